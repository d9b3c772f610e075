//! Coarse-level smoothing of the phase-shift decoder: each level but the finest is averaged
//! over a small window, ramp-corrected along the next finer level, before it picks that
//! level's period.

use super::BAND_ROWS;
use super::math::{atan2_turns, round_nearest, sin_cos_turns, wrap_turns};
use rayon::prelude::*;
use std::ops::Range;

/// Half-width (camera px) of the square window over which the phase of every level but the
/// finest is averaged before it predicts the next finer level's period. Measured on the
/// simulated booth (`tests/tests/phase_shift_accuracy.rs`): without it, pixels of modulation
/// ~0.02 at σ 2 DN (3 % of a face) pick the wrong period of a ratio-10 level now and then.
pub(super) const SMOOTHING_RADIUS: usize = 2;

/// The phase (rad) of a level averaged over the `(2r+1)²` window around each pixel, as
/// `weight`-weighted phasors, after moving each neighbour's phase to the centre along the
/// local ramp the next finer level shows: neighbour `q` of `p` contributes
/// `φ_q − 2π Δ/ratio`, `Δ` the finer level's phase difference `q − p` in turns wrapped to
/// `[−½, ½]`. The ramp correction keeps one-sided windows (silhouettes, where fringes
/// compress) unbiased. Pixels without weight in their window keep their own phase.
///
/// With `t ∈ [0, 1)` the finer level's phase in turns, `step = 2π / ratio` and
/// `k = round(t_q − t_p) ∈ {−1, 0, 1}`, `Δ = t_q − t_p − k` and the corrected phasor of `q` is
/// `e^{i(φ_q − step·t_q)} · e^{i·step·k} · e^{i·step·t_p}`: the first factor is computed once
/// per pixel (weighted), the last is common to the window and added to the angle of the sum.
///
/// `k` depends on both pixels, so the window sum is not separable as such; but it is in two
/// fixed representations of the finer phase, `t` itself (cut at 0) and `t − 1` where `t ≥ ½`
/// (cut at ½): in a representation where every weighted neighbour's phase lies within ½ turn
/// of the centre's, every `k` is 0 and the sum is a plain box sum of that representation's
/// phasors. So each representation's phasors are box-summed separably (5 + 5 taps), with the
/// window's minimum and maximum phase, and each pixel takes the representation that is exact
/// for it — on a surface, whichever of the two has its cut at least ¼ turn from the centre's
/// phase, as the finer phase changes by less than ¼ turn across a window. Only pixels for
/// which neither is exact (the finer phase is noise or jumps inside the window) sum their
/// window directly. The result is the direct `(2r+1)²` sum, up to `f32` summation order.
/// Bands of rows run in parallel; every pass over a row vectorises.
pub(super) fn smooth_level(
    coarse: &[f32],
    finer: &[f32],
    weight: &[f32],
    ratio: f32,
    w: usize,
    r: usize,
) -> Vec<f32> {
    let w = w.max(1);
    let h = coarse.len() / w;
    let level = Level {
        coarse,
        finer,
        weight,
        w,
        h,
        r,
        inv_ratio: 1.0 / ratio,
        rotation: Rotation::new(std::f32::consts::TAU / ratio),
    };
    let mut out = coarse.to_vec();
    out.par_chunks_mut(w * BAND_ROWS).enumerate().for_each_init(
        Scratch::default,
        |scratch, (b, band)| {
            level.smooth_band(b * BAND_ROWS, band, scratch);
        },
    );
    out
}

/// The inputs of one level's smoothing.
struct Level<'a> {
    coarse: &'a [f32],
    finer: &'a [f32],
    weight: &'a [f32],
    w: usize,
    h: usize,
    r: usize,
    inv_ratio: f32,
    rotation: Rotation,
}

/// Per-pixel terms of the window sums, one plane each: the weighted phasors of the two
/// representations (`a`: `t ∈ [0, 1)`, `b`: `t ∈ [−½, ½)`) and the smallest and largest
/// phase of the weighted pixels in each (±∞ where a pixel has no weight).
#[derive(Default)]
struct Terms {
    re_a: Vec<f32>,
    im_a: Vec<f32>,
    re_b: Vec<f32>,
    im_b: Vec<f32>,
    min_a: Vec<f32>,
    max_a: Vec<f32>,
    min_b: Vec<f32>,
    max_b: Vec<f32>,
}

