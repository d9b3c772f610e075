//! The phase-shift codec's decoder (DESIGN.md §3): least-squares N-step phase and modulation
//! per frequency, temporal (hierarchical multi-frequency) unwrapping from the cue upwards, per
//! coded axis, with a consistency check between frequency levels.
//!
//! Slide `k` of a group of `N` is `0.5 + 0.5 cos(θ + δ_k)` with `θ = 2π x / pitch + offset` and
//! `δ_k = s · 2π k / N` (see [`PhaseShiftPattern`]). A camera pixel sees `I_k = A + B cos(θ + δ_k)`,
//! so with `S = Σ I_k sin δ_k` and `C = Σ I_k cos δ_k`:
//! `θ = atan2(−S, C)` and the modulation (fringe amplitude) `B = (2/N) |C + iS|`. With SLStudio's
//! slides (`s = −1`, `N = 3`) this is exactly their `atan2(√3 (I1 − I2), 2 I0 − I1 − I2)`, and `B`
//! is a third of their "shading".
//!
//! Temporal unwrapping works in periods ("turns", `t = θ / 2π ∈ [0, 1)`). The coarsest frequency
//! has at most one period across the axis, so its phase is absolute: `T₀ = t₀`. Each finer level
//! `i` with `r = periods_i / periods_{i−1}` takes `T_i = t_i + round(r T_{i−1} − t_i)`; the
//! *disagreement* `r T_{i−1} − T_i`, in fine periods, is at most ½ in magnitude and close to 0
//! when the levels agree. For `[16, 1]` this is SLStudio's `P = round((φ_cue·16 − φ)/2π)`.
//! The projector coordinate is `T_last · pitch_last`.
//!
//! A pixel is decoded (mask 1) when its modulation — the smallest over all frequencies and
//! axes; with [`DecodeOptions::smooth_fine_level`] its RMS over the plane fit's 3×3 window,
//! the fit's precision, against `FIT_FLOOR_FACTOR` × the floor — is at least
//! [`DecodeOptions::min_modulation`], every level agrees
//! with the one below to within [`DecodeOptions::max_unwrap_disagreement`] fine periods, the
//! coordinate lies on the projector and, with [`DecodeOptions::mask_discontinuities`], it
//! passes the spatial checks of [`spatial`]: not a weak pixel (below twice the floor) on the
//! decoded region's edge, and continuing a smooth surface in two non-collinear directions
//! (what a period picked wrong does not). Pixels that have the modulation but fail the other
//! tests are *unwrap failures*: masked, and counted by [`unwrap_failure_count`]. With
//! [`DecodeOptions::smooth_fine_level`] the coordinates are then a modulation²-weighted plane
//! fit over each pixel's 3×3 neighbours on the same surface, and a pixel whose fitted
//! coordinate's expected noise (its window's modulations × the capture's noise level,
//! measured on the fit residuals) exceeds `MAX_FIT_SIGMA_PERIODS` of the fine pitch is
//! masked too (and counted with the unwrap failures). Last, with
//! [`DecodeOptions::mask_discontinuities`], pixels whose finest fringe lost much more contrast
//! than the next coarser one's, against the capture's median, are masked as blends of
//! different projector coordinates ([`contrast`]).
//!
//! [`Decoded::modulation`] is the smallest modulation over all frequencies and axes (the mask
//! test); [`Decoded::texture`] is the white frame if the pattern has one, else the mean of all
//! frames. Intermediates (camera-sized, in this order), per axis (`columns`, `rows`):
//! `wrapped_phase_<axis>_<f>` for each frequency index `f` (into `periods_across`), coarse →
//! fine (rad, `[0, 2π)`, offset removed), `unwrapped_phase_<axis>` (rad, finest level, before
//! masking) and `unwrap_disagreement_<axis>` (largest |disagreement| over levels, fine
//! periods). Modulation and mask are not repeated there.
//!
//! Passes over bands of rows, run in parallel (rayon), all in `f32`: wrapped phase,
//! modulation and texture, then the coarse levels' smoothing (stage `wrapped_phase`),
//! temporal unwrapping and mask (stage `temporal_unwrap`), spatial checks and the plane fit
//! and the blended-fringe test (stage `spatial`).

use crate::decode::check_frames;
use crate::{
    Axis, DecodeError, DecodeOptions, DecodeReport, Decoded, GrayF32, Intermediate,
    IntermediateKind, PatternDescription, PhaseShiftPattern, StageObserver,
};
use rayon::prelude::*;
use std::ops::Range;

mod contrast;
mod math;
mod smooth;
mod spatial;

use math::{atan2_turns, round_nearest, wrap_turns};
use smooth::{SMOOTHING_RADIUS, smooth_level};

/// A pixel on the edge of the decoded region (an 8-neighbour not decoded) is kept only with
/// at least this multiple of [`DecodeOptions::min_modulation`]: there the camera PSF mixes in
/// the light of what lies beyond (a silhouette, an occlusion step, a grazing surface) and the
/// plane fit is one-sided. Measured on the simulated face (`tests/tests/phase_shift_accuracy.rs`,
/// σ 2 DN): the jaw's dim silhouette pixels were off by 1.5–2.6 projector px (2–3.6 mm), all
/// below 2× the floor; one pass (one pixel layer) removes them, 2 or 3 passes cost 0.4 / 0.8 %
/// of the face's coverage for nothing more.
const EDGE_MODULATION_FACTOR: f32 = 2.0;

/// With the fine-level plane fit, the modulation floor applies to the RMS modulation of the
/// fit's 3×3 window, at this multiple of [`DecodeOptions::min_modulation`]. The fit averages
/// nine pixels, so at window RMS `B` its precision is a single pixel's at `3B`: at 0.6 × the
/// floor it is still 1.8× better than a lone pixel at the floor. Measured on the simulated
/// face (σ 2 DN, both_see): factor 1 → 97.44 % coverage, 0.75 → 97.87 % (one pixel at
/// 2.07 mm), 0.6 → 97.97 % with none beyond 2 mm; the real skull keeps ≤ 2 points beyond 5 mm.
const FIT_FLOOR_FACTOR: f32 = 0.6;

