//! Spatial checks and smoothing of the phase-shift decoder's projector coordinates, after
//! temporal unwrapping.
//!
//! Temporal unwrapping decides each pixel's period alone. Where that decision is wrong — a
//! pixel that mixes two surfaces through the camera's PSF at an occlusion step, or a dim pixel
//! whose coarse phase is noise — the coordinate is off by whole fine (or coarse) periods and
//! no longer continues the surface around it. [`spatial_mask`] keeps a pixel only if it
//! continues a smooth surface in two non-collinear directions: for a direction `d`, the
//! pixel and its neighbours `p + d`, `p + 2d` are all decoded, the first step is under half
//! a fine period and the second difference `T(p+2d) − 2T(p+d) + T(p)` is under a quarter of
//! one. A pixel on the right period passes from its own surface's side (edge pixels too); a
//! pixel one period off passes at most along a line of pixels that are off the same way.
//!
//! [`fit_plane`] then replaces every decoded coordinate by the value at the pixel of a
//! modulation²-weighted (inverse-variance) least-squares plane through its `3 × 3`
//! neighbours on the same surface (within half a fine period). A plane is exact on a linear
//! ramp whatever the weights, so one-sided windows at edges stay unbiased; on a full window
//! of equal weights it is the mean, cutting the noise of each coordinate by 3.

use rayon::prelude::*;

