//! Slide generation: the images the projector shows, in capture order, with their roles.

use crate::{Axis, Codec, GrayF32, MarkerMode, PatternDescription, TextureSlide};
use serde::Serialize;
use std::f64::consts::TAU;

/// What a slide is for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "role", rename_all = "kebab-case")]
pub enum SlideRole {
    /// Seed codec: the texture frame's slide (black or white).
    Texture,
    /// Seed codec: the fringe slide with its marker band.
    Structure,
    /// Phase-shift codec: step `step` of frequency `frequency` (index into `periods_across`) on
    /// `axis`.
    PhaseShift {
        /// Coded axis.
        axis: Axis,
        /// Index into the axis's `periods_across`.
        frequency: usize,
        /// Number of periods across the axis at this frequency.
        periods_across: f64,
        /// Step index k in 0..N.
        step: u32,
    },
}

/// One slide: its role and the projector image (`[0, 1]`).
#[derive(Debug, Clone)]
pub struct Slide {
    /// What it is for.
    pub role: SlideRole,
    /// The projector image.
    pub image: GrayF32,
}

/// Renders every slide of a pattern in capture order.
pub fn slides(pattern: &PatternDescription) -> Vec<Slide> {
    let (w, h) = (pattern.projector.width, pattern.projector.height);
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
        Codec::PhaseShift(ps) => {
            let mut out = Vec::new();
            for a in &ps.axes {
                let extent = f64::from(match a.axis {
                    Axis::Columns => w,
                    Axis::Rows => h,
                });
                for (frequency, &periods_across) in a.periods_across.iter().enumerate() {
                    let pitch = extent / periods_across;
                    for step in 0..a.steps {
                        let shift = TAU * f64::from(step) / f64::from(a.steps);
                        let image = GrayF32::from_fn(w, h, |x, y| {
                            let coord = f64::from(match a.axis {
                                Axis::Columns => x,
                                Axis::Rows => y,
                            });
                            image::Luma([(0.5 + 0.5 * (TAU * coord / pitch - shift).cos()) as f32])
                        });
                        let role = SlideRole::PhaseShift {
                            axis: a.axis,
                            frequency,
                            periods_across,
                            step,
                        };
                        out.push(Slide { role, image });
                    }
                }
            }
            out
        }
    }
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
