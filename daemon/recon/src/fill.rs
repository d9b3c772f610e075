//! Small-hole filling of a depth map (DESIGN.md §2 step 8).
//!
//! A *hole* is a connected region (8-connectivity) of camera pixels without depth. Only holes
//! that are small (at most [`FillOptions::max_hole_area_px`] pixels) and enclosed by valid depth
//! on all sides (they do not touch the image border) are filled; the background around the
//! silhouette is one large region connected to the border, so neither it nor notches in the
//! silhouette are ever filled. Depth is never invented over large holes.
//!
//! Filling solves Laplace's equation with the surrounding valid depth as Dirichlet boundary
//! (harmonic inpainting, successive over-relaxation). It interpolates **inverse depth** `1/z`
//! rather than `z`: for a pinhole camera `1/z` of a plane is an affine function of the pixel
//! coordinates, so a hole in a plane is filled exactly (up to lens distortion), whatever its
//! tilt. Filled pixels are reported in a separate mask.

use std::collections::VecDeque;

/// Knobs of hole filling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FillOptions {
    /// Largest hole (camera pixels) that is filled; larger holes stay empty. 0 disables
    /// filling.
    pub max_hole_area_px: usize,
}

impl Default for FillOptions {
    fn default() -> Self {
        Self {
            max_hole_area_px: 200,
        }
    }
}

/// What hole filling did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FillReport {
    /// Pixels that received depth.
    pub filled_px: usize,
    /// Holes that were filled.
    pub holes_filled: usize,
    /// Enclosed holes left empty because they are larger than the limit.
    pub holes_too_large: usize,
}

/// True when a depth sample is usable (finite and in front of the camera).
fn has_depth(z_mm: f32) -> bool {
    z_mm.is_finite() && z_mm > 0.0
}

/// A run of consecutive pixels without depth in one row: `x0..=x1` of row `y`.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: u32,
    x0: u32,
    x1: u32,
}

/// Union-find root of run `i`, halving the path on the way.
fn root(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let up = parent[parent[i as usize] as usize];
        parent[i as usize] = up;
        i = up;
    }
    i
}

/// The runs of pixels without depth, row by row (raster order), and for each row the index
/// of its first run (`row_start[y]..row_start[y + 1]`).
fn runs_without_depth(width: usize, height: usize, depth_mm: &[f32]) -> (Vec<Run>, Vec<usize>) {
    let mut runs = Vec::new();
    let mut row_start = Vec::with_capacity(height + 1);
    for (y, row) in depth_mm.chunks_exact(width).enumerate() {
        row_start.push(runs.len());
        let mut open: Option<usize> = None;
        for (x, &z) in row.iter().enumerate() {
            match (has_depth(z), open) {
                (false, None) => open = Some(x),
                (true, Some(x0)) => {
                    runs.push(Run {
                        y: y as u32,
                        x0: x0 as u32,
                        x1: x as u32 - 1,
                    });
                    open = None;
                }
                _ => {}
            }
        }
        if let Some(x0) = open {
            runs.push(Run {
                y: y as u32,
                x0: x0 as u32,
                x1: width as u32 - 1,
            });
        }
    }
    row_start.push(runs.len());
    (runs, row_start)
}