/// The eight neighbour directions; direction `i + 4 (mod 8)` is opposite to `i`.
const DIRECTIONS: [(isize, isize); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

/// Largest first difference to a neighbour on the same surface, in fine periods, and in
/// projector px: whichever is smaller. With coarse pitches (SLStudio's 114 px) half a period
/// would let the plane fit blend a surface with the one behind an occlusion step; a surface
/// whose coordinate changes by 6 projector px per camera px compresses the fringes far
/// beyond what the booth (≈ 1 projector px per camera px) decodes anyway. Measured on the
/// real skull scan (`tests/tests/skull.rs`): without the 6 px bound 17 points were off by
/// more than 5 mm, with it none.
const MAX_STEP_PERIODS: f32 = 0.5;
/// See [`MAX_STEP_PERIODS`].
const MAX_STEP_PX: f32 = 6.0;

/// Largest second difference along a direction that still continues the surface, in fine
/// periods. Noise of a second difference at the weakest modulation kept (0.02 at σ 2 DN,
/// 0.57 projector px per pixel on the booth's 12.8 px pitch) is ≈ 1.4 px; a quarter of the
/// pitch is 3.2 px, while a pixel one period off is off by a whole pitch.
const MAX_SECOND_DIFFERENCE_PERIODS: f32 = 0.25;
/// The same bound in projector px (whichever is smaller; see [`MAX_STEP_PERIODS`]).
const MAX_SECOND_DIFFERENCE_PX: f32 = 3.0;

/// Phase noise scales with the pitch: on a very coarse single-level pattern (the live
/// preview's one period across 1280 projector px, noise ≈ 4 px at σ 2 DN) the px bounds above,
/// set for pitches up to SLStudio's 114 px, would mask every pixel. The bounds in px therefore
/// never fall below these fractions of the pitch; for pitches ≤ 150 px they change nothing.
const NOISE_STEP_PERIODS: f32 = 0.04;
/// See [`NOISE_STEP_PERIODS`].
const NOISE_SECOND_DIFFERENCE_PERIODS: f32 = 0.02;

/// Largest first and second differences that still continue a surface, projector px, for a
/// fine pitch of `pitch` projector px.
fn continuation_bounds(pitch: f32) -> (f32, f32) {
    let max_step = (MAX_STEP_PERIODS * pitch).min(MAX_STEP_PX.max(NOISE_STEP_PERIODS * pitch));
    let max_second = (MAX_SECOND_DIFFERENCE_PERIODS * pitch)
        .min(MAX_SECOND_DIFFERENCE_PX.max(NOISE_SECOND_DIFFERENCE_PERIODS * pitch));
    (max_step, max_second)
}

/// Half-width of the plane fit's window (camera px).
pub(super) const FIT_RADIUS: usize = 1;

/// Whether a set of supported directions (bit `i` = direction `i`) holds two that are not
/// opposite, i.e. not collinear.
const fn two_non_collinear(bits: u8) -> bool {
    let mut i = 0;
    while i < 8 {
        if bits & (1 << i) != 0 {
            let others = bits & !(1 << i) & !(1 << ((i + 4) % 8));
            if others != 0 {
                return true;
            }
        }
        i += 1;
    }
    false
}

/// [`two_non_collinear`] for every bit set.
const NON_COLLINEAR: [bool; 256] = {
    let mut table = [false; 256];
    let mut bits = 0;
    while bits < 256 {
        table[bits] = two_non_collinear(bits as u8);
        bits += 1;
    }
    table
};

/// Passes of the edge test: each peels one layer of weak pixels off the decoded region's
/// edges (see `EDGE_MODULATION_FACTOR` in the decoder for the measurement).
const EDGE_PASSES: usize = 1;

/// Most passes of the continuation test: a pass can take away the support of a pixel that
/// the previous one kept.
const MAX_CONTINUATION_PASSES: usize = 4;

/// Clears `mask` (1 = decoded) where a pixel is weak on an edge or does not continue a smooth
/// surface on every axis. First [`EDGE_PASSES`] times, a pixel with an undecoded 8-neighbour
/// (or on the image border) whose `modulation` is below `edge_min_modulation` is masked;
/// then, until nothing changes (at most [`MAX_CONTINUATION_PASSES`]), a pixel that does not
/// continue a smooth surface in two non-collinear directions on every axis. `axes` are the
/// coordinate planes (projector px) with their finest pitch (projector px). Masked pixels
/// get NaN coordinates. Returns the number of pixels it masked.
pub(super) fn spatial_mask(
    axes: &mut [(&mut [f32], f32)],
    mask: &mut [f32],
    modulation: &[f32],
    edge_min_modulation: f32,
    w: usize,
) -> usize {
    let h = mask.len() / w.max(1);
    let mut removed = 0;
    for _ in 0..EDGE_PASSES {
        removed += mask_pass(mask, w, |before, x, y| {
            modulation[y * w + x] >= edge_min_modulation || !on_edge(before, w, h, x, y)
        });
    }
    let planes: Vec<(&[f32], f32)> = axes.iter().map(|(c, p)| (&**c, *p)).collect();
    // The first continuation pass looks at every pixel, a row and a direction at a time (so
    // it vectorises); a pixel's support depends only on pixels up to 2 px away, so later
    // passes only look again around the pixels the previous pass removed.
    let mut last = continuation_first_pass(&planes, mask, w);
    removed += last.len();
    let mut seen = vec![0u8; mask.len()];
    for pass in 1..MAX_CONTINUATION_PASSES {
        if last.is_empty() {
            break;
        }
        // Marks are the pass number (MAX_CONTINUATION_PASSES < 256), so no clearing.
        let mark = pass as u8;
        let mut candidates = Vec::new();
        for &i in &last {
            let (x, y) = (i % w, i / w);
            for yy in y.saturating_sub(2)..(y + 3).min(h) {
                for q in yy * w + x.saturating_sub(2)..yy * w + (x + 3).min(w) {
                    if mask[q] != 0.0 && seen[q] != mark {
                        seen[q] = mark;
                        candidates.push(q);
                    }
                }
            }
        }
        // Jacobi order, as the first pass: decide every candidate on the mask before this
        // pass, then clear.
        let mask_before: &[f32] = mask;
        last = candidates
            .into_iter()
            .filter(|&q| {
                let (x, y) = (q % w, q / w);
                !planes.iter().all(|&(coords, pitch)| {
                    NON_COLLINEAR[usize::from(support(coords, mask_before, pitch, w, h, x, y))]
                })
            })
            .collect();
        for &q in &last {
            mask[q] = 0.0;
        }
        removed += last.len();
    }
    for (coords, _) in axes.iter_mut() {
        coords
            .par_iter_mut()
            .zip(mask.par_iter())
            .for_each(|(c, &m)| {
                if m == 0.0 {
                    *c = f32::NAN;
                }
            });
    }
    removed
}

/// One pass over the decoded pixels of `mask` (rows in parallel): clears those for which
/// `keep(mask before the pass, x, y)` is false; returns how many it cleared.
fn mask_pass<F>(mask: &mut [f32], w: usize, keep: F) -> usize
where
    F: Fn(&[f32], usize, usize) -> bool + Sync,
{
    let before = mask.to_vec();
    mask.par_chunks_mut(w)
        .enumerate()
        .map(|(y, row)| {
            let mut removed = 0;
            for (x, m) in row.iter_mut().enumerate() {
                if *m != 0.0 && !keep(&before, x, y) {
                    *m = 0.0;
                    removed += 1;
                }
            }
            removed
        })
        .sum()
}

/// The first continuation pass over every decoded pixel (rows in parallel): clears those
/// that do not continue a smooth surface in two non-collinear directions on every axis, as
/// [`support`] decides on the mask before the pass; returns their indices.
fn continuation_first_pass(planes: &[(&[f32], f32)], mask: &mut [f32], w: usize) -> Vec<usize> {
    let before = mask.to_vec();
    let h = mask.len() / w.max(1);
    let removed: Vec<Vec<usize>> = mask
        .par_chunks_mut(w)
        .enumerate()
        .map(|(y, row)| {
            let mut keep = vec![true; w];
            let mut bits = vec![0u8; w];
            for &(coords, pitch) in planes {
                support_row(coords, &before, pitch, w, h, y, &mut bits);
                for (k, &b) in keep.iter_mut().zip(&bits) {
                    *k &= NON_COLLINEAR[usize::from(b)];
                }
            }
            let mut removed = Vec::new();
            for (x, (m, &k)) in row.iter_mut().zip(&keep).enumerate() {
                if *m != 0.0 && !k {
                    *m = 0.0;
                    removed.push(y * w + x);
                }
            }
            removed
        })
        .collect();
    removed.concat()
}

/// [`support`] for every pixel of row `y` into `bits`, one direction at a time over the row.
fn support_row(
    coords: &[f32],
    mask: &[f32],
    pitch: f32,
    w: usize,
    h: usize,
    y: usize,
    bits: &mut [u8],
) {
    let (max_step, max_second) = continuation_bounds(pitch);
    let bits = &mut bits[..w];
    bits.fill(0);
    let centre = &coords[y * w..(y + 1) * w];
    for (i, &(dx, dy)) in DIRECTIONS.iter().enumerate() {
        let (Some(y1), Some(y2)) = (
            y.checked_add_signed(dy).filter(|&v| v < h),
            y.checked_add_signed(2 * dy).filter(|&v| v < h),
        ) else {
            continue;
        };
        // Pixels x whose neighbours x + dx and x + 2dx are inside the row.
        let lo = (-2 * dx).max(0) as usize;
        let hi = w.saturating_sub((2 * dx).max(0) as usize);
        if lo >= hi {
            continue;
        }
        let shifted = |row: usize, by: isize| {
            let start = (row * w + lo).wrapping_add_signed(by);
            start..start + (hi - lo)
        };
        let (c1, m1) = (&coords[shifted(y1, dx)], &mask[shifted(y1, dx)]);
        let (c2, m2) = (&coords[shifted(y2, 2 * dx)], &mask[shifted(y2, 2 * dx)]);
        let bit = 1u8 << i;
        for ((((b, &c0), (&c1, &m1)), &c2), &m2) in bits[lo..hi]
            .iter_mut()
            .zip(&centre[lo..hi])
            .zip(c1.iter().zip(m1))
            .zip(c2)
            .zip(m2)
        {
            let step = c1 - c0;
            let second = c2 - 2.0 * c1 + c0;
            let ok =
                (m1 != 0.0) & (m2 != 0.0) & (step.abs() < max_step) & (second.abs() < max_second);
            *b |= if ok { bit } else { 0 };
        }
    }
}

/// Whether pixel `(x, y)` has an undecoded 8-neighbour or lies on the image border.
fn on_edge(mask: &[f32], w: usize, h: usize, x: usize, y: usize) -> bool {
    if x == 0 || y == 0 || x + 1 >= w || y + 1 >= h {
        return true;
    }
    (y - 1..=y + 1).any(|yy| mask[yy * w + x - 1..=yy * w + x + 1].contains(&0.0))
}

/// Bit `i` set when the pixel `(x, y)` continues the surface in direction `i`.
fn support(coords: &[f32], mask: &[f32], pitch: f32, w: usize, h: usize, x: usize, y: usize) -> u8 {
    let (max_step, max_second) = continuation_bounds(pitch);
    let centre = coords[y * w + x];
    let mut bits = 0u8;
    for (i, &(dx, dy)) in DIRECTIONS.iter().enumerate() {
        let (Some(x2), Some(y2)) = (
            x.checked_add_signed(2 * dx).filter(|&v| v < w),
            y.checked_add_signed(2 * dy).filter(|&v| v < h),
        ) else {
            continue;
        };
        // (x2, y2) in range implies (x1, y1) in range.
        let (x1, y1) = (x.wrapping_add_signed(dx), y.wrapping_add_signed(dy));
        let (q1, q2) = (y1 * w + x1, y2 * w + x2);
        if mask[q1] == 0.0 || mask[q2] == 0.0 {
            continue;
        }
        let step = coords[q1] - centre;
        let second = coords[q2] - 2.0 * coords[q1] + centre;
        if step.abs() < max_step && second.abs() < max_second {
            bits |= 1 << i;
        }
    }
    bits
}

/// A plane fit's output: the fitted coordinates and, per pixel, the fitted value's variance
/// in units of the inverse weight (`[(XᵀWX)⁻¹]₀₀`; with weights `B²` and a coordinate noise
/// `κ / B` per pixel, the fitted value's variance is `κ²` times this). Infinite where a
/// pixel has neither weight nor a fit, NaN where it is not decoded.
pub(super) struct PlaneFit {
    pub(super) coords: Vec<f32>,
    pub(super) variance: Vec<f32>,
}

/// The coordinates after a `weight`-weighted least-squares plane fit over each decoded
/// pixel's `(2r+1)²` window, restricted to decoded neighbours within half a fine period
/// (`pitch`, projector px) of the pixel; NaN stays NaN. Pixels whose neighbours do not span
/// a plane (fewer than three non-collinear) keep their value (variance `1 / weight`). Rows
/// in parallel; each window offset is one pass over the row, so the loops vectorise.
pub(super) fn fit_plane(
    coords: &[f32],
    weight: &[f32],
    pitch: f32,
    w: usize,
    r: usize,
) -> PlaneFit {
    let w = w.max(1);
    let h = coords.len() / w;
    let (max_step, _) = continuation_bounds(pitch);
    let mut variance = vec![0.0f32; coords.len()];
    let mut out = coords.to_vec();
    out.par_chunks_mut(w)
        .zip(variance.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (row, variance_row))| {
            // Moments over offsets (dx, dy) of the weights and of t = T_q − T_p, per pixel:
            // Σw, Σw·dx, Σw·dy, Σw·dx², Σw·dy², Σw·dx·dy, Σw·t, Σw·t·dx, Σw·t·dy.
            let mut m = [(); 9].map(|()| vec![0.0f32; w]);
            let centre = &coords[y * w..(y + 1) * w];
            // Only decoded pixels are fitted: the span from the row's first to its last.
            variance_row.fill(f32::NAN);
            let Some(first) = centre.iter().position(|c| c.is_finite()) else {
                return;
            };
            let last = centre.iter().rposition(|c| c.is_finite()).unwrap_or(first);
            let span = first..last + 1;
            for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                let dy = yy as f32 - y as f32;
                let (c_row, w_row) = (&coords[yy * w..(yy + 1) * w], &weight[yy * w..(yy + 1) * w]);
                for d in -(r as isize)..=(r as isize) {
                    let lo = span.start.max(d.min(0).unsigned_abs());
                    let hi = span.end.min(w - d.max(0) as usize);
                    if lo >= hi {
                        continue;
                    }
                    let src = (lo as isize + d) as usize..(hi as isize + d) as usize;
                    let dx = d as f32;
                    let [s, sx, sy, sxx, syy, sxy, st, stx, sty] = &mut m;
                    for (i, (&tq, &wq)) in (lo..hi).zip(c_row[src.clone()].iter().zip(&w_row[src]))
                    {
                        let t = tq - centre[i];
                        // NaN (either side undecoded) fails the comparison.
                        let same_surface = t.abs() < max_step;
                        let wq = if same_surface { wq } else { 0.0 };
                        let t = if same_surface { t } else { 0.0 };
                        s[i] += wq;
                        sx[i] += wq * dx;
                        sy[i] += wq * dy;
                        sxx[i] += wq * dx * dx;
                        syy[i] += wq * dy * dy;
                        sxy[i] += wq * dx * dy;
                        st[i] += wq * t;
                        stx[i] += wq * t * dx;
                        sty[i] += wq * t * dy;
                    }
                }
            }
            let [s, sx, sy, sxx, syy, sxy, st, stx, sty] = &m;
            let own_weight = &weight[y * w..(y + 1) * w];
            for i in span {
                let (o, v) = (&mut row[i], &mut variance_row[i]);
                // Normal equations [s sx sy; sx sxx sxy; sy sxy syy] (a gx gy)ᵀ = (st stx sty)ᵀ;
                // the value at the pixel, a, by Cramer's rule.
                let (s, sx, sy, sxx, syy, sxy) = (s[i], sx[i], sy[i], sxx[i], syy[i], sxy[i]);
                let (st, stx, sty) = (st[i], stx[i], sty[i]);
                let minor = sxx * syy - sxy * sxy;
                let det = s * minor - sx * (sx * syy - sxy * sy) + sy * (sx * sxy - sxx * sy);
                let det_a =
                    st * minor - sx * (stx * syy - sxy * sty) + sy * (stx * sxy - sxx * sty);
                let solvable = det > 1e-6 * s * s * s;
                let fitted = *o + det_a / if solvable { det } else { 1.0 };
                *o = if solvable { fitted } else { *o };
                // [(XᵀWX)⁻¹]₀₀ = minor / det; without a fit the pixel's own 1 / weight.
                let alone = 1.0 / own_weight[i];
                *v = if solvable { minor / det } else { alone };
                *v = if o.is_nan() { f32::NAN } else { *v };
            }
        });
    PlaneFit {
        coords: out,
        variance,
    }
}

