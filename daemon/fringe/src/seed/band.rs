//! Stage 6b: the marker band modelled instead of masked.
//!
//! Inside an added marker band the projector shows `½·main + ½·marker`: the main grating at
//! half amplitude on an offset that follows the marker grating along y. The first local fit
//! ([`super::gabor::refine_phase_by_local_fit`]) assumes one offset and one amplitude per
//! window, so every window that straddles a band edge sees an amplitude and an offset step and
//! its phase is biased (the band's median column error was 0.41 px against 0.05 px
//! elsewhere), or its fit error is high and the pixel is masked. Once the absolute phase is
//! known the band's position is known too (`|Φ − Φ_c| < π·w/λ`), so the refit here fits
//!
//! `s(x) ≈ c₀ + g(x)·(p cos Φ̂ + q sin Φ̂) + c_f·f(x)`
//!
//! in each window, with `f` the pixel's fraction inside the band and `g = 1 − f/2` the main
//! grating's relative amplitude: four unknowns, the band's own offset `c_f` included. Outside
//! the band (`f = 0`) it is the first fit again.
//!
//! Inside the band the offset is `½ + ¼ cos ψ` of the projector's light against `½` outside
//! (`ψ` the marker grating's phase), so the band's regressor is `f·cos ψ` when the marker's
//! demodulated phase is given ([`super::marker::marker_phase_in_columns`]; where the marker
//! energy weighed no pixel, filled along the column from the nearest row with a phase:
//! [`fill_marker_phase_gaps`]), `f` alone otherwise.
//! With `cos ψ` per pixel the offset's change *along x* is in the model without another
//! unknown: on a tilted surface the marker's projector row changes across the band, an offset
//! slope odd about the band's centre and so nearly collinear with `sin Φ` there, a phase bias
//! that alternates in sign with the marker's period along y. Fitted as a fifth unknown instead
//! (measured on the simulated face) it made the band's phase noisier and its gross errors more
//! numerous (949 → 1690 pixels > 2 mm); predicted from `ψ` (session 10, face σ 2 DN, median /
//! RMS / coverage / > 2 mm): 0.076 / 0.342 mm / 78.19 % / 0.340 % → 0.077 / 0.326 / 77.79 /
//! 0.232 %, σ 0 DN 0.327 → 0.240 % > 2 mm, σ 5 DN 0.212 → 0.163 %; plane and sphere
//! unchanged to 1 µm. The phase correction is `ε = atan2(−q, p)` (`Φ = Φ̂ + ε`), iterated like
//! the first fit, and the fit error (residual RMS over the carrier's RMS in the window) is
//! recomputed with the band model, so band pixels masked only for the marker's residual come
//! back.

use super::filter::{
    LowPass, Plane, Rect, bounding_box, box_cascade_kernel, box_cascade_row,
    separable_filter_in_spans,
};
use super::gabor::{MIN_SUPPORT, support_weighted_fit_error, wrap};
use rayon::prelude::*;

/// [`smoothed_start_phase`] keeps a pixel's own phase where the low-passed phase departs from
/// it by more than this (rad): occlusion steps and surface edges, which the low-pass blurs.
pub const START_MAX_DEPARTURE: f32 = 0.5;
/// ... or where the low-pass's support (its weight on unwrapped pixels, 0..1) is below this.
const START_MIN_SUPPORT: f32 = 0.3;

