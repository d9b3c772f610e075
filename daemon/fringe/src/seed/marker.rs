//! Stage 6: absolute phase from the marker band.
//!
//! Inside the band (projector columns `centre ± width/2`) the projector adds (or substitutes) a
//! grating along projector rows with period `λ_m`. [`marker_energy`] demodulates the signal
//! without its main carrier along camera y at the marker's camera period (sine/cosine Gabors
//! along y): local energy `E = G_sin² + G_cos²`, reported as the marker amplitude relative to
//! the main fringe amplitude. [`identify_marker_cycle`] classifies the unwrapped pixels into
//! fringe cycles `k = round((Φ − Φ_c)/2π)` (`Φ_c` the band centre's projector phase) and picks
//! the cycle of highest mean energy; its margin over the runner-up is the confidence. A wrong
//! cycle would shift the whole surface by one period, so an unclear winner is an error.
//!
//! [`marker_model`] returns the marker grating as seen by the camera so that the phase
//! refinement can subtract it: the added grating is a step in the signal's mean at the band
//! edges, the main bias source there.

use super::filter::{LowPass, Plane};
use crate::DecodeError;
use rayon::prelude::*;
use std::f64::consts::TAU;

/// The marker grating's demodulated signal.
#[derive(Debug, Clone)]
pub struct MarkerEnergy {
    /// Marker amplitude relative to the local main fringe amplitude (≈ 1 in an added band,
    /// ≈ 0 outside), NaN where undefined.
    pub relative_amplitude: Plane,
    /// Marker amplitude in signal units.
    pub amplitude: Plane,
    /// Marker grating phase `ψ` (rad, wrapped) so that the grating is `amplitude·cos ψ`.
    pub phase: Plane,
}

/// Demodulates `residual` (the signal minus its main carrier) along y at `period_px`, over the
/// pixels `weight` marks; `main_amplitude` normalises the energy.
pub fn marker_energy(
    residual: &Plane,
    weight: &[bool],
    main_amplitude: &Plane,
    period_px: f64,
) -> MarkerEnergy {
    let (w, h) = (residual.width, residual.height);
    let envelope = LowPass::gaussian(0.0, 0.75 * period_px);
    let omega = TAU / period_px;
    let carrier: Vec<(f32, f32)> = (0..h)
        .map(|y| {
            let p = (omega * y as f64) % TAU;
            (p.cos() as f32, p.sin() as f32)
        })
        .collect();
    let ok = |i: usize| weight[i] && residual.data[i].is_finite();
    let mut mean: Vec<[f32; 2]> = (0..w * h)
        .map(|i| {
            if ok(i) {
                [1.0, residual.data[i]]
            } else {
                [0.0, 0.0]
            }
        })
        .collect();
    envelope.apply(&mut mean, w);
    let mut demod: Vec<[f32; 2]> = vec![[0.0; 2]; w * h];
    demod.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (c, s) = carrier[y];
        for (x, d) in row.iter_mut().enumerate() {
            let i = y * w + x;
            if ok(i) && mean[i][0] > 0.0 {
                let v = residual.data[i] - mean[i][1] / mean[i][0];
                *d = [v * c, -v * s];
            }
        }
    });
    envelope.apply(&mut demod, w);
    let mut out = MarkerEnergy {
        relative_amplitude: Plane::filled(w, h, f32::NAN),
        amplitude: Plane::filled(w, h, f32::NAN),
        phase: Plane::filled(w, h, f32::NAN),
    };
    for (y, &(c, s)) in carrier.iter().enumerate() {
        for x in 0..w {
            let i = y * w + x;
            let support = mean[i][0];
            if !ok(i) || support < super::gabor::MIN_SUPPORT {
                continue;
            }
            let (br, bi) = (demod[i][0] / support, demod[i][1] / support);
            let amp = 2.0 * (br * br + bi * bi).sqrt();
            out.amplitude.data[i] = amp;
            out.phase.data[i] = (br * s + bi * c).atan2(br * c - bi * s);
            let a = main_amplitude.data[i];
            out.relative_amplitude.data[i] = if a.is_finite() && a > 0.0 {
                amp / a
            } else {
                f32::NAN
            };
        }
    }
    out
}

/// The marker cycle and how clearly it won.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerCycle {
    /// Fringe cycle of the marker, relative to the unwrapping: `round((Φ − Φ_c)/2π)` of its
    /// pixels. The absolute phase is `Φ − 2π·cycle`.
    pub cycle: i64,
    /// `1 − E_runner-up / E_best` in [0, 1].
    pub confidence: f64,
    /// Median relative energy of the winning cycle.
    pub best_energy: f64,
    /// Median relative energy of the runner-up.
    pub runner_up_energy: f64,
    /// Every competing cycle with its median relative energy and pixel count, best first.
    pub cycles: Vec<(i64, f64, usize)>,
}

