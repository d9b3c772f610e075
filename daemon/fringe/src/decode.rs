//! The codec-independent decoder interface: options, result, errors, and the dispatch from a
//! pattern description to its codec's decoder.

use crate::{Codec, GrayF32, PatternDescription};

/// Order in which spatial phase unwrapping visits pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UnwrapOrder {
    /// Breadth-first flood fill from the image centre (centre column first), as the report.
    CentreFlood,
    /// Highest-modulation pixel first (quality-guided).
    #[default]
    QualityGuided,
}

/// Knobs of the decoders that are not part of the pattern.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodeOptions {
    /// Spatial unwrapping order (seed codec).
    pub unwrap_order: UnwrapOrder,
    /// Pixels whose fringe modulation (amplitude, in normalised grey levels) is below this are
    /// masked out.
    pub min_modulation: f32,
    /// Phase-shift codec: largest disagreement between a frequency level and the prediction
    /// from the next coarser one, in fine periods (in `(0, 0.5]`); pixels beyond it are masked
    /// and counted as unwrap failures.
    pub max_unwrap_disagreement: f32,
    /// Phase-shift codec: average every level but the finest over a 5×5 window before it
    /// picks the next level's period (rescues dim pixels on faces). The smoothed phase follows
    /// the pixel's own finer phase, so the disagreement test no longer catches pixels whose
    /// finer phase is noise; calibration, which keeps pixels down to a lower modulation, turns
    /// it off.
    pub smooth_coarse_levels: bool,
    /// Phase-shift codec: mask pixels whose projector coordinate does not continue a smooth
    /// surface in two non-collinear directions (a period picked wrong at an occlusion step or
    /// on a dim pixel), and pixels whose finest fringe lost much more contrast than the next
    /// coarser one (a blend of different projector coordinates beside a silhouette); see
    /// `phase_shift` (spatial checks, blended-fringe test).
    pub mask_discontinuities: bool,
    /// Phase-shift codec: replace each projector coordinate by a modulation²-weighted plane
    /// fit over its 3×3 neighbours on the same surface (cuts noise by up to 3; exact on
    /// ramps, so edges and slopes stay unbiased; lateral resolution ~3 camera px).
    pub smooth_fine_level: bool,
}

impl Default for DecodeOptions {
    fn default() -> Self {
        Self {
            unwrap_order: UnwrapOrder::default(),
            min_modulation: 0.02,
            max_unwrap_disagreement: 0.25,
            smooth_coarse_levels: true,
            mask_discontinuities: true,
            smooth_fine_level: true,
        }
    }
}

/// What an intermediate image shows, so a viewer can choose a colour map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntermediateKind {
    /// A non-negative scalar such as modulation or energy.
    Scalar,
    /// A phase in radians (wrapped or unwrapped).
    Phase,
    /// A signed quantity such as the difference image.
    Signed,
    /// 0 / 1 (or a small set of labels such as residue charge −1/0/+1 and cuts).
    Labels,
}

/// One intermediate image of a decoder, for the UI and for debugging.
#[derive(Debug, Clone)]
pub struct Intermediate {
    /// File-name-friendly name, e.g. `"modulation"`, `"wrapped_phase"`, `"residues"`.
    pub name: &'static str,
    /// What the values mean.
    pub kind: IntermediateKind,
    /// Camera-sized image; NaN where undefined.
    pub image: GrayF32,
}

/// Figures a decoder reports about one decode.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct DecodeReport {
    /// Codec name (`"seed"`, `"phase-shift"`).
    pub codec: String,
    /// Fringe period found in the camera image, in camera pixels (seed codec).
    pub fringe_period_camera_px: Option<f64>,
    /// Number of phase residues found (seed codec).
    pub residues: Option<usize>,
    /// Number of branch cuts drawn (seed codec).
    pub branch_cuts: Option<usize>,
    /// Fringe cycle identified as the marker's, relative to the unwrapping seed (seed codec).
    pub marker_cycle: Option<i64>,
    /// Confidence in the marker cycle in [0, 1]: how clearly its energy stands out (seed codec).
    pub marker_confidence: Option<f64>,
    /// Fraction of camera pixels with a decoded projector coordinate.
    pub valid_fraction: f64,
}

/// The result of decoding: projector coordinates per camera pixel plus quality.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// Projector column per camera pixel (projector px), NaN where not decoded. Present when the
    /// pattern codes columns.
    pub projector_x: Option<GrayF32>,
    /// Projector row per camera pixel, NaN where not decoded. Present when the pattern codes
    /// rows.
    pub projector_y: Option<GrayF32>,
    /// Fringe amplitude per camera pixel, in normalised grey levels.
    pub modulation: GrayF32,
    /// 1.0 where the decoded coordinates are trusted, 0.0 elsewhere.
    pub mask: GrayF32,
    /// The colour/albedo image for texturing: the texture frame (seed) or the mean of the
    /// fringe frames (phase shift).
    pub texture: GrayF32,
    /// Named intermediate images.
    pub intermediates: Vec<Intermediate>,
    /// Figures about this decode.
    pub report: DecodeReport,
}

