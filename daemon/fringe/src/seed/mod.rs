//! The seed codec's decoder (DESIGN.md §2): one texture and one structure frame in, projector
//! columns per camera pixel out. One module per stage, each named after its math:
//!
//! 1. [`difference`]: `ΔI = structure − texture`; the texture frame is the albedo image and,
//!    when it measures albedo, the reference ΔI is divided by;
//! 2. [`frequency`]: the camera fringe period from the mean row power spectrum;
//! 3. [`gabor`]: sine/cosine Gabor phase and modulation, then a local fit `c + a cos Φ` that
//!    removes the fixed-frequency Gabor's bias (chirp, albedo and mask edges);
//! 4. [`marker`]: marker-band energy and the band's own pixels, whose absolute phase the band
//!    gives directly (seeds; a replacing band, which has no main phase, gives them at its
//!    edges: [`band_edges`]), their clusters cross-checked against each other
//!    ([`band_check`]: a cluster whole periods off its neighbours is dropped); optionally the
//!    marker grating's subtraction before a final fit;
//! 5. [`band`]: from the seeds' absolute phase the added marker band's position is known
//!    around them; the pixels whose fit windows reach it are refitted with the band's half
//!    amplitude and offset modelled (the offset from the marker grating's demodulated phase;
//!    instead of masked for their fit error or biased by the band's edges), starting from
//!    the low-passed provisional phase, and masked again;
//! 6. [`residues`]: 2×2-loop residues and greedy Goldstein branch cuts;
//! 7. [`unwrap`]: flood fill (breadth-first or quality-guided) outwards from the band seeds,
//!    never across a cut; pixels no seed reaches are masked (their 2π offset is unknown);
//!    then [`readmit`]: masked pixels whose own phase continues the plane of their unwrapped
//!    neighbourhood are added, ring by ring;
//! 8. projector column `x' = Φ λ / 2π` (`cos(2πx/λ)` has phase 0 at column 0).
//!
//! [`filter`] holds the image planes and the separable low-pass the Gabor filters are made of.
//! Masked pixels (no fringe, too little support, a poor local fit, implausible local
//! frequency, a predicted phase error ([`confidence`]) too large, unreachable by unwrapping)
//! are NaN in `projector_x` and 0 in `mask`.

pub mod band;
pub mod band_check;
pub mod band_edges;
pub mod confidence;
pub mod difference;
pub mod filter;
pub mod frequency;
pub mod gabor;
pub mod marker;
pub mod readmit;
pub mod residues;
pub mod unwrap;

use crate::{
    DecodeError, DecodeOptions, DecodeReport, Decoded, GrayF32, Intermediate, IntermediateKind,
    MarkerMode, PatternDescription, SeedPattern, StageObserver, UnwrapOrder,
};
use filter::{LowPass, Plane};
use gabor::wrap;
use rayon::prelude::*;
use std::borrow::Cow;
use std::f64::consts::TAU;