/// Cycles need at least this many pixels to compete (and this fraction of the median count).
const MIN_CYCLE_PIXELS: usize = 40;
/// Below this confidence the marker is not trusted.
pub const MIN_CONFIDENCE: f64 = 0.4;
/// Below this mean relative amplitude the best cycle is no marker at all.
const MIN_MARKER_ENERGY: f64 = 0.15;

/// A band pixel: relative marker amplitude at least this fraction of the winning cycle's
/// median (and at least [`MIN_MARKER_ENERGY`]).
const BAND_PIXEL_FRACTION_OF_BEST: f64 = 0.5;
/// A row crosses the band when at least this fraction of the band's camera width is band
/// pixels of the winning cycle in that row.
const BAND_ROW_FILL: f64 = 0.5;
/// The winning cycle's band pixels must cover at least this fraction of the band's expected
/// area in the region (band width × the region's rows).
const MIN_BAND_AREA_FRACTION: f64 = 0.25;
/// Rows crossing the band must be at least this fraction of the region's rows.
const MIN_BAND_ROW_FRACTION: f64 = 0.25;
/// Fewest rows crossing the band, whatever the region's size.
const MIN_BAND_ROWS: usize = 16;
/// The winner needs this many times the runner-up's band pixels.
const MIN_BAND_PIXEL_MARGIN: f64 = 3.0;

/// Picks the fringe cycle with the highest median marker energy in one unwrapped region
/// (`unwrapped` finite on the region's pixels only) and checks that it really is the band:
/// its band pixels (high energy) must cover a good share of the band's expected area in the
/// region (`band_width_px` camera pixels wide over the region's rows), form a vertical strip
/// (many rows, each crossing at least half the band's width) and outnumber the runner-up's
/// by [`MIN_BAND_PIXEL_MARGIN`]. A region that does not see its band clearly gets
/// [`DecodeError::MarkerNotFound`], never a guessed cycle: a wrong cycle would shift it by λ.
pub fn identify_marker_cycle(
    unwrapped: &Plane,
    energy: &Plane,
    band_centre_phase: f64,
    band_width_px: f64,
) -> Result<MarkerCycle, DecodeError> {
    use std::collections::BTreeMap;
    let w = unwrapped.width.max(1);
    // Per cycle the median energy: a marker band is a strip of uniformly high energy, while
    // spurious energy (an ear, eyebrows) is local and does not move the median.
    let mut cycles: BTreeMap<i64, Vec<f32>> = BTreeMap::new();
    let mut region_rows = vec![false; unwrapped.height];
    let cycle_of = |p: f32| ((f64::from(p) - band_centre_phase) / TAU).round() as i64;
    for (i, (&p, &e)) in unwrapped.data.iter().zip(&energy.data).enumerate() {
        if !p.is_finite() {
            continue;
        }
        region_rows[i / w] = true;
        if !e.is_finite() {
            continue;
        }
        cycles.entry(cycle_of(p)).or_default().push(e);
    }
    let mut counts: Vec<usize> = cycles.values().map(Vec::len).collect();
    counts.sort_unstable();
    let median_count = counts.get(counts.len() / 2).copied().unwrap_or(0);
    let min_count = MIN_CYCLE_PIXELS.max(median_count / 5);
    let mut means: Vec<(i64, f64, usize)> = cycles
        .iter_mut()
        .filter(|(_, v)| v.len() >= min_count)
        .map(|(&k, v)| {
            let n = v.len();
            (k, f64::from(super::difference::median(v).unwrap_or(0.0)), n)
        })
        .collect();
    means.sort_by(|a, b| b.1.total_cmp(&a.1));
    let Some(&(cycle, best, _)) = means.first() else {
        return Err(DecodeError::MarkerNotFound(
            "no fringe cycle has enough decoded pixels".into(),
        ));
    };
    let runner_cycle = means.get(1).map(|m| m.0);
    let runner = means.get(1).map_or(0.0, |m| m.1);
    let confidence = if best > 0.0 {
        (1.0 - runner / best).clamp(0.0, 1.0)
    } else {
        0.0
    };
    if best < MIN_MARKER_ENERGY {
        return Err(DecodeError::MarkerNotFound(format!(
            "best cycle's marker amplitude {best:.3} of the fringe amplitude is below {MIN_MARKER_ENERGY}"
        )));
    }
    if confidence < MIN_CONFIDENCE {
        return Err(DecodeError::MarkerNotFound(format!(
            "no clear marker cycle: best {best:.3} (cycle {cycle}), runner-up {runner:.3}, confidence {confidence:.2} < {MIN_CONFIDENCE}"
        )));
    }
    // Band pixels of the winner and of the runner-up, and the winner's rows crossing the band.
    let threshold = (BAND_PIXEL_FRACTION_OF_BEST * best).max(MIN_MARKER_ENERGY) as f32;
    let mut per_row = vec![0usize; unwrapped.height];
    let mut runner_band = 0usize;
    for (i, (&p, &e)) in unwrapped.data.iter().zip(&energy.data).enumerate() {
        if !(p.is_finite() && e.is_finite() && e >= threshold) {
            continue;
        }
        let k = cycle_of(p);
        if k == cycle {
            per_row[i / w] += 1;
        } else if Some(k) == runner_cycle {
            runner_band += 1;
        }
    }
    let band_pixels: usize = per_row.iter().sum();
    let rows = region_rows.iter().filter(|&&r| r).count();
    let row_fill = (BAND_ROW_FILL * band_width_px).max(1.0);
    let band_rows = per_row.iter().filter(|&&c| c as f64 >= row_fill).count();
    let expected_area = band_width_px.max(1.0) * rows as f64;
    let area_fraction = band_pixels as f64 / expected_area.max(1.0);
    if area_fraction < MIN_BAND_AREA_FRACTION {
        return Err(DecodeError::MarkerNotFound(format!(
            "cycle {cycle}'s band pixels cover {:.0} % of the band's expected area in the region (need {:.0} %)",
            100.0 * area_fraction,
            100.0 * MIN_BAND_AREA_FRACTION
        )));
    }
    let min_rows = MIN_BAND_ROWS.max((MIN_BAND_ROW_FRACTION * rows as f64).ceil() as usize);
    if band_rows < min_rows {
        return Err(DecodeError::MarkerNotFound(format!(
            "cycle {cycle}'s band pixels form no vertical strip: {band_rows} of {rows} rows cross it (need {min_rows})"
        )));
    }
    if (band_pixels as f64) < MIN_BAND_PIXEL_MARGIN * runner_band as f64 {
        return Err(DecodeError::MarkerNotFound(format!(
            "cycle {cycle} has {band_pixels} band pixels, the runner-up {runner_band} (need {MIN_BAND_PIXEL_MARGIN}×)"
        )));
    }
    Ok(MarkerCycle {
        cycle,
        confidence,
        best_energy: best,
        runner_up_energy: runner,
        cycles: means,
    })
}

