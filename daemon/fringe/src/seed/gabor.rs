//! Stage 3: wrapped phase and modulation from sine/cosine Gabor filters along x, then a
//! bias-removing refinement of the phase by a local fit.
//!
//! **Gabor pass.** `G_cos + i·G_sin = Σ ΔI(x) w(x − x₀) e^{iω(x₀ − x)}·e^{…}` is computed as
//! demodulation by `e^{−iωx}`, a Gaussian low-pass `w` (box cascade, [`super::filter`]) and
//! remodulation: `B = LP[(ΔI − mean)·e^{−iωx}] / LP[1]`, `φ = arg B + ωx`, modulation `2|B|`
//! (the fringe amplitude in grey levels). Pixels where ΔI is NaN carry zero weight
//! (normalised convolution).
//!
//! **Why a refinement.** A fixed-frequency Gabor is biased wherever the signal is not a
//! stationary sinusoid inside its window: where the camera period differs from `λ_cam` and
//! changes (perspective, the nose), where amplitude or mean jump (albedo edges, the marker band,
//! the silhouette where the window straddles background). [`refine_phase_by_local_fit`] fits
//! the model `s(x) = c(x) + a(x)·cos Φ(x)` in a Gaussian window around every pixel, by
//! alternating (backfitting) updates of the offset `c` and of the complex carrier amplitude in
//! the frame rotating with the current phase estimate: `z = LP[m·r·e^{−iΦ}] / LP[m]` with the
//! residual `r = s − c − a cos Φ`, then `Φ += arg(a/2 + z)`, `a = 2|a/2 + z|`. At the fixed
//! point the residual is locally orthogonal to `1`, `cos Φ` and `sin Φ`; a carrier that follows
//! the local phase is the local frequency adaptation, and because the window weights `m` are
//! real and positive, amplitude changes inside the window (albedo, the half-amplitude marker
//! band, a window cut by the mask) do not bias the fixed point. No trigonometric function is
//! evaluated in the loop: the carrier is a unit complex number updated by complex products.

use super::filter::{
    LowPass, Plane, RowFirBuffers, RowFirSet, box_cascade_kernel, box_cascade_row, fast_atan2,
    gaussian_kernel, grown_spans, separable_filter_in_spans,
};
use rayon::prelude::*;
use std::f64::consts::TAU;

/// Wrapped phase and modulation of the Gabor pass.
#[derive(Debug, Clone)]
pub struct GaborPhase {
    /// Wrapped phase `φ ∈ (−π, π]` (rad), NaN without support.
    pub phase: Plane,
    /// Fringe amplitude `2|B|` in the units of the input (grey levels), NaN without support.
    pub modulation: Plane,
}

/// Normalised-convolution support (low-passed weight) below which a pixel gets no estimate.
pub const MIN_SUPPORT: f32 = 0.3;

/// `x` wrapped into `(−π, π]`.
#[inline]
pub fn wrap(x: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    // Round to the nearest whole turn by adding and subtracting 1.5·2²³ (the f32 spacing there
    // is 1, so the sum is rounded to an integer; `round` is a library call without SSE4.1):
    // exact for |turns| < 2²², far beyond any phase here. NaN stays NaN; ±∞ becomes NaN.
    const ROUNDING: f32 = 12_582_912.0;
    let turns = x * (1.0 / TAU);
    let k = (turns + ROUNDING) - ROUNDING;
    let y = x - TAU * k;
    if y <= -PI {
        y + TAU
    } else if y > PI {
        y - TAU
    } else {
        y
    }
}

/// cos and sin of `ω·x` for every column (computed in f64 so large `x` stays accurate).
fn column_carrier(width: usize, omega: f64) -> Vec<(f32, f32)> {
    (0..width)
        .map(|x| {
            let p = (omega * x as f64) % TAU;
            (p.cos() as f32, p.sin() as f32)
        })
        .collect()
}

