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

/// Fills small enclosed holes of `depth_mm` (row-major, `width × height`, NaN = no depth) in
/// place. Returns the mask of filled pixels (same layout) and a summary.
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
    if depth_mm.len() != n || width < 3 || height < 3 || options.max_hole_area_px == 0 {
        return (filled, report);
    }
    let mut visited = vec![false; n];
    // Index of a pixel inside the hole being solved (u32::MAX elsewhere); reset after use.
    let mut local = vec![u32::MAX; n];
    let mut queue = VecDeque::new();
    let mut component: Vec<usize> = Vec::new();

    for start in 0..n {
        if visited[start] || has_depth(depth_mm[start]) {
            continue;
        }
        // Flood the whole region so it is visited once, keeping its pixels only while it is
        // small enough to be filled.
        component.clear();
        let mut area = 0usize;
        let mut touches_border = false;
        visited[start] = true;
        queue.push_back(start);
        while let Some(i) = queue.pop_front() {
            area += 1;
            if area <= options.max_hole_area_px {
                component.push(i);
            }
            let (x, y) = (i % width, i / width);
            if x == 0 || y == 0 || x == width - 1 || y == height - 1 {
                touches_border = true;
            }
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let (nx, ny) = (x as isize + dx, y as isize + dy);
                    if nx < 0 || ny < 0 || nx >= width as isize || ny >= height as isize {
                        continue;
                    }
                    let j = ny as usize * width + nx as usize;
                    if !visited[j] && !has_depth(depth_mm[j]) {
                        visited[j] = true;
                        queue.push_back(j);
                    }
                }
            }
        }
        if touches_border {
            continue;
        }
        if area > options.max_hole_area_px {
            report.holes_too_large += 1;
            continue;
        }
        solve_laplace(width, depth_mm, &component, &mut local);
        for &i in &component {
            filled[i] = true;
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
