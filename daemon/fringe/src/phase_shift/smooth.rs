//! Coarse-level smoothing of the phase-shift decoder: each level but the finest is averaged
//! over a small window, ramp-corrected along the next finer level, before it picks that
//! level's period.

use super::math::{atan2_turns, round_nearest, wrap_turns};
use rayon::prelude::*;

/// Half-width (camera px) of the square window over which the phase of every level but the
/// finest is averaged before it predicts the next finer level's period. Measured on the
/// simulated booth (`tests/tests/phase_shift_accuracy.rs`): without it, pixels of modulation
/// ~0.02 at σ 2 DN (3 % of a face) pick the wrong period of a ratio-10 level now and then.
pub(super) const SMOOTHING_RADIUS: usize = 2;

/// The phase (rad) of a level averaged over the `(2r+1)²` window around each pixel, as
/// `weight`-weighted phasors, after moving each neighbour's phase to the centre along the
/// local ramp the next finer level shows: neighbour `q` of `p` contributes
/// `φ_q − 2π Δ/ratio`, `Δ` the finer level's phase difference `q − p` in turns wrapped to
/// `[−½, ½)`. The ramp correction keeps one-sided windows (silhouettes, where fringes
/// compress) unbiased. Pixels without weight in their window keep their own phase.
///
/// Computed without trigonometry per neighbour: with `t` the finer level's phase in turns and
/// `k_q = round(t_q − t_p) ∈ {−1, 0, 1}`, the corrected phasor of `q` is
/// `e^{i(φ_q − step·t_q)} · e^{i·step·k_q} · e^{i·step·t_p}`; the first factor is precomputed per
/// pixel (weighted), the second is one of three constants, and the third is common to the
/// window, so it is added to the angle of the sum.
pub(super) fn smooth_level(
    coarse: &[f32],
    finer: &[f32],
    weight: &[f32],
    ratio: f32,
    w: usize,
    r: usize,
) -> Vec<f32> {
    const INV_TAU: f32 = 1.0 / std::f32::consts::TAU;
    let w = w.max(1);
    let h = coarse.len() / w;
    let step = std::f32::consts::TAU / ratio;
    // Weighted phasors e^{i(φ − step·t)}; zero where the weight is zero or a phase is NaN.
    let phasors: Vec<(f32, f32)> = coarse
        .par_iter()
        .zip(finer.par_iter())
        .zip(weight.par_iter())
        .map(|((&phi, &fine), &m)| {
            let a = phi - step * fine * INV_TAU;
            if m > 0.0 && a.is_finite() {
                let (sin, cos) = a.sin_cos();
                (m * cos, m * sin)
            } else {
                (0.0, 0.0)
            }
        })
        .collect();
    // e^{i·step·k} for k = −1, 0, 1.
    let (sin_step, cos_step) = step.sin_cos();
    let mut out = coarse.to_vec();
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let tf = finer[y * w + x] * INV_TAU;
            if !(o.is_finite() && tf.is_finite()) {
                continue;
            }
            // Sums of the phasors whose neighbours' rounding k is −1, 0 and 1.
            let mut sums = [(0.0f32, 0.0f32); 3];
            for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                for q in yy * w + x.saturating_sub(r)..yy * w + (x + r + 1).min(w) {
                    let (re, im) = phasors[q];
                    let d = finer[q] * INV_TAU - tf;
                    // NaN neighbours have a zero phasor; clamp keeps the index in range.
                    let k = round_nearest(d).clamp(-1.0, 1.0);
                    let slot = &mut sums[(k + 1.0) as usize];
                    slot.0 += re;
                    slot.1 += im;
                }
            }
            let (re, im) = (
                sums[1].0 + cos_step * (sums[0].0 + sums[2].0) + sin_step * (sums[0].1 - sums[2].1),
                sums[1].1 + cos_step * (sums[0].1 + sums[2].1) + sin_step * (sums[2].0 - sums[0].0),
            );
            if re != 0.0 || im != 0.0 {
                *o = wrap_turns(atan2_turns(im, re) + tf / ratio) * std::f32::consts::TAU;
            }
        }
    });
    out
}