/// The Gabor pass: sine/cosine Gabor filters along x at the given camera period, with the
/// envelope `envelope` (its σ_y > 0 averages a few rows as well), over the whole image.
pub fn gabor_wrapped_phase(signal: &Plane, period_px: f64, envelope: LowPass) -> GaborPhase {
    let whole = vec![0..signal.width; signal.height];
    gabor_wrapped_phase_near(signal, period_px, envelope, &whole)
}

/// The Gabor pass near the fringes: `lit[y]` is the columns of row `y` outside which ΔI is
/// taken to carry no fringe ([`super::difference::lit_spans`]). The estimates are made where
/// a lit sample can reach them (the lit columns widened by the filters' whole reach) and are
/// NaN elsewhere; inside, they are [`gabor_wrapped_phase`]'s up to rounding, the filters
/// reading the same samples. `lit` with another number of rows than the image is not used:
/// the whole image is estimated.
///
/// Two fused passes ([`super::filter::separable_filter_in_spans`]), each producing rows,
/// filtering them along x, combining them along y with the envelope's box-cascade kernel and
/// consuming the result in cache: the local mean (box cascade along x), then the demodulated
/// signal with the Gabor envelope along x, a sampled Gaussian ([`super::filter::RowFir`]: no
/// side lobes, so no ripple at twice the fringe frequency) at the transform length each row's
/// span needs. The support channel of a span without missing samples is the whole row's
/// (the filtered ones) at the columns estimated, so only spans with NaN samples transform it.
pub fn gabor_wrapped_phase_near(
    signal: &Plane,
    period_px: f64,
    envelope: LowPass,
    lit: &[std::ops::Range<usize>],
) -> GaborPhase {
    let (w, h) = (signal.width, signal.height);
    if lit.len() != h {
        return gabor_wrapped_phase(signal, period_px, envelope);
    }
    let omega = TAU / period_px;
    let carrier = column_carrier(w, omega);
    let kernel_y = box_cascade_kernel(envelope.y);
    let kernel_x = gaussian_kernel(super::filter::cascade_sigma(envelope.x));
    let firs = RowFirSet::new(&kernel_x, w);
    // Reaches: the y kernel's, the Gabor's along x, the mean's box cascade along x.
    let ry = kernel_y.len() / 2;
    let (r_fir, r_mean) = (kernel_x.len() / 2, envelope.x.iter().map(|b| b / 2).sum());
    // Estimated where lit samples reach through both passes; the Gabor's rows where its
    // estimates need them; the mean's rows where the Gabor's rows need it.
    let estimated = grown_spans(lit, r_fir + r_mean, 2 * ry, w);
    let gabor_rows = grown_spans(&estimated, r_fir, ry, w);
    let mean_rows = grown_spans(&gabor_rows, r_mean, ry, w);
    // Local mean first (normalised convolution over finite samples).
    let mut mean = super::filter::filled_vec(w * h, f32::NAN);
    separable_filter_in_spans(
        w,
        h,
        &kernel_y,
        &mut mean,
        w,
        |y| mean_rows[y].clone(),
        |y, x0, row: &mut [[f32; 2]], scratch: &mut Vec<[f32; 2]>| {
            for (r, &v) in row.iter_mut().zip(&signal.data[y * w + x0..]) {
                *r = if v.is_finite() { [1.0, v] } else { [0.0, 0.0] };
            }
            box_cascade_row(row, scratch, envelope.x);
        },
        |y, filtered, out| {
            let cols = gabor_rows[y].clone();
            for (o, f) in out[cols.clone()].iter_mut().zip(&filtered[cols]) {
                *o = if f[0] > 0.0 { f[1] / f[0] } else { f32::NAN };
            }
        },
    );
    // The Gabor envelope's support over a whole row without missing samples.
    let mut full_support = vec![[1.0f32]; w];
    firs.for_len(w)
        .apply(&mut full_support, 0..1, &mut RowFirBuffers::default());
    // The outputs go straight into the two planes, one row of each per image row.
    let mut phase = super::filter::filled_vec(w * h, f32::NAN);
    let mut modulation = super::filter::filled_vec(w * h, f32::NAN);
    let mut out: Vec<(&mut [f32], &mut [f32])> = phase
        .chunks_mut(w.max(1))
        .zip(modulation.chunks_mut(w.max(1)))
        .collect();
    separable_filter_in_spans(
        w,
        h,
        &kernel_y,
        &mut out,
        1,
        |y| gabor_rows[y].clone(),
        |y, x0, row: &mut [[f32; 3]], buffers: &mut RowFirBuffers| {
            if row.is_empty() {
                return;
            }
            let signal_row = &signal.data[y * w + x0..];
            let mean_row = &mean[y * w + x0..];
            let mut complete = true;
            for (x, r) in row.iter_mut().enumerate() {
                let (v, m) = (signal_row[x], mean_row[x]);
                *r = if v.is_finite() && m.is_finite() {
                    let d = v - m;
                    let (c, s) = carrier[x0 + x];
                    [d * c, -d * s, 1.0]
                } else {
                    complete = false;
                    [0.0; 3]
                };
            }
            let fir = firs.for_len(row.len());
            if complete {
                fir.apply(row, 0..2, buffers);
                for (r, f) in row.iter_mut().zip(&full_support[x0..]) {
                    r[2] = f[0];
                }
            } else {
                fir.apply(row, 0..3, buffers);
            }
        },
        |y, filtered, out| {
            let cols = estimated[y].clone();
            let signal_row = &signal.data[y * w..(y + 1) * w];
            let (phase_row, modulation_row) = &mut out[0];
            for x in cols {
                let support = filtered[x][2];
                if support < MIN_SUPPORT || !signal_row[x].is_finite() {
                    continue;
                }
                let f = filtered[x];
                let (br, bi) = (f[0] / support, f[1] / support);
                let (c, s) = carrier[x];
                // arg(B · e^{iωx})
                let (pr, pi) = (br * c - bi * s, br * s + bi * c);
                phase_row[x] = fast_atan2(pi, pr);
                modulation_row[x] = 2.0 * (br * br + bi * bi).sqrt();
            }
        },
    );
    drop(out);
    GaborPhase {
        phase: Plane {
            width: w,
            height: h,
            data: phase,
        },
        modulation: Plane {
            width: w,
            height: h,
            data: modulation,
        },
    }
}