/// How a plane of [`Terms`] combines over a window.
#[derive(Clone, Copy)]
enum Combine {
    Sum,
    Min,
    Max,
}

impl Combine {
    fn identity(self) -> f32 {
        match self {
            Self::Sum => 0.0,
            Self::Min => f32::INFINITY,
            Self::Max => f32::NEG_INFINITY,
        }
    }

    /// `dst[i] ∘= src[i]`.
    fn apply(self, dst: &mut [f32], src: &[f32]) {
        match self {
            Self::Sum => dst.iter_mut().zip(src).for_each(|(d, &s)| *d += s),
            Self::Min => dst.iter_mut().zip(src).for_each(|(d, &s)| *d = d.min(s)),
            Self::Max => dst.iter_mut().zip(src).for_each(|(d, &s)| *d = d.max(s)),
        }
    }
}

impl Terms {
    /// Every plane with how it combines.
    fn planes_mut(&mut self) -> [(&mut Vec<f32>, Combine); 8] {
        [
            (&mut self.re_a, Combine::Sum),
            (&mut self.im_a, Combine::Sum),
            (&mut self.re_b, Combine::Sum),
            (&mut self.im_b, Combine::Sum),
            (&mut self.min_a, Combine::Min),
            (&mut self.max_a, Combine::Max),
            (&mut self.min_b, Combine::Min),
            (&mut self.max_b, Combine::Max),
        ]
    }

    fn planes(&self) -> [&[f32]; 8] {
        [
            &self.re_a,
            &self.im_a,
            &self.re_b,
            &self.im_b,
            &self.min_a,
            &self.max_a,
            &self.min_b,
            &self.max_b,
        ]
    }

    /// Sets every plane to `len` samples of its combination's identity.
    fn reset(&mut self, len: usize) {
        for (plane, combine) in self.planes_mut() {
            plane.clear();
            plane.resize(len, combine.identity());
        }
    }
}

/// Buffers of one band, reused across the bands a thread runs.
#[derive(Default)]
struct Scratch {
    /// Finer phase in turns, `[0, 1)` (0 where NaN: such pixels have no phasor), rows of the
    /// band and its margins.
    turns: Vec<f32>,
    /// The weighted phasors of representation `a`, same rows (for the direct sums).
    phasor_re: Vec<f32>,
    phasor_im: Vec<f32>,
    /// The per-pixel terms of one row.
    terms: Terms,
    /// The terms summed along each row of the band and its margins.
    rows: Terms,
    /// The terms summed over each window of one output row.
    window: Terms,
    /// Per input row of the band, the columns whose row sums can be other than the identity.
    spans: Vec<Range<usize>>,
    /// Per pixel of an output row: the chosen sum (re, im) and finer phase of the centre.
    sum_re: Vec<f32>,
    sum_im: Vec<f32>,
    centre: Vec<f32>,
}

