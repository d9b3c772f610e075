//! Seeds from a *replacing* marker band ([`crate::MarkerMode::Replaced`]): the band shows
//! only the marker grating (along y), so its own pixels carry no main phase, and the absolute
//! phase is taken at its edges instead.
//!
//! Inside the band the difference image is the marker grating alone, which the demodulation
//! along y at the marker period ([`super::marker::marker_energy`], over every pixel with a
//! finite signal) finds with the full fringe amplitude; outside, the main grating varies along
//! x only and leaves almost nothing at that frequency. A row's band is a run of pixels whose
//! marker amplitude is at least [`MIN_RELATIVE_AMPLITUDE`] of the median main fringe amplitude,
//! as wide as the band should be ([`RUN_WIDTH_RANGE`] of `width_px / λ` camera periods),
//! nearly without main phase of its own ([`MAX_MAIN_INSIDE`]), with the main fringe running in
//! the same direction on both sides. The
//! band's edges sit at known absolute phases, `Φ_c ∓ π w / λ`; a valid pixel within one camera
//! period outside an edge, at `d` px from it, has `Φ ≈ Φ_edge ± ω d` (ω the row's local phase
//! step next to the edge, whose sign also says which edge is which), so its absolute phase is
//! that estimate plus the wrapped difference to its own phase, accepted when that difference
//! is below π/2. Seeds are then grouped into clusters as the added band's are
//! ([`marker::strip_clusters`]: continuous phase, small gaps) and kept when they form a
//! vertical strip of at least [`super::marker::MIN_CLUSTER_ROWS`] rows (or half a marker
//! period) and [`MIN_CLUSTER_SEEDS`] seeds.

use super::filter::Plane;
use super::gabor::wrap;
use super::marker::{self, BandSeeds, MarkerEnergy};
use std::f32::consts::FRAC_PI_2;

/// A row's band: marker amplitude at least this share of the median main fringe amplitude.
pub const MIN_RELATIVE_AMPLITUDE: f32 = 0.4;

/// A band run's width, relative to the band's expected width in camera pixels.
pub const RUN_WIDTH_RANGE: (f64, f64) = (0.5, 1.8);

/// Largest share of a band run's pixels with a valid main phase.
pub const MAX_MAIN_INSIDE: f64 = 0.2;

/// Fewest seeds of a kept cluster (edge seeds are a few pixels per row and side).
pub const MIN_CLUSTER_SEEDS: usize = 60;

/// Where the replacing band is: its absolute phases and sizes in camera pixels.
#[derive(Debug, Clone, Copy)]
pub struct ReplacedBand {
    /// Absolute phase of the band's centre column (rad).
    pub centre_phase: f64,
    /// Half the band's width in phase (rad), `π w / λ`.
    pub half_width_phase: f64,
    /// Camera fringe period (px).
    pub period_px: f64,
    /// The marker grating's period in camera rows (px).
    pub marker_period_px: f64,
}

/// The replacing band's seeds (their `contrast`: the median over the accepted row runs of
/// `1 − E_beside / E_band`) and its marker energy (relative to the median main fringe
/// amplitude), for the intermediates.
#[derive(Debug, Clone)]
pub struct ReplacedSeeds {
    /// The seeds, as [`marker::band_seeds`] gives them for an added band.
    pub seeds: BandSeeds,
    /// The marker grating's demodulation over every pixel with a finite signal.
    pub energy: MarkerEnergy,
}

