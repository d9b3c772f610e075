//! The predicted phase error of every pixel (rad), from the image's noise and the phase
//! estimate's conditioning, and the mask on it.
//!
//! A windowed fit of `c + a cos Φ` (or a Gabor filter, the same estimator with a fixed carrier)
//! in a window of weights `w` has, for white noise of σ `σ_n` on the signal, a phase error of
//! standard deviation `σ_φ = σ_n · √(2 / N) / a` where `N = (Σw)² / Σw²` is the window's
//! effective number of samples (its Σw² over (Σw)²: both quadratures share the noise, the
//! phase is the quadrature across the fitted carrier divided by its half amplitude `a/2`).
//! A window cut by the mask has `support · N` samples. The noise `σ_n` of ΔI is measured on
//! the image itself ([`difference_noise_sigma`]): the vertical fringes leave the vertical
//! second difference almost free of signal.
//!
//! The phase error converts to depth through the booth's geometry: the projector column is
//! `x' = Φ λ / 2π`, and a column error `δx'` moves the triangulated point by about
//! `z² δx' / (f_p B)` along the ray (projector focal length `f_p` in px, baseline `B`).

use super::filter::{LowPass, Plane, box_cascade_kernel};
use rayon::prelude::*;

/// Consistency constant of the median absolute deviation for a normal distribution.
const MAD_TO_SIGMA: f32 = 1.482_602_2;

/// Every how many pixels one enters the noise estimate's median (odd, so the sample does not
/// follow the fringe period or the row length).
const NOISE_STRIDE: usize = 5;

/// The effective number of samples `(Σw)² / Σw²` of a low-pass window (its kernels have unit
/// sum, so `1 / (Σkx² · Σky²)`).
pub fn effective_samples(window: LowPass) -> f64 {
    let energy = |widths: [usize; 3]| -> f64 {
        box_cascade_kernel(widths)
            .iter()
            .map(|&k| f64::from(k) * f64::from(k))
            .sum()
    };
    1.0 / (energy(window.x) * energy(window.y))
}

/// σ of the white noise on `difference` (its units), from the median absolute vertical second
/// difference over pixels with `signal` and both vertical neighbours signal: for vertical
/// fringes `ΔI(y−1) − 2ΔI(y) + ΔI(y+1)` is noise of variance `6σ²` (the fringe's tilt and
/// curvature leave little; depth edges are outliers the median ignores). `None` when fewer
/// than 16 such pixels exist.
pub fn difference_noise_sigma(difference: &Plane, signal: &[bool]) -> Option<f32> {
    let w = difference.width;
    let n = difference.data.len();
    if n < 3 * w {
        return None;
    }
    let mut values: Vec<f32> = (w..n - w)
        .into_par_iter()
        .step_by(NOISE_STRIDE)
        .filter_map(|i| {
            if !(signal[i] && signal[i - w] && signal[i + w]) {
                return None;
            }
            let d = difference.data[i - w] - 2.0 * difference.data[i] + difference.data[i + w];
            d.is_finite().then_some(d.abs())
        })
        .collect();
    if values.len() < 16 {
        return None;
    }
    let median = super::difference::median(&mut values)?;
    Some(MAD_TO_SIGMA * median / 6f32.sqrt())
}

/// `σ_φ = σ_n · √(2 / (support · N)) / a` (rad): the phase error a windowed fringe fit of
/// amplitude `amplitude` (the units of `noise_sigma`) over `support · N` effective samples
/// has for white noise. Infinite for a vanishing amplitude or support, NaN propagates.
#[inline]
pub fn predicted_phase_sigma(
    noise_sigma: f32,
    amplitude: f32,
    support: f32,
    effective_samples: f32,
) -> f32 {
    let samples = support * effective_samples;
    if amplitude > 0.0 && samples > 0.0 {
        noise_sigma * (2.0 / samples).sqrt() / amplitude
    } else if amplitude.is_nan() || support.is_nan() {
        f32::NAN
    } else {
        f32::INFINITY
    }
}

