//! Structured-light patterns and their decoders. Pure: no I/O, no clock.
//!
//! A *codec* is a pair: the slides to project ([`slides`]) and a decoder from the captured
//! camera frames to projector coordinates per camera pixel, with modulation and mask
//! ([`decode`]). Every codec is described by a versioned [`PatternDescription`] (JSON), so any
//! rig's slides can be described and decoded.
//!
//! Images are [`GrayF32`]: `f32` grey levels normalised to `[0, 1]` (8-bit frames divided by
//! 255, 16-bit by 65535). Projector coordinates are in projector pixels with OpenCV's
//! convention (0 = centre of the first column).
//!
//! Time is passed in: decoders report the end of each stage to a [`StageObserver`], which the
//! caller may use to time them.

pub mod decode;
pub mod pattern;
pub mod phase_shift;
pub mod seed;
pub mod slides;

pub use decode::{
    DecodeError, DecodeOptions, DecodeReport, Decoded, Intermediate, IntermediateKind,
    StageObserver, UnwrapOrder, decode,
};
pub use pattern::{
    Axis, Codec, MarkerBand, MarkerMode, PatternDescription, PatternError, PhaseShiftAxis,
    PhaseShiftPattern, PhaseStepSign, ProjectorSize, SeedPattern, SlideQuantization, TextureSlide,
};
pub use slides::{
    Slide, SlideInfo, SlideRole, phase_shift_intensity, seed_intensity, slide_infos, slide_roles,
    slides,
};

/// A grey image with `f32` samples normalised to `[0, 1]`.
pub type GrayF32 = image::ImageBuffer<image::Luma<f32>, Vec<f32>>;