/// The phase the band refit starts from: the provisional unwrapped phase `unwrapped` (over the
/// rectangle `rect` of the image, NaN where not unwrapped) low-passed by `window` over its
/// finite pixels (normalised convolution), wrapped, in place of `first`'s phase wherever it
/// is within [`START_MAX_DEPARTURE`] of the pixel's own; `first` elsewhere.
///
/// Why: a backfitting iteration corrects each window's *mean* phase error, so an error that
/// varies within a window is never removed (each iteration multiplies its spectrum by
/// `1 − Ŵ(k)`, ≈ 1 at wavenumbers the window averages out). The first fit's bias at the band
/// varies across the band, within one window, so the refit kept it (an error alternating in
/// sign across the band and with the marker's period along y: ±0.25 mm on the simulated
/// sphere). Started from a phase without that sub-window structure (a low-pass of a smooth
/// phase differs from it by a nearly constant offset over a window, which the first
/// iteration removes), the refit converges to the band model's phase.
pub fn smoothed_start_phase(
    unwrapped: &Plane,
    rect: Rect,
    first: &Plane,
    window: LowPass,
) -> Plane {
    let mut sums: Vec<[f32; 2]> = unwrapped
        .data
        .par_iter()
        .map(|&p| if p.is_finite() { [p, 1.0] } else { [0.0, 0.0] })
        .collect();
    window.apply(&mut sums, rect.width);
    let mut start = first.clone();
    let w = first.width;
    start.data[rect.y0 * w..(rect.y0 + rect.height) * w]
        .par_chunks_mut(w)
        .zip(sums.par_chunks(rect.width.max(1)))
        .zip(unwrapped.data.par_chunks(rect.width.max(1)))
        .for_each(|((row, sums), own)| {
            for ((out, &[sum, support]), &p) in row[rect.x0..rect.x0 + rect.width]
                .iter_mut()
                .zip(sums)
                .zip(own)
            {
                if p.is_finite() && support >= START_MIN_SUPPORT {
                    let smooth = sum / support;
                    if wrap(smooth - p).abs() <= START_MAX_DEPARTURE {
                        *out = wrap(smooth);
                    }
                }
            }
        });
    start
}

/// Result of [`refit_with_band_model`], over the rectangle it worked in (row-major, NaN where
/// not refitted).
#[derive(Debug, Clone)]
pub struct BandRefit {
    /// Where the refit worked; no pixel outside it is refitted.
    pub rect: Rect,
    /// Wrapped phase (rad) of the pixels whose window touches the band.
    pub phase: Vec<f32>,
    /// Fit error (residual RMS / carrier RMS) of those pixels under the band model.
    pub fit_error: Vec<f32>,
}

/// Regressors: `[1, g cos Φ̂, g sin Φ̂, f cos ψ]` (`f` alone without the marker's phase).
const REGRESSORS: usize = 4;
/// Moments per pixel: the 10 products `r_i r_j` (i ≤ j), the 4 products `s r_i` and `s²`.
const MOMENTS: usize = REGRESSORS * (REGRESSORS + 1) / 2 + REGRESSORS + 1;
/// Channels filtered per pixel: the moments, then the band fraction `f` itself (the window's
/// band share, which the band regressor no longer sums to when it carries `cos ψ`).
const CHANNELS: usize = MOMENTS + 1;

/// Windows whose weighted band fraction `Σ m f / Σ m` is below this are left to the first fit.
const MIN_BAND_SHARE: f32 = 1e-3;