/// With the fine-level plane fit, a pixel is kept only if the standard deviation of its
/// fitted coordinate is at most this fraction of the fine pitch. That deviation is
/// `κ · √variance`: the fit's variance factor from its window's modulations and geometry
/// ([`spatial::PlaneFit`]) times the capture's own noise scale, measured on the fit
/// residuals ([`spatial::noise_scale`]; on the simulated booth it comes out at 0.0115 /
/// 0.0272 px at σ 2 / 5 DN against the model's `√(2/N)·σ·pitch/2π` = 0.0113 / 0.0282 px).
/// So the floor follows the noise: a fixed modulation floor lets noise through at σ 5 DN
/// (one-sided fit windows of modulation 0.02–0.04 at silhouettes, σ_fit ≈ 0.6–0.9 px, off by
/// 1.7–2.2 px ≈ 2 mm) that it does not at σ 2. At 0.03 periods (0.38 px on the booth's
/// 12.8 px pitch, ≈ 0.5 mm; a 2 mm error would be a 4σ event) the face at σ 5 DN keeps 2
/// pixels beyond 2 mm instead of 27 (coverage 96.10 → 95.71 %), at σ 2 DN 97.97 → 97.89 %
/// with none; 0.04 periods keeps 3 at σ 5 DN (`tests/tests/phase_shift_accuracy.rs`).
const MAX_FIT_SIGMA_PERIODS: f32 = 0.03;

/// Rows per parallel work item.
const BAND_ROWS: usize = 16;

/// One frequency of one axis, as the decoder needs it.
#[derive(Debug, Clone)]
struct Level {
    /// Index into the axis's `periods_across`.
    frequency: usize,
    /// Index of the frame of step 0 in the capture.
    first_frame: usize,
    /// Grating pitch in projector px.
    pitch_px: f64,
    /// `sin δ_k` per step.
    sin: Vec<f32>,
    /// `cos δ_k` per step.
    cos: Vec<f32>,
    /// Phase offset of the pattern in turns, removed from the wrapped phase.
    offset_turns: f32,
    /// `periods_across` over that of the next coarser level (unused for the coarsest).
    ratio_to_coarser: f32,
}

/// One coded axis: its levels ordered coarse → fine.
#[derive(Debug, Clone)]
struct AxisPlan {
    axis: Axis,
    /// Extent of the axis on the projector (px).
    extent_px: f64,
    levels: Vec<Level>,
}

impl AxisPlan {
    fn suffix(&self) -> usize {
        match self.axis {
            Axis::Columns => 0,
            Axis::Rows => 1,
        }
    }
}

/// Builds the decoding plan of every axis (levels coarse → fine).
fn plan(pattern: &PatternDescription, ps: &PhaseShiftPattern) -> Vec<AxisPlan> {
    let offset_turns = (ps.phase_offset_rad / std::f64::consts::TAU) as f32;
    ps.axes
        .iter()
        .zip(ps.axis_first_frames())
        .map(|(a, axis_first)| {
            let extent_px = a.extent_px(pattern.projector);
            let order = a.coarse_to_fine();
            let levels = order
                .iter()
                .enumerate()
                .map(|(i, &frequency)| {
                    let periods_across = a.periods_across[frequency];
                    let shifts: Vec<f64> = (0..a.steps)
                        .map(|k| ps.step_shift_rad(k, a.steps))
                        .collect();
                    Level {
                        frequency,
                        first_frame: axis_first + frequency * a.steps as usize,
                        pitch_px: extent_px / periods_across,
                        sin: shifts.iter().map(|d| d.sin() as f32).collect(),
                        cos: shifts.iter().map(|d| d.cos() as f32).collect(),
                        offset_turns,
                        ratio_to_coarser: match i.checked_sub(1) {
                            Some(coarser) => {
                                (periods_across / a.periods_across[order[coarser]]) as f32
                            }
                            None => 1.0,
                        },
                    }
                })
                .collect();
            AxisPlan {
                axis: a.axis,
                extent_px,
                levels,
            }
        })
        .collect()
}

/// One frequency level's wrapped phase and modulation, computed from its own frames before
/// the rest of the capture is in ([`early_level`]); [`decode_with_early`] uses it instead of
/// computing it again (the result is the same, bit for bit).
#[derive(Debug, Clone)]
pub struct EarlyLevel {
    /// The level's first frame (capture order): which level it is.
    first_frame: usize,
    /// Frame size.
    size: (u32, u32),
    /// Wrapped phase (rad), as stage 1 computes it.
    wrapped: Vec<f32>,
    /// The level's modulation.
    modulation: Vec<f32>,
}

/// The frame ranges (capture order) of the levels whose stage-1 work can be done as soon as
/// their frames are in, ordered by their last frame: every level but the one captured last
/// (what is left to do after the last frame anyway).
pub fn early_groups(pattern: &PatternDescription, ps: &PhaseShiftPattern) -> Vec<Range<usize>> {
    let mut groups: Vec<Range<usize>> = plan(pattern, ps)
        .iter()
        .flat_map(|a| {
            a.levels
                .iter()
                .map(|l| l.first_frame..l.first_frame + l.sin.len())
        })
        .collect();
    groups.sort_by_key(|g| g.end);
    groups.pop();
    groups
}

/// Stage 1 of the level whose frames are `frames` (capture order `group`, one of
/// [`early_groups`]): its wrapped phase and modulation.
pub fn early_level(
    pattern: &PatternDescription,
    ps: &PhaseShiftPattern,
    group: Range<usize>,
    frames: &[GrayF32],
) -> Result<EarlyLevel, DecodeError> {
    pattern.validate()?;
    check_frames(group.len(), "phase-shift", frames)?;
    let axes = plan(pattern, ps);
    let Some(level) = axes
        .iter()
        .flat_map(|a| a.levels.iter())
        .find(|l| l.first_frame == group.start && l.sin.len() == group.len())
    else {
        return Err(DecodeError::InvalidOption {
            option: "early group",
            reason: format!("frames {group:?} are not one frequency level of the pattern"),
        });
    };
    let size = frames[0].dimensions();
    let (w, n) = (size.0 as usize, size.0 as usize * size.1 as usize);
    let raw: Vec<&[f32]> = frames.iter().map(|f| f.as_raw().as_slice()).collect();
    let mut wrapped = vec![0.0f32; n];
    let mut modulation = vec![0.0f32; n];
    let mut planes: Vec<&mut [f32]> = vec![modulation.as_mut_slice(), wrapped.as_mut_slice()];
    for_each_band(&mut planes, w, |first_row, band| {
        let (modulation_band, wrapped_band) = band.split_at_mut(1);
        let rows = modulation_band[0].len() / w;
        let mut s = vec![0.0f32; w];
        let mut c = vec![0.0f32; w];
        for row in 0..rows {
            let local = row * w..(row + 1) * w;
            let modulation_row = &mut modulation_band[0][local.clone()];
            modulation_row.fill(f32::INFINITY);
            wrapped_phase_row(
                level,
                &raw,
                (first_row + row) * w,
                &mut s,
                &mut c,
                &mut wrapped_band[0][local],
                modulation_row,
            );
        }
        0
    });
    Ok(EarlyLevel {
        first_frame: group.start,
        size,
        wrapped,
        modulation,
    })
}