impl Level<'_> {
    /// Smooths the output rows `first_row..` held in `band`.
    fn smooth_band(&self, first_row: usize, band: &mut [f32], s: &mut Scratch) {
        let (w, h, r) = (self.w, self.h, self.r);
        let last_row = first_row + band.len() / w;
        let in_first = first_row.saturating_sub(r);
        let in_last = (last_row + r).min(h);
        let in_rows = in_last - in_first;
        s.turns.clear();
        s.turns.resize(in_rows * w, 0.0);
        s.phasor_re.clear();
        s.phasor_re.resize(in_rows * w, 0.0);
        s.phasor_im.clear();
        s.phasor_im.resize(in_rows * w, 0.0);
        s.rows.reset(in_rows * w);
        // Per input row, the span of columns whose row sums can differ from the identity:
        // the weighted pixels widened by r (empty when the row has no weight).
        s.spans.clear();
        for y in in_first..in_last {
            let local = (y - in_first) * w..(y - in_first + 1) * w;
            let weights = &self.weight[y * w..(y + 1) * w];
            let weighted = weights.iter().position(|&m| m > 0.0).and_then(|first| {
                let last = weights.iter().rposition(|&m| m > 0.0)?;
                Some(first..last + 1)
            });
            let weighted = weighted.unwrap_or(0..0);
            self.row_terms(
                y,
                &mut s.turns[local.clone()],
                &mut s.terms,
                weighted.clone(),
            );
            let span = if weighted.is_empty() {
                0..0
            } else {
                weighted.start.saturating_sub(r)..(weighted.end + r).min(w)
            };
            s.spans.push(span.clone());
            s.phasor_re[local.clone()].copy_from_slice(&s.terms.re_a);
            s.phasor_im[local.clone()].copy_from_slice(&s.terms.im_a);
            // Along the row: output x gathers inputs x + d, d ∈ [−r, r], inside the row.
            for ((dst, combine), src) in s.rows.planes_mut().into_iter().zip(s.terms.planes()) {
                let dst = &mut dst[local.clone()];
                for d in -(r as isize)..=(r as isize) {
                    let lo = span.start.max(d.min(0).unsigned_abs());
                    let hi = span.end.min(w.saturating_sub(d.max(0) as usize));
                    if lo >= hi {
                        continue;
                    }
                    let from = (lo as isize + d) as usize..(hi as isize + d) as usize;
                    combine.apply(&mut dst[lo..hi], &src[from]);
                }
            }
        }
        for (y, out) in (first_row..last_row).zip(band.chunks_mut(w)) {
            let window_rows = y.saturating_sub(r)..(y + r + 1).min(h);
            // Outside the union of the window rows' spans every sum is zero: pixels keep
            // their own phase.
            let span = window_rows
                .clone()
                .map(|yy| s.spans[yy - in_first].clone())
                .filter(|span| !span.is_empty())
                .reduce(|a, b| a.start.min(b.start)..a.end.max(b.end));
            let Some(span) = span else {
                continue;
            };
            s.window.reset(w);
            for yy in window_rows {
                let local = (yy - in_first) * w..(yy - in_first + 1) * w;
                for ((dst, combine), src) in s.window.planes_mut().into_iter().zip(s.rows.planes())
                {
                    combine.apply(&mut dst[span.clone()], &src[local.clone()][span.clone()]);
                }
            }
            self.finish_row(y, in_first, out, s, span);
        }
    }

    /// The finer phase in turns of row `y` into `turns` and the per-pixel terms into `terms`
    /// (computed over `span`, the row's weighted pixels; the identity elsewhere).
    fn row_terms(&self, y: usize, turns: &mut [f32], terms: &mut Terms, span: Range<usize>) {
        const INV_TAU: f32 = 1.0 / std::f32::consts::TAU;
        let w = self.w;
        terms.reset(w);
        let range = y * w..(y + 1) * w;
        let (coarse, finer, weight) = (
            &self.coarse[range.clone()],
            &self.finer[range.clone()],
            &self.weight[range],
        );
        let turns = &mut turns[..w];
        let Terms {
            re_a,
            im_a,
            re_b,
            im_b,
            min_a,
            max_a,
            min_b,
            max_b,
        } = terms;
        let (re_a, im_a, re_b, im_b) = (
            &mut re_a[..w],
            &mut im_a[..w],
            &mut re_b[..w],
            &mut im_b[..w],
        );
        let (min_a, max_a, min_b, max_b) = (
            &mut min_a[..w],
            &mut max_a[..w],
            &mut min_b[..w],
            &mut max_b[..w],
        );
        let Rotation { sin, cos } = self.rotation;
        for (t, &fine) in turns.iter_mut().zip(finer) {
            let ta = fine * INV_TAU;
            *t = if ta.is_finite() { ta } else { 0.0 };
        }
        for i in span {
            let ta = finer[i] * INV_TAU;
            let a = coarse[i] * INV_TAU - ta * self.inv_ratio;
            let valid = (weight[i] > 0.0) & a.is_finite();
            let (sin_a, cos_a) = sin_cos_turns(if valid { a } else { 0.0 });
            let m = if valid { weight[i] } else { 0.0 };
            let ta = if ta.is_finite() { ta } else { 0.0 };
            let (re, im) = (m * cos_a, m * sin_a);
            // Representation b: t − 1 where t ≥ ½, so there the phasor e^{i(φ − step·t)}
            // turns by +step.
            let upper = ta >= 0.5;
            let tb = if upper { ta - 1.0 } else { ta };
            re_a[i] = re;
            im_a[i] = im;
            re_b[i] = if upper { cos * re - sin * im } else { re };
            im_b[i] = if upper { cos * im + sin * re } else { im };
            min_a[i] = if valid { ta } else { f32::INFINITY };
            max_a[i] = if valid { ta } else { f32::NEG_INFINITY };
            min_b[i] = if valid { tb } else { f32::INFINITY };
            max_b[i] = if valid { tb } else { f32::NEG_INFINITY };
        }
    }

    /// Output row `y` over the columns `span` from its window sums in `s.window`: each pixel
    /// takes the representation that is exact for it, or sums its window directly.
    fn finish_row(
        &self,
        y: usize,
        in_first: usize,
        out: &mut [f32],
        s: &mut Scratch,
        span: Range<usize>,
    ) {
        let (w, h, r) = (self.w, self.h, self.r);
        let x0 = span.start;
        let out = &mut out[span.clone()];
        let finer = &self.finer[y * w..(y + 1) * w][span.clone()];
        let row_start = (y - in_first) * w;
        let row = row_start + span.start..row_start + span.end;
        let wnd = &s.window;
        let (re_a, im_a, re_b, im_b) = (
            &wnd.re_a[span.clone()],
            &wnd.im_a[span.clone()],
            &wnd.re_b[span.clone()],
            &wnd.im_b[span.clone()],
        );
        let (min_a, max_a, min_b, max_b) = (
            &wnd.min_a[span.clone()],
            &wnd.max_a[span.clone()],
            &wnd.min_b[span.clone()],
            &wnd.max_b[span.clone()],
        );
        let n = span.len();
        for plane in [&mut s.sum_re, &mut s.sum_im, &mut s.centre] {
            plane.clear();
            plane.resize(n, 0.0);
        }
        let (sum_re, sum_im, centre) = (&mut s.sum_re[..n], &mut s.sum_im[..n], &mut s.centre[..n]);
        let turns = &s.turns[row];
        // Representation a is exact where every weighted neighbour lies within ½ turn of the
        // centre (round(t_q − t_p) = 0 for |t_q − t_p| ≤ ½, ties to even), else b; NaN
        // marks the pixels that need the direct sum.
        for i in 0..n {
            let ta = turns[i];
            let tb = if ta >= 0.5 { ta - 1.0 } else { ta };
            let exact_a = (max_a[i] - ta <= 0.5) & (ta - min_a[i] <= 0.5);
            let exact_b = (max_b[i] - tb <= 0.5) & (tb - min_b[i] <= 0.5);
            sum_re[i] = if exact_a { re_a[i] } else { re_b[i] };
            sum_im[i] = if exact_a { im_a[i] } else { im_b[i] };
            centre[i] = if exact_a {
                ta
            } else if exact_b {
                tb
            } else {
                f32::NAN
            };
        }
        for i in 0..n {
            if !centre[i].is_nan() {
                continue;
            }
            // Direct sum over the window, in representation a (the input `t`).
            let (x, tp) = (x0 + i, turns[i]);
            let mut sums = [(0.0f32, 0.0f32); 3];
            for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                let local = (yy - in_first) * w;
                for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                    let q = local + xx;
                    let k = round_nearest(s.turns[q] - tp).clamp(-1.0, 1.0);
                    let slot = &mut sums[(k + 1.0) as usize];
                    slot.0 += s.phasor_re[q];
                    slot.1 += s.phasor_im[q];
                }
            }
            let Rotation { sin, cos } = self.rotation;
            sum_re[i] = sums[1].0 + cos * (sums[0].0 + sums[2].0) + sin * (sums[0].1 - sums[2].1);
            sum_im[i] = sums[1].1 + cos * (sums[0].1 + sums[2].1) + sin * (sums[2].0 - sums[0].0);
            centre[i] = tp;
        }
        for i in 0..n {
            let (sr, si) = (sum_re[i], sum_im[i]);
            let smoothed = wrap_turns(atan2_turns(si, sr) + centre[i] * self.inv_ratio)
                * std::f32::consts::TAU;
            let keep = !(out[i].is_finite() & finer[i].is_finite()) | ((sr == 0.0) & (si == 0.0));
            out[i] = if keep { out[i] } else { smoothed };
        }
    }
}

