//! The phase-shift codec's decoder: N-step phase per frequency, temporal unwrapping from the
//! one-period cue upwards, per axis.

use crate::{
    DecodeError, DecodeOptions, Decoded, GrayF32, PatternDescription, PhaseShiftPattern,
    StageObserver,
};

/// Decodes the frames of a phase-shift pattern.
pub fn decode(
    _pattern: &PatternDescription,
    _ps: &PhaseShiftPattern,
    _frames: &[GrayF32],
    _options: &DecodeOptions,
    _observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    Err(DecodeError::NoFringeSignal(
        "phase-shift decoder not built yet".into(),
    ))
}