/// Refits the phase of every pixel whose window reaches the band (`fraction > 0` somewhere in
/// it) with the band model (module docs). `weight` marks the pixels that take part,
/// `initial_phase` is their current wrapped phase, `fraction` their band fraction (0..1),
/// `marker_phase` gives the marker grating's phase `ψ` over a crop, row-major, the crop's
/// size ([`super::marker::marker_phase_in_columns`]; NaN where unknown):
/// with it the band's offset is `c_f·f·cos ψ`, without it `c_f·f` (module docs).
/// Work is confined to the bounding box of the band's weighted pixels plus the window's reach,
/// and in it each row to the columns a window reaching the band reads ([`band_spans`]).
pub fn refit_with_band_model(
    signal: &Plane,
    weight: &[bool],
    initial_phase: &Plane,
    fraction: &[f32],
    marker_phase: Option<&(dyn Fn(Rect) -> Vec<f32> + Sync)>,
    envelope: LowPass,
    iterations: usize,
) -> BandRefit {
    let (w, h) = (signal.width, signal.height);
    let mut out = BandRefit {
        rect: Rect {
            x0: 0,
            y0: 0,
            width: 0,
            height: 0,
        },
        phase: Vec::new(),
        fit_error: Vec::new(),
    };
    let usable = |i: usize| {
        weight[i]
            && signal.data[i].is_finite()
            && initial_phase.data[i].is_finite()
            && fraction[i].is_finite()
    };
    let in_band = |i: usize| usable(i) && fraction[i] > 0.0;
    let Some(b) = bounding_box(w, h, in_band) else {
        return out;
    };
    let (x0, x1, y0, y1) = (b.x0, b.x0 + b.width - 1, b.y0, b.y0 + b.height - 1);
    // Outputs: windows reaching the band (one reach); inputs: their windows (two reaches).
    let reach = |ws: [usize; 3]| ws.iter().map(|b| b / 2).sum::<usize>();
    let (mx, my) = (2 * reach(envelope.x), 2 * reach(envelope.y));
    let (x0, x1) = (x0.saturating_sub(mx), (x1 + mx).min(w - 1));
    let (y0, y1) = (y0.saturating_sub(my), (y1 + my).min(h - 1));
    let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
    // Per crop pixel: (signal, f, g, band regressor) or None when it does not take part, and
    // the carrier; row by row (no division per pixel).
    let mut inputs: Vec<Option<[f32; 4]>> = super::filter::filled_vec(cw * ch, None);
    let mut carrier: Vec<[f32; 2]> = super::filter::filled_vec(cw * ch, [1.0, 0.0]);
    let crop = Rect {
        x0,
        y0,
        width: cw,
        height: ch,
    };
    super::filter::fill_rect_pair(crop, w, &mut inputs, &mut carrier, |i, input, u| {
        *input = usable(i).then(|| {
            let f = fraction[i].clamp(0.0, 1.0);
            [signal.data[i], f, 1.0 - 0.5 * f, f]
        });
        let (s, c) = initial_phase.data[i].sin_cos();
        if c.is_finite() {
            *u = [c, s];
        }
    });
    // The crop's marker phase; one of another size than the crop is not used.
    let crop_psi = marker_phase
        .map(|psi_in| psi_in(crop))
        .filter(|psi| psi.len() == cw * ch);
    if let Some(crop_psi) = crop_psi {
        // The band regressor f·cos ψ; where the marker's phase is not known even after the
        // gaps are filled, no marker offset is modelled (the window's other pixels carry it).
        let psi = fill_marker_phase_gaps(&crop_psi, cw, ch);
        inputs.par_iter_mut().zip(&psi).for_each(|(input, &p)| {
            if let Some(v) = input {
                let c = p.cos();
                v[3] = if c.is_finite() { v[1] * c } else { 0.0 };
            }
        });
    }
    let kernel_y = box_cascade_kernel(envelope.y);
    let spans = band_spans(crop, w, in_band, mx, my);
    let mut fits = super::filter::filled_vec(cw * ch, None::<BandFit>);
    for _ in 0..iterations.max(1) {
        separable_filter_in_spans(
            cw,
            ch,
            &kernel_y,
            &mut fits,
            cw,
            |y| spans[y].clone(),
            |y, x0, row: &mut [[f32; CHANNELS]], scratch: &mut Vec<[f32; CHANNELS]>| {
                let (start, end) = (y * cw + x0, y * cw + x0 + row.len());
                let (inputs, carrier) = (&inputs[start..end], &carrier[start..end]);
                for ((mo, input), u) in row.iter_mut().zip(inputs).zip(carrier) {
                    *mo = [0.0; CHANNELS];
                    if let Some([s, f, g, band]) = *input {
                        mo[..MOMENTS].copy_from_slice(&moments([1.0, g * u[0], g * u[1], band], s));
                        mo[MOMENTS] = f;
                    }
                }
                box_cascade_row(row, scratch, envelope.x);
            },
            |y, moments, out| {
                let inputs = &inputs[y * cw..(y + 1) * cw];
                for ((o, mo), input) in out.iter_mut().zip(moments).zip(inputs) {
                    *o = None;
                    if input.is_none()
                        || mo[0] < MIN_SUPPORT
                        || mo[MOMENTS] < MIN_BAND_SHARE * mo[0]
                    {
                        continue;
                    }
                    *o = solve_band_window(mo);
                }
            },
        );
        carrier.par_iter_mut().zip(&fits).for_each(|(u, fit)| {
            if let Some(fit) = fit {
                // u · e^{iε} with e^{iε} = (p − i q)/|p − i q|.
                let (er, ei) = (fit.p / fit.amplitude, -fit.q / fit.amplitude);
                let (vr, vi) = (u[0] * er - u[1] * ei, u[0] * ei + u[1] * er);
                let n = (vr * vr + vi * vi).sqrt();
                if n > 0.0 {
                    *u = [vr / n, vi / n];
                }
            }
        });
    }
    out.rect = crop;
    (out.phase, out.fit_error) = fits
        .par_iter()
        .zip(&carrier)
        .map(|(fit, u)| match fit {
            Some(fit) => (super::filter::fast_atan2(u[1], u[0]), fit.fit_error),
            None => (f32::NAN, f32::NAN),
        })
        .unzip();
    out
}

