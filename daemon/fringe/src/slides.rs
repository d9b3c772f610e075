//! Slide generation: the images the projector shows, in capture order, with their roles.
//!
//! [`slide_roles`] lists what each frame of a capture is without rendering anything (for
//! `slides.json` and for decoders); [`slides`] renders the projector images.

use crate::{
    Axis, Codec, GrayF32, MarkerMode, PatternDescription, PhaseShiftPattern, TextureSlide,
};
use serde::Serialize;
use std::f64::consts::TAU;

/// What a slide is for. Serialises as an object tagged by `"role"`, e.g.
/// `{"role": "phase-shift", "axis": "columns", "frequency": 0, ...}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "role", rename_all = "kebab-case")]
pub enum SlideRole {
    /// Seed codec: the texture frame's slide (black or white).
    Texture,
    /// Seed codec: the fringe slide with its marker band.
    Structure,
    /// Phase-shift codec: the optional full-white slide captured first (board detection,
    /// texture).
    White,
    /// Phase-shift codec: step `step` of frequency `frequency` (index into `periods_across`) on
    /// `axis`.
    PhaseShift {
        /// Coded axis.
        axis: Axis,
        /// Index into the axis's `periods_across`.
        frequency: usize,
        /// Number of periods across the axis at this frequency.
        periods_across: f64,
        /// Grating pitch along the axis, in projector pixels.
        pitch_px: f64,
        /// Step index k in 0..N.
        step: u32,
        /// Steps N of this frequency.
        steps: u32,
        /// Phase shift of this step, `s · 2π k / N`, in radians.
        shift_rad: f64,
    },
}

impl SlideRole {
    /// A one-line human description, e.g. `"columns, 16 periods (pitch 114 px), step 2/3"`.
    pub fn describe(&self) -> String {
        match self {
            SlideRole::Texture => "texture (projector black or white)".to_owned(),
            SlideRole::Structure => "fringe with marker band".to_owned(),
            SlideRole::White => "white".to_owned(),
            SlideRole::PhaseShift {
                axis,
                periods_across,
                pitch_px,
                step,
                steps,
                ..
            } => {
                let axis = match axis {
                    Axis::Columns => "columns",
                    Axis::Rows => "rows",
                };
                format!(
                    "{axis}, {periods_across} periods (pitch {pitch_px} px), step {}/{steps}",
                    step + 1
                )
            }
        }
    }
}

/// One slide: its role and the projector image (`[0, 1]`).
#[derive(Debug, Clone)]
pub struct Slide {
    /// What it is for.
    pub role: SlideRole,
    /// The projector image.
    pub image: GrayF32,
}

/// One entry of a `slides.json` listing: frame index, role and a description.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SlideInfo {
    /// Index of the frame in the capture (0-based, capture order).
    pub index: usize,
    /// The role, flattened into this object (`"role": "phase-shift", "axis": ...`).
    #[serde(flatten)]
    pub role: SlideRole,
    /// [`SlideRole::describe`].
    pub description: String,
}

/// The role of every frame of a capture, in capture order, without rendering the slides.
/// Its length is [`PatternDescription::frame_count`].
pub fn slide_roles(pattern: &PatternDescription) -> Vec<SlideRole> {
    match &pattern.codec {
        Codec::Seed(_) => vec![SlideRole::Texture, SlideRole::Structure],
        Codec::PhaseShift(ps) => {
            let mut roles = Vec::with_capacity(ps.frame_count());
            if ps.white_frame {
                roles.push(SlideRole::White);
            }
            for a in &ps.axes {
                let extent = a.extent_px(pattern.projector);
                for (frequency, &periods_across) in a.periods_across.iter().enumerate() {
                    for step in 0..a.steps {
                        roles.push(SlideRole::PhaseShift {
                            axis: a.axis,
                            frequency,
                            periods_across,
                            pitch_px: extent / periods_across,
                            step,
                            steps: a.steps,
                            shift_rad: ps.step_shift_rad(step, a.steps),
                        });
                    }
                }
            }
            roles
        }
    }
}

/// The `slides.json` listing of a pattern: one [`SlideInfo`] per frame.
pub fn slide_infos(pattern: &PatternDescription) -> Vec<SlideInfo> {
    slide_roles(pattern)
        .into_iter()
        .enumerate()
        .map(|(index, role)| SlideInfo {
            index,
            role,
            description: role.describe(),
        })
        .collect()
}