/// The fit error a pixel is masked on: `√(residual mean square / carrier mean square)`
/// divided by the window's `support` (0..1).
///
/// Why the support: a window cut by the mask (silhouette, occlusion, shadow) has fewer
/// samples to average its model error over and no samples on one side to balance it, so the
/// same relative residual biases its phase more. Measured on the simulated face against the
/// ground-truth wrapped phase (σ 2 DN, outside the marker band, first fit): keeping 80 % of the
/// both-see pixels, 0.96 % of them are off by more than 0.56 rad (≈ 2 mm) when ranked by the
/// plain fit error, 0.76 % by fit error / support (0.81 % by fit error / √support, 0.47 % and
/// 0.81 % with the albedo-normalised input). Infinite when the carrier vanishes.
#[inline]
pub fn support_weighted_fit_error(residual_ms: f32, carrier_ms: f32, support: f32) -> f32 {
    if carrier_ms > 0.0 && support > 0.0 {
        (residual_ms.max(0.0) / carrier_ms).sqrt() / support
    } else {
        f32::INFINITY
    }
}

/// Result of [`refine_phase_by_local_fit`].
#[derive(Debug, Clone)]
pub struct LocalFit {
    /// Wrapped phase `Φ mod 2π ∈ (−π, π]` (rad); NaN outside the weights' support.
    pub phase: Plane,
    /// Carrier amplitude `a` (units of the input signal).
    pub amplitude: Plane,
    /// Local offset `c` (units of the input signal).
    pub offset: Plane,
    /// RMS of the residual `s − c − a cos Φ` in the window, divided by the carrier's RMS
    /// `a/√2` and by the window's support (its weight on pixels that take part, 1 inside the
    /// mask, ½ for a window cut in half by it; see [`support_weighted_fit_error`]): near 0 where
    /// the model fits, ≳ 1 where there is no clean fringe.
    pub fit_error: Plane,
    /// The fitted fringe without its offset, `a cos Φ` (units of the input signal).
    pub carrier: Plane,
    /// The window's support: its weight on pixels that take part (0..1), which
    /// [`Self::fit_error`] is divided by.
    pub support: Plane,
}