/// Fills small enclosed holes of `depth_mm` (row-major, `width × height`, NaN = no depth) in
/// place. Returns the mask of filled pixels (same layout) and a summary.
///
/// The regions without depth are found as runs of pixels per row joined across rows
/// (8-connectivity, union-find over runs), so the large background costs one scan of the
/// image, not a flood fill; each small enclosed hole is then flooded on its own (from its
/// first pixel in raster order, breadth first) for the solver.
///
/// # Panics
/// Never; a `depth_mm` whose length is not `width × height` is left untouched and reported as
/// nothing filled.
pub fn fill_small_holes(
    width: usize,
    height: usize,
    depth_mm: &mut [f32],
    options: &FillOptions,
) -> (Vec<bool>, FillReport) {
    let n = width * height;
    let mut filled = vec![false; depth_mm.len()];
    let mut report = FillReport::default();
    if depth_mm.len() != n
        || width < 3
        || height < 3
        || options.max_hole_area_px == 0
        || n >= u32::MAX as usize
    {
        return (filled, report);
    }
    let (runs, row_start) = runs_without_depth(width, height, depth_mm);
    // Join each run with the runs of the row above that touch it (8-connectivity: their
    // x ranges overlap once widened by one pixel).
    let mut parent: Vec<u32> = (0..runs.len() as u32).collect();
    for y in 1..height {
        let (above, here) = (
            row_start[y - 1]..row_start[y],
            row_start[y]..row_start[y + 1],
        );
        let mut a = above.start;
        for r in here {
            let run = runs[r];
            // Runs of the row above ending left of this one's widened start never touch it
            // nor any later run of this row.
            while a < above.end && runs[a].x1 + 1 < run.x0 {
                a += 1;
            }
            let mut b = a;
            while b < above.end && runs[b].x0 <= run.x1 + 1 {
                let (ra, rb) = (root(&mut parent, r as u32), root(&mut parent, b as u32));
                if ra != rb {
                    // The smaller index stays the root: the root is the region's first run.
                    let (lo, hi) = (ra.min(rb), ra.max(rb));
                    parent[hi as usize] = lo;
                }
                b += 1;
            }
        }
    }
    // Area and border contact per region (indexed by its root run).
    let mut area = vec![0usize; runs.len()];
    let mut touches_border = vec![false; runs.len()];
    for (i, run) in runs.iter().enumerate() {
        let r = root(&mut parent, i as u32) as usize;
        area[r] += (run.x1 - run.x0 + 1) as usize;
        touches_border[r] |= run.y == 0
            || run.y as usize == height - 1
            || run.x0 == 0
            || run.x1 as usize == width - 1;
    }

    // Per-pixel scratch, only once a hole is to be filled: flood marks and the solver's
    // local indices (u32::MAX elsewhere; reset after use).
    let mut scratch: Option<(Vec<bool>, Vec<u32>)> = None;
    let mut queue = VecDeque::new();
    let mut component: Vec<usize> = Vec::new();
    // Roots are the regions' first runs, so regions come in the raster order of their first
    // pixel.
    for (i, run) in runs.iter().enumerate() {
        if parent[i] as usize != i || touches_border[i] {
            continue;
        }
        if area[i] > options.max_hole_area_px {
            report.holes_too_large += 1;
            continue;
        }
        let (visited, local) = scratch.get_or_insert_with(|| (vec![false; n], vec![u32::MAX; n]));
        let start = run.y as usize * width + run.x0 as usize;
        component.clear();
        visited[start] = true;
        queue.push_back(start);
        while let Some(p) = queue.pop_front() {
            component.push(p);
            // The hole does not touch the border: all eight neighbours exist.
            for j in [
                p - width - 1,
                p - width,
                p - width + 1,
                p - 1,
                p + 1,
                p + width - 1,
                p + width,
                p + width + 1,
            ] {
                if !visited[j] && !has_depth(depth_mm[j]) {
                    visited[j] = true;
                    queue.push_back(j);
                }
            }
        }
        solve_laplace(width, depth_mm, &component, local);
        for &p in &component {
            filled[p] = true;
        }
        report.filled_px += component.len();
        report.holes_filled += 1;
    }
    (filled, report)
}