/// Renders every slide of a pattern in capture order.
pub fn slides(pattern: &PatternDescription) -> Vec<Slide> {
    let (w, h) = (pattern.projector.width, pattern.projector.height);
    let roles = slide_roles(pattern);
    match &pattern.codec {
        Codec::Seed(seed) => {
            let texture_level = match seed.texture_slide {
                TextureSlide::Black => 0.0,
                TextureSlide::White => 1.0,
            };
            let texture = GrayF32::from_pixel(w, h, image::Luma([texture_level]));
            let structure = GrayF32::from_fn(w, h, |x, y| {
                image::Luma([seed_intensity(seed, f64::from(x), f64::from(y)) as f32])
            });
            vec![
                Slide {
                    role: SlideRole::Texture,
                    image: texture,
                },
                Slide {
                    role: SlideRole::Structure,
                    image: structure,
                },
            ]
        }
        Codec::PhaseShift(ps) => roles
            .into_iter()
            .map(|role| Slide {
                role,
                image: render_phase_shift(ps, role, w, h),
            })
            .collect(),
    }
}

/// Pre-distorts rendered slides for a non-linear projector: every value `v` becomes
/// `projector_level_for(v)` (the level at which the rig's response is the fraction `v` of its
/// range, e.g. `rig_calibration::ResponseCurve::predistort`), clamped to `[0, 1]` and rounded
/// to the 8-bit level the projector will show. The camera then sees the sinusoids the
/// decoders assume. Roles are unchanged; decode the captured frames as usual, without
/// linearising them again.
pub fn predistort_slides(slides: &mut [Slide], projector_level_for: impl Fn(f64) -> f64) {
    // Slide values are quantised to 8 bits at the end, so a 256-entry table is exact for
    // already-quantised slides; other values are looked up at their exact level.
    let table: Vec<f32> = (0..=255u32)
        .map(|k| eight_bit(projector_level_for(f64::from(k) / 255.0)))
        .collect();
    for slide in slides {
        for v in slide.image.iter_mut() {
            let scaled = f64::from(*v).clamp(0.0, 1.0) * 255.0;
            let level = scaled.round();
            *v = if (scaled - level).abs() < 1e-4 {
                // `level` is an integer in 0..=255 (clamped above).
                table[level as usize]
            } else {
                eight_bit(projector_level_for(f64::from(*v)))
            };
        }
    }
}

/// A level in `[0, 1]` rounded to the nearest of the 256 8-bit levels (NaN → 0).
fn eight_bit(level: f64) -> f32 {
    let v = if level.is_nan() {
        0.0
    } else {
        level.clamp(0.0, 1.0)
    };
    ((v * 255.0).round() / 255.0) as f32
}

/// Renders one phase-shift slide (or the white slide).
fn render_phase_shift(ps: &PhaseShiftPattern, role: SlideRole, w: u32, h: u32) -> GrayF32 {
    let SlideRole::PhaseShift {
        axis,
        pitch_px,
        shift_rad,
        ..
    } = role
    else {
        return GrayF32::from_pixel(w, h, image::Luma([1.0]));
    };
    // The slide is constant across the coded axis's other direction: render one profile.
    let extent = match axis {
        Axis::Columns => w,
        Axis::Rows => h,
    };
    let profile: Vec<f32> = (0..extent)
        .map(|c| phase_shift_intensity(ps, f64::from(c), pitch_px, shift_rad) as f32)
        .collect();
    GrayF32::from_fn(w, h, |x, y| {
        let c = match axis {
            Axis::Columns => x,
            Axis::Rows => y,
        };
        image::Luma([profile[c as usize]])
    })
}

/// Intensity in `[0, 1]` of a phase-shift slide at coordinate `coord` along its axis
/// (projector px), pitch `pitch_px` and step shift `shift_rad`, quantised as the pattern says.
pub fn phase_shift_intensity(
    ps: &PhaseShiftPattern,
    coord: f64,
    pitch_px: f64,
    shift_rad: f64,
) -> f64 {
    ps.quantization
        .apply(ps.intensity(coord, pitch_px, shift_rad))
}