/// Decodes the frames of a phase-shift pattern (capture order as [`crate::slides`] gives).
pub fn decode(
    pattern: &PatternDescription,
    ps: &PhaseShiftPattern,
    frames: &[GrayF32],
    options: &DecodeOptions,
    observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    decode_with_early(pattern, ps, frames, Vec::new(), options, observer)
}

/// [`decode`], with the levels of `early` ([`early_level`], from these same frames) taken as
/// they are instead of computed again.
pub fn decode_with_early(
    pattern: &PatternDescription,
    ps: &PhaseShiftPattern,
    frames: &[GrayF32],
    early: Vec<EarlyLevel>,
    options: &DecodeOptions,
    observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    pattern.validate()?;
    check_frames(ps.frame_count(), "phase-shift", frames)?;
    let max_disagreement = options.max_unwrap_disagreement;
    if !(max_disagreement > 0.0 && max_disagreement <= 0.5) {
        return Err(DecodeError::InvalidOption {
            option: "max_unwrap_disagreement",
            reason: format!("{max_disagreement} must be in (0, 0.5] fine periods"),
        });
    }
    let min_modulation = options.min_modulation;
    if min_modulation.is_nan() {
        return Err(DecodeError::InvalidOption {
            option: "min_modulation",
            reason: "NaN".into(),
        });
    }
    let (width, height) = frames[0].dimensions();
    let (w, n) = (width as usize, width as usize * height as usize);
    let raw: Vec<&[f32]> = frames.iter().map(|f| f.as_raw().as_slice()).collect();
    let axes = plan(pattern, ps);
    let level_count: usize = axes.iter().map(|a| a.levels.len()).sum();

    // Stage 1: wrapped phase of every level, the weakest modulation, the texture. Levels
    // computed early come with their wrapped phase and modulation.
    let levels: Vec<&Level> = axes.iter().flat_map(|a| a.levels.iter()).collect();
    let mut wrapped: Vec<Vec<f32>> = Vec::with_capacity(level_count);
    let mut early_modulation: Vec<Option<Vec<f32>>> = Vec::with_capacity(level_count);
    let mut early = early;
    for level in &levels {
        match early
            .iter()
            .position(|e| e.first_frame == level.first_frame)
        {
            Some(at) => {
                let part = early.swap_remove(at);
                if part.size != (width, height) || part.wrapped.len() != n {
                    return Err(DecodeError::InvalidOption {
                        option: "early level",
                        reason: format!(
                            "computed from {}x{} frames, the capture is {width}x{height}",
                            part.size.0, part.size.1
                        ),
                    });
                }
                wrapped.push(part.wrapped);
                early_modulation.push(Some(part.modulation));
            }
            None => {
                wrapped.push(vec![0.0f32; n]);
                early_modulation.push(None);
            }
        }
    }
    if let Some(part) = early.first() {
        return Err(DecodeError::InvalidOption {
            option: "early level",
            reason: format!("frame {} starts no level of the pattern", part.first_frame),
        });
    }
    let mut min_mod = vec![0.0f32; n];
    let mut texture = if ps.white_frame {
        Vec::new()
    } else {
        vec![0.0f32; n]
    };
    {
        let early_modulation = &early_modulation;
        let mut planes: Vec<&mut [f32]> = vec![min_mod.as_mut_slice()];
        planes.extend(wrapped.iter_mut().map(|p| p.as_mut_slice()));
        if !ps.white_frame {
            planes.push(texture.as_mut_slice());
        }
        let texture_scale = 1.0 / raw.len() as f32;
        for_each_band(&mut planes, w, |first_row, band| {
            let (min_band, rest) = band.split_at_mut(1);
            let (wrapped_band, texture_band) = rest.split_at_mut(level_count);
            let rows = min_band[0].len() / w;
            let mut s = vec![0.0f32; w];
            let mut c = vec![0.0f32; w];
            for row in 0..rows {
                let local = row * w..(row + 1) * w;
                let start = (first_row + row) * w;
                let min_row = &mut min_band[0][local.clone()];
                min_row.fill(f32::INFINITY);
                for ((level, plane), early) in levels
                    .iter()
                    .zip(wrapped_band.iter_mut())
                    .zip(early_modulation)
                {
                    match early {
                        Some(modulation) => {
                            for (m, &modulation) in
                                min_row.iter_mut().zip(&modulation[start..start + w])
                            {
                                *m = weaker_modulation(*m, modulation);
                            }
                        }
                        None => wrapped_phase_row(
                            level,
                            &raw[level.first_frame..],
                            start,
                            &mut s,
                            &mut c,
                            &mut plane[local.clone()],
                            min_row,
                        ),
                    }
                }
                if let Some(texture_plane) = texture_band.first_mut() {
                    let out = &mut texture_plane[local];
                    out.fill(0.0);
                    for frame in &raw {
                        for (o, &v) in out.iter_mut().zip(&frame[start..start + w]) {
                            *o += v;
                        }
                    }
                    for o in out.iter_mut() {
                        *o *= texture_scale;
                    }
                }
            }
            0
        });
    }
    // Every level but the finest only has to pick the next level's period: average its phase
    // over a small window (modulation-weighted phasors) so that dim pixels unwrap safely.
    if options.smooth_coarse_levels {
        let weight: Vec<f32> = min_mod
            .iter()
            .map(|&m| if m >= min_modulation { m } else { 0.0 })
            .collect();
        let mut first = 0;
        for axis in &axes {
            let count = axis.levels.len();
            // From the raw planes: each level is corrected along its finer level's raw ramp.
            let smoothed: Vec<Vec<f32>> = (first..first + count.saturating_sub(1))
                .zip(&axis.levels[1..])
                .map(|(i, finer)| {
                    smooth_level(
                        &wrapped[i],
                        &wrapped[i + 1],
                        &weight,
                        finer.ratio_to_coarser,
                        w,
                        SMOOTHING_RADIUS,
                    )
                })
                .collect();
            for (i, plane) in smoothed.into_iter().enumerate() {
                wrapped[first + i] = plane;
            }
            first += count;
        }
    }
    observer.stage_done("wrapped_phase");

    // Stage 2: temporal unwrapping, consistency, coordinates and mask. With the fine-level
    // plane fit, the floor applies to the fit window's RMS modulation (its precision), see
    // FIT_FLOOR_FACTOR.
    let (floor_modulation, floor) = if options.smooth_fine_level {
        (
            spatial::window_rms(&min_mod, w, spatial::FIT_RADIUS),
            FIT_FLOOR_FACTOR * min_modulation,
        )
    } else {
        (min_mod.clone(), min_modulation)
    };
    let mut mask = vec![0.0f32; n];
    let mut unwrapped: Vec<Vec<f32>> = axes.iter().map(|_| vec![0.0f32; n]).collect();
    let mut disagreement: Vec<Vec<f32>> = axes.iter().map(|_| vec![0.0f32; n]).collect();
    let mut coords: Vec<Vec<f32>> = axes.iter().map(|_| vec![0.0f32; n]).collect();
    let valid = {
        let axis_count = axes.len();
        let mut planes: Vec<&mut [f32]> = vec![mask.as_mut_slice()];
        planes.extend(unwrapped.iter_mut().map(|p| p.as_mut_slice()));
        planes.extend(disagreement.iter_mut().map(|p| p.as_mut_slice()));
        planes.extend(coords.iter_mut().map(|p| p.as_mut_slice()));
        let (wrapped, floor_modulation, axes) = (&wrapped, &floor_modulation, &axes);
        for_each_band(&mut planes, w, |first_row, band| {
            let (mask_band, rest) = band.split_at_mut(1);
            let (unwrapped_band, rest) = rest.split_at_mut(axis_count);
            let (disagreement_band, coord_band) = rest.split_at_mut(axis_count);
            let rows = mask_band[0].len() / w;
            let mut turns = vec![0.0f32; w];
            let mut worst = vec![0.0f32; w];
            let mut valid = 0usize;
            for row in 0..rows {
                let local = row * w..(row + 1) * w;
                let global = (first_row + row) * w..(first_row + row + 1) * w;
                let mask_row = &mut mask_band[0][local.clone()];
                // Start from the modulation test; each axis may clear a pixel.
                for (m, &modulation) in mask_row.iter_mut().zip(&floor_modulation[global.clone()]) {
                    *m = if modulation >= floor { 1.0 } else { 0.0 };
                }
                let mut level_index = 0;
                for (ai, axis) in axes.iter().enumerate() {
                    let axis_planes = &wrapped[level_index..level_index + axis.levels.len()];
                    level_index += axis.levels.len();
                    unwrap_row(axis, axis_planes, global.clone(), &mut turns, &mut worst);
                    let (Some(coarsest), Some(finest)) = (axis.levels.first(), axis.levels.last())
                    else {
                        continue;
                    };
                    // The coarsest phase is absolute but wraps at its pitch: a pixel near
                    // coordinate 0 whose cue phase came out just below a full turn lands one
                    // cue pitch too far. No projector coordinate exceeds extent − 0.5 ≤
                    // cue pitch − 0.5, so such coordinates move back by one cue pitch.
                    let cue_pitch = coarsest.pitch_px as f32;
                    let pitch = finest.pitch_px as f32;
                    let last = (axis.extent_px - 0.5) as f32;
                    for (((((t, &d), coord), unwrapped), disagreement), m) in turns
                        .iter()
                        .zip(&worst)
                        .zip(&mut coord_band[ai][local.clone()])
                        .zip(&mut unwrapped_band[ai][local.clone()])
                        .zip(&mut disagreement_band[ai][local.clone()])
                        .zip(mask_row.iter_mut())
                    {
                        let mut c = t * pitch;
                        if c >= cue_pitch - 0.5 {
                            c -= cue_pitch;
                        }
                        *coord = c;
                        *unwrapped = c * (std::f32::consts::TAU / pitch);
                        *disagreement = d;
                        let good = d <= max_disagreement && c >= -0.5 && c <= last;
                        *m = if good { *m } else { 0.0 };
                    }
                }
                for plane in coord_band.iter_mut() {
                    for (coord, &m) in plane[local.clone()].iter_mut().zip(mask_row.iter()) {
                        *coord = if m > 0.0 { *coord } else { f32::NAN };
                    }
                }
                valid += mask_row.iter().filter(|&&m| m > 0.0).count();
            }
            valid
        })
    };
    observer.stage_done("temporal_unwrap");

    // Stage 3: spatial checks, the fine-level plane fit and the blended-fringe test.
    let mut valid = valid;
    if options.mask_discontinuities {
        let mut planes: Vec<(&mut [f32], f32)> = coords
            .iter_mut()
            .zip(&axes)
            .map(|(c, a)| (c.as_mut_slice(), finest_pitch(a)))
            .collect();
        valid -= spatial::spatial_mask(
            &mut planes,
            &mut mask,
            &min_mod,
            EDGE_MODULATION_FACTOR * min_modulation,
            w,
        );
    }
    if options.smooth_fine_level {
        let weight: Vec<f32> = min_mod.par_iter().map(|&m| m * m).collect();
        for (c, a) in coords.iter_mut().zip(&axes) {
            let pitch = finest_pitch(a);
            let fit = spatial::fit_plane(c, &weight, pitch, w, spatial::FIT_RADIUS);
            let kappa2 = spatial::noise_scale(c, &fit, &weight);
            // The largest variance factor kept: σ_fit² = κ² · variance ≤ (bound · pitch)².
            // Without noise (κ² = 0) nothing is masked.
            let max_variance = (MAX_FIT_SIGMA_PERIODS * pitch).powi(2) / kappa2;
            for (m, &v) in mask.iter_mut().zip(&fit.variance) {
                if *m > 0.0 && v > max_variance {
                    *m = 0.0;
                    valid -= 1;
                }
            }
            *c = fit.coords;
        }
        for c in &mut coords {
            for (c, &m) in c.iter_mut().zip(&mask) {
                *c = if m > 0.0 { *c } else { f32::NAN };
            }
        }
    }
    // Last, so that the pixels it removes do not make their neighbours edge pixels for the
    // spatial checks or shrink their fit windows.
    if options.mask_discontinuities {
        valid -= contrast::mask_blended_fringes(&axes, &raw, &mut mask, &mut coords);
    }
    observer.stage_done("spatial");

    if valid == 0 {
        let best = min_mod
            .iter()
            .copied()
            .filter(|m| m.is_finite())
            .fold(f32::NEG_INFINITY, f32::max);
        let strong = min_mod.iter().filter(|&&m| m >= min_modulation).count();
        let reason = if best.is_finite() {
            format!(
                "no pixel is decoded: largest modulation {best:.4} (min_modulation \
                 {min_modulation}), {strong} pixels failed temporal unwrapping"
            )
        } else {
            "no finite samples in the frames".to_owned()
        };
        return Err(DecodeError::NoFringeSignal(reason));
    }

    let image = |data: Vec<f32>| GrayF32::from_raw(width, height, data);
    let mut projector_x = None;
    let mut projector_y = None;
    let mut intermediates = Vec::with_capacity(level_count + 2 * axes.len());
    let mut wrapped_planes = wrapped.into_iter();
    for (((axis, unwrapped), disagreement), coords) in
        axes.iter().zip(unwrapped).zip(disagreement).zip(coords)
    {
        let names = &INTERMEDIATE_NAMES[axis.suffix()];
        for (level, phase) in axis.levels.iter().zip(wrapped_planes.by_ref()) {
            if let Some(img) = image(phase) {
                intermediates.push(Intermediate {
                    name: names.wrapped[level.frequency],
                    kind: IntermediateKind::Phase,
                    image: img,
                });
            }
        }
        if let Some(img) = image(unwrapped) {
            intermediates.push(Intermediate {
                name: names.unwrapped,
                kind: IntermediateKind::Phase,
                image: img,
            });
        }
        if let Some(img) = image(disagreement) {
            intermediates.push(Intermediate {
                name: names.disagreement,
                kind: IntermediateKind::Scalar,
                image: img,
            });
        }
        match axis.axis {
            Axis::Columns => projector_x = image(coords),
            Axis::Rows => projector_y = image(coords),
        }
    }
    let texture = if ps.white_frame {
        Some(frames[0].clone())
    } else {
        image(texture)
    };
    // Every buffer has exactly width × height samples, so `from_raw` cannot fail here.
    let (Some(modulation), Some(mask), Some(texture)) = (image(min_mod), image(mask), texture)
    else {
        return Err(DecodeError::NoFringeSignal(
            "internal buffer size mismatch".into(),
        ));
    };
    observer.stage_done("outputs");

    Ok(Decoded {
        projector_x,
        projector_y,
        modulation,
        mask,
        texture,
        intermediates,
        report: DecodeReport {
            codec: "phase-shift".to_owned(),
            valid_fraction: valid as f64 / n as f64,
            ..DecodeReport::default()
        },
    })
}