/// The phase bias (rad) a linear offset gradient `g` (signal units per px, along x) puts into
/// a fit of `c + a cos Φ` in a Gaussian window of σ `sigma_px` along x, at local frequency
/// `omega` (rad/px): `g·x` is odd about the window's centre, so it projects only onto the odd
/// regressor `sin(Φ − Φ₀)`, with coefficient `g ⟨x sin ωx⟩ / ⟨sin² ωx⟩`, i.e.
/// `δφ = g σ² ω e^{−s²/2} / (a (1 − e^{−2s²}) / 2)`, `s = ωσ`: negligible where the window spans
/// a period or more (`s ≳ 4`), large where the fringe is stretched (projector-grazing
/// surfaces, whose irradiance also changes fastest there). Infinite for `a ≤ 0`.
#[inline]
pub fn offset_gradient_phase_bias(gradient: f32, amplitude: f32, omega: f32, sigma_px: f32) -> f32 {
    let s = omega.abs() * sigma_px;
    // Where e^{−2s²} < 2^-25 (half an ulp below 1), `1 − e^{−2s²}` rounds to 1 in f32: the
    // exponential is skipped there (most pixels: s ≈ 4.7 at the default window), the same
    // value bit for bit.
    let exponent = -2.0 * s * s;
    let conditioning = if exponent < -17.5 {
        0.5
    } else {
        0.5 * (1.0 - exponent.exp())
    };
    if amplitude > 0.0 && conditioning > 0.0 {
        (gradient * sigma_px * sigma_px * omega * (-0.5 * s * s).exp()).abs()
            / (amplitude * conditioning)
    } else if amplitude.is_nan() {
        f32::NAN
    } else {
        f32::INFINITY
    }
}

/// The inputs of [`predicted_phase_sigma_plane`].
pub struct PhaseSigmaInputs<'a> {
    /// σ of the noise on ΔI ([`difference_noise_sigma`]; 0 = no noise term).
    pub noise_sigma: f32,
    /// The Gabor modulation (ΔI units): the fringe amplitude times the filter's gain at the
    /// local frequency, so its noise σ grows where the fringe is off the filter's frequency.
    pub gabor_modulation: &'a Plane,
    /// The Gabor envelope.
    pub gabor_window: LowPass,
    /// The local fit's offset, amplitude (normalised ΔI units) and wrapped phase, `None`
    /// without a local fit (no bias term).
    pub fit: Option<(&'a Plane, &'a Plane, &'a Plane)>,
    /// The local fit's window.
    pub fit_window: LowPass,
}

/// Pixels this far to each side along x give the offset gradient and local frequency of
/// [`offset_gradient_phase_bias`]. Measured (σ 2 DN): ±2 px left one sphere pixel 2.05 mm off
/// at the end of a bias ramp along a mask edge (sphere RMS 0.147 mm, face coverage 76.56 %,
/// gross 0.316 %); ±3 px none (0.142 mm; face 76.47 %, 0.288 %).
const GRADIENT_STEP_PX: usize = 3;