/// Refines a wrapped phase by fitting `c + a cos Φ` locally (see the module docs).
///
/// `weight` is 1 for pixels that take part (the mask), 0 elsewhere; `initial_phase` is the
/// Gabor phase (or any estimate within about ±1 rad). Pixels with weight 0, non-finite input or
/// too little support come out NaN. Work is confined to the weights' bounding box, and in it
/// each row to its weighted columns plus the window's reach.
pub fn refine_phase_by_local_fit(
    signal: &Plane,
    weight: &[bool],
    initial_phase: &Plane,
    envelope: LowPass,
    iterations: usize,
) -> LocalFit {
    let (w, h) = (signal.width, signal.height);
    let nan = || Plane::filled(w, h, f32::NAN);
    let mut out = LocalFit {
        phase: nan(),
        amplitude: nan(),
        offset: nan(),
        fit_error: nan(),
        carrier: nan(),
        support: nan(),
    };
    let usable =
        |i: usize| weight[i] && signal.data[i].is_finite() && initial_phase.data[i].is_finite();
    // Bounding box of the weights, with a margin of the filter's reach.
    let Some(b) = super::filter::bounding_box(w, h, usable) else {
        return out;
    };
    let (x0, x1, y0, y1) = (b.x0, b.x0 + b.width - 1, b.y0, b.y0 + b.height - 1);
    let reach = |ws: [usize; 3]| ws.iter().map(|b| b / 2).sum::<usize>();
    let (mx, my) = (reach(envelope.x), reach(envelope.y));
    let (x0, x1) = (x0.saturating_sub(mx), (x1 + mx).min(w - 1));
    let (y0, y1) = (y0.saturating_sub(my), (y1 + my).min(h - 1));
    let (cw, ch) = (x1 - x0 + 1, y1 - y0 + 1);
    let n = cw * ch;
    // The crop's weight m, signal s (0 where m is) and reference carrier u = e^{iΦ̂} (each
    // iteration fits c₀ + Re(b·e^{iΦ̂}) in every window), row by row (no division per pixel).
    let mut m = vec![0.0f32; n];
    let mut s = vec![0.0f32; n];
    let mut u = super::filter::filled_vec(n, [1.0f32, 0.0]);
    m.par_chunks_mut(cw)
        .zip(s.par_chunks_mut(cw))
        .zip(u.par_chunks_mut(cw))
        .enumerate()
        .for_each(|(row, ((m, s), u))| {
            let start = (y0 + row) * w + x0;
            for (k, ((m, s), u)) in m.iter_mut().zip(s.iter_mut()).zip(u.iter_mut()).enumerate() {
                let i = start + k;
                if usable(i) {
                    *m = 1.0;
                    *s = signal.data[i];
                    let (sin, cos) = initial_phase.data[i].sin_cos();
                    *u = [cos, sin];
                }
            }
        });
    let kernel_y = box_cascade_kernel(envelope.y);
    let iterations = iterations.max(1);
    let spans = weighted_spans(&m, cw, mx);
    let crop = Crop {
        width: cw,
        height: ch,
        weight: &m,
        signal: &s,
        spans: &spans,
        kernel_y: &kernel_y,
        envelope,
    };
    // Before the last iteration only the carriers go on (8 moments: no Σws², no fit error),
    // into a second buffer; the last keeps each pixel's fit (9 moments) for the scatter below.
    if iterations > 1 {
        let mut next_u = super::filter::filled_vec(n, [1.0f32, 0.0]);
        for _ in 1..iterations {
            fit_iteration::<8, _>(&crop, &u, &mut next_u, |out, u, _| *out = u);
            std::mem::swap(&mut u, &mut next_u);
        }
    }
    // The last iteration's fits, then scattered into the image-sized planes row by row
    // (measured: writing them into the six planes from inside the filter is slower).
    let mut fits: Vec<PixelFit> = super::filter::filled_vec(n, PixelFit::default());
    fit_iteration::<9, _>(&crop, &u, &mut fits, |out, u, fit| {
        *out = PixelFit { u, fit }
    });
    let rows = y0 * w..(y1 + 1) * w;
    out.phase.data[rows.clone()]
        .par_chunks_mut(w)
        .zip(out.amplitude.data[rows.clone()].par_chunks_mut(w))
        .zip(out.offset.data[rows.clone()].par_chunks_mut(w))
        .zip(out.fit_error.data[rows.clone()].par_chunks_mut(w))
        .zip(out.carrier.data[rows.clone()].par_chunks_mut(w))
        .zip(out.support.data[rows].par_chunks_mut(w))
        .zip(fits.par_chunks(cw))
        .for_each(
            |((((((phase, amplitude), offset), fit_error), carrier), support), fits)| {
                for (k, p) in fits.iter().enumerate() {
                    let Some(fit) = p.fit else {
                        continue;
                    };
                    let j = x0 + k;
                    let amp = (fit.br * fit.br + fit.bi * fit.bi).sqrt();
                    phase[j] = fast_atan2(p.u[1], p.u[0]);
                    amplitude[j] = amp;
                    offset[j] = fit.c0;
                    carrier[j] = amp * p.u[0];
                    support[j] = fit.support;
                    fit_error[j] =
                        support_weighted_fit_error(fit.residual_ms, 0.5 * amp * amp, fit.support);
                }
            },
        );
    out
}