/// Tuning of the seed decoder: the accuracy measures, switchable so their effect can be
/// measured (`tests/tests/seed_accuracy.rs`). [`SeedTuning::default`] is what
/// [`crate::decode`] uses; [`SeedTuning::textbook`] is the plain method of DESIGN.md §2.
#[derive(Debug, Clone, PartialEq)]
pub struct SeedTuning {
    /// Gabor envelope σ along x, in camera fringe periods.
    pub sigma_x_periods: f64,
    /// Local-fit window σ along x, in camera fringe periods. Measured on the simulated face
    /// (σ 2 DN, 2 iterations): 0.5 → median 0.075 mm, RMS 1.59 mm, 1.17 % gross (0.6); 0.75 →
    /// 0.074 mm, 0.89 mm, 0.98 % (but 78 % instead of 81 % coverage: a wider window fits
    /// curved fringes less well and more pixels fail `max_fit_error`); 1.0 → 1.37 mm.
    pub fit_sigma_x_periods: f64,
    /// Gabor envelope σ along y, in camera pixels (0 = one row).
    pub sigma_y_px: f64,
    /// Divide ΔI by the texture frame, low-passed by [`Self::albedo_reference_sigma_px`]
    /// ([`difference::albedo_reference`]): with the white slide the texture frame is ambient +
    /// projector light, both ∝ albedo; with the black slide it is the ambient light's image,
    /// used when there is ambient light worth the name. The ratio is albedo-free, so eyebrows,
    /// lips and moles no longer put amplitude and offset steps into the fit's windows.
    pub albedo_normalisation: bool,
    /// σ (px) of the low-pass the texture frame is smoothed with before it serves as albedo
    /// reference (0 = none). Unsmoothed, the dim black-slide ambient image's noise cost more
    /// than its albedo edges gained (median 0.140 px with, 0.104 px without). Smoothed, on the
    /// first fit against the ground-truth wrapped phase (simulated face, σ 2 DN, 80 % of
    /// both-see kept) 0.47 / 0.50 / 0.52 % of the pixels are off by > 0.56 rad at σ 1 / 1.5 /
    /// 2.5 px instead of 0.76 % without the division; through the whole decode (median /
    /// RMS / coverage / gross; before the smoothing was confined to signal pixels) σ 1: face
    /// σ 2 DN 0.085 mm / 0.338 / 76.71 % / 0.344 %, σ 5 DN 0.137 / 0.306 / 68.6 % / 0.12 %,
    /// plane σ 5 DN RMS 0.150 mm; σ 2.5: 0.075 / 0.344 / 77.01 / 0.363, σ 5 DN 0.110 / 0.309
    /// / 71.9 / 0.19, plane 0.127; σ 4: 0.071 / 0.351 / 76.96 / 0.394, σ 5 DN 0.096 / 0.308 /
    /// 71.9 / 0.22, plane 0.115. Without the division: 0.067 / 0.342 / 74.62 / 0.414.
    pub albedo_reference_sigma_px: f64,
    /// Backfitting iterations of the local fit before the marker stage (0 = Gabor phase only).
    /// Measured on the simulated face (window 0.75 periods): 1 → RMS 1.76 mm, 2 → 0.89 mm,
    /// 4 → 1.14 mm (the iteration drifts on curved fringes).
    pub fit_iterations: usize,
    /// Subtract the demodulated marker grating and fit again with this many iterations
    /// (0 = off, the default: measured on the simulated face it raised the median column error
    /// from 0.118 to 0.140 px, the model of the grating being too crude at the band edges).
    pub marker_subtraction_iterations: usize,
    /// Mask pixels whose local fit error (residual RMS / carrier RMS / the window's support,
    /// [`gabor::support_weighted_fit_error`]) exceeds this. Measured on the simulated face
    /// with the band refit and the smoothed albedo reference (σ 2 DN, median / RMS / coverage
    /// / gross): 0.5 → 0.073 / 0.32 mm / 75.0 % / 0.28 %; 0.55 → 0.075 / 0.34 / 77.0 / 0.36;
    /// 0.6 → 0.078 / 1.84 / 79.3 / 1.22; 0.7 → 24.6 mm RMS, 20.7 % gross. Beyond 0.55 the
    /// gross errors are clusters whole periods off at the chin-over-neck and nose occlusions
    /// (unwrapping through the pixels the looser limit lets in), not the pixels' own phase.
    pub max_fit_error: f32,
    /// Mask pixels whose local phase gradient is outside `[lo, hi]` times the global
    /// `2π/λ_cam` (and above 0.8π rad/px, where the fringe aliases).
    pub local_frequency_range: (f32, f32),
    /// Mask both pixels of a vertical neighbour pair whose wrapped phase differs by more than
    /// this (rad): occlusion steps that leave no residue.
    pub max_phase_step_y: f32,
    /// Mask pixels whose predicted phase error ([`confidence`]: the Gabor phase's noise σ
    /// and the local fit's offset-gradient bias in quadrature; infinite where the bias cannot
    /// be measured) exceeds this (rad). The default 0.14 rad is a quarter of the phase of a
    /// gross depth error in the booth (2 mm ≈ 0.56 rad: 1.12 mm per projector px at 600 mm,
    /// λ/2π = 3.18 px/rad), so a gross error is a > 4σ event. Measured (median / RMS /
    /// coverage / gross, σ 2 DN): sphere RMS 0.159 → 0.142 mm, gross 0.009 → 0 %; face
    /// 0.075 / 0.346 / 76.77 / 0.380 → 0.074 / 0.329 / 76.47 / 0.288 (almost all of it from
    /// the pixels whose bias cannot be measured). At 0.045 rad the sphere measured 0.130 mm
    /// but the face at σ 5 DN kept 42.9 % instead of 71.4 %; at 0.06, 69.0 %.
    pub max_phase_sigma: f32,
    /// Re-admission after unwrapping ([`readmit`]) of pixels with a fitted phase that the
    /// masks refused but whose phase continues the plane of their unwrapped neighbourhood
    /// (`None` = off). Default: 9×9 window, ≥ 40 unwrapped neighbours, the neighbourhood a
    /// plane within 0.05 rad RMS (≈ 0.18 mm), the pixel within 0.1 rad (≈ 0.36 mm) of it, 10
    /// rings. Measured (face σ 2 DN, coverage / RMS / gross): off 76.47 % / 0.329 mm /
    /// 0.288 %; 3×3 rings of a 7×7 window (≥ 24) 77.17 / 0.335 / 0.315; 10 rings of 7×7
    /// 78.21 / 0.346 / 0.360; default 78.19 / 0.342 / 0.340 (sphere RMS 0.142 → 0.148 mm, no
    /// gross); one ring with ≥ 12 neighbours and 0.1 rad plane RMS 78.74 / 0.360 / 0.430 but
    /// sphere 0.159 mm; candidates limited to fit error ≤ 1.0, ≥ 12 neighbours, 3 rings:
    /// 81.7 % but 0.70 % gross (the biased pixels at occlusions agree with a loose plane).
    /// Since session 10 the candidates are the pixels the predicted phase error
    /// ([`Self::max_phase_sigma`]) trusts, and more rings: with the band refit's marker phase
    /// ([`band`]), face σ 2 DN 77.79 % / 0.326 mm / 0.232 % (10 rings, every signal pixel a
    /// candidate) → 77.70 / 0.323 / 0.219 (trusted only) → 78.64 / 0.329 / 0.240 (20 rings;
    /// sphere RMS 0.148 → 0.149 mm); 30 rings 79.24 / 0.334 / 0.259 but sphere 0.150, 40
    /// rings 79.64 % and sphere 0.150 (its band's bias, which the planes continue, set the
    /// limit). With the band refit's smoothed start ([`Self::band_refit_start_sigma_x_periods`],
    /// the sphere's band bias removed): 20 rings 79.76 / 0.311 / 0.233, sphere 0.140; 40
    /// rings 80.64 / 0.320 / 0.270, sphere 0.142; with the marker phase's gaps filled, 40
    /// rings 80.76 / 0.306 / 0.261, **80 rings 81.61 / 0.313 / 0.289, sphere 0.143** (pixels
    /// decoded outside both-see 464 → 604), 150 rings 81.86 / 0.315 / 0.296 (770 outside).
    pub readmission: Option<readmit::Readmission>,
    /// Iterations of the band-model refit after unwrapping ([`band`]: the added marker band's
    /// half amplitude and offset modelled instead of masked; 0 = off).
    pub band_refit_iterations: usize,
    /// The band refit's window σ along x, in camera fringe periods (its σ along y is
    /// [`Self::sigma_y_px`]). The band's bias has the band's own scale (one period), which a
    /// backfitting iteration in a wider window only averages: each iteration corrects a
    /// window's mean phase error, not a pixel's. Measured (session 10, 20 readmission rings,
    /// σ 2 DN; face median / RMS / coverage / > 2 mm, sphere and plane RMS): 0.75 (the first
    /// fit's) 0.078 mm / 0.329 mm / 78.64 % / 0.240 %, sphere 0.149 mm, plane 0.095 mm; 0.6
    /// 0.076 / 0.331 / 78.86 / 0.271, 0.145, 0.090; **0.55** 0.078 / 0.344 / 79.92 / 0.310,
    /// 0.145, 0.089 (σ 0 DN 80.59 % / 0.331 %, σ 5 DN 74.25 % / 0.204 %, raw γ 2.2 80.56 % /
    /// 0.457 %); 0.5 0.078 / 0.352 / 79.96 / 0.378, 0.144, 0.088 (raw γ 2.2 0.497 %). The
    /// first fit itself at 0.5 periods everywhere was worse (RMS 1.59 mm:
    /// [`Self::fit_sigma_x_periods`]).
    pub band_refit_sigma_x_periods: f64,
    /// σ along x (camera fringe periods; along y [`Self::sigma_y_px`]) of the low-pass of the
    /// provisional unwrapped phase the band refit starts from ([`band::smoothed_start_phase`];
    /// 0 = it starts from the first fit's phase). Measured (session 10, σ 2 DN; face median /
    /// RMS / coverage / > 2 mm, sphere RMS; 20 readmission rings): off 0.078 mm / 0.344 mm /
    /// 79.92 % / 0.310 %, 0.145 mm; 1.0 0.078 / 0.337 / 79.64 / 0.379, 0.144; 0.75 0.076 /
    /// 0.324 / 79.58 / 0.277, 0.141; **0.5** 0.075 / 0.311 / 79.76 / 0.233, 0.140 (σ 0 DN
    /// 0.251 %, σ 5 DN 0.120 %, raw γ 2.2 0.457 → 0.280 %; the sphere's band error, ±0.25 mm
    /// alternating with the marker's period, down to ±0.1 mm without the alternation).
    pub band_refit_start_sigma_x_periods: f64,
}

impl Default for SeedTuning {
    fn default() -> Self {
        Self {
            sigma_x_periods: 0.5,
            fit_sigma_x_periods: 0.75,
            sigma_y_px: 1.5,
            albedo_normalisation: true,
            albedo_reference_sigma_px: 2.5,
            fit_iterations: 2,
            marker_subtraction_iterations: 0,
            max_fit_error: 0.55,
            local_frequency_range: (0.3, 2.5),
            max_phase_step_y: 1.0,
            max_phase_sigma: 0.14,
            readmission: Some(readmit::Readmission {
                radius: 4,
                min_neighbours: 40,
                max_plane_rms: 0.05,
                tolerance: 0.1,
                passes: 80,
            }),
            band_refit_iterations: 2,
            band_refit_sigma_x_periods: 0.55,
            band_refit_start_sigma_x_periods: 0.5,
        }
    }
}