/// Per row of `crop`, the columns (crop-relative) whose samples a window reaching a band pixel
/// (`in_band(image index)`) can read: the band's columns in the rows within `reach_y` of it
/// (a window's rows), widened by `reach_x` (a window's columns). `reach_x` and `reach_y` are
/// twice the window's reach: windows of output pixels reaching the band, and their inputs.
/// Outside a row's span no output whose window reaches the band reads the row, so the refit
/// produces it as zero (empty for a row no such window reads).
fn band_spans(
    crop: Rect,
    image_width: usize,
    in_band: impl Fn(usize) -> bool + Sync,
    reach_x: usize,
    reach_y: usize,
) -> Vec<std::ops::Range<usize>> {
    let (cw, ch) = (crop.width, crop.height);
    let band = super::filter::row_extents(cw, ch, |x, y| {
        in_band((crop.y0 + y) * image_width + crop.x0 + x)
    });
    (0..ch)
        .map(|y| {
            band[y.saturating_sub(reach_y)..(y + reach_y + 1).min(ch)]
                .iter()
                .flatten()
                .copied()
                .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
                .map_or(0..0, |(first, last)| {
                    first.saturating_sub(reach_x)..(last + 1 + reach_x).min(cw)
                })
        })
        .collect()
}

/// Rows of a gap in the marker's phase (pixels the marker energy did not weigh: masked by
/// the loose masks, e.g. for the marker's own fit error) that [`fill_marker_phase_gaps`] fills
/// from the nearest known row: a third of the default marker's camera period (~45 rows).
const MAX_PSI_GAP_ROWS: usize = 16;

/// The marker grating's phase `ψ` over a `cw × ch` crop (row-major), each column's gaps of up to
/// [`MAX_PSI_GAP_ROWS`] filled from the nearest row with a phase, advanced by the marker's
/// phase step per row (the median over the crop's vertical pairs: the marker grating runs
/// along y); NaN beyond. Measured on the simulated face: a third of the band's pixels on the
/// neck had no phase, and the unmodelled marker offset there put their depth up to 1.8 mm
/// off.
fn fill_marker_phase_gaps(psi: &[f32], cw: usize, ch: usize) -> Vec<f32> {
    let at = |x: usize, y: usize| psi[y * cw + x];
    let mut steps: Vec<f32> = (0..ch.saturating_sub(1))
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..cw).filter_map(move |x| {
                let (a, b) = (at(x, y), at(x, y + 1));
                (a.is_finite() && b.is_finite()).then(|| wrap(b - a))
            })
        })
        .collect();
    let per_row = super::difference::median(&mut steps).unwrap_or(0.0);
    // Row by row, in parallel: a known pixel keeps its phase; a gap pixel takes the nearest
    // known row of its column within MAX_PSI_GAP_ROWS, the one above on a tie.
    let mut out = vec![f32::NAN; cw * ch];
    if cw == 0 {
        return out;
    }
    out.par_chunks_mut(cw).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            let v = at(x, y);
            if v.is_finite() {
                *o = wrap(v);
                continue;
            }
            let above = (1..=MAX_PSI_GAP_ROWS.min(y)).find(|&d| at(x, y - d).is_finite());
            let below = (1..=MAX_PSI_GAP_ROWS.min(ch - 1 - y))
                .take_while(|&d| above.is_none_or(|a| d < a))
                .find(|&d| at(x, y + d).is_finite());
            *o = match (above, below) {
                (_, Some(d)) => wrap(at(x, y + d) - per_row * d as f32),
                (Some(d), None) => wrap(at(x, y - d) + per_row * d as f32),
                (None, None) => f32::NAN,
            };
        }
    });
    out
}