/// The finest level's pitch of an axis (projector px).
fn finest_pitch(axis: &AxisPlan) -> f32 {
    axis.levels
        .last()
        .map_or(f32::INFINITY, |l| l.pitch_px as f32)
}

/// Number of unwrap failures of a decode made with `min_modulation`: pixels whose (weakest)
/// modulation passes but that are masked, because their frequency levels disagree, they
/// decode off the projector or fail the spatial checks.
pub fn unwrap_failure_count(decoded: &Decoded, min_modulation: f32) -> usize {
    decoded
        .modulation
        .as_raw()
        .iter()
        .zip(decoded.mask.as_raw())
        .filter(|&(&m, &k)| m >= min_modulation && k == 0.0)
        .count()
}

/// Static names of one axis's intermediates (names are `&'static str`).
struct AxisNames {
    wrapped: [&'static str; crate::pattern::MAX_PHASE_SHIFT_FREQUENCIES],
    unwrapped: &'static str,
    disagreement: &'static str,
}

/// Intermediate names for columns (0) and rows (1).
const INTERMEDIATE_NAMES: [AxisNames; 2] = [
    AxisNames {
        wrapped: [
            "wrapped_phase_columns_0",
            "wrapped_phase_columns_1",
            "wrapped_phase_columns_2",
            "wrapped_phase_columns_3",
            "wrapped_phase_columns_4",
            "wrapped_phase_columns_5",
            "wrapped_phase_columns_6",
            "wrapped_phase_columns_7",
        ],
        unwrapped: "unwrapped_phase_columns",
        disagreement: "unwrap_disagreement_columns",
    },
    AxisNames {
        wrapped: [
            "wrapped_phase_rows_0",
            "wrapped_phase_rows_1",
            "wrapped_phase_rows_2",
            "wrapped_phase_rows_3",
            "wrapped_phase_rows_4",
            "wrapped_phase_rows_5",
            "wrapped_phase_rows_6",
            "wrapped_phase_rows_7",
        ],
        unwrapped: "unwrapped_phase_rows",
        disagreement: "unwrap_disagreement_rows",
    },
];

/// `current` lowered to `modulation` where that is weaker; NaN sticks (so the weakest over
/// several levels does not depend on their order).
#[inline]
fn weaker_modulation(current: f32, modulation: f32) -> f32 {
    if (modulation < current) | modulation.is_nan() {
        modulation
    } else {
        current
    }
}

/// Wrapped phase (rad, `[0, 2π)`, offset removed) of one level over one row; lowers
/// `min_modulation` to this level's modulation where it is weaker (NaN sticks). `frames`
/// start with the level's first frame; `s` and `c` are scratch rows.
fn wrapped_phase_row(
    level: &Level,
    frames: &[&[f32]],
    start: usize,
    s: &mut [f32],
    c: &mut [f32],
    wrapped: &mut [f32],
    min_modulation: &mut [f32],
) {
    let w = s.len();
    s.fill(0.0);
    c.fill(0.0);
    for (k, (&sin, &cos)) in level.sin.iter().zip(&level.cos).enumerate() {
        let row = &frames[k][start..start + w];
        for ((s, c), &v) in s.iter_mut().zip(c.iter_mut()).zip(row) {
            *s += v * sin;
            *c += v * cos;
        }
    }
    let scale = 2.0 / level.sin.len() as f32;
    let offset = level.offset_turns;
    for (((t, m), &s), &c) in wrapped
        .iter_mut()
        .zip(min_modulation.iter_mut())
        .zip(&*s)
        .zip(&*c)
    {
        let modulation = scale * (s * s + c * c).sqrt();
        *m = weaker_modulation(*m, modulation);
        *t = wrap_turns(atan2_turns(-s, c) - offset) * std::f32::consts::TAU;
    }
}

/// Temporally unwraps one row of one axis: `planes` are the axis's wrapped phases (rad),
/// coarse → fine, `range` the row's samples in them. Leaves the finest level's unwrapped phase
/// in `turns` and the largest |disagreement| over levels (fine periods, NaN if undefined) in
/// `worst`.
fn unwrap_row(
    axis: &AxisPlan,
    planes: &[Vec<f32>],
    range: std::ops::Range<usize>,
    turns: &mut [f32],
    worst: &mut [f32],
) {
    const INV_TAU: f32 = 1.0 / std::f32::consts::TAU;
    worst.fill(0.0);
    let mut levels = axis.levels.iter().zip(planes);
    let Some((_, coarsest)) = levels.next() else {
        turns.fill(f32::NAN);
        return;
    };
    for (t, &phase) in turns.iter_mut().zip(&coarsest[range.clone()]) {
        *t = phase * INV_TAU;
    }
    for (level, plane) in levels {
        let ratio = level.ratio_to_coarser;
        for ((t, wst), &phase) in turns
            .iter_mut()
            .zip(worst.iter_mut())
            .zip(&plane[range.clone()])
        {
            let fine = phase * INV_TAU;
            let predicted = *t * ratio;
            let unwrapped = fine + round_nearest(predicted - fine);
            let d = (predicted - unwrapped).abs();
            *wst = if (d > *wst) | d.is_nan() { d } else { *wst };
            *t = unwrapped;
        }
    }
}

/// Splits each plane (all `w × h`) into bands of [`BAND_ROWS`] rows and runs `f(first_row,
/// band_planes)` on the bands in parallel; returns the sum of the counts `f` returns.
fn for_each_band<F>(planes: &mut [&mut [f32]], w: usize, f: F) -> usize
where
    F: Fn(usize, &mut [&mut [f32]]) -> usize + Sync,
{
    let band_len = w * BAND_ROWS;
    let Some(len) = planes.first().map(|p| p.len()) else {
        return 0;
    };
    let band_count = len.div_ceil(band_len.max(1));
    let mut bands: Vec<Vec<&mut [f32]>> = (0..band_count)
        .map(|_| Vec::with_capacity(planes.len()))
        .collect();
    for plane in planes.iter_mut() {
        for (b, chunk) in plane.chunks_mut(band_len.max(1)).enumerate() {
            bands[b].push(chunk);
        }
    }
    bands
        .into_par_iter()
        .enumerate()
        .map(|(b, mut band)| f(b * BAND_ROWS, &mut band))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        Codec, PhaseShiftAxis, PhaseStepSign, ProjectorSize, SlideQuantization, decode, slides,
    };

