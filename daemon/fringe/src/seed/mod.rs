//! The seed codec's decoder (DESIGN.md §2): difference image, FFT fringe frequency,
//! sine/cosine Gabor phase and modulation, residues and branch cuts, flood-fill unwrapping,
//! marker-band absolute phase.

use crate::{
    DecodeError, DecodeOptions, Decoded, GrayF32, PatternDescription, SeedPattern, StageObserver,
};

/// Decodes a texture + structure pair.
pub fn decode(
    _pattern: &PatternDescription,
    _seed: &SeedPattern,
    _frames: &[GrayF32],
    _options: &DecodeOptions,
    _observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    Err(DecodeError::NoFringeSignal(
        "seed decoder not built yet".into(),
    ))
}