/// Harmonic inpainting of inverse depth over one enclosed hole (`pixels`), writing depth back.
/// Every 4-neighbour of a hole pixel exists (the hole does not touch the border) and is either
/// in the hole or has depth.
fn solve_laplace(width: usize, depth_mm: &mut [f32], pixels: &[usize], local: &mut [u32]) {
    for (k, &i) in pixels.iter().enumerate() {
        local[i] = k as u32;
    }
    // Per hole pixel: the four neighbours, each either another hole pixel (its local index) or
    // a fixed boundary value of inverse depth.
    enum Neighbour {
        Hole(usize),
        Fixed(f64),
    }
    let mut neighbours: Vec<[Neighbour; 4]> = Vec::with_capacity(pixels.len());
    let mut boundary_sum = 0.0f64;
    let mut boundary_count = 0usize;
    for &i in pixels {
        let around = [i - 1, i + 1, i - width, i + width];
        let nb = around.map(|j| {
            if local[j] != u32::MAX {
                Neighbour::Hole(local[j] as usize)
            } else {
                let inv = 1.0 / f64::from(depth_mm[j]);
                boundary_sum += inv;
                boundary_count += 1;
                Neighbour::Fixed(inv)
            }
        });
        neighbours.push(nb);
    }
    let start = if boundary_count > 0 {
        boundary_sum / boundary_count as f64
    } else {
        0.0
    };
    let mut value = vec![start; pixels.len()];
    // Over-relaxation factor close to the optimum for a square of the hole's extent.
    let extent = (pixels.len() as f64).sqrt() + 2.0;
    let omega = 2.0 / (1.0 + (std::f64::consts::PI / extent).sin());
    let tolerance = start.abs() * 1e-13;
    for _ in 0..20_000 {
        let mut max_change = 0.0f64;
        for k in 0..value.len() {
            let sum: f64 = neighbours[k]
                .iter()
                .map(|nb| match nb {
                    Neighbour::Hole(m) => value[*m],
                    Neighbour::Fixed(v) => *v,
                })
                .sum();
            let change = omega * (0.25 * sum - value[k]);
            value[k] += change;
            max_change = max_change.max(change.abs());
        }
        if max_change <= tolerance {
            break;
        }
    }
    for (k, &i) in pixels.iter().enumerate() {
        depth_mm[i] = (1.0 / value[k]) as f32;
        local[i] = u32::MAX;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Depth (mm) of the plane `n · X = d` seen by a pinhole camera (f = 1000 px, centre at
    /// (w/2, h/2)) at pixel (x, y).
    fn plane_depth(x: usize, y: usize, w: usize, h: usize) -> f32 {
        let (f, cx, cy) = (1000.0, w as f64 / 2.0, h as f64 / 2.0);
        let (a, b) = ((x as f64 - cx) / f, (y as f64 - cy) / f);
        // Tilted plane through (0, 0, 600 mm) with normal (0.3, -0.2, 1).
        let n = [0.3, -0.2, 1.0];
        let d = 600.0;
        (d / (n[0] * a + n[1] * b + n[2])) as f32
    }

    fn plane(w: usize, h: usize) -> Vec<f32> {
        (0..w * h)
            .map(|i| plane_depth(i % w, i / w, w, h))
            .collect()
    }

    fn punch(depth: &mut [f32], w: usize, x0: usize, y0: usize, side: usize) -> Vec<usize> {
        let mut out = Vec::new();
        for y in y0..y0 + side {
            for x in x0..x0 + side {
                depth[y * w + x] = f32::NAN;
                out.push(y * w + x);
            }
        }
        out
    }

    #[test]
    fn small_hole_in_a_tilted_plane_is_filled_within_0_01_mm() {
        let (w, h) = (80, 60);
        let mut depth = plane(w, h);
        let hole = punch(&mut depth, w, 30, 20, 14); // 196 px ≤ 200
        let (filled, report) = fill_small_holes(w, h, &mut depth, &FillOptions::default());
        assert_eq!(report.filled_px, 196);
        assert_eq!(report.holes_filled, 1);
        let mut worst = 0.0f32;
        for &i in &hole {
            let truth = plane_depth(i % w, i / w, w, h);
            worst = worst.max((depth[i] - truth).abs());
        }
        assert!(worst < 0.01, "worst error {worst} mm");
        // The mask marks exactly the filled pixels.
        let marked: Vec<usize> = (0..w * h).filter(|&i| filled[i]).collect();
        assert_eq!(marked, hole);
    }

    #[test]
    fn irregular_hole_on_a_plane_is_filled_within_0_01_mm() {
        let (w, h) = (64, 64);
        let mut depth = plane(w, h);
        let mut hole = Vec::new();
        for y in 10..30usize {
            for x in 10..40usize {
                let inside = (x as i32 - 25).pow(2) / 4 + (y as i32 - 20).pow(2) < 30;
                if inside {
                    depth[y * w + x] = f32::NAN;
                    hole.push(y * w + x);
                }
            }
        }
        assert!(hole.len() > 50 && hole.len() <= 200, "{}", hole.len());
        let (filled, _) = fill_small_holes(w, h, &mut depth, &FillOptions::default());
        for &i in &hole {
            assert!(filled[i]);
            let truth = plane_depth(i % w, i / w, w, h);
            assert!((depth[i] - truth).abs() < 0.01, "pixel {i}");
        }
    }

    #[test]
    fn large_hole_stays_empty() {
        let (w, h) = (80, 60);
        let mut depth = plane(w, h);
        let hole = punch(&mut depth, w, 20, 20, 15); // 225 px > 200
        let (filled, report) = fill_small_holes(w, h, &mut depth, &FillOptions::default());
        assert_eq!(report.filled_px, 0);
        assert_eq!(report.holes_too_large, 1);
        assert!(hole.iter().all(|&i| depth[i].is_nan() && !filled[i]));
        assert!(filled.iter().all(|f| !f));
    }

    #[test]
    fn holes_touching_the_border_or_the_background_are_never_filled() {
        let (w, h) = (60, 40);
        let mut depth = plane(w, h);
        // Background on the right third, with a small notch into the surface (silhouette).
        for y in 0..h {
            for x in 40..w {
                depth[y * w + x] = f32::NAN;
            }
        }
        let notch = punch(&mut depth, w, 36, 10, 4);
        // A small hole at the top border.
        let edge = punch(&mut depth, w, 5, 0, 3);
        // A one-pixel hole touching the background only diagonally belongs to it (a bump of
        // the background at (39, 25), the hole at (38, 24)).
        depth[25 * w + 39] = f32::NAN;
        depth[24 * w + 38] = f32::NAN;
        let before_nan = depth.iter().filter(|z| z.is_nan()).count();
        let (filled, report) = fill_small_holes(w, h, &mut depth, &FillOptions::default());
        assert_eq!(report.filled_px, 0);
        assert_eq!(depth.iter().filter(|z| z.is_nan()).count(), before_nan);
        assert!(notch.iter().chain(&edge).all(|&i| !filled[i]));
        assert!(!filled[24 * w + 38]);
    }

    #[test]
    fn two_holes_one_small_one_large() {
        let (w, h) = (100, 60);
        let mut depth = plane(w, h);
        let small = punch(&mut depth, w, 10, 10, 5);
        let large = punch(&mut depth, w, 50, 10, 20);
        let (filled, report) = fill_small_holes(w, h, &mut depth, &FillOptions::default());
        assert_eq!(report.filled_px, 25);
        assert_eq!(report.holes_filled, 1);
        assert_eq!(report.holes_too_large, 1);
        assert!(small.iter().all(|&i| filled[i] && depth[i].is_finite()));
        assert!(large.iter().all(|&i| !filled[i] && depth[i].is_nan()));
    }

    /// What should be filled, by a plain flood fill of each region without depth: the
    /// pixels of enclosed regions of at most `max` pixels, and the number of enclosed larger
    /// ones.
    fn reference(w: usize, h: usize, depth: &[f32], max: usize) -> (Vec<bool>, usize) {
        let mut seen = vec![false; w * h];
        let mut fill = vec![false; w * h];
        let mut too_large = 0;
        for start in 0..w * h {
            if seen[start] || has_depth(depth[start]) {
                continue;
            }
            seen[start] = true;
            let (mut stack, mut region, mut border) = (vec![start], Vec::new(), false);
            while let Some(i) = stack.pop() {
                region.push(i);
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                border |= x == 0 || y == 0 || x == w as i64 - 1 || y == h as i64 - 1;
                for (dx, dy) in [
                    (-1, -1),
                    (0, -1),
                    (1, -1),
                    (-1, 0),
                    (1, 0),
                    (-1, 1),
                    (0, 1),
                    (1, 1),
                ] {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= 0 && ny >= 0 && nx < w as i64 && ny < h as i64 {
                        let j = ny as usize * w + nx as usize;
                        if !seen[j] && !has_depth(depth[j]) {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
            if !border && region.len() <= max {
                region.iter().for_each(|&i| fill[i] = true);
            } else if !border {
                too_large += 1;
            }
        }
        (fill, too_large)
    }

    #[test]
    fn random_holes_are_filled_exactly_where_a_plain_flood_fill_says() {
        let (w, h) = (97, 71);
        // A deterministic pseudo-random pattern of holes of all sizes and shapes: blobs
        // around random centres, some merging, some on the border, some large.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move |m: u64| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state % m
        };
        let (mut holes_filled, mut holes_too_large) = (0, 0);
        for round in 0..20 {
            let mut depth = plane(w, h);
            for _ in 0..30 {
                let (cx, cy) = (next(w as u64) as i64, next(h as u64) as i64);
                let (rx, ry) = (next(9) as i64, next(6) as i64);
                for y in (cy - ry).max(0)..(cy + ry + 1).min(h as i64) {
                    for x in (cx - rx).max(0)..(cx + rx + 1).min(w as i64) {
                        if next(4) > 0 {
                            depth[y as usize * w + x as usize] = f32::NAN;
                        }
                    }
                }
            }
            // Non-positive depth counts as missing too.
            depth[next((w * h) as u64) as usize] = -1.0;
            let (expected, too_large) = reference(w, h, &depth, 200);
            let (filled, report) = fill_small_holes(w, h, &mut depth, &FillOptions::default());
            assert_eq!(filled, expected, "round {round}");
            assert_eq!(report.holes_too_large, too_large, "round {round}");
            assert_eq!(report.filled_px, expected.iter().filter(|&&f| f).count());
            assert!((0..w * h).all(|i| !filled[i] || has_depth(depth[i])));
            holes_filled += report.holes_filled;
            holes_too_large += report.holes_too_large;
        }
        // The pattern exercises both outcomes.
        assert!(
            holes_filled > 20 && holes_too_large > 5,
            "{holes_filled} {holes_too_large}"
        );
    }

    #[test]
    fn disabled_or_malformed_input_fills_nothing() {
        let (w, h) = (20, 20);
        let mut depth = plane(w, h);
        punch(&mut depth, w, 5, 5, 3);
        let off = FillOptions {
            max_hole_area_px: 0,
        };
        let (_, report) = fill_small_holes(w, h, &mut depth, &off);
        assert_eq!(report.filled_px, 0);
        let (filled, report) = fill_small_holes(w + 1, h, &mut depth, &FillOptions::default());
        assert_eq!(report.filled_px, 0);
        assert_eq!(filled.len(), depth.len());
        // All-NaN input (fully masked) is one border region: nothing to fill, no panic.
        let mut empty = vec![f32::NAN; w * h];
        let (_, report) = fill_small_holes(w, h, &mut empty, &FillOptions::default());
        assert_eq!(report, FillReport::default());
    }
}