    fn pattern(width: u32, height: u32, ps: PhaseShiftPattern) -> PatternDescription {
        PatternDescription::new(ProjectorSize { width, height }, Codec::PhaseShift(ps))
    }

    /// The camera sees the slides exactly (identity camera), scaled to `bias + gain · slide`.
    fn identity_frames(p: &PatternDescription, bias: f32, gain: f32) -> Vec<GrayF32> {
        slides(p)
            .into_iter()
            .map(|s| {
                let mut img = s.image;
                img.pixels_mut().for_each(|v| v[0] = bias + gain * v[0]);
                img
            })
            .collect()
    }

    fn options() -> DecodeOptions {
        DecodeOptions {
            min_modulation: 0.05,
            ..DecodeOptions::default()
        }
    }

    /// Largest |decoded − expected| (projector px) over the image; panics on masked pixels.
    fn max_error(coords: &GrayF32, mask: &GrayF32, expected: impl Fn(u32, u32) -> f64) -> f64 {
        let mut worst = 0.0f64;
        for (x, y, v) in coords.enumerate_pixels() {
            assert_eq!(mask.get_pixel(x, y)[0], 1.0, "pixel ({x}, {y}) masked");
            worst = worst.max((f64::from(v[0]) - expected(x, y)).abs());
        }
        worst
    }