/// Why a set of frames could not be decoded.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    /// The pattern needs a different number of frames.
    #[error("pattern {codec} needs {expected} frames, got {got}")]
    FrameCount {
        /// Codec name.
        codec: &'static str,
        /// Frames the pattern needs.
        expected: usize,
        /// Frames given.
        got: usize,
    },
    /// Frames differ in size.
    #[error("frame {index} is {got_width}x{got_height}, frame 0 is {width}x{height}")]
    SizeMismatch {
        /// Index of the offending frame.
        index: usize,
        /// Size of frame 0.
        width: u32,
        /// Size of frame 0.
        height: u32,
        /// Size of the offending frame.
        got_width: u32,
        /// Size of the offending frame.
        got_height: u32,
    },
    /// Frames too small to decode.
    #[error("frames are {width}x{height}; at least {min}x{min} is needed")]
    TooSmall {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Minimum side.
        min: u32,
    },
    /// No fringe signal: the structure frame does not differ from the texture frame, or the
    /// frequency spectrum has no clear peak.
    #[error("no fringe signal in the frames: {0}")]
    NoFringeSignal(String),
    /// The marker band could not be located with confidence.
    #[error("marker band not found: {0}")]
    MarkerNotFound(String),
    /// A decode option is out of range.
    #[error("invalid decode option {option}: {reason}")]
    InvalidOption {
        /// Which option.
        option: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The pattern description is invalid.
    #[error(transparent)]
    Pattern(#[from] crate::PatternError),
}

/// Receives the end of each decoder stage; lets the caller time stages without the pure core
/// reading a clock. `()` ignores them.
pub trait StageObserver {
    /// Called when the named stage has finished.
    fn stage_done(&mut self, stage: &'static str);
}

impl StageObserver for () {
    fn stage_done(&mut self, _stage: &'static str) {}
}

/// Decodes captured frames (in the capture order [`crate::slides`] gives) into projector
/// coordinates.
pub fn decode(
    pattern: &PatternDescription,
    frames: &[GrayF32],
    options: &DecodeOptions,
    observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    decode_with_early(pattern, frames, Vec::new(), options, observer)
}

/// Part of a decode done from some of the frames before the rest are in (capture order; the
/// capture loop receives its frames one by one): see [`early_groups`]. Opaque; hand it to
/// [`decode_with_early`] with all the frames.
#[derive(Debug, Clone)]
pub struct EarlyDecode(crate::phase_shift::EarlyLevel);

/// The groups of frames (capture order) whose part of the decode can run as soon as they are
/// in, ordered by their last frame ([`decode_early`]); empty for a codec without such parts.
/// Phase shift: every frequency level but the one captured last (its wrapped phase and
/// modulation).
pub fn early_groups(pattern: &PatternDescription) -> Vec<std::ops::Range<usize>> {
    match &pattern.codec {
        Codec::Seed(_) => Vec::new(),
        Codec::PhaseShift(ps) => crate::phase_shift::early_groups(pattern, ps),
    }
}

/// The part of the decode of group `group` (one of [`early_groups`]) from its frames,
/// `frames` (prepared exactly as the frames later given to [`decode_with_early`]).
pub fn decode_early(
    pattern: &PatternDescription,
    group: std::ops::Range<usize>,
    frames: &[GrayF32],
) -> Result<EarlyDecode, DecodeError> {
    match &pattern.codec {
        Codec::Seed(_) => Err(DecodeError::InvalidOption {
            option: "early group",
            reason: "the seed codec has no early groups".into(),
        }),
        Codec::PhaseShift(ps) => {
            crate::phase_shift::early_level(pattern, ps, group, frames).map(EarlyDecode)
        }
    }
}

/// [`decode`], taking the parts in `early` ([`decode_early`] of these same frames) as they are
/// instead of computing them again: the result is the same, bit for bit.
pub fn decode_with_early(
    pattern: &PatternDescription,
    frames: &[GrayF32],
    early: Vec<EarlyDecode>,
    options: &DecodeOptions,
    observer: &mut dyn StageObserver,
) -> Result<Decoded, DecodeError> {
    pattern.validate()?;
    check_frames(pattern.frame_count(), pattern.codec.name(), frames)?;
    match &pattern.codec {
        Codec::Seed(seed) if early.is_empty() => {
            crate::seed::decode(pattern, seed, frames, options, observer)
        }
        Codec::Seed(_) => Err(DecodeError::InvalidOption {
            option: "early group",
            reason: "the seed codec has no early groups".into(),
        }),
        Codec::PhaseShift(ps) => crate::phase_shift::decode_with_early(
            pattern,
            ps,
            frames,
            early.into_iter().map(|e| e.0).collect(),
            options,
            observer,
        ),
    }
}

/// Checks frame count and that all frames share frame 0's size.
pub fn check_frames(
    expected: usize,
    codec: &'static str,
    frames: &[GrayF32],
) -> Result<(), DecodeError> {
    if frames.len() != expected {
        return Err(DecodeError::FrameCount {
            codec,
            expected,
            got: frames.len(),
        });
    }
    let Some(first) = frames.first() else {
        return Err(DecodeError::FrameCount {
            codec,
            expected,
            got: 0,
        });
    };
    let (width, height) = first.dimensions();
    for (index, f) in frames.iter().enumerate().skip(1) {
        let (got_width, got_height) = f.dimensions();
        if (got_width, got_height) != (width, height) {
            return Err(DecodeError::SizeMismatch {
                index,
                width,
                height,
                got_width,
                got_height,
            });
        }
    }
    const MIN: u32 = 16;
    if width < MIN || height < MIN {
        return Err(DecodeError::TooSmall {
            width,
            height,
            min: MIN,
        });
    }
    Ok(())
}