/// The window moments of one pixel with regressors `r` and signal `s`: the products
/// `r_i r_j` (i ≤ j, row by row), then `s r_i`, then `s²`.
#[inline]
fn moments(r: [f32; REGRESSORS], s: f32) -> [f32; MOMENTS] {
    let mut m = [0.0f32; MOMENTS];
    let mut k = 0;
    for i in 0..REGRESSORS {
        for j in i..REGRESSORS {
            m[k] = r[i] * r[j];
            k += 1;
        }
    }
    for (i, &ri) in r.iter().enumerate() {
        m[k + i] = s * ri;
    }
    m[MOMENTS - 1] = s * s;
    m
}

/// Index of `r_i r_j` in [`moments`].
const fn product_index(i: usize, j: usize) -> usize {
    let (i, j) = if i <= j { (i, j) } else { (j, i) };
    // Rows 0..i hold REGRESSORS, REGRESSORS − 1, … products.
    i * REGRESSORS - i * i.saturating_sub(1) / 2 + (j - i)
}

/// One window's band-model fit.
#[derive(Debug, Clone, Copy)]
struct BandFit {
    /// `g cos Φ̂` and `g sin Φ̂` coefficients.
    p: f32,
    q: f32,
    /// `√(p² + q²)`, > 0.
    amplitude: f32,
    /// Residual RMS over the window's carrier RMS `a·√(Σ m g² / 2 Σ m)`, over the window's
    /// support ([`super::gabor::support_weighted_fit_error`]).
    fit_error: f32,
}

/// Solves the 4×4 normal equations of a window; when the band fraction is (nearly) constant
/// over the window, `f` is collinear with the offset and the 3×3 system without
/// them is solved instead. `None` when even that is ill-conditioned (too little of a fringe in
/// the window).
fn solve_band_window(mo: &[f32; CHANNELS]) -> Option<BandFit> {
    const R: usize = REGRESSORS;
    let mut a = [[0.0f32; R]; R];
    for (i, row) in a.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = mo[product_index(i, j)];
        }
    }
    let first_rhs = R * (R + 1) / 2;
    let mut rhs = [0.0f32; R];
    for (i, r) in rhs.iter_mut().enumerate() {
        *r = mo[first_rhs + i];
    }
    let m0 = a[0][0];
    let theta = cholesky_solve(&a, &rhs, R).or_else(|| cholesky_solve(&a, &rhs, 3))?;
    let (p, q) = (theta[1], theta[2]);
    let amplitude = (p * p + q * q).sqrt();
    if amplitude.is_nan() || amplitude <= 0.0 {
        return None;
    }
    let explained: f32 = theta.iter().zip(&rhs).map(|(t, r)| t * r).sum();
    let residual_ms = ((mo[MOMENTS - 1] - explained) / m0).max(0.0);
    // Σ m g² = Σ m (g² cos² + g² sin²).
    let carrier_ms = 0.5 * amplitude * amplitude * (a[1][1] + a[2][2]) / m0;
    Some(BandFit {
        p,
        q,
        amplitude,
        fit_error: support_weighted_fit_error(residual_ms, carrier_ms, m0),
    })
}

