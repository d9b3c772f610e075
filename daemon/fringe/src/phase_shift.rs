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
//! A pixel is decoded (mask 1) when every frequency of every axis has modulation of at least
//! [`DecodeOptions::min_modulation`], every level agrees with the one below to within
//! [`DecodeOptions::max_unwrap_disagreement`] fine periods, and the coordinate lies on the
//! projector. Pixels that have the modulation but fail the other two are *unwrap failures*:
//! masked, marked in the `unwrap_failures` intermediate and counted by [`unwrap_failure_count`].
//!
//! Intermediates (camera-sized, in this order): per axis (`columns`, `rows`) and frequency index
//! `f` (into `periods_across`) `modulation_<axis>_<f>` and `wrapped_phase_<axis>_<f>` (rad,
//! `[0, 2π)`, offset removed); per axis `unwrapped_phase_<axis>` (rad, finest level, before
//! masking) and `unwrap_disagreement_<axis>` (largest |disagreement| over levels, fine periods);
//! then `unwrap_failures` (labels: 1 = enough modulation but inconsistent levels or off the
//! projector).
//! [`Decoded::modulation`] (the smallest modulation over all frequencies and axes) and
//! [`Decoded::mask`] are not repeated there.
//!
//! Work is split into bands of rows run in parallel (rayon); everything is `f32`.

use crate::decode::check_frames;
use crate::{
    Axis, DecodeError, DecodeOptions, DecodeReport, Decoded, GrayF32, Intermediate,
    IntermediateKind, PatternDescription, PhaseShiftPattern, StageObserver,
};
use rayon::prelude::*;

/// Rows per parallel work item.
const BAND_ROWS: usize = 16;