impl SeedTuning {
    /// The plain method: Gabor phase only (σ = 1 period, one row), no normalisation, no
    /// refinement, no marker subtraction, modulation threshold as the only mask criterion.
    pub fn textbook() -> Self {
        Self {
            sigma_x_periods: 1.0,
            fit_sigma_x_periods: 1.0,
            sigma_y_px: 0.0,
            albedo_normalisation: false,
            albedo_reference_sigma_px: 0.0,
            fit_iterations: 0,
            marker_subtraction_iterations: 0,
            max_fit_error: f32::INFINITY,
            local_frequency_range: (f32::NEG_INFINITY, f32::INFINITY),
            max_phase_step_y: f32::INFINITY,
            max_phase_sigma: f32::INFINITY,
            readmission: None,
            band_refit_iterations: 0,
            band_refit_sigma_x_periods: 0.75,
            band_refit_start_sigma_x_periods: 0.0,
        }
    }
}

/// Decodes a texture + structure pair with the default tuning.
pub fn decode(
    pattern: &PatternDescription,
    seed: &SeedPattern,
    frames: &[GrayF32],
    options: &DecodeOptions,
    observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    decode_tuned(
        pattern,
        seed,
        frames,
        options,
        &SeedTuning::default(),
        observer,
    )
}

/// Fit-error limit of the pixels the marker band is searched among when the band refit is on
/// (the band refit then models the marker grating that raises the first fit's error there).
/// The band search was validated at this limit; with no limit at all (measured on the
/// simulated face) a spurious band cluster on the nose passed the seed filters and put 27,000
/// pixels two periods off, and at 0.55 the band of the bench's synthetic pair was masked
/// whole ("marker band not found").
const BAND_SEARCH_MAX_FIT_ERROR: f32 = 0.6;

/// Fewest pixels above the modulation threshold for a decode to be attempted.
const MIN_SIGNAL_PIXELS: usize = 64;