/// Intensity of the seed structure slide at projector pixel (x, y): the main grating
/// `0.5 + 0.5 cos(2π x / λ)`, and inside the marker band the marker grating
/// `0.5 + 0.5 cos(2π y / λ_m)` either replacing it or added to it at half amplitude each.
pub fn seed_intensity(seed: &crate::SeedPattern, x: f64, y: f64) -> f64 {
    let main = 0.5 + 0.5 * (TAU * x / seed.period_px).cos();
    let m = seed.marker;
    if (x - m.center_column).abs() * 2.0 >= m.width_px {
        return main;
    }
    let marker = 0.5 + 0.5 * (TAU * y / m.period_px).cos();
    match m.mode {
        MarkerMode::Replaced => marker,
        MarkerMode::Added => 0.5 * main + 0.5 * marker,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PhaseShiftAxis, PhaseStepSign, ProjectorSize, SlideQuantization};

    fn phase_shift(ps: PhaseShiftPattern, width: u32, height: u32) -> PatternDescription {
        PatternDescription::new(ProjectorSize { width, height }, Codec::PhaseShift(ps))
    }

    #[test]
    fn three_step_slides_follow_the_documented_formula() {
        let p = phase_shift(
            PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])]),
            1824,
            8,
        );
        let s = slides(&p);
        assert_eq!(s.len(), 6);
        for (i, slide) in s.iter().enumerate() {
            let (frequency, k) = (i / 3, (i % 3) as f64);
            let pitch = if frequency == 0 { 114.0 } else { 1824.0 };
            for x in [0u32, 1, 57, 113, 500, 1823] {
                let expected = 0.5 + 0.5 * (TAU * f64::from(x) / pitch - TAU * k / 3.0).cos();
                for y in [0, 7] {
                    let got = f64::from(slide.image.get_pixel(x, y)[0]);
                    // Tolerance: f32 rounding of a value in [0, 1].
                    assert!(
                        (got - expected).abs() < 1e-6,
                        "slide {i} x {x}: {got} vs {expected}"
                    );
                }
            }
        }
        assert_eq!(
            s[4].role,
            SlideRole::PhaseShift {
                axis: Axis::Columns,
                frequency: 1,
                periods_across: 1.0,
                pitch_px: 1824.0,
                step: 1,
                steps: 3,
                shift_rad: -TAU / 3.0,
            }
        );
    }

    #[test]
    fn row_slides_positive_sign_offset_and_quantization() {
        let ps = PhaseShiftPattern {
            white_frame: true,
            step_sign: PhaseStepSign::Positive,
            phase_offset_rad: 0.3,
            quantization: SlideQuantization::EightBit,
            ..PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Rows, 4, &[1.0, 10.0])])
        };
        let p = phase_shift(ps, 32, 200);
        let s = slides(&p);
        assert_eq!(s[0].role, SlideRole::White);
        assert!(s[0].image.pixels().all(|v| v[0] == 1.0));
        // Slide of frequency 1 (10 periods, pitch 20 rows), step 3.
        let slide = &s[1 + 4 + 3];
        for y in 0..200u32 {
            let exact = 0.5 + 0.5 * (TAU * f64::from(y) / 20.0 + 0.3 + TAU * 3.0 / 4.0).cos();
            let got = f64::from(slide.image.get_pixel(5, y)[0]);
            // 8-bit quantisation: within half a level, and on a level.
            assert!(
                (got - exact).abs() <= 0.5 / 255.0 + 1e-6,
                "row {y}: {got} vs {exact}"
            );
            assert!(((got * 255.0) - (got * 255.0).round()).abs() < 1e-4);
            assert_eq!(slide.image.get_pixel(0, y), slide.image.get_pixel(31, y));
        }
    }

    #[test]
    fn predistorted_slides_are_mapped_and_on_8_bit_levels() {
        let p = phase_shift(
            PhaseShiftPattern {
                white_frame: true,
                quantization: SlideQuantization::EightBit,
                ..PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[4.0])])
            },
            64,
            2,
        );
        let original = slides(&p);
        let mut mapped = original.clone();
        // The inverse of a 2.2 power law.
        predistort_slides(&mut mapped, |v| v.powf(1.0 / 2.2));
        for (a, b) in original.iter().zip(&mapped) {
            assert_eq!(a.role, b.role);
            for (&u, &v) in a.image.iter().zip(b.image.iter()) {
                let exact = f64::from(u).powf(1.0 / 2.2);
                // Within half an 8-bit level of the exact pre-distortion, and on a level.
                assert!(
                    (f64::from(v) - exact).abs() <= 0.5 / 255.0 + 1e-6,
                    "{u} → {v}"
                );
                assert!((f64::from(v) * 255.0 - (f64::from(v) * 255.0).round()).abs() < 1e-4);
            }
        }
        // White stays white; an unquantised seed slide is mapped value by value.
        assert!(mapped[0].image.iter().all(|&v| v == 1.0));
        let mut seed = slides(&PatternDescription::default_seed(ProjectorSize {
            width: 64,
            height: 8,
        }));
        let before = seed[1].image.clone();
        predistort_slides(&mut seed, |v| v * v);
        for (&u, &v) in before.iter().zip(seed[1].image.iter()) {
            assert!((f64::from(v) - f64::from(u).powi(2)).abs() <= 0.5 / 255.0 + 1e-6);
        }
    }

    #[test]
    fn frame_count_matches_slides_and_roles() {
        let patterns = [
            PatternDescription::default_seed(ProjectorSize {
                width: 640,
                height: 240,
            }),
            phase_shift(
                PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])]),
                320,
                240,
            ),
            phase_shift(
                PhaseShiftPattern {
                    white_frame: true,
                    ..PhaseShiftPattern::new(vec![
                        PhaseShiftAxis::new(Axis::Columns, 5, &[1.0, 8.0, 40.0]),
                        PhaseShiftAxis::new(Axis::Rows, 4, &[6.0, 1.0]),
                    ])
                },
                320,
                240,
            ),
        ];
        for p in &patterns {
            p.validate().unwrap();
            assert_eq!(slides(p).len(), p.frame_count());
            assert_eq!(slide_roles(p).len(), p.frame_count());
            let roles: Vec<SlideRole> = slides(p).iter().map(|s| s.role).collect();
            assert_eq!(roles, slide_roles(p));
        }
        assert_eq!(patterns[2].frame_count(), 1 + 15 + 8);
    }

    #[test]
    fn slide_infos_serialise_for_slides_json() {
        let p = phase_shift(
            PhaseShiftPattern {
                white_frame: true,
                ..PhaseShiftPattern::new(vec![PhaseShiftAxis::new(Axis::Columns, 3, &[16.0, 1.0])])
            },
            1824,
            1140,
        );
        let infos = slide_infos(&p);
        let json = serde_json::to_value(&infos).unwrap();
        assert_eq!(json[0]["role"], "white");
        assert_eq!(json[0]["index"], 0);
        assert_eq!(json[3]["role"], "phase-shift");
        assert_eq!(json[3]["axis"], "columns");
        assert_eq!(json[3]["frequency"], 0);
        assert_eq!(json[3]["step"], 2);
        assert_eq!(json[3]["pitch_px"], 114.0);
        assert_eq!(
            json[3]["description"],
            "columns, 16 periods (pitch 114 px), step 3/3"
        );
        let seed = slide_infos(&PatternDescription::default_seed(ProjectorSize {
            width: 64,
            height: 64,
        }));
        assert_eq!(serde_json::to_value(&seed).unwrap()[1]["role"], "structure");
    }

    #[test]
    fn seed_slide_has_marker_band_added_at_half_amplitude() {
        let p = PatternDescription::default_seed(ProjectorSize {
            width: 1280,
            height: 1024,
        });
        let Codec::Seed(seed) = &p.codec else {
            unreachable!()
        };
        // Outside the band: main grating only.
        assert!((seed_intensity(seed, 100.0, 3.0) - 1.0).abs() < 1e-12);
        // Band centre (x = 480 is a main-grating maximum), y = 20 is a marker minimum.
        assert!((seed_intensity(seed, 480.0, 20.0) - 0.5).abs() < 1e-12);
        let s = slides(&p);
        assert_eq!(s[0].role, SlideRole::Texture);
        assert!(s[0].image.pixels().all(|v| v[0] == 0.0));
    }
}