/// Fraction (0..1) of a pixel inside the band, from its absolute phase: a linear ramp one
/// pixel's phase step wide around each band edge.
#[inline]
pub fn band_fraction(
    absolute_phase: f64,
    centre_phase: f64,
    half_width_phase: f64,
    phase_per_px: f64,
) -> f32 {
    let d = (absolute_phase - centre_phase).abs();
    (0.5 + (half_width_phase - d) / phase_per_px.max(1e-6)).clamp(0.0, 1.0) as f32
}

/// The marker grating as the camera sees it, `fraction·A_m·(1 + cos ψ)` (its mean equals its
/// amplitude), to subtract from the signal before the final phase fit.
pub fn marker_model(marker: &MarkerEnergy, fraction: &[f32]) -> Plane {
    let (w, h) = (marker.amplitude.width, marker.amplitude.height);
    let data = (0..w * h)
        .map(|i| {
            let (a, p, f) = (marker.amplitude.data[i], marker.phase.data[i], fraction[i]);
            if f > 0.0 && a.is_finite() && p.is_finite() {
                f * a * (1.0 + p.cos())
            } else {
                0.0
            }
        })
        .collect();
    Plane {
        width: w,
        height: h,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A phase ramp unwrapped three cycles above absolute; the band carries an added grating.
    #[test]
    fn marker_in_a_known_cycle_is_found() {
        let (w, h) = (200, 120);
        let period = 10.0;
        let centre_phase = TAU * 6.0; // band centre at column 6 periods
        let mut unwrapped = Plane::filled(w, h, 0.0);
        let mut residual = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let phi = TAU * x as f64 / period;
                unwrapped.data[y * w + x] = (phi + 3.0 * TAU) as f32;
                let in_band = ((phi - centre_phase) / TAU).round() == 0.0;
                let m = if in_band {
                    0.25 * (1.0 + (TAU * y as f64 / 20.0).cos())
                } else {
                    0.0
                };
                residual.data[y * w + x] = (0.25 + m) as f32;
            }
        }
        let weight = vec![true; w * h];
        let amp = Plane::filled(w, h, 0.25);
        let e = marker_energy(&residual, &weight, &amp, 20.0);
        let c =
            identify_marker_cycle(&unwrapped, &e.relative_amplitude, centre_phase, 10.0).unwrap();
        assert_eq!(c.cycle, 3);
        assert!(c.confidence > 0.8, "confidence {}", c.confidence);
        // Shifting the unwrapping by one cycle shifts the answer by one.
        let shifted = Plane {
            data: unwrapped
                .data
                .iter()
                .map(|p| p + std::f32::consts::TAU)
                .collect(),
            ..unwrapped.clone()
        };
        let c2 =
            identify_marker_cycle(&shifted, &e.relative_amplitude, centre_phase, 10.0).unwrap();
        assert_eq!(c2.cycle, 4);
    }

    #[test]
    fn no_marker_is_an_error_not_a_guess() {
        let (w, h) = (100, 60);
        let unwrapped = Plane {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| (TAU * (i % w) as f64 / 10.0) as f32)
                .collect(),
        };
        let flat = Plane::filled(w, h, 0.3);
        let e = marker_energy(&flat, &vec![true; w * h], &Plane::filled(w, h, 0.25), 20.0);
        assert!(matches!(
            identify_marker_cycle(&unwrapped, &e.relative_amplitude, 0.0, 10.0),
            Err(DecodeError::MarkerNotFound(_))
        ));
        let nan = Plane::filled(w, h, f32::NAN);
        assert!(matches!(
            identify_marker_cycle(&nan, &nan, 0.0, 10.0),
            Err(DecodeError::MarkerNotFound(_))
        ));
    }

    /// Two regions unwrapped separately (left and right half, the right one 2 cycles off). Only
    /// the left one sees the band; the right one has bright spurious marker energy on a short
    /// piece of one cycle at its bottom edge (49 of 200 rows) (a specular patch, a hair edge). The left region
    /// gets its cycle; the right one must be an error (masked by the decoder), not a cycle
    /// shifted by λ.
    #[test]
    fn a_region_that_cannot_see_the_band_is_not_given_a_cycle() {
        let (w, h) = (400, 200);
        let period = 10.0;
        let centre_phase = TAU * 6.0; // band centre at camera column 60, in the left half
        let mut left = Plane::filled(w, h, f32::NAN);
        let mut right = Plane::filled(w, h, f32::NAN);
        let mut residual = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let phi = TAU * x as f64 / period;
                let in_band = ((phi - centre_phase) / TAU).round() == 0.0;
                // Spurious energy: the bottom 49 rows of camera columns 295..305.
                let spurious = ((phi - TAU * 30.0) / TAU).round() == 0.0 && y >= h - 49;
                let m = if in_band || spurious {
                    0.25 * (1.0 + (TAU * y as f64 / 20.0).cos())
                } else {
                    0.0
                };
                residual.data[i] = (0.25 + m) as f32;
                if x < w / 2 {
                    left.data[i] = (phi + TAU) as f32;
                } else if x < 295 || (x < 305 && spurious) {
                    // The right region ends at column 295, but for a 49-row tongue at its
                    // bottom edge that reaches into the next cycle.
                    // The right region's unwrapping is 2 cycles off its true offset.
                    right.data[i] = (phi + 3.0 * TAU) as f32;
                }
            }
        }
        let weight = vec![true; w * h];
        let amp = Plane::filled(w, h, 0.25);
        let e = marker_energy(&residual, &weight, &amp, 20.0);
        let c = identify_marker_cycle(&left, &e.relative_amplitude, centre_phase, period)
            .expect("the left region sees its band");
        assert_eq!(c.cycle, 1);
        // The old rule (highest median energy with confidence ≥ 0.4 among cycles of at least
        // a fifth of the median count) picks the spurious cycle here: check the test is a
        // real trap, then that the new rule refuses it.
        let spurious_k = 30 + 3 - 6;
        let mut per_cycle: std::collections::BTreeMap<i64, Vec<f32>> = Default::default();
        for (&p, &en) in right.data.iter().zip(&e.relative_amplitude.data) {
            if p.is_finite() && en.is_finite() {
                let k = ((f64::from(p) - centre_phase) / TAU).round() as i64;
                per_cycle.entry(k).or_default().push(en);
            }
        }
        let spurious_pixels = per_cycle[&spurious_k].len();
        let typical = per_cycle[&(spurious_k - 3)].len();
        assert!(
            spurious_pixels >= typical / 5,
            "{spurious_pixels} vs {typical}"
        );
        let r = identify_marker_cycle(&right, &e.relative_amplitude, centre_phase, period);
        assert!(
            matches!(r, Err(DecodeError::MarkerNotFound(_))),
            "right region: {r:?}"
        );
    }
}