/// Decodes a texture + structure pair with explicit tuning.
pub fn decode_tuned(
    _pattern: &PatternDescription,
    seed: &SeedPattern,
    frames: &[GrayF32],
    options: &DecodeOptions,
    tuning: &SeedTuning,
    observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    crate::decode::check_frames(2, "seed", frames)?;
    let texture = Plane::from_gray(&frames[0]);
    let (w, h) = (texture.width, texture.height);
    let n = w * h;

    // 1. Difference image.
    // check_frames made both frames the same size; the structure frame is only read here.
    let diff = difference::difference_of_samples(&texture, frames[1].as_raw());
    observer.stage_done("difference");

    // 2. Camera fringe period.
    let period = frequency::fringe_period_from_row_spectrum(&diff)?;
    observer.stage_done("frequency");

    // 3. Gabor phase, modulation, local fit, mask.
    let envelope = LowPass::gaussian(tuning.sigma_x_periods * period, tuning.sigma_y_px);
    let min_mod = options.min_modulation.max(0.0);
    let lit = difference::lit_spans(&diff, min_mod);
    let gabor = gabor::gabor_wrapped_phase_near(&diff, period, envelope, &lit);
    let fit_window = LowPass::gaussian(tuning.fit_sigma_x_periods * period, tuning.sigma_y_px);
    let signal: Vec<bool> = gabor
        .modulation
        .data
        .par_iter()
        .map(|&m| m.is_finite() && m >= min_mod)
        .collect();
    observer.stage_done("gabor");
    let signal_count = signal.iter().filter(|&&s| s).count();
    if signal_count < MIN_SIGNAL_PIXELS {
        return Err(DecodeError::NoFringeSignal(format!(
            "{signal_count} pixels have fringe modulation ≥ {min_mod}"
        )));
    }
    let reference = if tuning.albedo_normalisation {
        let smoothing = (tuning.albedo_reference_sigma_px > 0.0).then(|| {
            LowPass::gaussian(
                tuning.albedo_reference_sigma_px,
                tuning.albedo_reference_sigma_px,
            )
        });
        difference::albedo_reference(&texture, &diff, &signal, seed.texture_slide, smoothing)
    } else {
        None
    };
    let normalised = difference::normalise_by_albedo(&diff, reference.as_ref());
    observer.stage_done("albedo_reference");
    let (phase, amplitude, fit_error, carrier, support, offset) = if tuning.fit_iterations > 0 {
        let fit = gabor::refine_phase_by_local_fit(
            &normalised,
            &signal,
            &gabor.phase,
            fit_window,
            tuning.fit_iterations,
        );
        (
            fit.phase,
            fit.amplitude,
            fit.fit_error,
            fit.carrier,
            Some(fit.support),
            Some(fit.offset),
        )
    } else {
        let amplitude = match &reference {
            None => gabor.modulation.clone(),
            Some(r) => Plane {
                data: gabor
                    .modulation
                    .data
                    .par_iter()
                    .zip(&r.data)
                    .map(|(m, r)| m / r)
                    .collect(),
                width: w,
                height: h,
            },
        };
        let carrier = Plane {
            data: amplitude
                .data
                .par_iter()
                .zip(&gabor.phase.data)
                .map(|(a, p)| a * p.cos())
                .collect(),
            width: w,
            height: h,
        };
        (
            gabor.phase.clone(),
            amplitude,
            Plane::filled(w, h, 0.0),
            carrier,
            None,
            None,
        )
    };
    observer.stage_done("local_fit");
    // The predicted phase error (rad): pixels whose σ makes a gross error (2 mm, 0.56 rad in
    // the booth) a likelier than 4σ event, or whose bias cannot be measured, are not trusted.
    let phase_sigma = confidence::predicted_phase_sigma_plane(&confidence::PhaseSigmaInputs {
        noise_sigma: confidence::difference_noise_sigma(&diff, &signal).unwrap_or(0.0),
        gabor_modulation: &gabor.modulation,
        gabor_window: envelope,
        fit: offset.as_ref().map(|o| (o, &amplitude, &phase)),
        fit_window,
    });
    let trusted: Vec<bool> = signal
        .par_iter()
        .zip(&phase_sigma.data)
        .map(|(&s, &p)| s && (p.is_nan() || p <= tuning.max_phase_sigma))
        .collect();
    let omega = (TAU / period) as f32;
    let tight = FitLimit {
        error: MaskedFitError::plain(&fit_error),
        max: tuning.max_fit_error,
    };
    // With the band refit, the band is searched for with a fit-error limit of at least
    // BAND_SEARCH_MAX_FIT_ERROR (the marker grating itself raises the first fit's error in the
    // band; the refit then models it and the final masks use the tuning's limit). The search
    // limit applies to the fit error not divided by the support, as it was validated: a band
    // near a silhouette has windows cut by the mask (the bench's synthetic band lies 10–35 px
    // inside the ellipse's edge and was masked whole by the support-weighted error). Both
    // masks are made in one pass.
    let band_refit = tuning.band_refit_iterations > 0 && seed.marker.mode == MarkerMode::Added;
    let (valid, loose_valid) = if band_refit && tuning.max_fit_error < BAND_SEARCH_MAX_FIT_ERROR {
        let loose = FitLimit {
            error: MaskedFitError {
                error: &fit_error,
                times: support.as_ref(),
            },
            max: BAND_SEARCH_MAX_FIT_ERROR,
        };
        let [valid, loose_valid] =
            phase_masks(&trusted, &phase, &amplitude, [tight, loose], omega, tuning);
        (valid, Some(loose_valid))
    } else {
        let [valid] = phase_masks(&trusted, &phase, &amplitude, [tight], omega, tuning);
        (valid, None)
    };
    observer.stage_done("masks");

    // 4. Marker band seeds: the band gives the absolute phase of its own pixels directly
    // (marker::band_seeds), so every surface that sees the band is anchored by its own band
    // pixels, searched for in the loose masks when there are.
    let band_valid: &[bool] = loose_valid.as_deref().unwrap_or(&valid);
    let period_ratio = seed.period_px / period; // projector px per camera px along x
    let marker_period_cam = seed.marker.period_px / period_ratio;
    let subtract_marker =
        tuning.marker_subtraction_iterations > 0 && seed.marker.mode == MarkerMode::Added;
    let centre_phase = TAU * seed.marker.center_column / seed.period_px;
    let half_width_phase = std::f64::consts::PI * seed.marker.width_px / seed.period_px;
    // The added band's marker grating is in the signal minus its main carrier (measured:
    // slightly clearer than in the fitted offset, whose x window blurs the one-period band).
    let carrier_residual = (seed.marker.mode == MarkerMode::Added).then(|| Plane {
        width: w,
        height: h,
        data: normalised
            .data
            .par_iter()
            .zip(&carrier.data)
            .map(|(s, c)| s - c)
            .collect(),
    });
    let (energy, mut band) = if let Some(carrier_residual) = &carrier_residual {
        let energy = marker::marker_energy(
            carrier_residual,
            band_valid,
            &amplitude,
            marker_period_cam,
            subtract_marker,
        );
        observer.stage_done("marker_energy");
        let band = marker::band_seeds(
            &phase,
            band_valid,
            &energy.relative_amplitude,
            centre_phase,
            marker_period_cam,
        );
        (energy, band)
    } else {
        // No main grating inside a replacing band: its edges give the seeds (band_edges).
        let replaced = band_edges::replaced_band_seeds(
            &normalised,
            &valid,
            &phase,
            &amplitude,
            band_edges::ReplacedBand {
                centre_phase,
                half_width_phase,
                period_px: period,
                marker_period_px: marker_period_cam,
            },
        );
        observer.stage_done("marker_energy");
        (replaced.energy, replaced.seeds)
    };
    // Seed clusters whole periods off their neighbours are spurious (band_check).
    let keep = band_check::consistent_clusters(
        &phase,
        band_valid,
        &band.seeds,
        &band.cluster_of_seed,
        band.clusters,
        period,
    );
    band_check::retain_clusters(&mut band, &keep);
    observer.stage_done("band_seeds");
    if band.seeds.is_empty() {
        return Err(DecodeError::MarkerNotFound(format!(
            "no vertical strip of marker-band pixels ({} candidate pixels in clusters too small)",
            band.rejected.len()
        )));
    }
    let phase_per_px = f64::from(omega);
    // 5. The band refit, from the seeds' absolute phase.
    let (phase, fit_error, valid) = if let (true, Some(residual)) = (band_refit, &carrier_residual)
    {
        // The marker grating's phase for the refit's crop alone: the same values as over the
        // marker energy's whole box, from the same pixels (the search's masks, kept apart
        // from `valid`, which the refit takes over).
        let marker_weight: Cow<'_, [bool]> = match &loose_valid {
            Some(loose) => Cow::Borrowed(loose),
            None => Cow::Owned(valid.clone()),
        };
        let marker_rows = energy.rows.clone();
        let marker_phase = |crop: filter::Rect| {
            marker::marker_phase_in_columns(
                residual,
                &marker_weight,
                marker_period_cam,
                marker_rows.clone(),
                crop,
            )
        };
        let band_phase = BandPhase {
            centre: centre_phase,
            half_width: half_width_phase,
            per_px: phase_per_px,
        };
        let refit = refit_band(
            &normalised,
            &signal,
            &trusted,
            BandInputs {
                phase,
                amplitude: &amplitude,
                fit_error,
                valid,
                marker_phase: &marker_phase,
            },
            band_phase,
            LowPass::gaussian(
                tuning.band_refit_sigma_x_periods * period,
                tuning.sigma_y_px,
            ),
            omega,
            tuning,
            &mut band.seeds,
        );
        observer.stage_done("band_refit");
        refit
    } else {
        (phase, fit_error, valid)
    };

    // 6. and 7. Residues and branch cuts, then unwrapping outwards from the seeds; pixels no seed
    // reaches stay masked.
    let residues = residues::find_residues(&phase, &valid);
    let cuts = residues::branch_cuts(&residues, &valid, w, h);
    observer.stage_done("residues");
    // Unwrapping quality: modulation, discounted by the local fit's error.
    let quality = Plane {
        width: w,
        height: h,
        data: (0..n)
            .into_par_iter()
            .map(|i| {
                let m = gabor.modulation.data[i];
                let e = fit_error.data[i];
                if m.is_finite() && e.is_finite() {
                    m / (1.0 + 4.0 * e)
                } else {
                    0.0
                }
            })
            .collect(),
    };
    // The flood fill is serial: the outputs that do not depend on it are made beside it.
    let (unwrapped, (residue_labels, wrapped_out, candidate)) = rayon::join(
        || {
            unwrap::unwrap_from_seeds(
                &phase,
                &valid,
                &cuts.cut,
                &band.seeds,
                match options.unwrap_order {
                    UnwrapOrder::CentreFlood => None,
                    UnwrapOrder::QualityGuided => Some(&quality),
                },
            )
        },
        || {
            let mut residue_labels = Plane::filled(w, h, 0.0);
            for (l, &c) in residue_labels.data.iter_mut().zip(&cuts.cut) {
                if c {
                    *l = 0.5;
                }
            }
            for r in &residues {
                residue_labels.data[r.y as usize * w + r.x as usize] = f32::from(r.charge);
            }
            let wrapped_out = Plane {
                data: phase
                    .data
                    .par_iter()
                    .zip(&valid)
                    .map(|(&p, &v)| if v { p } else { f32::NAN })
                    .collect(),
                width: w,
                height: h,
            };
            // The readmission's candidates: fringe signal, a predicted phase error within the
            // limit (the confidence model's refusals stay refused) and a fitted phase.
            let candidate: Vec<bool> = tuning.readmission.map_or_else(Vec::new, |_| {
                (0..n)
                    .into_par_iter()
                    .map(|i| trusted[i] && phase.data[i].is_finite())
                    .collect()
            });
            (residue_labels, wrapped_out, candidate)
        },
    );
    let mut absolute = unwrapped.phase.data.clone();
    observer.stage_done("unwrap");
    // Masked pixels whose own phase continues the unwrapped surface around them.
    if let Some(params) = tuning.readmission {
        readmit::readmit_consistent_pixels(&mut absolute, &phase.data, &candidate, w, params);
    }
    observer.stage_done("readmit");
    // The band fraction of every unwrapped pixel: only the marker subtraction and a replacing
    // band read it (the default added band without subtraction does not).
    let fraction: Option<Vec<f32>> = (subtract_marker || seed.marker.mode == MarkerMode::Replaced)
        .then(|| {
            absolute
                .par_iter()
                .map(|&p| {
                    if p.is_finite() {
                        marker::band_fraction(
                            f64::from(p),
                            centre_phase,
                            half_width_phase,
                            phase_per_px,
                        )
                    } else {
                        0.0
                    }
                })
                .collect()
        });
    // The energy has the marker's phase exactly when the subtraction is on.
    let model = fraction
        .as_deref()
        .filter(|_| subtract_marker)
        .and_then(|f| marker::marker_model(&energy, f).map(|model| (model, f)));
    let final_phase = if let Some((model, fraction)) = model {
        // Inside an added band the main grating has half its amplitude: without the marker
        // grating, ΔI/(1 − f/2) is the same stationary fringe `a(1 + cos Φ)` on both sides of
        // the band's edges, which a fit with one offset and one amplitude per window needs.
        let cleaned = Plane {
            width: w,
            height: h,
            data: normalised
                .data
                .iter()
                .zip(&model.data)
                .zip(fraction)
                .map(|((s, m), f)| (s - m) / (1.0 - 0.5 * f))
                .collect(),
        };
        let reached: Vec<bool> = absolute.iter().map(|p| p.is_finite()).collect();
        let fit = gabor::refine_phase_by_local_fit(
            &cleaned,
            &reached,
            &phase,
            fit_window,
            tuning.marker_subtraction_iterations,
        );
        Some(fit.phase)
    } else {
        None
    };
    if let Some(fp) = &final_phase {
        for (a, &p) in absolute.iter_mut().zip(&fp.data) {
            if a.is_finite() {
                // The refit moves the phase by far less than π: follow it from the old value.
                *a = if p.is_finite() {
                    *a + wrap(p - wrap(*a))
                } else {
                    f32::NAN
                };
            }
        }
    }
    if let (MarkerMode::Replaced, Some(fraction)) = (seed.marker.mode, &fraction) {
        // No main grating inside a replacing band: its pixels carry no projector column.
        for (a, &f) in absolute.iter_mut().zip(fraction) {
            if f > 0.0 {
                *a = f32::NAN;
            }
        }
    }
    observer.stage_done("final");

    // 8. Projector columns.
    let to_column = (seed.period_px / TAU) as f32;
    let projector_x: Vec<f32> = absolute.par_iter().map(|&p| p * to_column).collect();
    let mask: Vec<f32> = projector_x
        .par_iter()
        .map(|v| if v.is_finite() { 1.0 } else { 0.0 })
        .collect();
    let decoded_count = mask.iter().filter(|&&m| m > 0.0).count();

    let intermediate = |name, kind, p: Plane| Intermediate {
        name,
        kind,
        image: p.into_gray(),
    };
    let mask_plane = Plane {
        width: w,
        height: h,
        data: mask,
    };
    // Band seeds: cluster number (1, 2, …); rejected candidates −1.
    let mut seed_labels = Plane::filled(w, h, 0.0);
    for (&(i, _), &k) in band.seeds.iter().zip(&band.cluster_of_seed) {
        seed_labels.data[i as usize] = (k + 1) as f32;
    }
    for &i in &band.rejected {
        seed_labels.data[i as usize] = -1.0;
    }
    let mut intermediates = vec![
        intermediate("difference", IntermediateKind::Signed, diff),
        intermediate(
            "modulation",
            IntermediateKind::Scalar,
            gabor.modulation.clone(),
        ),
        intermediate(
            "normalised_difference",
            IntermediateKind::Signed,
            normalised,
        ),
        intermediate("gabor_phase", IntermediateKind::Phase, gabor.phase),
        intermediate("wrapped_phase", IntermediateKind::Phase, wrapped_out),
        intermediate("fit_error", IntermediateKind::Scalar, fit_error),
        intermediate("phase_sigma", IntermediateKind::Scalar, phase_sigma),
        intermediate("residues", IntermediateKind::Labels, residue_labels),
        intermediate("band_seeds", IntermediateKind::Labels, seed_labels),
        intermediate("unwrapped_phase", IntermediateKind::Phase, unwrapped.phase),
        intermediate(
            "marker_energy",
            IntermediateKind::Scalar,
            energy.relative_amplitude,
        ),
    ];
    if let Some(fp) = final_phase {
        intermediates.push(intermediate(
            "final_wrapped_phase",
            IntermediateKind::Phase,
            fp,
        ));
    }
    intermediates.push(intermediate(
        "mask",
        IntermediateKind::Labels,
        mask_plane.clone(),
    ));

    observer.stage_done("outputs");
    let report = DecodeReport {
        codec: "seed".into(),
        fringe_period_camera_px: Some(period),
        residues: Some(residues.len()),
        branch_cuts: Some(cuts.count),
        marker_cycle: Some((centre_phase / TAU).round() as i64),
        marker_confidence: Some(band.contrast),
        valid_fraction: decoded_count as f64 / n as f64,
    };
    Ok(Decoded {
        projector_x: Some(
            Plane {
                width: w,
                height: h,
                data: projector_x,
            }
            .into_gray(),
        ),
        projector_y: None,
        modulation: gabor.modulation.into_gray(),
        mask: mask_plane.into_gray(),
        texture: frames[0].clone(),
        intermediates,
        report,
    })
}