/// Finds the replacing band in every row and seeds the valid pixels outside its edges (see the
/// module docs). `signal` is the albedo-normalised ΔI, `valid` the main phase's mask, `wrapped`
/// its wrapped phase and `main_amplitude` its fitted amplitude.
pub fn replaced_band_seeds(
    signal: &Plane,
    valid: &[bool],
    wrapped: &Plane,
    main_amplitude: &Plane,
    band: ReplacedBand,
) -> ReplacedSeeds {
    let (w, h) = (signal.width, signal.height);
    let mut amplitudes: Vec<f32> = main_amplitude
        .data
        .iter()
        .zip(valid)
        .filter(|&(a, &v)| v && a.is_finite())
        .map(|(&a, _)| a)
        .collect();
    // NaN without a valid pixel: then no row has a band.
    let reference = super::difference::median(&mut amplitudes).unwrap_or(f32::NAN);
    let finite: Vec<bool> = signal.data.iter().map(|v| v.is_finite()).collect();
    let energy = marker::marker_energy(
        signal,
        &finite,
        &Plane::filled(w, h, reference),
        band.marker_period_px,
        false,
    );
    let omega = std::f64::consts::TAU / band.period_px;
    let expected_width = 2.0 * band.half_width_phase / omega;
    let (min_run, max_run) = (
        (RUN_WIDTH_RANGE.0 * expected_width).floor() as usize,
        (RUN_WIDTH_RANGE.1 * expected_width).ceil() as usize,
    );
    let reach = band.period_px.ceil() as usize;
    let mut seeds: Vec<(u32, f32)> = Vec::new();
    let mut contrasts: Vec<f32> = Vec::new();
    for y in 0..h {
        let row = y * w;
        let in_band = |x: usize| energy.relative_amplitude.data[row + x] >= MIN_RELATIVE_AMPLITUDE;
        let mut x = 0;
        while x < w {
            if !in_band(x) {
                x += 1;
                continue;
            }
            let start = x;
            while x < w && in_band(x) {
                x += 1;
            }
            let width = x - start;
            if !(min_run..=max_run).contains(&width) || start == 0 || x == w {
                continue;
            }
            // Inside the band there is no main fringe: a run mostly of valid main phase is a
            // surface whose fringe varies along y as well (tilted, or an albedo pattern).
            let main_inside = (start..x).filter(|&xx| valid[row + xx]).count();
            if main_inside as f64 > MAX_MAIN_INSIDE * width as f64 {
                continue;
            }
            // The run [start, x): its left edge at start − 0.5, its right edge at x − 0.5.
            let left: Vec<usize> = (start.saturating_sub(reach)..start).collect();
            let right: Vec<usize> = (x..(x + reach).min(w)).collect();
            // The main fringe must continue on both sides, in the same direction.
            let step = |xs: &[usize]| row_phase_step(wrapped, valid, row, xs);
            let (Some(sl), Some(sr)) = (step(&left), step(&right)) else {
                continue;
            };
            if sl.signum() != sr.signum() {
                continue;
            }
            // Phase rising along x: the left edge is the band's low edge.
            let (left_edge, right_edge) = if sl > 0.0 {
                (
                    band.centre_phase - band.half_width_phase,
                    band.centre_phase + band.half_width_phase,
                )
            } else {
                (
                    band.centre_phase + band.half_width_phase,
                    band.centre_phase - band.half_width_phase,
                )
            };
            for (xs, edge, edge_x, s) in [
                (&left, left_edge, start as f64 - 0.5, sl),
                (&right, right_edge, x as f64 - 0.5, sr),
            ] {
                for &xx in xs.iter() {
                    let i = row + xx;
                    if !valid[i] {
                        continue;
                    }
                    let estimate = (edge + f64::from(s) * (xx as f64 - edge_x)) as f32;
                    let d = wrap(wrapped.data[i] - wrap(estimate));
                    if d.abs() < FRAC_PI_2 {
                        seeds.push((i as u32, estimate + d));
                    }
                }
            }
            let mean_energy = |xs: &mut dyn Iterator<Item = usize>| {
                let (sum, n) = xs
                    .map(|xx| energy.relative_amplitude.data[row + xx])
                    .filter(|e| e.is_finite())
                    .fold((0.0f32, 0usize), |(s, n), e| (s + e, n + 1));
                (n > 0).then(|| sum / n as f32)
            };
            let inside = mean_energy(&mut (start..x));
            let outside = mean_energy(&mut left.iter().chain(&right).copied());
            if let (Some(i), Some(o)) = (inside, outside)
                && i > 0.0
            {
                contrasts.push(1.0 - o / i);
            }
        }
    }
    let min_rows = marker::MIN_CLUSTER_ROWS
        .max((marker::MIN_CLUSTER_MARKER_PERIODS * band.marker_period_px).ceil() as usize);
    let mut seeds = marker::strip_clusters(seeds, |&(_, p)| p, (w, h), min_rows, MIN_CLUSTER_SEEDS);
    seeds.contrast = f64::from(super::difference::median(&mut contrasts).unwrap_or(0.0));
    ReplacedSeeds { seeds, energy }
}

