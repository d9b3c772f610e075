//! Stage 4: phase residues and Goldstein-style branch cuts.
//!
//! A residue is a 2×2 pixel loop `(x, y) → (x+1, y) → (x+1, y+1) → (x, y+1)` whose wrapped
//! phase differences sum to ±2π (charge ±1) instead of 0; it sits at the loop's top-left pixel.
//! Unwrapping along a path that encircles a residue gains 2π, so residues are neutralised by
//! branch cuts that unwrapping may not cross: greedily, from the image centre outwards, each
//! unpaired residue is joined to the nearest unpaired residue of opposite charge when that is
//! nearer than the mask border (or image edge), otherwise to that border. Cuts are 8-connected
//! pixel lines, which a 4-connected flood fill cannot cross.

use super::filter::Plane;
use super::gabor::wrap;
use rayon::prelude::*;

/// One residue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Residue {
    /// Column of the loop's top-left pixel.
    pub x: u32,
    /// Row of the loop's top-left pixel.
    pub y: u32,
    /// +1 or −1.
    pub charge: i8,
}

/// Finds residues in every 2×2 loop whose four pixels are valid.
pub fn find_residues(wrapped: &Plane, valid: &[bool]) -> Vec<Residue> {
    let (w, h) = (wrapped.width, wrapped.height);
    if w < 2 || h < 2 {
        return Vec::new();
    }
    let p = &wrapped.data;
    (0..h - 1)
        .into_par_iter()
        .flat_map_iter(|y| {
            let mut row = Vec::new();
            for x in 0..w - 1 {
                let (a, b, c, d) = (
                    y * w + x,
                    y * w + x + 1,
                    (y + 1) * w + x + 1,
                    (y + 1) * w + x,
                );
                if !(valid[a] && valid[b] && valid[c] && valid[d]) {
                    continue;
                }
                let sum =
                    wrap(p[b] - p[a]) + wrap(p[c] - p[b]) + wrap(p[d] - p[c]) + wrap(p[a] - p[d]);
                let charge = (sum / std::f32::consts::TAU).round() as i32;
                if charge != 0 {
                    row.push(Residue {
                        x: x as u32,
                        y: y as u32,
                        charge: charge.signum() as i8,
                    });
                }
            }
            row
        })
        .collect()
}

/// Branch cuts drawn for a set of residues.
#[derive(Debug, Clone)]
pub struct BranchCuts {
    /// `true` on cut pixels (row-major, image-sized).
    pub cut: Vec<bool>,
    /// Number of cuts drawn (pairs plus cuts to the border).
    pub count: usize,
    /// Cuts between two residues of opposite charge.
    pub pairs: usize,
    /// Cuts from a residue to the mask border or image edge.
    pub to_border: usize,
}

/// Largest distance (px) searched for a partner or the border.
pub const MAX_CUT_LENGTH: u32 = 48;
/// Spatial hash cell size (px).
const CELL: u32 = 16;