/// One frequency of one axis, as the decoder needs it.
#[derive(Debug, Clone)]
struct Level {
    /// Index into the axis's `periods_across`.
    frequency: usize,
    /// Index of the frame of step 0 in the capture.
    first_frame: usize,
    /// Periods across the axis.
    periods_across: f64,
    /// Grating pitch in projector px.
    pitch_px: f64,
    /// `sin δ_k` per step.
    sin: Vec<f32>,
    /// `cos δ_k` per step.
    cos: Vec<f32>,
    /// Phase offset of the pattern in turns, removed from the wrapped phase.
    offset_turns: f32,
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
            let levels = a
                .coarse_to_fine()
                .into_iter()
                .map(|frequency| {
                    let periods_across = a.periods_across[frequency];
                    let shifts: Vec<f64> = (0..a.steps)
                        .map(|k| ps.step_shift_rad(k, a.steps))
                        .collect();
                    Level {
                        frequency,
                        first_frame: axis_first + frequency * a.steps as usize,
                        periods_across,
                        pitch_px: extent_px / periods_across,
                        sin: shifts.iter().map(|d| d.sin() as f32).collect(),
                        cos: shifts.iter().map(|d| d.cos() as f32).collect(),
                        offset_turns,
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

/// Decodes the frames of a phase-shift pattern (capture order as [`crate::slides`] gives).
pub fn decode(
    pattern: &PatternDescription,
    ps: &PhaseShiftPattern,
    frames: &[GrayF32],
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
    let (width, height) = frames[0].dimensions();
    let (w, h) = (width as usize, height as usize);
    let n = w * h;
    let raw: Vec<&[f32]> = frames.iter().map(|f| f.as_raw().as_slice()).collect();
    let axes = plan(pattern, ps);

    // Stage 1: wrapped phase (turns) and modulation of every level.
    let level_count: usize = axes.iter().map(|a| a.levels.len()).sum();
    let mut wrapped = vec![vec![0.0f32; n]; level_count];
    let mut modulation = vec![vec![0.0f32; n]; level_count];
    {
        let levels: Vec<&Level> = axes.iter().flat_map(|a| a.levels.iter()).collect();
        let mut planes: Vec<&mut [f32]> = wrapped
            .iter_mut()
            .chain(modulation.iter_mut())
            .map(|p| p.as_mut_slice())
            .collect();
        for_each_band(&mut planes, w, |first_row, band| {
            let (wrapped_band, modulation_band) = band.split_at_mut(level_count);
            let rows = wrapped_band.first().map_or(0, |p| p.len() / w);
            let mut s = vec![0.0f32; w];
            let mut c = vec![0.0f32; w];
            for row in 0..rows {
                let start = (first_row + row) * w;
                for (li, level) in levels.iter().enumerate() {
                    wrapped_phase_row(
                        level,
                        &raw,
                        start,
                        &mut s,
                        &mut c,
                        &mut wrapped_band[li][row * w..(row + 1) * w],
                        &mut modulation_band[li][row * w..(row + 1) * w],
                    );
                }
            }
            (0, 0)
        });
    }
    observer.stage_done("wrapped_phase");

    // Stage 2: temporal unwrapping, consistency, coordinates and mask.
    let min_modulation = options.min_modulation;
    let mut mask = vec![0.0f32; n];
    let mut failed = vec![0.0f32; n];
    let mut min_mod = vec![0.0f32; n];
    let mut unwrapped: Vec<Vec<f32>> = axes.iter().map(|_| vec![0.0f32; n]).collect();
    let mut disagreement: Vec<Vec<f32>> = axes.iter().map(|_| vec![0.0f32; n]).collect();
    let mut coords: Vec<Vec<f32>> = axes.iter().map(|_| vec![0.0f32; n]).collect();
    let (valid, unwrap_failures) = {
        let axis_count = axes.len();
        let mut planes: Vec<&mut [f32]> = vec![
            mask.as_mut_slice(),
            min_mod.as_mut_slice(),
            failed.as_mut_slice(),
        ];
        planes.extend(unwrapped.iter_mut().map(|p| p.as_mut_slice()));
        planes.extend(disagreement.iter_mut().map(|p| p.as_mut_slice()));
        planes.extend(coords.iter_mut().map(|p| p.as_mut_slice()));
        let wrapped = &wrapped;
        let modulation = &modulation;
        let axes = &axes;
        for_each_band(&mut planes, w, |first_row, band| {
            let (head, rest) = band.split_at_mut(3);
            let (unwrapped_band, rest) = rest.split_at_mut(axis_count);
            let (disagreement_band, coord_band) = rest.split_at_mut(axis_count);
            let (mask_band, rest) = head.split_at_mut(1);
            let (min_mod_band, failed_band) = rest.split_at_mut(1);
            let start = first_row * w;
            let mut valid = 0usize;
            let mut failures = 0usize;
            for i in 0..mask_band[0].len() {
                let p = start + i;
                let m = modulation
                    .iter()
                    .map(|plane| plane[p])
                    .fold(f32::INFINITY, f32::min);
                // `f32::min` ignores NaN: check the modulations themselves.
                let strong = modulation.iter().all(|plane| plane[p] >= min_modulation);
                min_mod_band[0][i] = if modulation.iter().any(|plane| plane[p].is_nan()) {
                    f32::NAN
                } else {
                    m
                };
                let mut consistent = true;
                let mut level_index = 0;
                for (ai, axis) in axes.iter().enumerate() {
                    let unwrap = unwrap_pixel(axis, &wrapped[level_index..], p);
                    level_index += axis.levels.len();
                    unwrapped_band[ai][i] = unwrap.turns * std::f32::consts::TAU;
                    disagreement_band[ai][i] = unwrap.disagreement;
                    coord_band[ai][i] = unwrap.coordinate;
                    let on_projector = unwrap.coordinate >= -0.5
                        && f64::from(unwrap.coordinate) <= axis.extent_px - 0.5;
                    consistent &= unwrap.disagreement <= max_disagreement && on_projector;
                }
                let ok = strong && consistent;
                let failure = strong && !consistent;
                mask_band[0][i] = if ok { 1.0 } else { 0.0 };
                failed_band[0][i] = if failure { 1.0 } else { 0.0 };
                valid += usize::from(ok);
                failures += usize::from(failure);
                if !ok {
                    for plane in coord_band.iter_mut() {
                        plane[i] = f32::NAN;
                    }
                }
            }
            (valid, failures)
        })
    };
    observer.stage_done("temporal_unwrap");

    if valid == 0 {
        let best = min_mod
            .iter()
            .copied()
            .filter(|m| m.is_finite())
            .fold(f32::NEG_INFINITY, f32::max);
        let reason = if best.is_finite() {
            format!(
                "no pixel is decoded: largest modulation {best:.4} (min_modulation \
                 {min_modulation}), {unwrap_failures} pixels failed temporal unwrapping"
            )
        } else {
            "no finite samples in the frames".to_owned()
        };
        return Err(DecodeError::NoFringeSignal(reason));
    }

    // Stage 3: texture.
    let texture = if ps.white_frame {
        frames[0].clone()
    } else {
        mean_image(&raw, w, h)
    };
    observer.stage_done("texture");

    let image = |data: Vec<f32>| GrayF32::from_raw(width, height, data);
    let mut projector_x = None;
    let mut projector_y = None;
    let mut intermediates = Vec::with_capacity(2 * level_count + 2 * axes.len());
    let mut wrapped_iter = wrapped.into_iter();
    let mut modulation_iter = modulation.into_iter();
    for (((axis, unwrapped), disagreement), coords) in
        axes.iter().zip(unwrapped).zip(disagreement).zip(coords)
    {
        let names = &INTERMEDIATE_NAMES[axis.suffix()];
        for level in &axis.levels {
            let (Some(m), Some(t)) = (modulation_iter.next(), wrapped_iter.next()) else {
                break;
            };
            if let Some(img) = image(m) {
                intermediates.push(Intermediate {
                    name: names.modulation[level.frequency],
                    kind: IntermediateKind::Scalar,
                    image: img,
                });
            }
            let phase: Vec<f32> = t.into_iter().map(|t| t * std::f32::consts::TAU).collect();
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
    if let Some(img) = image(failed) {
        intermediates.push(Intermediate {
            name: UNWRAP_FAILURES,
            kind: IntermediateKind::Labels,
            image: img,
        });
    }
    // The buffers have exactly width × height samples, so `from_raw` cannot fail here.
    let (Some(modulation), Some(mask)) = (image(min_mod), image(mask)) else {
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

/// Name of the intermediate marking unwrap failures.
pub const UNWRAP_FAILURES: &str = "unwrap_failures";

/// Number of unwrap failures of a phase-shift decode (pixels with enough modulation whose
/// frequency levels disagree or that decode off the projector); `None` for other codecs.
pub fn unwrap_failure_count(decoded: &Decoded) -> Option<usize> {
    decoded
        .intermediates
        .iter()
        .find(|i| i.name == UNWRAP_FAILURES)
        .map(|i| i.image.as_raw().iter().filter(|&&v| v > 0.5).count())
}

/// Static names of one axis's intermediates (names are `&'static str`).
struct AxisNames {
    modulation: [&'static str; crate::pattern::MAX_PHASE_SHIFT_FREQUENCIES],
    wrapped: [&'static str; crate::pattern::MAX_PHASE_SHIFT_FREQUENCIES],
    unwrapped: &'static str,
    disagreement: &'static str,
}

/// Intermediate names for columns (0) and rows (1).
const INTERMEDIATE_NAMES: [AxisNames; 2] = [
    AxisNames {
        modulation: [
            "modulation_columns_0",
            "modulation_columns_1",
            "modulation_columns_2",
            "modulation_columns_3",
            "modulation_columns_4",
            "modulation_columns_5",
            "modulation_columns_6",
            "modulation_columns_7",
        ],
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
        modulation: [
            "modulation_rows_0",
            "modulation_rows_1",
            "modulation_rows_2",
            "modulation_rows_3",
            "modulation_rows_4",
            "modulation_rows_5",
            "modulation_rows_6",
            "modulation_rows_7",
        ],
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

/// Wrapped phase (turns, `[0, 1)`, offset removed) and modulation of one level over one row.
/// `s` and `c` are scratch rows.
fn wrapped_phase_row(
    level: &Level,
    frames: &[&[f32]],
    start: usize,
    s: &mut [f32],
    c: &mut [f32],
    wrapped: &mut [f32],
    modulation: &mut [f32],
) {
    let w = s.len();
    s.fill(0.0);
    c.fill(0.0);
    for (k, (&sin, &cos)) in level.sin.iter().zip(&level.cos).enumerate() {
        let row = &frames[level.first_frame + k][start..start + w];
        for ((s, c), &v) in s.iter_mut().zip(c.iter_mut()).zip(row) {
            *s += v * sin;
            *c += v * cos;
        }
    }
    let scale = 2.0 / level.sin.len() as f32;
    let offset = level.offset_turns;
    for (((t, m), &s), &c) in wrapped
        .iter_mut()
        .zip(modulation.iter_mut())
        .zip(&*s)
        .zip(&*c)
    {
        *m = scale * (s * s + c * c).sqrt();
        *t = wrap_turns(atan2_turns(-s, c) - offset);
    }
}

/// Result of temporally unwrapping one pixel on one axis.
struct PixelUnwrap {
    /// Unwrapped phase of the finest level, in turns.
    turns: f32,
    /// Largest |disagreement| between consecutive levels, in fine periods (NaN if undefined).
    disagreement: f32,
    /// Projector coordinate (px).
    coordinate: f32,
}

/// Unwraps one pixel of one axis; `wrapped` starts at this axis's coarsest level.
fn unwrap_pixel(axis: &AxisPlan, wrapped: &[Vec<f32>], p: usize) -> PixelUnwrap {
    let mut levels = axis.levels.iter().zip(wrapped);
    let Some((coarsest, plane)) = levels.next() else {
        return PixelUnwrap {
            turns: f32::NAN,
            disagreement: f32::NAN,
            coordinate: f32::NAN,
        };
    };
    let mut turns = plane[p];
    let mut periods = coarsest.periods_across;
    let mut pitch = coarsest.pitch_px;
    let mut worst = 0.0f32;
    // The coarsest phase is absolute but wraps at its pitch: a pixel near coordinate 0 whose
    // cue phase came out just below a full turn would land one cue pitch too far. No projector
    // coordinate exceeds extent − 0.5 ≤ pitch − 0.5, so such values are moved back by one turn
    // once the finer levels have located the pixel precisely (see below).
    let cue_pitch = coarsest.pitch_px as f32;
    for (level, plane) in levels {
        let ratio = (level.periods_across / periods) as f32;
        let predicted = turns * ratio;
        let t = plane[p];
        let unwrapped = t + (predicted - t).round();
        worst = worst.max((predicted - unwrapped).abs());
        if (predicted - unwrapped).is_nan() {
            worst = f32::NAN;
        }
        turns = unwrapped;
        periods = level.periods_across;
        pitch = level.pitch_px;
    }
    let pitch = pitch as f32;
    let mut coordinate = turns * pitch;
    if coordinate >= cue_pitch - 0.5 {
        coordinate -= cue_pitch;
        turns = coordinate / pitch;
    }
    PixelUnwrap {
        turns,
        disagreement: worst,
        coordinate,
    }
}

/// Wraps a phase in turns into `[0, 1)`.
#[inline]
fn wrap_turns(t: f32) -> f32 {
    let r = t - t.floor();
    // `t - floor(t)` can round up to exactly 1.0 for tiny negative t.
    if r >= 1.0 { 0.0 } else { r }
}

/// `atan2(y, x)` in turns, in `[0, 1)`: a branch-light polynomial approximation (absolute error
/// below 1e-8 turns ≈ 6e-8 rad in exact arithmetic; `f32` rounding dominates), so that the
/// loop vectorises. NaN in → NaN out; `(0, 0)` gives 0.
#[inline]
fn atan2_turns(y: f32, x: f32) -> f32 {
    // Minimax-style fit of atan(a)/a as a polynomial in a² on a ∈ [0, 1] (fitted for rigd).
    const C: [f32; 8] = [
        0.999_999_3,
        -0.333_298_6,
        0.199_465_57,
        -0.139_085_73,
        0.096_420_39,
        -0.055_910_055,
        0.021_861_339,
        -0.004_054_113,
    ];
    let ax = x.abs();
    let ay = y.abs();
    let hi = ax.max(ay);
    let lo = ax.min(ay);
    let a = if hi > 0.0 { lo / hi } else { 0.0 };
    let s = a * a;
    let poly = C[0]
        + s * (C[1] + s * (C[2] + s * (C[3] + s * (C[4] + s * (C[5] + s * (C[6] + s * C[7]))))));
    let mut r = a * poly * (1.0 / std::f32::consts::TAU);
    if ay > ax {
        r = 0.25 - r;
    }
    if x < 0.0 {
        r = 0.5 - r;
    }
    if y < 0.0 {
        r = 1.0 - r;
    }
    if x.is_nan() || y.is_nan() {
        return f32::NAN;
    }
    if r >= 1.0 { 0.0 } else { r }
}

/// Mean of all frames, pixel by pixel.
fn mean_image(frames: &[&[f32]], w: usize, h: usize) -> GrayF32 {
    let mut out = vec![0.0f32; w * h];
    let scale = 1.0 / frames.len().max(1) as f32;
    out.par_chunks_mut(w * BAND_ROWS)
        .enumerate()
        .for_each(|(band, chunk)| {
            let start = band * w * BAND_ROWS;
            let end = start + chunk.len();
            for f in frames {
                for (o, &v) in chunk.iter_mut().zip(&f[start..end]) {
                    *o += v;
                }
            }
            for o in chunk.iter_mut() {
                *o *= scale;
            }
        });
    // `out` has w × h samples (the frames' size).
    GrayF32::from_raw(w as u32, h as u32, out).unwrap_or_default()
}

/// Splits each plane (all `w × h`) into bands of [`BAND_ROWS`] rows and runs `f(first_row,
/// band_planes)` on the bands in parallel; returns the sum of the `(usize, usize)` counts.
fn for_each_band<F>(planes: &mut [&mut [f32]], w: usize, f: F) -> (usize, usize)
where
    F: Fn(usize, &mut [&mut [f32]]) -> (usize, usize) + Sync,
{
    let band_len = w * BAND_ROWS;
    let Some(len) = planes.first().map(|p| p.len()) else {
        return (0, 0);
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
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
}