/// The median phase step (rad per px, signed) between neighbouring valid pixels among the
/// columns `xs` of the row starting at image index `row`; `None` with fewer than 3 steps.
fn row_phase_step(wrapped: &Plane, valid: &[bool], row: usize, xs: &[usize]) -> Option<f32> {
    let mut steps: Vec<f32> = xs
        .windows(2)
        .filter(|p| valid[row + p[0]] && valid[row + p[1]])
        .map(|p| wrap(wrapped.data[row + p[1]] - wrapped.data[row + p[0]]))
        .collect();
    if steps.len() < 3 {
        return None;
    }
    super::difference::median(&mut steps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    /// A `w × h` ΔI of a vertical main grating `cos(ω x)` (camera period `period`, absolute
    /// phase `ω x` so projector column `x λ / period`) with a replacing band, the horizontal
    /// marker grating, over `band_x` columns.
    fn replaced_difference(
        w: usize,
        h: usize,
        period: f64,
        band_x: std::ops::Range<usize>,
    ) -> Plane {
        let mut p = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let v = if band_x.contains(&x) {
                    0.5 + 0.5 * (TAU * y as f64 / (2.0 * period)).cos()
                } else {
                    0.5 + 0.5 * (TAU * x as f64 / period).cos()
                };
                p.data[y * w + x] = v as f32;
            }
        }
        p
    }

    #[test]
    fn edge_seeds_carry_the_band_edges_absolute_phase() {
        let (w, h, period) = (240, 96, 20.0);
        // The band: projector columns [100, 120) of λ = 20, so camera columns [100, 120)
        // here (1:1), centre phase 2π·110/20, half width π.
        let signal = replaced_difference(w, h, period, 100..120);
        let omega = (TAU / period) as f32;
        let mut wrapped = Plane::filled(w, h, f32::NAN);
        let mut valid = vec![false; w * h];
        let amplitude = Plane::filled(w, h, 0.5);
        for y in 0..h {
            for x in 0..w {
                // The main phase is known outside the band, with a 2-px masked margin.
                if !(98..122).contains(&x) {
                    wrapped.data[y * w + x] = wrap(omega * x as f32);
                    valid[y * w + x] = true;
                }
            }
        }
        let band = ReplacedBand {
            centre_phase: TAU * 110.0 / 20.0,
            half_width_phase: std::f64::consts::PI,
            period_px: period,
            marker_period_px: 2.0 * period,
        };
        let r = replaced_band_seeds(&signal, &valid, &wrapped, &amplitude, band);
        assert!(
            r.seeds.clusters >= 1,
            "no cluster: {:?}",
            r.seeds.rejected.len()
        );
        assert!(r.seeds.seeds.len() > 200, "{} seeds", r.seeds.seeds.len());
        for &(i, p) in &r.seeds.seeds {
            let x = i as usize % w;
            assert!(!(98..122).contains(&x), "seed at x = {x} inside the band");
            // Absolute phase within 1 mrad of the truth ω x (f32 rounding).
            let truth = omega * x as f32;
            assert!(
                (p - truth).abs() < 1e-3,
                "seed at x = {x}: {p} rad, truth {truth} rad"
            );
        }
    }

    #[test]
    fn no_band_gives_no_seeds() {
        let (w, h, period) = (240, 96, 20.0);
        let signal = replaced_difference(w, h, period, 0..0);
        let omega = (TAU / period) as f32;
        let mut wrapped = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                wrapped.data[y * w + x] = wrap(omega * x as f32);
            }
        }
        let band = ReplacedBand {
            centre_phase: TAU * 110.0 / 20.0,
            half_width_phase: std::f64::consts::PI,
            period_px: period,
            marker_period_px: 2.0 * period,
        };
        let r = replaced_band_seeds(
            &signal,
            &vec![true; w * h],
            &wrapped,
            &Plane::filled(w, h, 0.5),
            band,
        );
        assert!(r.seeds.seeds.is_empty(), "{} seeds", r.seeds.seeds.len());
    }
}