    #[derive(Default)]
    struct Stages(Vec<&'static str>);
    impl StageObserver for Stages {
        fn stage_done(&mut self, stage: &'static str) {
            self.0.push(stage);
        }
    }

    #[test]
    fn three_step_two_frequencies_recover_columns_exactly() {
        // SLStudio's 2x3 on its 1824-column projector (pitch 114 px), camera = projector.
        let p = pattern(
            1824,
            24,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])]),
        );
        let frames = identity_frames(&p, 0.1, 0.6);
        let mut stages = Stages::default();
        let d = decode(&p, &frames, &options(), &mut stages).unwrap();
        let px = d.projector_x.as_ref().unwrap();
        assert!(d.projector_y.is_none());
        // Tolerance 1e-3 projector px, noise-free f32 input.
        let err = max_error(px, &d.mask, |x, _| f64::from(x));
        assert!(err < 1e-3, "max error {err} px");
        // Modulation is the fringe amplitude: gain × 0.5 (normalised grey levels).
        assert!(d.modulation.pixels().all(|m| (m[0] - 0.3).abs() < 1e-5));
        // Texture is the mean of the frames: bias + gain × 0.5.
        assert!(d.texture.pixels().all(|t| (t[0] - 0.4).abs() < 1e-5));
        assert_eq!(d.report.codec, "phase-shift");
        assert_eq!(d.report.valid_fraction, 1.0);
        assert_eq!(unwrap_failure_count(&d, 0.05), 0);
        assert_eq!(
            stages.0,
            ["wrapped_phase", "temporal_unwrap", "spatial", "outputs"]
        );
        let names: Vec<&str> = d.intermediates.iter().map(|i| i.name).collect();
        assert_eq!(
            names,
            [
                "wrapped_phase_columns_1",
                "wrapped_phase_columns_0",
                "unwrapped_phase_columns",
                "unwrap_disagreement_columns",
            ]
        );
        // Wrapped phase of the 16-period level is 2π x / 114 mod 2π (rad).
        let wrapped = &d.intermediates[1].image;
        for x in [0u32, 50, 113, 114, 1000, 1823] {
            let expected =
                (std::f64::consts::TAU * f64::from(x) / 114.0).rem_euclid(std::f64::consts::TAU);
            let got = f64::from(wrapped.get_pixel(x, 3)[0]);
            let diff = (got - expected).abs();
            assert!(
                diff.min(std::f64::consts::TAU - diff) < 1e-4,
                "x {x}: {got} vs {expected} rad"
            );
        }
    }

    #[test]
    fn three_levels_unwrap_across_every_period_in_any_capture_order() {
        // 1 → 5 → 40 periods across 1600 columns (pitch 40 px), captured fine first.
        let p = pattern(
            1600,
            16,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(
                Axis::Columns,
                3,
                &[40.0, 1.0, 5.0],
            )]),
        );
        let d = decode(&p, &identity_frames(&p, 0.0, 1.0), &options(), &mut ()).unwrap();
        let err = max_error(d.projector_x.as_ref().unwrap(), &d.mask, |x, _| {
            f64::from(x)
        });
        assert!(err < 1e-3, "max error {err} px");
    }

    #[test]
    fn early_levels_give_the_same_decode_bit_for_bit() {
        let ps = PhaseShiftPattern::new(vec![
            PhaseShiftAxis::new(Axis::Columns, 4, &[8.0, 1.0]),
            PhaseShiftAxis::new(Axis::Rows, 3, &[1.0, 6.0]),
        ]);
        let p = pattern(96, 64, ps.clone());
        // Uneven bias and gain, pseudo-random noise, a few NaN samples.
        let frames: Vec<GrayF32> = identity_frames(&p, 0.0, 1.0)
            .into_iter()
            .enumerate()
            .map(|(f, mut img)| {
                for (i, v) in img.pixels_mut().enumerate() {
                    let hash = (i as u32 ^ (f as u32).wrapping_mul(0x9E37_79B9))
                        .wrapping_mul(0x85EB_CA6B)
                        .rotate_left(13);
                    let noise = (hash % 1000) as f32 / 1000.0 - 0.5;
                    let gain = 0.2 + 0.6 * (i % 96) as f32 / 96.0;
                    v[0] = 0.1 + gain * v[0] + 0.01 * noise;
                    if i % 397 == 5 {
                        v[0] = f32::NAN;
                    }
                }
                img
            })
            .collect();
        let groups = crate::decode::early_groups(&p);
        // Every level but the one captured last: columns 8, 1 and rows 1 (frames 0..15).
        assert_eq!(groups, vec![0..4, 4..8, 8..11]);
        let opts = DecodeOptions::default();
        let whole = decode(&p, &frames, &opts, &mut ()).unwrap();
        let early: Vec<_> = groups
            .iter()
            .map(|g| crate::decode::decode_early(&p, g.clone(), &frames[g.clone()]).unwrap())
            .collect();
        let parts = crate::decode::decode_with_early(&p, &frames, early, &opts, &mut ()).unwrap();
        let bits = |img: &GrayF32| img.as_raw().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(whole.report.valid_fraction > 0.5);
        assert_eq!(whole.report, parts.report);
        for (a, b) in [
            (&whole.modulation, &parts.modulation),
            (&whole.mask, &parts.mask),
            (&whole.texture, &parts.texture),
            (
                whole.projector_x.as_ref().unwrap(),
                parts.projector_x.as_ref().unwrap(),
            ),
            (
                whole.projector_y.as_ref().unwrap(),
                parts.projector_y.as_ref().unwrap(),
            ),
        ] {
            assert_eq!(bits(a), bits(b));
        }
        assert_eq!(whole.intermediates.len(), parts.intermediates.len());
        for (a, b) in whole.intermediates.iter().zip(&parts.intermediates) {
            assert_eq!(a.name, b.name);
            assert_eq!(bits(&a.image), bits(&b.image), "{}", a.name);
        }
        // A group that is not a level, and an early level of other frames' size, are refused.
        assert!(crate::decode::decode_early(&p, 1..5, &frames[1..5]).is_err());
        let small = pattern(48, 32, ps);
        let small_frames = identity_frames(&small, 0.0, 1.0);
        let wrong_size = crate::decode::decode_early(&small, 0..4, &small_frames[0..4]).unwrap();
        assert!(
            crate::decode::decode_with_early(&p, &frames, vec![wrong_size], &opts, &mut ())
                .is_err()
        );
    }

    #[test]
    fn rows_both_axes_four_and_five_steps() {
        let ps = PhaseShiftPattern {
            white_frame: true,
            ..PhaseShiftPattern::new(vec![
                PhaseShiftAxis::new(Axis::Rows, 4, &[1.0, 12.0]),
                PhaseShiftAxis::new(Axis::Columns, 5, &[1.0, 8.0, 32.0]),
            ])
        };
        let p = pattern(640, 480, ps);
        let frames = identity_frames(&p, 0.05, 0.8);
        let d = decode(&p, &frames, &options(), &mut ()).unwrap();
        let ex = max_error(d.projector_x.as_ref().unwrap(), &d.mask, |x, _| {
            f64::from(x)
        });
        let ey = max_error(d.projector_y.as_ref().unwrap(), &d.mask, |_, y| {
            f64::from(y)
        });
        assert!(ex < 1e-3 && ey < 1e-3, "max error x {ex} px, y {ey} px");
        // With a white frame the texture is that frame.
        assert!(d.texture.pixels().all(|t| (t[0] - 0.85).abs() < 1e-6));
        assert!(
            d.intermediates
                .iter()
                .any(|i| i.name == "unwrapped_phase_rows")
        );
    }

    #[test]
    fn positive_steps_phase_offset_and_8_bit_slides() {
        let ps = PhaseShiftPattern {
            step_sign: PhaseStepSign::Positive,
            phase_offset_rad: 1.0,
            quantization: SlideQuantization::EightBit,
            ..PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])])
        };
        let p = pattern(1824, 16, ps);
        let d = decode(&p, &identity_frames(&p, 0.0, 1.0), &options(), &mut ()).unwrap();
        let err = max_error(d.projector_x.as_ref().unwrap(), &d.mask, |x, _| {
            f64::from(x)
        });
        // 8-bit slides: intensity error ≤ 1/510 gives a phase error of about 1/255 rad at
        // most, i.e. 114 / 2π / 255 ≈ 0.07 px; measured well below.
        assert!(err < 0.05, "max error {err} px");
    }

    #[test]
    fn wrong_sign_in_the_description_mirrors_the_coordinates() {
        // Slides made with positive steps, decoded as negative: the phase comes out negated,
        // so the decode must not agree with the truth (the sign convention matters).
        let truth = pattern(
            1824,
            16,
            PhaseShiftPattern {
                step_sign: PhaseStepSign::Positive,
                ..PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])])
            },
        );
        let assumed = pattern(
            1824,
            16,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])]),
        );
        let d = decode(
            &assumed,
            &identity_frames(&truth, 0.0, 1.0),
            &options(),
            &mut (),
        )
        .unwrap();
        let px = d.projector_x.unwrap();
        let v = px.get_pixel(300, 4)[0];
        assert!((v - (1824.0 - 300.0)).abs() < 1e-2, "got {v}");
    }

    #[test]
    fn blended_fringes_are_masked() {
        // The booth's levels (pitches 12.8, 128, 1280 px). In a 40×8 block each camera pixel
        // sees an even blend of projector columns x and x + 4 (0.31 fine periods apart): the
        // fine phasors partly cancel (contrast × cos(0.31 π) = 0.56) while the middle level's
        // hardly do (× 0.995), and the blend decodes 2 px off with every other test passed.
        let p = pattern(
            1280,
            16,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(
                Axis::Columns,
                4,
                &[100.0, 10.0, 1.0],
            )]),
        );
        let clean = identity_frames(&p, 0.1, 0.8);
        let mut frames = clean.clone();
        for (f, c) in frames.iter_mut().zip(&clean) {
            for y in 4..12 {
                for x in 400..440 {
                    let v = 0.5 * (c.get_pixel(x, y)[0] + c.get_pixel(x + 4, y)[0]);
                    f.put_pixel(x, y, image::Luma([v]));
                }
            }
        }
        let d = decode(&p, &frames, &options(), &mut ()).unwrap();
        let px = d.projector_x.as_ref().unwrap();
        for y in 0..16 {
            for x in 0..1280 {
                let m = d.mask.get_pixel(x, y)[0];
                if (4..12).contains(&y) && (400..440).contains(&x) {
                    assert_eq!(m, 0.0, "blended pixel ({x}, {y}) kept");
                    assert!(px.get_pixel(x, y)[0].is_nan());
                } else if !(398..442).contains(&x) {
                    assert_eq!(m, 1.0, "clean pixel ({x}, {y}) masked");
                }
            }
        }
        // Without the spatial checks the block decodes, about 2 px (half the spread) off.
        let unchecked = DecodeOptions {
            mask_discontinuities: false,
            ..options()
        };
        let d = decode(&p, &frames, &unchecked, &mut ()).unwrap();
        let px = d.projector_x.as_ref().unwrap();
        for y in 5..11 {
            for x in 402..438 {
                assert_eq!(d.mask.get_pixel(x, y)[0], 1.0);
                let error = f64::from(px.get_pixel(x, y)[0]) - f64::from(x);
                assert!((error - 2.0).abs() < 0.1, "({x}, {y}) off by {error} px");
            }
        }
    }

    #[test]
    fn low_modulation_and_inconsistent_levels_are_masked_and_counted() {
        let p = pattern(
            1824,
            16,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])]),
        );
        let mut frames = identity_frames(&p, 0.0, 1.0);
        // Rows 0..4: the fringe amplitude is 0.02 < 0.05.
        for f in &mut frames {
            for y in 0..4 {
                for x in 0..1824 {
                    let v = f.get_pixel(x, y)[0];
                    f.put_pixel(x, y, image::Luma([0.5 + (v - 0.5) * 0.04]));
                }
            }
        }
        // Rows 4..16, columns 600..700: the cue is shifted by 0.4 fine periods (45.6 px), so
        // the levels disagree by 0.4 periods > 0.25. The coarse level is averaged over a 5×5
        // window before it picks the fine period, so the two columns either side of the
        // block's edges see a mix and may go either way; the block's interior must be masked
        // and every pixel clear of it kept.
        let cue = slides(&pattern(
            1824,
            16,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])]),
        ));
        for k in 0..3 {
            for y in 4..16 {
                for x in 600..700u32 {
                    let shifted = (f64::from(x) + 0.4 * 114.0) as u32;
                    let v = cue[3 + k].image.get_pixel(shifted, y)[0];
                    frames[3 + k].put_pixel(x, y, image::Luma([v]));
                }
            }
        }
        let d = decode(&p, &frames, &options(), &mut ()).unwrap();
        let px = d.projector_x.as_ref().unwrap();
        for x in 0..1824 {
            for y in 0..4 {
                assert_eq!(d.mask.get_pixel(x, y)[0], 0.0);
                assert!(px.get_pixel(x, y)[0].is_nan());
                assert!((d.modulation.get_pixel(x, y)[0] - 0.02).abs() < 1e-5);
            }
            for y in 4..16 {
                let m = d.mask.get_pixel(x, y)[0];
                if (602..698).contains(&x) {
                    assert_eq!(m, 0.0, "x {x} y {y}");
                } else if !(598..702).contains(&x) {
                    assert_eq!(m, 1.0, "x {x} y {y}");
                }
            }
        }
        let failures = unwrap_failure_count(&d, 0.05);
        assert!((96 * 12..=104 * 12).contains(&failures), "{failures}");
        let valid = (4..16)
            .flat_map(|y| (0..1824).map(move |x| (x, y)))
            .filter(|&(x, y)| d.mask.get_pixel(x, y)[0] == 1.0)
            .count();
        let expected_valid = valid as f64 / (16.0 * 1824.0);
        assert!((d.report.valid_fraction - expected_valid).abs() < 1e-12);
        assert_eq!(failures, 12 * 1824 - valid);
        // A looser threshold accepts them (0.4 ≤ 0.45) — and then they decode one period off
        // or not, but they are no longer counted.
        let loose = DecodeOptions {
            max_unwrap_disagreement: 0.45,
            ..options()
        };
        let d = decode(&p, &frames, &loose, &mut ()).unwrap();
        assert_eq!(unwrap_failure_count(&d, 0.05), 0);
    }

    #[test]
    fn nan_pixels_are_masked_and_all_nan_is_no_signal() {
        let p = pattern(
            256,
            32,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[8.0, 1.0])]),
        );
        let mut frames = identity_frames(&p, 0.0, 1.0);
        frames[4].put_pixel(10, 10, image::Luma([f32::NAN]));
        let d = decode(&p, &frames, &options(), &mut ()).unwrap();
        assert_eq!(d.mask.get_pixel(10, 10)[0], 0.0);
        assert!(d.projector_x.as_ref().unwrap().get_pixel(10, 10)[0].is_nan());
        assert_eq!(d.mask.get_pixel(11, 10)[0], 1.0);
        assert_eq!(unwrap_failure_count(&d, 0.05), 0);

        for f in &mut frames {
            f.pixels_mut().for_each(|v| v[0] = f32::NAN);
        }
        assert!(matches!(
            decode(&p, &frames, &options(), &mut ()),
            Err(DecodeError::NoFringeSignal(_))
        ));
        // Flat frames: no fringe at all.
        for f in &mut frames {
            f.pixels_mut().for_each(|v| v[0] = 0.5);
        }
        assert!(matches!(
            decode(&p, &frames, &options(), &mut ()),
            Err(DecodeError::NoFringeSignal(_))
        ));
    }

    #[test]
    fn bad_frame_count_size_and_options_are_typed_errors() {
        let p = pattern(
            256,
            32,
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[8.0, 1.0])]),
        );
        let frames = identity_frames(&p, 0.0, 1.0);
        assert_eq!(
            decode(&p, &frames[..5], &options(), &mut ()).unwrap_err(),
            DecodeError::FrameCount {
                codec: "phase-shift",
                expected: 6,
                got: 5
            }
        );
        let Codec::PhaseShift(ps) = &p.codec else {
            unreachable!()
        };
        // The codec's own entry point checks too.
        assert!(matches!(
            super::decode(&p, ps, &[], &options(), &mut ()),
            Err(DecodeError::FrameCount { .. })
        ));
        let mut odd = frames.clone();
        odd[2] = GrayF32::new(255, 32);
        assert!(matches!(
            decode(&p, &odd, &options(), &mut ()),
            Err(DecodeError::SizeMismatch { index: 2, .. })
        ));
        let tiny: Vec<GrayF32> = (0..6).map(|_| GrayF32::new(8, 8)).collect();
        assert!(matches!(
            decode(&p, &tiny, &options(), &mut ()),
            Err(DecodeError::TooSmall { .. })
        ));
        let bad = DecodeOptions {
            max_unwrap_disagreement: 0.7,
            ..options()
        };
        assert!(matches!(
            decode(&p, &frames, &bad, &mut ()),
            Err(DecodeError::InvalidOption { .. })
        ));
        let mut invalid = p.clone();
        if let Codec::PhaseShift(ps) = &mut invalid.codec {
            ps.axes[0].steps = 2;
        }
        assert!(matches!(
            decode(&invalid, &frames, &options(), &mut ()),
            Err(DecodeError::Pattern(_))
        ));
    }
}