/// Solves the leading `n × n` block of `a θ = rhs` by Cholesky, in f32 (the moments'
/// precision: the seed accuracy table is the same to its printed precision as with f64, and
/// the band refit 1 ms faster on one thread); the other entries of `θ` are 0. `None` when a
/// pivot is small against its diagonal entry (near collinear).
#[allow(clippy::needless_range_loop)] // triangular index arithmetic reads clearer with indices
#[inline(always)] // each call site has a constant n: the loops unroll (same operations in the same order)
fn cholesky_solve<const R: usize>(a: &[[f32; R]; R], rhs: &[f32; R], n: usize) -> Option<[f32; R]> {
    let mut l = [[0.0f32; R]; R];
    // The reciprocals of the pivots, so each is divided by once.
    let mut inv_pivot = [0.0f32; R];
    for j in 0..n {
        let mut d = a[j][j];
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        if !(d > 1e-4 * a[j][j] && a[j][j] > 1e-6 * a[0][0]) {
            return None;
        }
        l[j][j] = d.sqrt();
        inv_pivot[j] = 1.0 / l[j][j];
        for i in j + 1..n {
            let mut v = a[i][j];
            for k in 0..j {
                v -= l[i][k] * l[j][k];
            }
            l[i][j] = v * inv_pivot[j];
        }
    }
    let mut z = [0.0f32; R];
    for i in 0..n {
        let mut v = rhs[i];
        for k in 0..i {
            v -= l[i][k] * z[k];
        }
        z[i] = v * inv_pivot[i];
    }
    let mut theta = [0.0f32; R];
    for i in (0..n).rev() {
        let mut v = z[i];
        for k in i + 1..n {
            v -= l[k][i] * theta[k];
        }
        theta[i] = v * inv_pivot[i];
    }
    Some(theta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::gabor::{refine_phase_by_local_fit, wrap};
    use std::f64::consts::TAU;

    /// Fringe period (camera px) of the synthetic scenes.
    const PERIOD: f64 = 11.0;

    /// A synthetic added band: a `PERIOD`-px ramp `0.6·(½ + ½ cos Φ)` with, over columns
    /// 100..122, half of it and half the marker grating `½ + ½ cos ψ`, `ψ = 2π (y + tilt·(x −
    /// 111)) / 40` (tilt 0: the marker's row does not change along x).
    struct BandScene {
        w: usize,
        h: usize,
        signal: Plane,
        /// The true wrapped phase Φ.
        truth: Plane,
        /// The true marker phase ψ, wrapped.
        psi: Plane,
        fraction: Vec<f32>,
    }

    fn band_scene(w: usize, h: usize, tilt: f64) -> BandScene {
        let (b0, b1) = (100.0, 122.0);
        let mut scene = BandScene {
            w,
            h,
            signal: Plane::filled(w, h, 0.0),
            truth: Plane::filled(w, h, 0.0),
            psi: Plane::filled(w, h, 0.0),
            fraction: vec![0.0f32; w * h],
        };
        for y in 0..h {
            for x in 0..w {
                let xf = x as f64;
                let phi = TAU * xf / PERIOD + 0.4;
                let psi = TAU * (y as f64 + tilt * (xf - 111.0)) / 40.0;
                let main = 0.5 + 0.5 * phi.cos();
                let inside = (b0..b1).contains(&xf);
                let v = if inside {
                    0.5 * main + 0.25 * (1.0 + psi.cos())
                } else {
                    main
                };
                let i = y * w + x;
                scene.signal.data[i] = (0.6 * v) as f32;
                scene.truth.data[i] = wrap(phi as f32);
                scene.psi.data[i] = wrap(psi as f32);
                scene.fraction[i] = if inside { 1.0 } else { 0.0 };
            }
        }
        scene
    }

    impl BandScene {
        /// The refit from `initial` and its largest phase error over rows 10..h−10 of
        /// columns `columns` (rad).
        fn worst_refit_error(
            &self,
            initial: &Plane,
            psi: Option<&Plane>,
            window: LowPass,
            columns: std::ops::Range<usize>,
        ) -> f32 {
            let weight = vec![true; self.w * self.h];
            let psi_in = psi.map(|p| move |r: Rect| p.crop(r));
            let band = refit_with_band_model(
                &self.signal,
                &weight,
                initial,
                &self.fraction,
                psi_in
                    .as_ref()
                    .map(|f| f as &(dyn Fn(Rect) -> Vec<f32> + Sync)),
                window,
                2,
            );
            let mut e = 0.0f32;
            for (k, &p) in band.phase.iter().enumerate() {
                let i = band.rect.image_index(k, self.w);
                let (x, y) = (i % self.w, i / self.w);
                if p.is_finite() && (10..self.h - 10).contains(&y) && columns.contains(&x) {
                    e = e.max(wrap(p - self.truth.data[i]).abs());
                }
            }
            e
        }
    }

    /// An added band (columns 100..122 of a 12 px-period ramp) with the marker grating along
    /// y: the band model recovers the phase at the band's edges where the plain fit is biased.
    #[test]
    fn band_model_removes_the_band_edge_bias() {
        let BandScene {
            w,
            h,
            signal: s,
            truth,
            fraction,
            ..
        } = band_scene(240, 64, 0.0);
        let env = LowPass::gaussian(0.75 * PERIOD, 1.5);
        let weight = vec![true; w * h];
        let plain = refine_phase_by_local_fit(&s, &weight, &truth, env, 2);
        let band = refit_with_band_model(&s, &weight, &truth, &fraction, None, env, 2);
        // The refit's crop as image planes (NaN outside it).
        let mut band_phase = Plane::filled(w, h, f32::NAN);
        let mut band_fit_error = Plane::filled(w, h, f32::NAN);
        for k in 0..band.phase.len() {
            let i = band.rect.image_index(k, w);
            band_phase.data[i] = band.phase[k];
            band_fit_error.data[i] = band.fit_error[k];
        }
        let worst = |p: &Plane| {
            let mut e = 0.0f32;
            for y in 10..h - 10 {
                for x in 80..142 {
                    let v = p.at(x, y);
                    if v.is_finite() {
                        e = e.max(wrap(v - truth.at(x, y)).abs());
                    }
                }
            }
            e
        };
        let (before, after) = (worst(&plain.phase), worst(&band_phase));
        assert!(
            after < 0.02 && after < 0.2 * before,
            "band edge phase error {after} rad with the band model, {before} rad without \
             (want < 0.02 rad and a fifth)"
        );
        let refitted = band_phase.data.iter().filter(|p| p.is_finite()).count();
        assert!(refitted > 0 && band_phase.at(20, 30).is_nan());
        // The marker grating's change along y inside a window (σ_y 1.5 rows, period 40
        // rows) is the only unmodelled part: residual ≈ 0.22 carrier RMS at its steepest.
        let fe = (0..h)
            .map(|y| band_fit_error.at(111, y))
            .fold(0.0f32, f32::max);
        assert!(
            fe < 0.3,
            "band model fit error {fe} inside the band (limit 0.3)"
        );
    }

    /// A tilted surface: the marker's projector row changes along x across the band (ψ turns
    /// by 1.4 rad over its 22 columns), an offset slope odd about the band's centre. With the
    /// marker's phase the band model holds the band's phase within 0.02 rad; with `f` alone
    /// it is biased, alternating with the marker's period along y.
    #[test]
    fn marker_phase_removes_the_tilted_band_bias() {
        let scene = band_scene(240, 80, 0.4);
        let env = LowPass::gaussian(0.75 * PERIOD, 1.5);
        let worst = |psi: Option<&Plane>| scene.worst_refit_error(&scene.truth, psi, env, 90..132);
        let (with_psi, without) = (worst(Some(&scene.psi)), worst(None));
        assert!(
            with_psi < 0.02 && with_psi < 0.25 * without,
            "band phase error {with_psi} rad with the marker's phase, {without} rad with f alone \
             (want < 0.02 rad and a quarter)"
        );
    }

    /// The marker's phase gaps are filled along columns from the nearest known row (the upper
    /// one on a tie), advanced by the grating's phase step per row, up to MAX_PSI_GAP_ROWS
    /// rows; beyond, NaN.
    #[test]
    fn marker_phase_gaps_are_filled_along_columns() {
        let (w, h) = (6, 60);
        let step = TAU as f32 / 45.0;
        let truth = |y: usize| wrap(0.3 + step * y as f32);
        let mut psi = Plane::filled(w, h, f32::NAN);
        for y in 0..h {
            for x in 0..w {
                // Column 0 known everywhere; 1 with a 10-row gap; 2 known on rows 0..20 only.
                let known = match x {
                    1 => !(20..30).contains(&y),
                    2 => y < 20,
                    _ => true,
                };
                if known {
                    psi.data[y * w + x] = truth(y);
                }
            }
        }
        // Column 3: a 9-row gap (rows 40..49) whose two sides disagree by 1 rad: each gap row
        // takes the nearer side, the upper one on the tie (row 44, 5 rows from both).
        for y in 40..49 {
            psi.data[y * w + 3] = f32::NAN;
        }
        for y in 49..h {
            psi.data[y * w + 3] = wrap(truth(y) + 1.0);
        }
        let filled = fill_marker_phase_gaps(&psi.data, w, h);
        for y in 40..49 {
            let expected = if y <= 44 {
                truth(y)
            } else {
                wrap(truth(y) + 1.0)
            };
            let v = filled[y * w + 3];
            assert!(
                wrap(v - expected).abs() < 1e-4,
                "row {y}: {v} against {expected}"
            );
        }
        for y in 0..h {
            // Tolerance: f32 rounding of the step times ≤ 16 rows.
            assert!(wrap(filled[y * w + 1] - truth(y)).abs() < 1e-4, "row {y}");
            let v = filled[y * w + 2];
            if y < 20 + MAX_PSI_GAP_ROWS {
                assert!(wrap(v - truth(y)).abs() < 1e-4, "row {y}: {v}");
            } else {
                assert!(
                    v.is_nan(),
                    "row {y}, {} rows past the last known one",
                    y - 19
                );
            }
        }
    }

    /// The refit keeps an initial phase error that varies within its window (here one of the
    /// fringe's own period across the band, 0.15 rad): backfitting corrects a window's mean
    /// error only. Started from the low-passed provisional phase it converges to the truth.
    #[test]
    fn smoothed_start_removes_an_error_the_refit_would_keep() {
        let scene = band_scene(240, 48, 0.0);
        let (w, h) = (scene.w, scene.h);
        // The biased phase: 0.15 rad of the fringe's own period across the band and a period
        // either side of it, wrapped, and unwrapped as the provisional flood would give it.
        let mut biased = Plane::filled(w, h, 0.0);
        let mut unwrapped = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let xf = x as f64;
                let phi = TAU * xf / PERIOD + 0.4;
                let bias = if (100.0 - PERIOD..122.0 + PERIOD).contains(&xf) {
                    0.15 * (TAU * xf / PERIOD).sin()
                } else {
                    0.0
                };
                biased.data[y * w + x] = wrap((phi + bias) as f32);
                unwrapped.data[y * w + x] = (phi + bias) as f32;
            }
        }
        let whole = Rect {
            x0: 0,
            y0: 0,
            width: w,
            height: h,
        };
        let start = smoothed_start_phase(
            &unwrapped,
            whole,
            &biased,
            LowPass::gaussian(0.5 * PERIOD, 1.5),
        );
        let env = LowPass::gaussian(0.55 * PERIOD, 1.5);
        let worst = |initial: &Plane| scene.worst_refit_error(initial, None, env, 95..127);
        let (from_start, from_biased) = (worst(&start), worst(&biased));
        assert!(
            from_start < 0.02 && from_start < 0.25 * from_biased,
            "band phase error {from_start} rad from the smoothed start, {from_biased} rad from \
             the biased phase (want < 0.02 rad and a quarter)"
        );
    }
}