/// Per row of a `width`-column weight crop, the columns from its first to its last non-zero
/// weight widened by `reach` on each side (clipped to the row; empty for a row without
/// weight): where a row filter of that reach has non-zero output.
fn weighted_spans(weight: &[f32], width: usize, reach: usize) -> Vec<std::ops::Range<usize>> {
    let height = weight.len() / width.max(1);
    super::filter::row_extents(width, height, |x, y| weight[y * width + x] != 0.0)
        .into_iter()
        .map(|e| {
            e.map_or(0..0, |(a, b)| {
                a.saturating_sub(reach)..(b + 1 + reach).min(width)
            })
        })
        .collect()
}

/// The cropped inputs of the local fit.
struct Crop<'a> {
    width: usize,
    height: usize,
    /// 1 where a pixel takes part, 0 elsewhere.
    weight: &'a [f32],
    /// The signal (0 where the weight is 0).
    signal: &'a [f32],
    /// Per row, the columns of its weighted pixels and the row filter's reach around them
    /// ([`weighted_spans`]): its window moments are zero elsewhere.
    spans: &'a [std::ops::Range<usize>],
    kernel_y: &'a [f32],
    envelope: LowPass,
}

/// One backfitting iteration: the window moments of each row (`K` = 8 without `Σws²`, 9 with)
/// are made, filtered along x and combined along y in cache (the moment image is never
/// written out), solved, and the carrier rotated by the fit's phase. `store(out, u, fit)`
/// gets each crop pixel's output, its new carrier (the old one where there is no fit) and its
/// window's fit.
fn fit_iteration<const K: usize, T: Send>(
    crop: &Crop<'_>,
    u: &[[f32; 2]],
    outputs: &mut [T],
    store: impl Fn(&mut T, [f32; 2], Option<WindowFit>) + Sync,
) {
    let cw = crop.width;
    let (m, s) = (crop.weight, crop.signal);
    separable_filter_in_spans(
        cw,
        crop.height,
        crop.kernel_y,
        outputs,
        cw,
        |y| crop.spans[y].clone(),
        |y, x0, row: &mut [[f32; K]], scratch: &mut Vec<[f32; K]>| {
            let (start, end) = (y * cw + x0, y * cw + x0 + row.len());
            let (mr, sr, ur) = (&m[start..end], &s[start..end], &u[start..end]);
            for (x, mo) in row.iter_mut().enumerate() {
                let (wv, sv) = (mr[x], sr[x]);
                *mo = [0.0; K];
                if wv == 0.0 {
                    continue;
                }
                let [ur, ui] = ur[x];
                let ws = wv * sv;
                let all = [
                    wv,
                    wv * ur,
                    wv * ui,
                    wv * (ur * ur - ui * ui),
                    wv * 2.0 * ur * ui,
                    ws,
                    ws * ur,
                    -ws * ui,
                    ws * sv,
                ];
                mo.copy_from_slice(&all[..K]);
            }
            box_cascade_row(row, scratch, crop.envelope.x);
        },
        |y, moments, out| {
            let (mr, ur) = (&m[y * cw..(y + 1) * cw], &u[y * cw..(y + 1) * cw]);
            for (x, (o, mo)) in out.iter_mut().zip(moments).enumerate() {
                let u = ur[x];
                let fit = (mr[x] != 0.0 && mo[0] >= MIN_SUPPORT)
                    .then(|| solve_window(mo))
                    .flatten();
                let Some(fit) = fit else {
                    store(o, u, None);
                    continue;
                };
                // u · b/|b|, normalised: the same direction as u · b, so one normalisation
                // (one square root and one reciprocal) does.
                let (vr, vi) = (u[0] * fit.br - u[1] * fit.bi, u[0] * fit.bi + u[1] * fit.br);
                let vn = (vr * vr + vi * vi).sqrt();
                let next = if vn > 0.0 {
                    let inv = 1.0 / vn;
                    [vr * inv, vi * inv]
                } else {
                    u
                };
                store(o, next, Some(fit));
            }
        },
    );
}