/// Where the marker band is in absolute phase (rad).
#[derive(Debug, Clone, Copy)]
struct BandPhase {
    centre: f64,
    half_width: f64,
    /// Phase per camera pixel along x (the fraction ramp's width at the band edges).
    per_px: f64,
}

/// The first fit's planes [`refit_band`] starts from (and updates).
struct BandInputs<'a> {
    phase: Plane,
    amplitude: &'a Plane,
    fit_error: Plane,
    valid: Vec<bool>,
    /// The marker grating's phase `ψ` over a crop ([`marker::marker_phase_in_columns`]).
    marker_phase: &'a (dyn Fn(filter::Rect) -> Vec<f32> + Sync),
}

/// The band-model refit ([`band`]) before unwrapping: every pixel with fringe signal near the
/// band seeds gets a provisional absolute phase from them (breadth first), hence its band
/// fraction; the pixels whose windows reach the band are refitted with the band model and
/// masked again with the new fit error. Returns the updated wrapped phase, fit error and
/// valid mask; each seed's absolute phase follows its pixel's new phase (the refit moves it by
/// far less than π).
#[allow(clippy::too_many_arguments)] // one stage's inputs, named at the single call site
fn refit_band(
    normalised: &Plane,
    signal: &[bool],
    trusted: &[bool],
    first: BandInputs<'_>,
    band_phase: BandPhase,
    fit_window: LowPass,
    omega: f32,
    tuning: &SeedTuning,
    seeds: &mut [(u32, f32)],
) -> (Plane, Plane, Vec<bool>) {
    let (w, h) = (first.phase.width, first.phase.height);
    let n = w * h;
    // Candidates: signal pixels in the seeds' bounding box widened by one fringe period (the
    // band's edges) and the fit's reach twice (the refit's windows and their inputs).
    let (x0, x1, y0, y1) = seeds.iter().fold((w, 0, h, 0), |b, &(i, _)| {
        let (x, y) = (i as usize % w, i as usize / w);
        (b.0.min(x), b.1.max(x), b.2.min(y), b.3.max(y))
    });
    if x0 > x1 || y0 > y1 {
        return (first.phase, first.fit_error, first.valid);
    }
    let reach = |ws: [usize; 3]| ws.iter().map(|b| b / 2).sum::<usize>();
    let period_px = (TAU / f64::from(omega)).ceil() as usize;
    let (mx, my) = (period_px + 2 * reach(fit_window.x), 2 * reach(fit_window.y));
    let (x0, x1) = (x0.saturating_sub(mx), (x1 + mx).min(w - 1));
    let (y0, y1) = (y0.saturating_sub(my), (y1 + my).min(h - 1));
    // Only the box's pixels can be candidates, so the provisional flood never leaves it: it
    // runs on the box alone (the same pixels reached from the same seeds in the same order),
    // row by row without a division per pixel.
    let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
    let mut box_phase = vec![0.0f32; bw * bh];
    let mut candidate = vec![false; bw * bh];
    let candidate_box = filter::Rect {
        x0,
        y0,
        width: bw,
        height: bh,
    };
    filter::fill_rect_pair(
        candidate_box,
        w,
        &mut box_phase,
        &mut candidate,
        |i, p, c| {
            *p = first.phase.data[i];
            *c = signal[i] && first.phase.data[i].is_finite();
        },
    );
    let box_phase = Plane {
        width: bw,
        height: bh,
        data: box_phase,
    };
    let box_seeds: Vec<(u32, f32)> = seeds
        .iter()
        .map(|&(i, p)| {
            let (x, y) = (i as usize % w, i as usize / w);
            (((y - y0) * bw + x - x0) as u32, p)
        })
        .collect();
    let no_cuts = vec![false; bw * bh];
    let provisional = unwrap::unwrap_from_seeds(&box_phase, &candidate, &no_cuts, &box_seeds, None);
    let mut fraction = filter::filled_vec(n, f32::NAN);
    fraction[y0 * w..(y1 + 1) * w]
        .par_chunks_mut(w)
        .zip(provisional.phase.data.par_chunks(bw))
        .for_each(|(row, provisional)| {
            for (f, &p) in row[x0..=x1].iter_mut().zip(provisional) {
                if p.is_finite() {
                    *f = marker::band_fraction(
                        f64::from(p),
                        band_phase.centre,
                        band_phase.half_width,
                        band_phase.per_px,
                    );
                }
            }
        });
    let weight: Vec<bool> = fraction.par_iter().map(|f| f.is_finite()).collect();
    let start = (tuning.band_refit_start_sigma_x_periods > 0.0).then(|| {
        band::smoothed_start_phase(
            &provisional.phase,
            candidate_box,
            &first.phase,
            LowPass::gaussian(
                tuning.band_refit_start_sigma_x_periods * TAU / f64::from(omega),
                tuning.sigma_y_px,
            ),
        )
    });
    let refit = band::refit_with_band_model(
        normalised,
        &weight,
        start.as_ref().unwrap_or(&first.phase),
        &fraction,
        Some(first.marker_phase),
        fit_window,
        tuning.band_refit_iterations,
    );
    // The refitted pixels take their new phase and fit error; the masks change only within
    // 2 px of them and are recomputed there (exactly: from a rectangle 2 px larger still).
    let BandInputs {
        mut phase,
        amplitude,
        mut fit_error,
        mut valid,
        ..
    } = first;
    let r = refit.rect;
    for (k, (&p, &e)) in refit.phase.iter().zip(&refit.fit_error).enumerate() {
        if p.is_finite() {
            let i = r.image_index(k, w);
            phase.data[i] = p;
            fit_error.data[i] = e;
        }
    }
    let (changed, outer) = (r.grown(2, w, h), r.grown(4, w, h));
    let limit = FitLimit {
        error: MaskedFitError::plain(&fit_error),
        max: tuning.max_fit_error,
    };
    let [masks] = phase_masks_in(trusted, &phase, amplitude, [limit], omega, tuning, outer);
    for (k, &m) in masks.iter().enumerate() {
        let (x, y) = (outer.x0 + k % outer.width, outer.y0 + k / outer.width);
        if (changed.x0..changed.x0 + changed.width).contains(&x)
            && (changed.y0..changed.y0 + changed.height).contains(&y)
        {
            valid[y * w + x] = m;
        }
    }
    for (i, p) in seeds.iter_mut() {
        let new = phase.data[*i as usize];
        if new.is_finite() {
            *p += wrap(new - wrap(*p));
        }
    }
    (phase, fit_error, valid)
}