/// Median of a χ² variable with one degree of freedom.
const CHI2_1_MEDIAN: f32 = 0.454_936_4;

/// Every how many decoded pixels one enters the noise estimate (it is a median).
const NOISE_SAMPLE_STRIDE: usize = 3;

/// The coordinate noise scale `κ²` (projector px² × weight) of [`PlaneFit`]: a pixel's own
/// coordinate `T_p` has variance `κ² / w_p` and its fit residual `T_p − fit_p` variance
/// `κ² / w_p · (1 − h_p)`, `h_p = w_p · variance_p` its leverage in its own fit; so `κ²` is
/// the median of `(T_p − fit_p)² · w_p / (1 − h_p)` over decoded pixels, over the median of
/// χ²₁. Robust to the few pixels off by a step. 0 when nothing is fitted.
pub(super) fn noise_scale(coords: &[f32], fit: &PlaneFit, weight: &[f32]) -> f32 {
    let mut samples: Vec<f32> = coords
        .par_iter()
        .zip(&fit.coords)
        .zip(&fit.variance)
        .zip(weight)
        .filter_map(|(((&t, &f), &v), &wp)| {
            let h = wp * v;
            let z = (t - f) * (t - f) * wp / (1.0 - h);
            // Leverage near 1: the residual says nothing (a pixel alone fits itself).
            (h < 0.9 && z.is_finite()).then_some(z)
        })
        .collect();
    samples = samples.into_iter().step_by(NOISE_SAMPLE_STRIDE).collect();
    if samples.is_empty() {
        return 0.0;
    }
    let mid = samples.len() / 2;
    let (_, median, _) = samples.select_nth_unstable_by(mid, f32::total_cmp);
    *median / CHI2_1_MEDIAN
}