/// One pixel's last carrier and its window's fit.
#[derive(Debug, Clone, Copy)]
struct PixelFit {
    u: [f32; 2],
    fit: Option<WindowFit>,
}

impl Default for PixelFit {
    fn default() -> Self {
        Self {
            u: [1.0, 0.0],
            fit: None,
        }
    }
}

/// The least-squares fit in one window.
#[derive(Debug, Clone, Copy)]
struct WindowFit {
    c0: f32,
    br: f32,
    bi: f32,
    /// Weighted mean squared residual.
    residual_ms: f32,
    /// The window's weight on pixels that take part (`Σw m / Σw`, 0..1).
    support: f32,
}

/// Solves the 3×3 normal equations of `s ≈ c₀ + Re(b·e^{iΦ̂})` from the window moments
/// `[M0, Re M1, Im M1, Re M2, Im M2, S0, Re S1, Im S1, S2]` with `M_k = Σw e^{ikΦ̂}`,
/// `S0 = Σws`, `S1 = Σws e^{−iΦ̂}`, `S2 = Σws²`. `None` when the system is ill-conditioned
/// (the window does not see enough of a fringe).
/// With 8 moments (no `S2`) the residual is not known and comes out NaN.
///
/// Solved in f32, the moments' own precision: the seed accuracy table is the same to its
/// printed precision as with an f64 solve, and the local fit 2.7 ms faster on one thread
/// (docs/NOTES.md, session 13).
fn solve_window(mo: &[f32]) -> Option<WindowFit> {
    let at = |k: usize| mo.get(k).map_or(f32::NAN, |&v| v);
    let (m0, m1r, m1i, m2r, m2i) = (at(0), at(1), at(2), at(3), at(4));
    let (s0, s1r, s1i, s2) = (at(5), at(6), at(7), at(8));
    // Symmetric matrix [[a, b, c], [b, d, e], [c, e, f]].
    let (a, b, c) = (m0, m1r, -m1i);
    let (d, e, f) = (0.5 * (m0 + m2r), -0.5 * m2i, 0.5 * (m0 - m2r));
    let (r0, r1, r2) = (s0, s1r, s1i);
    let co00 = d * f - e * e;
    let co01 = c * e - b * f;
    let co02 = b * e - c * d;
    let det = a * co00 + b * co01 + c * co02;
    // Relative to the interior value m0 · m0/2 · m0/2.
    let min_det = 1e-3 * m0 * m0 * m0 * 0.25;
    if det.is_nan() || det <= min_det {
        return None;
    }
    let co11 = a * f - c * c;
    let co12 = b * c - a * e;
    let co22 = a * d - b * b;
    let inv_det = 1.0 / det;
    let c0 = (co00 * r0 + co01 * r1 + co02 * r2) * inv_det;
    let br = (co01 * r0 + co11 * r1 + co12 * r2) * inv_det;
    let bi = (co02 * r0 + co12 * r1 + co22 * r2) * inv_det;
    // Σw r² = Σw s² − θ·(Xᵀ W s).
    let residual = (s2 - (c0 * r0 + br * r1 + bi * r2)) / m0;
    Some(WindowFit {
        c0,
        br,
        bi,
        residual_ms: residual,
        support: m0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(
        w: usize,
        h: usize,
        phase_of: impl Fn(f64, f64) -> f64,
        amp: impl Fn(f64, f64) -> f64,
    ) -> (Plane, Plane) {
        let mut s = Plane::filled(w, h, 0.0);
        let mut p = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let (xf, yf) = (x as f64, y as f64);
                let ph = phase_of(xf, yf);
                s.data[y * w + x] = (amp(xf, yf) * (0.5 + 0.5 * ph.cos())) as f32;
                p.data[y * w + x] = wrap(ph as f32);
            }
        }
        (s, p)
    }

    fn max_err_inside(est: &Plane, truth: &Plane, border: usize) -> f32 {
        let mut worst = 0.0f32;
        let by = border.min(est.height / 4);
        for y in by..est.height - by {
            for x in border..est.width - border {
                let e = wrap(est.at(x, y) - truth.at(x, y)).abs();
                worst = worst.max(if e.is_nan() { f32::INFINITY } else { e });
            }
        }
        worst
    }

    #[test]
    fn wrap_lands_in_the_half_open_turn_and_keeps_whole_turns() {
        use std::f32::consts::PI;
        // Every f32 from −2000 to 2000 rad in steps of ~1e-3 rad, and the turn boundaries.
        let sweep = (-2_000_000..=2_000_000).map(|k| k as f32 * 1e-3);
        let edges = (-300..=300).flat_map(|k| {
            let b = (k as f32 + 0.5) * std::f32::consts::TAU;
            [b, b.next_down(), b.next_up()]
        });
        for x in sweep.chain(edges) {
            let y = wrap(x);
            assert!(y > -PI && y <= PI, "wrap({x}) = {y}");
            // x − y is a whole number of turns, to the f32 rounding of x (1e-3 rad at 2000 rad).
            let turns = (f64::from(x) - f64::from(y)) / std::f64::consts::TAU;
            assert!(
                (turns - turns.round()).abs() * std::f64::consts::TAU < 1e-3,
                "wrap({x}) = {y}"
            );
        }
        assert_eq!(wrap(PI), PI);
        assert!(wrap(f32::NAN).is_nan());
    }

    #[test]
    fn gabor_recovers_a_linear_phase_ramp_within_a_milliradian() {
        let period = 14.7;
        let (s, truth) = ramp(
            256,
            64,
            |x, y| TAU * x / period + 0.3 + 0.002 * y,
            |_, _| 0.6,
        );
        let env = LowPass::gaussian(period * 0.6, 1.0);
        let g = gabor_wrapped_phase(&s, period, env);
        let worst = max_err_inside(&g.phase, &truth, 40);
        assert!(
            worst < 3e-3,
            "worst Gabor phase error {worst} rad (tolerance 3e-3 rad)"
        );
        let fit = refine_phase_by_local_fit(&s, &vec![true; 256 * 64], &g.phase, env, 4);
        let worst_fit = max_err_inside(&fit.phase, &truth, 60);
        assert!(
            worst_fit < 1e-3,
            "worst fitted phase error {worst_fit} rad (tolerance 1e-3 rad)"
        );
        let m = g.modulation.at(128, 32);
        assert!(
            (m - 0.3).abs() < 0.01,
            "modulation {m}, expected 0.3 grey levels"
        );
    }

    /// Confined to lit spans, the Gabor reads the same samples: inside the estimated region
    /// its phase and modulation are the whole image's up to rounding (10 µrad, 1e-5 of the
    /// amplitude), outside it they are NaN, and no pixel the whole-image pass gives modulation
    /// is left out where a lit sample reaches it.
    #[test]
    fn gabor_near_lit_spans_equals_the_whole_image_pass_there() {
        let (w, h, period) = (640, 96, 23.0);
        // A lit disc on a dark background: ΔI = 0 outside it.
        let inside =
            |x: f64, y: f64| ((x - 300.0) / 150.0).powi(2) + ((y - 48.0) / 40.0).powi(2) < 1.0;
        let (mut s, _) = ramp(w, h, |x, y| TAU * x / period + 0.01 * y, |_, _| 0.5);
        for y in 0..h {
            for x in 0..w {
                if !inside(x as f64, y as f64) {
                    s.data[y * w + x] = 0.0;
                }
            }
        }
        let env = LowPass::gaussian(0.5 * period, 1.5);
        let whole = gabor_wrapped_phase(&s, period, env);
        let lit = super::super::difference::lit_spans(&s, 0.02);
        let near = gabor_wrapped_phase_near(&s, period, env, &lit);
        let (mut compared, mut outside) = (0, 0);
        for i in 0..w * h {
            let (pn, mn) = (near.phase.data[i], near.modulation.data[i]);
            if mn.is_nan() {
                assert!(pn.is_nan());
                outside += 1;
                // Far from the disc the whole-image pass sees only zeros.
                assert!(
                    whole.modulation.data[i].is_nan() || whole.modulation.data[i] < 1e-4,
                    "pixel {i} left out with modulation {}",
                    whole.modulation.data[i]
                );
                continue;
            }
            compared += 1;
            let dm = (mn - whole.modulation.data[i]).abs();
            assert!(
                dm <= 1e-5 * 0.5,
                "pixel {i}: modulation {mn} against {}",
                whole.modulation.data[i]
            );
            if mn > 0.05 {
                let dp = wrap(pn - whole.phase.data[i]).abs();
                assert!(dp <= 1e-5, "pixel {i}: phase differs by {dp} rad");
            }
        }
        // The estimates cover the disc and its reach, not the whole image.
        assert!(
            compared > (TAU / 2.0 * 150.0 * 40.0) as usize,
            "{compared} pixels estimated"
        );
        assert!(outside > w * h / 4, "{outside} pixels left out");
        // Spans for another number of rows than the image's are not used: the whole image.
        let mismatched = gabor_wrapped_phase_near(&s, period, env, &lit[..h - 1]);
        assert!(
            mismatched
                .modulation
                .data
                .iter()
                .zip(&whole.modulation.data)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
    }

    #[test]
    fn local_fit_removes_chirp_bias() {
        let period = 12.0;
        // A chirped phase (local period 12 px · (1 ± 20 %)) and a smooth amplitude ramp.
        let phase = |x: f64, _y: f64| TAU * x / period + 0.0004 * (x - 128.0).powi(2);
        let amp = |x: f64, _y: f64| 0.3 + 0.4 * x / 256.0;
        let (s, truth) = ramp(256, 32, phase, amp);
        let env = LowPass::gaussian(period * 0.5, 1.0);
        let g = gabor_wrapped_phase(&s, period, env);
        let before = max_err_inside(&g.phase, &truth, 60);
        let weight = vec![true; 256 * 32];
        let fit = refine_phase_by_local_fit(&s, &weight, &g.phase, env, 6);
        let after = max_err_inside(&fit.phase, &truth, 60);
        assert!(
            after < before * 0.5 && after < 0.01,
            "local fit error {after} rad vs Gabor {before} rad (want < 0.01 rad and half the Gabor error)"
        );
    }

    #[test]
    fn local_fit_of_masked_input_is_all_nan() {
        let s = Plane::filled(32, 32, 0.5);
        let p = Plane::filled(32, 32, 0.0);
        let fit = refine_phase_by_local_fit(
            &s,
            &vec![false; 32 * 32],
            &p,
            LowPass::gaussian(3.0, 1.0),
            3,
        );
        assert!(fit.phase.data.iter().all(|v| v.is_nan()));
    }
}