/// The fit error the masks test at a pixel: a plane's value, or its product with a second
/// plane's (the support-weighted fit error times the support is the error the band search
/// was validated with), formed as it is tested instead of as a plane of its own.
#[derive(Clone, Copy)]
struct MaskedFitError<'a> {
    error: &'a Plane,
    times: Option<&'a Plane>,
}

impl<'a> MaskedFitError<'a> {
    /// The plane's own values.
    fn plain(error: &'a Plane) -> Self {
        Self { error, times: None }
    }

    /// The fit error of pixel `i`.
    #[inline]
    fn at(&self, i: usize) -> f32 {
        match self.times {
            Some(t) => self.error.data[i] * t.data[i],
            None => self.error.data[i],
        }
    }
}

/// One fit-error test of the masks: the error tested at each pixel and its limit.
#[derive(Clone, Copy)]
struct FitLimit<'a> {
    error: MaskedFitError<'a>,
    max: f32,
}

/// The pixels whose phase is trusted, for each of `K` fit-error tests: fringe signal, a finite
/// phase and amplitude, a local fit error within the test's limit, a plausible local frequency
/// (`omega` is the global `2π/λ_cam`) and no large vertical phase step to a neighbour.
fn phase_masks<const K: usize>(
    signal: &[bool],
    phase: &Plane,
    amplitude: &Plane,
    limits: [FitLimit<'_>; K],
    omega: f32,
    tuning: &SeedTuning,
) -> [Vec<bool>; K] {
    let whole = filter::Rect {
        x0: 0,
        y0: 0,
        width: phase.width,
        height: phase.height,
    };
    phase_masks_in(signal, phase, amplitude, limits, omega, tuning, whole)
}

/// [`phase_masks`] over the rectangle `r` (row-major, `r.width × r.height`). A pixel's mask
/// depends on pixels up to 2 away (the frequency test on its row neighbours' fit test, the
/// step test on its column neighbours' frequency test), so it is exact for pixels at least 2
/// inside `r` or on the image's border; the outermost two rings of an interior rectangle
/// treat `r`'s edge as the image's.
///
/// One pass over the inputs for all `K` tests (bit `k` of a byte per pixel is test `k`), in
/// parallel bands of rows: each band makes the fit and frequency tests of its rows and of the
/// row above and below it, then the step test, so no image-sized intermediate is written.
fn phase_masks_in<const K: usize>(
    signal: &[bool],
    phase: &Plane,
    amplitude: &Plane,
    limits: [FitLimit<'_>; K],
    omega: f32,
    tuning: &SeedTuning,
    r: filter::Rect,
) -> [Vec<bool>; K] {
    let (w, rw, rows) = (phase.width, r.width, r.height);
    let mut outs: [Vec<bool>; K] = std::array::from_fn(|_| vec![false; rw * rows]);
    if rw * rows == 0 {
        return outs;
    }
    // Image index of the rectangle's row `k`'s first sample.
    let row_start = |k: usize| (r.y0 + k) * w + r.x0;
    let (flo, fhi) = tuning.local_frequency_range;
    let fmax = (fhi * omega).min(0.8 * std::f32::consts::PI);
    let frequency_test = flo.is_finite() || fhi.is_finite();
    let step_test = tuning.max_phase_step_y.is_finite();
    // The fit tests of row k, then its frequency tests, as bits.
    let tests_of_row = |k: usize, fit: &mut [u8], frequency: &mut [u8]| {
        let start = row_start(k);
        for (x, f) in fit.iter_mut().enumerate() {
            let i = start + x;
            *f = 0;
            if signal[i] && phase.data[i].is_finite() && amplitude.data[i].is_finite() {
                for (bit, limit) in limits.iter().enumerate() {
                    if limit.error.at(i) <= limit.max {
                        *f |= 1 << bit;
                    }
                }
            }
        }
        if !frequency_test {
            frequency.copy_from_slice(fit);
            return;
        }
        for (x, o) in frequency.iter_mut().enumerate() {
            // The tests whose fit holds at x and both its row neighbours take the frequency
            // test; the others keep their fit test.
            let all_three = if x == 0 || x + 1 >= rw {
                0
            } else {
                fit[x] & fit[x - 1] & fit[x + 1]
            };
            let in_range = all_three != 0 && {
                let i = start + x;
                let f = 0.5 * wrap(phase.data[i + 1] - phase.data[i - 1]);
                f >= flo * omega && f <= fmax
            };
            *o = (fit[x] & !all_three) | if in_range { all_three } else { 0 };
        }
    };
    let band = filter::band_rows(rows);
    let mut per_band: Vec<Vec<&mut [bool]>> =
        (0..rows.div_ceil(band)).map(|_| Vec::new()).collect();
    for out in outs.iter_mut() {
        for (b, chunk) in out.chunks_mut(band * rw).enumerate() {
            per_band[b].push(chunk);
        }
    }
    per_band
        .into_par_iter()
        .enumerate()
        .for_each(|(b, mut chunks)| {
            let (a, e) = (b * band, ((b + 1) * band).min(rows));
            // The band's rows and one either side (clipped to the rectangle).
            let (lo, hi) = (a.saturating_sub(1), (e + 1).min(rows));
            let mut fit = vec![0u8; rw];
            let mut frequency = vec![0u8; (hi - lo) * rw];
            for (k, row) in (lo..hi).zip(frequency.chunks_exact_mut(rw)) {
                tests_of_row(k, &mut fit, row);
            }
            let frequency_row = |k: usize| &frequency[(k - lo) * rw..(k - lo + 1) * rw];
            let phase_row = |k: usize| &phase.data[row_start(k)..row_start(k) + rw];
            // Occlusion steps (chin over neck, nose over cheek) shift the fringes between two rows
            // without leaving a residue: both sides of a large vertical phase step are masked.
            // The tests of row `k` that hold on both sides of a step to the row `other`.
            let max_step = tuning.max_phase_step_y;
            let clear_steps = |bits: &mut [u8], k: usize, other: usize| {
                let (mine, theirs) = (phase_row(k), phase_row(other));
                for ((b, &f), (&p, &q)) in bits
                    .iter_mut()
                    .zip(frequency_row(other))
                    .zip(mine.iter().zip(theirs))
                {
                    let both = *b & f;
                    // The difference lower − upper, as the step test was validated.
                    let d = if other > k { q - p } else { p - q };
                    if both != 0 && wrap(d).abs() > max_step {
                        *b &= !both;
                    }
                }
            };
            let mut bits = vec![0u8; rw];
            for k in a..e {
                bits.copy_from_slice(frequency_row(k));
                if step_test {
                    if k > 0 {
                        clear_steps(&mut bits, k, k - 1);
                    }
                    if k + 1 < rows {
                        clear_steps(&mut bits, k, k + 1);
                    }
                }
                for (bit, out) in chunks.iter_mut().enumerate() {
                    for (o, &b) in out[(k - a) * rw..(k - a + 1) * rw].iter_mut().zip(&bits) {
                        *o = b & (1 << bit) != 0;
                    }
                }
            }
        });
    outs
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ProjectorSize, slides::seed_intensity};

    fn pattern() -> (PatternDescription, SeedPattern) {
        let p = PatternDescription::default_seed(ProjectorSize {
            width: 1280,
            height: 1024,
        });
        let Codec::Seed(s) = p.codec else {
            unreachable!("default_seed is a seed pattern")
        };
        (p, s)
    }
    use crate::Codec;

    /// A tilted plane seen through an analytic mapping: projector column `x' = 300 + 0.9 x`.
    fn plane_frames(seed: &SeedPattern) -> Vec<GrayF32> {
        let (w, h) = (400, 300);
        let texture = GrayF32::from_pixel(w, h, image::Luma([0.05]));
        let structure = GrayF32::from_fn(w, h, |x, y| {
            let px = 300.0 + 0.9 * f64::from(x);
            let py = 100.0 + 0.95 * f64::from(y);
            image::Luma([(0.05 + 0.6 * seed_intensity(seed, px, py)) as f32])
        });
        vec![texture, structure]
    }

    #[test]
    fn synthetic_plane_decodes_to_the_right_columns() {
        let (p, seed) = pattern();
        let frames = plane_frames(&seed);
        let d = decode(&p, &seed, &frames, &DecodeOptions::default(), &mut ()).unwrap();
        let px = d.projector_x.unwrap();
        let (mut n, mut worst, mut errors, mut band_worst) = (0usize, 0.0f64, Vec::new(), 0.0f64);
        for (i, &v) in px.as_raw().iter().enumerate() {
            if v.is_finite() {
                let (x, y) = (i % 400, i / 400);
                let e = (f64::from(v) - (300.0 + 0.9 * x as f64)).abs();
                // The marker band covers camera columns 189..=211 (projector 470..490); the
                // local fit's windows (σ 0.75 periods ≈ 17 px) reach ~2σ beyond its edges.
                let in_band = (160..=240).contains(&x);
                if (30..370).contains(&x) && (30..270).contains(&y) {
                    if in_band {
                        band_worst = band_worst.max(e);
                    } else {
                        worst = worst.max(e);
                        errors.push(e);
                    }
                }
                n += 1;
            }
        }
        errors.sort_by(f64::total_cmp);
        let p99 = errors[errors.len() * 99 / 100];
        // Measured: worst 0.055 px outside the band zone (0.285 px at the 99th percentile with
        // the zone 180..=220: windows reaching into the band are biased by its edges).
        assert!(
            p99 < 0.1,
            "99th percentile interior column error {p99} px (tolerance 0.1 px)"
        );
        assert!(n > 400 * 300 * 8 / 10, "only {n} pixels decoded");
        eprintln!("interior worst {worst} px, marker band worst {band_worst} px");
        assert!(
            band_worst < 1.5,
            "marker band worst column error {band_worst} px (tolerance 1.5 px; measured 0.76)"
        );
        assert!(
            worst < 0.25,
            "worst interior column error {worst} px (tolerance 0.25 px)"
        );
        assert!((d.report.fringe_period_camera_px.unwrap() - 20.0 / 0.9).abs() < 0.05);
        assert_eq!(d.report.residues, Some(0));
    }

    /// The marker subtraction (off by default) needs the marker's phase over the whole box:
    /// with it on, the synthetic plane still decodes to its columns away from the band (99th
    /// percentile within 0.1 px, as without it) and its final fit moves the phase.
    #[test]
    fn marker_subtraction_decodes_the_synthetic_plane() {
        let (p, seed) = pattern();
        let frames = plane_frames(&seed);
        let decode_with = |iterations: usize| {
            let tuning = SeedTuning {
                marker_subtraction_iterations: iterations,
                ..SeedTuning::default()
            };
            let d = decode_tuned(
                &p,
                &seed,
                &frames,
                &DecodeOptions::default(),
                &tuning,
                &mut (),
            )
            .unwrap();
            d.projector_x.unwrap().into_raw()
        };
        let (plain, subtracted) = (decode_with(0), decode_with(1));
        let mut errors: Vec<f64> = subtracted
            .iter()
            .enumerate()
            .filter(|&(i, v)| {
                let (x, y) = (i % 400, i / 400);
                v.is_finite()
                    && (30..370).contains(&x)
                    && !(160..=240).contains(&x)
                    && (30..270).contains(&y)
            })
            .map(|(i, &v)| (f64::from(v) - (300.0 + 0.9 * (i % 400) as f64)).abs())
            .collect();
        assert!(
            errors.len() > 200 * 240 * 8 / 10,
            "only {} pixels decoded",
            errors.len()
        );
        errors.sort_by(f64::total_cmp);
        let p99 = errors[errors.len() * 99 / 100];
        assert!(
            p99 < 0.1,
            "99th percentile column error {p99} px (tolerance 0.1 px)"
        );
        let moved = plain
            .iter()
            .zip(&subtracted)
            .filter(|(a, b)| a.is_finite() && b.is_finite() && a.to_bits() != b.to_bits())
            .count();
        assert!(moved > 0, "the subtraction's refit changed no pixel");
    }

    /// The masks of a rectangle equal the whole image's 2 px inside it (and on the image's
    /// border), so the band refit can recompute them locally.
    #[test]
    fn masks_of_a_rectangle_equal_the_whole_images_inside_it() {
        let (w, h) = (60, 40);
        // A ramp with phase steps, dropouts and a fit error that crosses the limit.
        let hash = |i: usize| ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f32;
        let plane = |f: &dyn Fn(usize) -> f32| Plane {
            width: w,
            height: h,
            data: (0..w * h).map(f).collect(),
        };
        let phase =
            plane(&|i| wrap(0.3 * (i % w) as f32 + if hash(i) % 7.0 < 1.0 { 2.0 } else { 0.0 }));
        let amplitude = plane(&|_| 0.2);
        let fit_error = plane(&|i| (hash(i + 1) % 100.0) / 150.0);
        let signal: Vec<bool> = (0..w * h).map(|i| hash(i + 2) % 13.0 >= 1.0).collect();
        let tuning = SeedTuning::default();
        let limit = FitLimit {
            error: MaskedFitError::plain(&fit_error),
            max: tuning.max_fit_error,
        };
        let [whole] = phase_masks(&signal, &phase, &amplitude, [limit], 0.3, &tuning);
        for r in [
            filter::Rect {
                x0: 10,
                y0: 5,
                width: 30,
                height: 20,
            },
            filter::Rect {
                x0: 0,
                y0: 0,
                width: 25,
                height: 40,
            },
            filter::Rect {
                x0: 35,
                y0: 12,
                width: 25,
                height: 28,
            },
        ] {
            let [local] = phase_masks_in(&signal, &phase, &amplitude, [limit], 0.3, &tuning, r);
            for (k, &m) in local.iter().enumerate() {
                let (x, y) = (r.x0 + k % r.width, r.y0 + k / r.width);
                let inside_x =
                    (x >= r.x0 + 2 || r.x0 == 0) && (x + 2 < r.x0 + r.width || r.x0 + r.width == w);
                let inside_y = (y >= r.y0 + 2 || r.y0 == 0)
                    && (y + 2 < r.y0 + r.height || r.y0 + r.height == h);
                if inside_x && inside_y {
                    assert_eq!(m, whole[y * w + x], "pixel ({x}, {y}) of {r:?}");
                }
            }
        }
        assert!(whole.iter().any(|&v| v) && whole.iter().any(|&v| !v));
        // Two tests in one pass (a looser limit on the error times a support plane) give each
        // test's own mask.
        let support = plane(&|i| 0.5 + (hash(i + 3) % 50.0) / 100.0);
        let loose = FitLimit {
            error: MaskedFitError {
                error: limit.error.error,
                times: Some(&support),
            },
            max: 0.6,
        };
        let [tight_of_pair, loose_of_pair] =
            phase_masks(&signal, &phase, &amplitude, [limit, loose], 0.3, &tuning);
        let [loose_alone] = phase_masks(&signal, &phase, &amplitude, [loose], 0.3, &tuning);
        assert_eq!(tight_of_pair, whole);
        assert_eq!(loose_of_pair, loose_alone);
        assert_ne!(loose_alone, whole);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let (p, seed) = pattern();
        let frames = plane_frames(&seed);
        let small = GrayF32::new(100, 100);
        assert!(matches!(
            decode(
                &p,
                &seed,
                &[frames[0].clone(), small],
                &DecodeOptions::default(),
                &mut ()
            ),
            Err(DecodeError::SizeMismatch { .. })
        ));
        let nan = GrayF32::from_pixel(64, 64, image::Luma([f32::NAN]));
        assert!(matches!(
            decode(
                &p,
                &seed,
                &[nan.clone(), nan],
                &DecodeOptions::default(),
                &mut ()
            ),
            Err(DecodeError::NoFringeSignal(_))
        ));
        let flat = GrayF32::from_pixel(64, 64, image::Luma([0.4]));
        assert!(matches!(
            decode(
                &p,
                &seed,
                &[flat.clone(), flat],
                &DecodeOptions::default(),
                &mut ()
            ),
            Err(DecodeError::NoFringeSignal(_))
        ));
        // Fringes too faint for the modulation threshold: fully masked.
        let options = DecodeOptions {
            min_modulation: 10.0,
            ..DecodeOptions::default()
        };
        assert!(matches!(
            decode(&p, &seed, &frames, &options, &mut ()),
            Err(DecodeError::NoFringeSignal(_))
        ));
    }
}