/// The predicted phase error of every pixel (rad): the noise σ of the Gabor phase the local
/// fit starts from ([`predicted_phase_sigma`] with the Gabor modulation and window) and the
/// local fit's offset-gradient bias ([`offset_gradient_phase_bias`], offset gradient and local
/// frequency from central differences over ±[`GRADIENT_STEP_PX`] px), in quadrature. Where
/// the bias cannot be measured (a neighbour without a fitted phase or offset: a silhouette,
/// an occlusion, a masked fringe) it is unknown and the pixel's σ infinite; NaN where the
/// pixel itself has no estimate.
pub fn predicted_phase_sigma_plane(inputs: &PhaseSigmaInputs<'_>) -> Plane {
    let modulation = inputs.gabor_modulation;
    let (w, h) = (modulation.width, modulation.height);
    let gabor_samples = effective_samples(inputs.gabor_window) as f32;
    let sigma_fit_x = super::filter::cascade_sigma(inputs.fit_window.x) as f32;
    let step = GRADIENT_STEP_PX;
    let mut data = vec![0.0f32; w * h];
    // Row by row (the column without a division per pixel), in parallel over rows.
    data.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, out)| {
            for (x, o) in out.iter_mut().enumerate() {
                let i = y * w + x;
                let noise = || {
                    predicted_phase_sigma(
                        inputs.noise_sigma,
                        modulation.data[i],
                        1.0,
                        gabor_samples,
                    )
                };
                let Some((offset, amplitude, phase)) = inputs.fit else {
                    *o = noise();
                    continue;
                };
                // Without a fitted phase the pixel has no estimate, whatever its noise.
                *o = if !phase.data[i].is_finite() {
                    f32::NAN
                } else if x < step || x + step >= w {
                    f32::INFINITY
                } else {
                    let (l, r) = (i - step, i + step);
                    let g = (offset.data[r] - offset.data[l]) / (2 * step) as f32;
                    let omega =
                        super::gabor::wrap(phase.data[r] - phase.data[l]) / (2 * step) as f32;
                    let bias = offset_gradient_phase_bias(g, amplitude.data[i], omega, sigma_fit_x);
                    if bias.is_finite() {
                        // `hypot` in f64, rounded once: what glibc's `hypotf` computes (the
                        // squares of f32 values cannot overflow f64; an infinite or NaN
                        // `noise` propagates), inlined instead of a library call per pixel.
                        let (a, b) = (f64::from(noise()), f64::from(bias));
                        (a * a + b * b).sqrt() as f32
                    } else {
                        f32::INFINITY
                    }
                };
            }
        });
    Plane {
        width: w,
        height: h,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::{filter::cascade_sigma, gabor};
    use std::f64::consts::TAU;

    /// Deterministic standard normal samples (splitmix64 + Box–Muller).
    fn normal_samples(n: usize, seed: u64) -> Vec<f32> {
        let mut state = seed;
        let mut uniform = move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        (0..n)
            .map(|_| {
                let (u, v) = (uniform().max(1e-300), uniform());
                ((-2.0 * u.ln()).sqrt() * (TAU * v).cos()) as f32
            })
            .collect()
    }

    /// `offset + gradient·x + amplitude·cos(2πx/period)` plus white noise of σ `noise`.
    fn fringe(w: usize, h: usize, period: f64, amplitude: f64, gradient: f64, noise: f32) -> Plane {
        let n = normal_samples(w * h, 7);
        Plane {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| {
                    let x = (i % w) as f64;
                    (0.5 + gradient * x + amplitude * (TAU * x / period).cos()) as f32
                        + noise * n[i]
                })
                .collect(),
        }
    }

    fn true_phase(w: usize, h: usize, period: f64) -> Plane {
        Plane {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| gabor::wrap((TAU * (i % w) as f64 / period) as f32))
                .collect(),
        }
    }

    #[test]
    fn the_noise_of_vertical_fringes_is_recovered() {
        let (w, h) = (300, 200);
        for sigma in [0.004f32, 0.01, 0.03] {
            let image = fringe(w, h, 22.0, 0.2, 0.0, sigma);
            let estimate = difference_noise_sigma(&image, &vec![true; w * h]).unwrap();
            // Tolerance 5 % of σ (the median of ~12,000 samples scatters by ~1.2 %).
            assert!(
                (estimate / sigma - 1.0).abs() < 0.05,
                "noise σ {sigma}: estimated {estimate}"
            );
        }
        assert_eq!(
            difference_noise_sigma(&image_of(w, h), &vec![false; w * h]),
            None
        );
    }

    fn image_of(w: usize, h: usize) -> Plane {
        Plane::filled(w, h, 0.0)
    }

    #[test]
    fn the_predicted_noise_sigma_matches_the_gabor_phase_scatter() {
        let (w, h, period) = (400, 300, 22.0);
        let noise = 0.01f32;
        let image = fringe(w, h, period, 0.1, 0.0, noise);
        let envelope = LowPass::gaussian(0.5 * period, 1.5);
        let g = gabor::gabor_wrapped_phase(&image, period, envelope);
        let truth = true_phase(w, h, period);
        let samples = effective_samples(envelope) as f32;
        let (mut sq, mut predicted, mut n) = (0.0f64, 0.0f64, 0usize);
        for y in 20..h - 20 {
            for x in 40..w - 40 {
                let i = y * w + x;
                let e = gabor::wrap(g.phase.data[i] - truth.data[i]);
                sq += f64::from(e * e);
                predicted += f64::from(predicted_phase_sigma(
                    noise,
                    g.modulation.data[i],
                    1.0,
                    samples,
                ));
                n += 1;
            }
        }
        let (measured, predicted) = ((sq / n as f64).sqrt(), predicted / n as f64);
        // Measured ≈ 0.009 rad; tolerance 15 % (the windows overlap: a few hundred
        // independent ones).
        assert!(
            (measured / predicted - 1.0).abs() < 0.15,
            "Gabor phase scatter {measured} rad, predicted {predicted} rad"
        );
    }

    #[test]
    fn the_offset_gradient_bias_skips_only_exponentials_that_round_away() {
        // The formula with both exponentials, as it was before the shortcut.
        let reference = |g: f32, a: f32, omega: f32, sigma: f32| {
            let s = omega.abs() * sigma;
            let conditioning = 0.5 * (1.0 - (-2.0 * s * s).exp());
            if conditioning > 0.0 {
                (g * sigma * sigma * omega * (-0.5 * s * s).exp()).abs() / (a * conditioning)
            } else {
                f32::INFINITY
            }
        };
        for k in 0..200_000 {
            let s = k as f32 * 5e-5; // s = ωσ from 0 to 10, across the shortcut's threshold
            let (omega, sigma) = (s / 18.75, 18.75);
            let (g, a) = (1e-3 * (1 + k % 7) as f32, 0.2 + 0.01 * (k % 11) as f32);
            let (got, want) = (
                offset_gradient_phase_bias(g, a, omega, sigma),
                reference(g, a, omega, sigma),
            );
            assert_eq!(got.to_bits(), want.to_bits(), "s {s}: {got} vs {want}");
        }
    }

    #[test]
    fn the_offset_gradient_bias_matches_the_local_fit() {
        let (w, h) = (400, 40);
        let global_period = 22.0;
        let window = LowPass::gaussian(0.75 * global_period, 1.5);
        let sigma = cascade_sigma(window.x) as f32;
        let (amplitude, gradient) = (0.2, 0.002);
        // Stretched fringe (twice the period the window was made for): s = ωσ ≈ 2.4; at the
        // window's own period s ≈ 4.7 and the bias vanishes.
        for (period, tolerance) in [(2.0 * global_period, 0.2), (global_period, 0.0)] {
            let image = fringe(w, h, period, amplitude, gradient, 0.0);
            let truth = true_phase(w, h, period);
            let fit =
                gabor::refine_phase_by_local_fit(&image, &vec![true; w * h], &truth, window, 2);
            let omega = (TAU / period) as f32;
            let predicted =
                offset_gradient_phase_bias(gradient as f32, amplitude as f32, omega, sigma);
            let (mut sum, mut n) = (0.0f64, 0usize);
            for y in 10..h - 10 {
                for x in 120..w - 120 {
                    let i = y * w + x;
                    sum += f64::from(gabor::wrap(fit.phase.data[i] - truth.data[i])).abs();
                    n += 1;
                }
            }
            let measured = (sum / n as f64) as f32;
            if tolerance > 0.0 {
                // Measured 0.047 rad, predicted 0.049; tolerance 20 % (the fit's Gaussian is a
                // box cascade, and its iterations follow the biased phase).
                assert!(
                    (measured / predicted - 1.0).abs() < tolerance,
                    "period {period}: bias {measured} rad, predicted {predicted} rad"
                );
            } else {
                // Measured 0.0026 rad, predicted 2e-5: what is left is the box cascade's
                // non-Gaussian window (the formula is for a Gaussian). Tolerance 0.005 rad.
                assert!(
                    measured < 0.005 && predicted < 0.001,
                    "period {period}: bias {measured} rad, predicted {predicted} rad"
                );
            }
        }
        assert_eq!(
            offset_gradient_phase_bias(0.1, 0.0, 0.3, 10.0),
            f32::INFINITY
        );
    }

    #[test]
    fn pixels_without_measurable_bias_have_infinite_sigma() {
        let (w, h) = (40, 3);
        let mut phase = true_phase(w, h, 22.0);
        phase.data[w + 20] = f32::NAN;
        let amplitude = Plane::filled(w, h, 0.2);
        let offset = Plane::filled(w, h, 0.5);
        let modulation = Plane::filled(w, h, 0.2);
        let window = LowPass::gaussian(16.5, 1.5);
        let sigma = predicted_phase_sigma_plane(&PhaseSigmaInputs {
            noise_sigma: 0.01,
            gabor_modulation: &modulation,
            gabor_window: window,
            fit: Some((&offset, &amplitude, &phase)),
            fit_window: window,
        });
        let at = |x: usize| sigma.data[w + x];
        assert!(at(20).is_nan(), "no estimate at the pixel itself");
        assert_eq!(at(20 - GRADIENT_STEP_PX), f32::INFINITY);
        assert_eq!(at(20 + GRADIENT_STEP_PX), f32::INFINITY);
        assert_eq!(at(0), f32::INFINITY, "border: no neighbour to the left");
        assert!(at(10).is_finite() && at(10) < 0.01, "σ {} rad", at(10));
    }
}