/// Root mean square of `values` over each pixel's `(2r+1)²` window (non-finite values and
/// pixels outside the image are left out); NaN where the window has none. Separable: sums of
/// squares and counts along rows, then down columns, each a pass over whole rows.
pub(super) fn window_rms(values: &[f32], w: usize, r: usize) -> Vec<f32> {
    let w = w.max(1);
    let n = values.len();
    let h = n / w;
    // Along rows: Σv² and the count of finite samples.
    let mut row_sum = vec![0.0f32; n];
    let mut row_count = vec![0.0f32; n];
    row_sum
        .par_chunks_mut(w)
        .zip(row_count.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (sum, count))| {
            let row = &values[y * w..(y + 1) * w];
            for d in -(r as isize)..=(r as isize) {
                let (lo, hi) = (d.min(0).unsigned_abs(), w - d.max(0) as usize);
                if lo >= hi {
                    continue;
                }
                let src = &row[(lo as isize + d) as usize..(hi as isize + d) as usize];
                for ((s, c), &v) in sum[lo..hi].iter_mut().zip(&mut count[lo..hi]).zip(src) {
                    let finite = v.is_finite();
                    *s += if finite { v * v } else { 0.0 };
                    *c += if finite { 1.0 } else { 0.0 };
                }
            }
        });
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(w).enumerate().for_each(|(y, o_row)| {
        let mut sum = vec![0.0f32; w];
        let mut count = vec![0.0f32; w];
        for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
            let src = yy * w..(yy + 1) * w;
            for ((s, c), (&rs, &rc)) in sum
                .iter_mut()
                .zip(&mut count)
                .zip(row_sum[src.clone()].iter().zip(&row_count[src]))
            {
                *s += rs;
                *c += rc;
            }
        }
        for ((o, &s), &c) in o_row.iter_mut().zip(&sum).zip(&count) {
            *o = if c > 0.0 {
                (s / c.max(1.0)).sqrt()
            } else {
                f32::NAN
            };
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_are_unchanged_up_to_150_px_and_follow_the_noise_beyond() {
        // The booth's fine pitch and SLStudio's: the bounds measured on the face and skull.
        assert_eq!(continuation_bounds(12.8), (6.0, 3.0));
        assert_eq!(continuation_bounds(114.0), (6.0, 3.0));
        // One period across 1280 px (the preview): 4 % and 2 % of the pitch.
        let (step, second) = continuation_bounds(1280.0);
        assert!((step - 51.2).abs() < 1e-3 && (second - 25.6).abs() < 1e-3);
    }

    #[test]
    fn collinear_pairs_are_not_enough() {
        assert!(!NON_COLLINEAR[0]);
        assert!(!NON_COLLINEAR[0b0000_0001]);
        // Directions 0 and 4 are opposite (a line), 0 and 1 are not.
        assert!(!NON_COLLINEAR[0b0001_0001]);
        assert!(NON_COLLINEAR[0b0000_0011]);
        assert!(NON_COLLINEAR[0b0001_0011]);
        assert!(NON_COLLINEAR[0xff]);
    }

    /// A ramp `T = 3 + 1.2 x + 0.4 y` (projector px) over 20 × 12 with a pitch of 12.8 px.
    fn ramp(w: usize, h: usize) -> Vec<f32> {
        (0..w * h)
            .map(|i| 3.0 + 1.2 * (i % w) as f32 + 0.4 * (i / w) as f32)
            .collect()
    }

    #[test]
    fn noise_scale_recovers_the_coordinate_noise_of_a_noisy_ramp() {
        // A ramp with noise of standard deviation κ / B per pixel, B varying 0.02–0.2 across
        // the image, κ = 0.0113 px (the model's value at σ 2 DN on the booth): the estimate
        // from the fit residuals is within 5 % of κ, and the fitted value's standard deviation
        // κ·√variance matches the scatter of the fitted coordinates about the truth.
        let (w, h) = (200, 150);
        let kappa = 0.0113f32;
        let truth = ramp(w, h);
        let modulation: Vec<f32> = (0..w * h)
            .map(|i| 0.02 + 0.18 * (i % w) as f32 / w as f32)
            .collect();
        let mut state = 7u64;
        let mut gauss = || {
            // Sum of 12 uniforms − 6: unit variance, near-Gaussian.
            (0..12)
                .map(|_| {
                    state = state
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1_442_695_040_888_963_407);
                    (state >> 40) as f32 / (1u64 << 24) as f32
                })
                .sum::<f32>()
                - 6.0
        };
        let coords: Vec<f32> = truth
            .iter()
            .zip(&modulation)
            .map(|(&t, &b)| t + kappa / b * gauss())
            .collect();
        let weight: Vec<f32> = modulation.iter().map(|b| b * b).collect();
        let fit = fit_plane(&coords, &weight, 12.8, w, FIT_RADIUS);
        let estimate = noise_scale(&coords, &fit, &weight).sqrt();
        assert!(
            (estimate / kappa - 1.0).abs() < 0.05,
            "κ estimate {estimate} px vs {kappa} px"
        );
        // Normalised fitted errors (interior pixels): unit variance within 10 %.
        let (mut sum, mut count) = (0.0f64, 0usize);
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let i = y * w + x;
                let z = (fit.coords[i] - truth[i]) / (kappa * fit.variance[i].sqrt());
                sum += f64::from(z * z);
                count += 1;
            }
        }
        let unit = sum / count as f64;
        assert!((unit - 1.0).abs() < 0.1, "normalised variance {unit}");
    }

    #[test]
    fn incremental_passes_equal_full_passes() {
        // A ramp with scattered pixels one period off, lines and clusters of them (which lose
        // support over several passes), holes, and a second axis.
        let (w, h) = (67, 41);
        let mut columns = ramp(w, h);
        let mut rows: Vec<f32> = (0..w * h).map(|i| 0.9 * (i / w) as f32).collect();
        let mut mask = vec![1.0f32; w * h];
        let mut state = 12345u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        for i in 0..w * h {
            match next() % 23 {
                0 => columns[i] += 12.8,
                1 => rows[i] -= 12.8,
                2 => mask[i] = 0.0,
                3 => columns[i] += 2.5,
                _ => {}
            }
        }
        for i in 0..w * h {
            if mask[i] == 0.0 {
                columns[i] = f32::NAN;
                rows[i] = f32::NAN;
            }
        }
        let modulation: Vec<f32> = (0..w * h).map(|i| 0.05 + (i % 5) as f32 * 0.02).collect();
        // Reference: every pass over every pixel.
        let mut reference = mask.clone();
        let mut reference_removed = mask_pass(&mut reference, w, |before, x, y| {
            modulation[y * w + x] >= 0.08 || !on_edge(before, w, h, x, y)
        });
        let planes: [(&[f32], f32); 2] = [(&columns, 12.8), (&rows, 12.8)];
        for _ in 0..MAX_CONTINUATION_PASSES {
            let pass = mask_pass(&mut reference, w, |before, x, y| {
                planes.iter().all(|&(c, pitch)| {
                    NON_COLLINEAR[usize::from(support(c, before, pitch, w, h, x, y))]
                })
            });
            reference_removed += pass;
            if pass == 0 {
                break;
            }
        }
        let (mut c, mut r) = (columns.clone(), rows.clone());
        let removed = spatial_mask(
            &mut [(&mut c, 12.8), (&mut r, 12.8)],
            &mut mask,
            &modulation,
            0.08,
            w,
        );
        assert_eq!(mask, reference);
        assert_eq!(removed, reference_removed);
        assert!(removed > 100, "{removed}");
    }

    #[test]
    fn a_pixel_one_period_off_is_masked_and_its_neighbours_kept() {
        let (w, h) = (20, 12);
        let mut coords = ramp(w, h);
        // One pixel off by a period, and a line of four along x off by a period.
        coords[5 * w + 6] += 12.8;
        for x in 10..14 {
            coords[8 * w + x] += 12.8;
        }
        let mut mask = vec![1.0f32; w * h];
        let modulation = vec![0.5f32; w * h];
        let removed = spatial_mask(&mut [(&mut coords, 12.8)], &mut mask, &modulation, 0.1, w);
        assert_eq!(mask[5 * w + 6], 0.0);
        assert!(coords[5 * w + 6].is_nan());
        for x in 10..14 {
            assert_eq!(mask[8 * w + x], 0.0, "line pixel {x}");
        }
        // Every right pixel keeps support from some side (image corners included).
        assert_eq!(removed, 5);
    }

    #[test]
    fn the_plane_fit_is_exact_on_a_ramp_and_averages_noise() {
        let (w, h) = (20, 12);
        let truth = ramp(w, h);
        // Uneven weights and a masked pixel: still exact on a ramp (tolerance 1e-4 px).
        let mut coords = truth.clone();
        coords[3 * w + 3] = f32::NAN;
        let weight: Vec<f32> = (0..w * h).map(|i| 0.1 + (i % 7) as f32 * 0.05).collect();
        let fitted = fit_plane(&coords, &weight, 12.8, w, 1).coords;
        for i in 0..w * h {
            if i == 3 * w + 3 {
                assert!(fitted[i].is_nan());
            } else {
                assert!(
                    (fitted[i] - truth[i]).abs() < 1e-4,
                    "pixel {i}: {}",
                    fitted[i]
                );
            }
        }
        // Alternating ±0.3 px noise in a chequerboard: the 3×3 mean of equal weights leaves
        // at most a ninth of it (0.033 px) inside the image.
        let noisy: Vec<f32> = truth
            .iter()
            .enumerate()
            .map(|(i, t)| t + if (i % w + i / w) % 2 == 0 { 0.3 } else { -0.3 })
            .collect();
        let fitted = fit_plane(&noisy, &vec![1.0; w * h], 12.8, w, 1).coords;
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let i = y * w + x;
                assert!(
                    (fitted[i] - truth[i]).abs() < 0.035,
                    "({x}, {y}): {}",
                    fitted[i]
                );
            }
        }
        // A neighbour a period away (another surface) is left out of the fit.
        let mut step = truth.clone();
        step[5 * w + 6] += 12.8;
        let fitted = fit_plane(&step, &vec![1.0; w * h], 12.8, w, 1).coords;
        assert!((fitted[5 * w + 5] - truth[5 * w + 5]).abs() < 1e-4);
    }
}