/// `e^{i·step}`.
#[derive(Clone, Copy)]
struct Rotation {
    sin: f32,
    cos: f32,
}

impl Rotation {
    fn new(step: f32) -> Self {
        let (sin, cos) = step.sin_cos();
        Self { sin, cos }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The window sum written directly (every neighbour rounded against the centre).
    fn direct(
        coarse: &[f32],
        finer: &[f32],
        weight: &[f32],
        ratio: f32,
        w: usize,
        r: usize,
    ) -> Vec<f32> {
        use std::f64::consts::TAU;
        let h = coarse.len() / w;
        let step = TAU / f64::from(ratio);
        let mut out = coarse.to_vec();
        for y in 0..h {
            for x in 0..w {
                let p = y * w + x;
                let tp = f64::from(finer[p]) / TAU;
                if !(coarse[p].is_finite() && finer[p].is_finite()) {
                    continue;
                }
                let (mut re, mut im) = (0.0f64, 0.0f64);
                for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        let q = yy * w + xx;
                        let tq = f64::from(finer[q]) / TAU;
                        if !(weight[q] > 0.0 && coarse[q].is_finite() && finer[q].is_finite()) {
                            continue;
                        }
                        let k = (tq - tp).round_ties_even().clamp(-1.0, 1.0);
                        let a = f64::from(coarse[q]) - step * (tq - k);
                        re += f64::from(weight[q]) * a.cos();
                        im += f64::from(weight[q]) * a.sin();
                    }
                }
                if re != 0.0 || im != 0.0 {
                    out[p] = ((im.atan2(re) + step * tp).rem_euclid(TAU)) as f32;
                }
            }
        }
        out
    }

    /// A deterministic pseudo-random number in [0, 1).
    fn noise(i: usize, salt: u64) -> f32 {
        let mut z = (i as u64)
            .wrapping_add(salt)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }

    #[test]
    fn equals_the_direct_window_sum_on_ramps_steps_noise_and_holes() {
        use std::f32::consts::TAU;
        let (w, h, ratio) = (97usize, 81usize, 10.0f32);
        // A finer phase ramp of 0.08 turns per px (the booth's ~12.8 px pitch) bent by a
        // quadratic, with a patch of pure noise (phases anywhere, as in the background) and a
        // step of 0.4 turns (an occlusion); the coarse phase follows the finer level's
        // unwrapped phase / ratio plus noise; holes of zero weight and NaN.
        let mut finer = vec![0.0f32; w * h];
        let mut coarse = vec![0.0f32; w * h];
        let mut weight = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut t = 0.08 * x as f32 + 0.03 * y as f32 + 0.002 * (x * y) as f32 / 10.0;
                if x > 60 {
                    t += 0.4;
                }
                let noisy = (20..35).contains(&x) && (30..50).contains(&y);
                let fine = if noisy {
                    noise(i, 1)
                } else {
                    t + 0.02 * (noise(i, 2) - 0.5)
                };
                finer[i] = (fine - fine.floor()) * TAU;
                let c = t / ratio + 0.01 * (noise(i, 3) - 0.5);
                coarse[i] = (c - c.floor()) * TAU;
                // Rows 0..20 and columns 85.. have no weight (the background around a face:
                // whole bands and row ends skipped).
                let background = y < 20 || x >= 85;
                weight[i] = if background || noise(i, 4) < 0.1 {
                    0.0
                } else {
                    0.02 + noise(i, 5)
                };
            }
        }
        finer[5 * w + 7] = f32::NAN;
        coarse[40 * w + 50] = f32::NAN;
        let fast = smooth_level(&coarse, &finer, &weight, ratio, w, SMOOTHING_RADIUS);
        let slow = direct(&coarse, &finer, &weight, ratio, w, SMOOTHING_RADIUS);
        let mut worst = 0.0f32;
        for (i, (&a, &b)) in fast.iter().zip(&slow).enumerate() {
            assert_eq!(a.is_nan(), b.is_nan(), "pixel {i}");
            if a.is_nan() {
                continue;
            }
            let d = (a - b).abs();
            worst = worst.max(d.min(TAU - d));
        }
        // Tolerance 1e-4 rad: f32 sums and the polynomial sin/cos/atan2 against f64.
        assert!(worst < 1e-4, "worst {worst} rad");
    }
}