/// Marks the pixels of an 8-connected line from (x0, y0) to (x1, y1).
fn draw_line(cut: &mut [bool], w: usize, (x0, y0): (i64, i64), (x1, y1): (i64, i64)) {
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    loop {
        cut[y as usize * w + x as usize] = true;
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// The nearest pixel (Chebyshev rings) that is invalid, or just outside the image (clamped to
/// its edge), within `max_r`; returns the point and its Euclidean distance squared.
fn nearest_border(
    valid: &[bool],
    w: usize,
    h: usize,
    x: i64,
    y: i64,
    max_r: i64,
) -> Option<((i64, i64), i64)> {
    let mut best: Option<((i64, i64), i64)> = None;
    for r in 1..=max_r {
        if let Some((_, d2)) = best
            && d2 <= r * r
        {
            break;
        }
        for (px, py) in ring(x, y, r) {
            let outside = px < 0 || py < 0 || px >= w as i64 || py >= h as i64;
            if outside || !valid[py as usize * w + px as usize] {
                let d2 = (px - x).pow(2) + (py - y).pow(2);
                let pt = (px.clamp(0, w as i64 - 1), py.clamp(0, h as i64 - 1));
                if best.is_none_or(|(_, b)| d2 < b) {
                    best = Some((pt, d2));
                }
            }
        }
    }
    best
}

/// Points of the square ring of Chebyshev radius `r` around (x, y).
fn ring(x: i64, y: i64, r: i64) -> impl Iterator<Item = (i64, i64)> {
    (-r..=r)
        .flat_map(move |d| [(x + d, y - r), (x + d, y + r)])
        .chain((-r + 1..r).flat_map(move |d| [(x - r, y + d), (x + r, y + d)]))
}

/// Pairs residues greedily (centre outwards) and draws the branch cuts.
pub fn branch_cuts(
    residues: &[Residue],
    valid: &[bool],
    width: usize,
    height: usize,
) -> BranchCuts {
    let mut out = BranchCuts {
        cut: vec![false; width * height],
        count: 0,
        pairs: 0,
        to_border: 0,
    };
    if residues.is_empty() {
        return out;
    }
    let (cx, cy) = (width as i64 / 2, height as i64 / 2);
    let mut order: Vec<usize> = (0..residues.len()).collect();
    let dist_c = |r: &Residue| (r.x as i64 - cx).pow(2) + (r.y as i64 - cy).pow(2);
    order.sort_by_key(|&i| dist_c(&residues[i]));
    let gw = (width as u32).div_ceil(CELL) as usize;
    let gh = (height as u32).div_ceil(CELL) as usize;
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); gw * gh];
    for (i, r) in residues.iter().enumerate() {
        grid[(r.y / CELL) as usize * gw + (r.x / CELL) as usize].push(i);
    }
    let mut paired = vec![false; residues.len()];
    let max_r = i64::from(MAX_CUT_LENGTH);
    for &i in &order {
        if paired[i] {
            continue;
        }
        paired[i] = true;
        let r = residues[i];
        let (x, y) = (i64::from(r.x), i64::from(r.y));
        let border = nearest_border(valid, width, height, x, y, max_r);
        let limit2 = border.map_or(max_r * max_r, |(_, d2)| d2);
        // Nearest unpaired opposite charge within the limit.
        let cells = (limit2 as f64).sqrt().ceil() as i64 / i64::from(CELL) + 1;
        let (gx, gy) = (x / i64::from(CELL), y / i64::from(CELL));
        let mut best: Option<(usize, i64)> = None;
        for qy in (gy - cells).max(0)..=(gy + cells).min(gh as i64 - 1) {
            for qx in (gx - cells).max(0)..=(gx + cells).min(gw as i64 - 1) {
                for &j in &grid[qy as usize * gw + qx as usize] {
                    let o = residues[j];
                    if paired[j] || o.charge == r.charge {
                        continue;
                    }
                    let d2 = (i64::from(o.x) - x).pow(2) + (i64::from(o.y) - y).pow(2);
                    if d2 <= limit2 && best.is_none_or(|(_, b)| d2 < b) {
                        best = Some((j, d2));
                    }
                }
            }
        }
        if let Some((j, _)) = best {
            paired[j] = true;
            let o = residues[j];
            draw_line(
                &mut out.cut,
                width,
                (x, y),
                (i64::from(o.x), i64::from(o.y)),
            );
            out.pairs += 1;
        } else {
            let target = border.map(|(p, _)| p).unwrap_or_else(|| {
                // No border within reach: the nearest image edge.
                let candidates = [
                    (0, y),
                    (width as i64 - 1, y),
                    (x, 0),
                    (x, height as i64 - 1),
                ];
                let d = |p: &(i64, i64)| (p.0 - x).abs() + (p.1 - y).abs();
                candidates.into_iter().min_by_key(d).unwrap_or((x, y))
            });
            draw_line(&mut out.cut, width, (x, y), target);
            out.to_border += 1;
        }
        out.count += 1;
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A ramp plus a vortex pair: +1 at (20.5, 30.5) and −1 at (40.5, 30.5).
    pub(crate) fn vortex_pair(w: usize, h: usize) -> Plane {
        let mut p = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f64, y as f64);
                let v = (yf - 30.5).atan2(xf - 20.5) - (yf - 30.5).atan2(xf - 40.5) + 0.3 * xf;
                p.data[y * w + x] = wrap(v as f32);
            }
        }
        p
    }

    #[test]
    fn vortex_pair_is_found_and_paired_with_one_cut() {
        let (w, h) = (64, 64);
        let p = vortex_pair(w, h);
        let valid = vec![true; w * h];
        let res = find_residues(&p, &valid);
        assert_eq!(res.len(), 2, "residues {res:?}");
        assert!(
            res.contains(&Residue {
                x: 20,
                y: 30,
                charge: 1
            }),
            "{res:?}"
        );
        assert!(
            res.contains(&Residue {
                x: 40,
                y: 30,
                charge: -1
            }),
            "{res:?}"
        );
        let cuts = branch_cuts(&res, &valid, w, h);
        assert_eq!((cuts.count, cuts.pairs, cuts.to_border), (1, 1, 0));
        for x in 20..=40 {
            assert!(cuts.cut[30 * w + x], "cut pixel ({x}, 30) missing");
        }
        assert_eq!(cuts.cut.iter().filter(|&&c| c).count(), 21);
    }

    #[test]
    fn lone_residue_is_cut_to_the_border() {
        let (w, h) = (64, 64);
        let mut p = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                p.data[y * w + x] = ((y as f64 - 10.5).atan2(x as f64 - 50.5)) as f32;
            }
        }
        let valid = vec![true; w * h];
        let res = find_residues(&p, &valid);
        assert_eq!(res.len(), 1);
        let cuts = branch_cuts(&res, &valid, w, h);
        assert_eq!((cuts.pairs, cuts.to_border), (0, 1));
        // The nearest edge is the top one, 10 px away.
        assert!(
            cuts.cut[50] || cuts.cut[49] || cuts.cut[51],
            "cut does not reach the top edge"
        );
    }

    #[test]
    fn no_residues_in_masked_or_smooth_input() {
        let p = Plane::filled(16, 16, f32::NAN);
        assert!(find_residues(&p, &[false; 256]).is_empty());
        let smooth = Plane::filled(16, 16, 1.0);
        assert!(find_residues(&smooth, &[true; 256]).is_empty());
        let cuts = branch_cuts(&[], &[true; 256], 16, 16);
        assert_eq!(cuts.count, 0);
    }
}
