//! The versioned pattern description (DESIGN.md §7): which codec, its parameters, and the
//! projector it is made for. Stored as JSON next to every capture and in `examples/`.
//!
//! ```json
//! {"format": "rigd-pattern", "version": 1,
//!  "projector": {"width": 1280, "height": 1024},
//!  "codec": {"name": "seed", "period_px": 20.0, ...}}
//! ```

use serde::{Deserialize, Serialize};

/// The `format` tag of a pattern description file.
pub const PATTERN_FORMAT: &str = "rigd-pattern";
/// The current (and only) pattern description version.
pub const PATTERN_VERSION: u32 = 1;

/// Size of the projector's image in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectorSize {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
}

/// A complete, versioned description of what the projector shows and how to decode it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternDescription {
    /// Always [`PATTERN_FORMAT`].
    pub format: String,
    /// Always [`PATTERN_VERSION`] for files this code writes.
    pub version: u32,
    /// The projector's image size.
    pub projector: ProjectorSize,
    /// The codec and its parameters.
    pub codec: Codec,
}

/// The codecs rigd knows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "kebab-case")]
pub enum Codec {
    /// Texture frame + one sinusoidal fringe slide with a marker band (DESIGN.md §2).
    Seed(SeedPattern),
    /// N-step phase shifting at one or more periods, temporal unwrapping (DESIGN.md §3).
    PhaseShift(PhaseShiftPattern),
}

impl Codec {
    /// The codec's name as written in JSON.
    pub fn name(&self) -> &'static str {
        match self {
            Codec::Seed(_) => "seed",
            Codec::PhaseShift(_) => "phase-shift",
        }
    }
}

/// What the projector shows while the texture frame is captured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TextureSlide {
    /// Projector black: the texture frame is ambient light only.
    #[default]
    Black,
    /// Projector white: the texture frame is ambient plus full projector light.
    White,
}

/// How the marker grating sits in the main grating.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MarkerMode {
    /// Inside the band the main grating is kept and the marker grating is added on top, each at
    /// half amplitude.
    #[default]
    Added,
    /// Inside the band the marker grating replaces the main grating.
    Replaced,
}

/// The marker band: a vertical strip of projector columns where a grating along y is shown,
/// which identifies one fringe cycle and so fixes absolute phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerBand {
    /// Projector column at the centre of the band.
    pub center_column: f64,
    /// Width of the band in projector columns (one main period by default).
    pub width_px: f64,
    /// Period of the marker grating along projector rows.
    pub period_px: f64,
    /// Whether the marker replaces or adds to the main grating.
    #[serde(default)]
    pub mode: MarkerMode,
}

/// Parameters of the seed codec.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeedPattern {
    /// Period λ of the main grating along projector columns, in projector pixels.
    pub period_px: f64,
    /// The marker band.
    pub marker: MarkerBand,
    /// What the projector shows during the texture frame.
    #[serde(default)]
    pub texture_slide: TextureSlide,
}

/// A projector axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Axis {
    /// Fringes vary along x: they code projector columns (vertical stripes).
    Columns,
    /// Fringes vary along y: they code projector rows (horizontal stripes).
    Rows,
}

/// One coded axis of a phase-shift pattern: `steps` shifted sinusoids at each of `periods`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseShiftAxis {
    /// The coded axis.
    pub axis: Axis,
    /// Phase steps per frequency (N ≥ 3).
    pub steps: u32,
    /// Number of fringe periods across the axis for each frequency, in capture order (the
    /// slides of frequency 0 come first). At least one must be 1 (or the set must allow
    /// temporal unwrapping from a frequency of 1 period), e.g. `[16, 1]` for SLStudio's 2x3.
    pub periods_across: Vec<f64>,
}

/// Parameters of the phase-shift codec. Slide `k` of a group is
/// `0.5 + 0.5 cos(2π x / pitch − 2π k / N)`, `pitch = extent / periods_across`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseShiftPattern {
    /// Coded axes in capture order.
    pub axes: Vec<PhaseShiftAxis>,
}

/// A pattern description that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatternError {
    /// Not a rigd pattern file, or a version this code does not read.
    #[error("not a rigd pattern description (format {format:?}, version {version})")]
    Format {
        /// The `format` field found.
        format: String,
        /// The `version` field found.
        version: u32,
    },
    /// A parameter is out of range.
    #[error("invalid pattern parameter {field}: {reason}")]
    Invalid {
        /// Which parameter.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The JSON could not be parsed.
    #[error("cannot parse pattern description: {0}")]
    Parse(String),
}

impl PatternDescription {
    /// Builds a description with the current format and version.
    pub fn new(projector: ProjectorSize, codec: Codec) -> Self {
        Self {
            format: PATTERN_FORMAT.to_owned(),
            version: PATTERN_VERSION,
            projector,
            codec,
        }
    }

    /// The seed pattern DESIGN.md §2 describes for a projector of the given size: λ = 20 px,
    /// marker band one period wide centred on column 480, marker period 2λ, marker added to
    /// the main grating, texture frame under projector black.
    pub fn default_seed(projector: ProjectorSize) -> Self {
        Self::new(
            projector,
            Codec::Seed(SeedPattern {
                period_px: 20.0,
                marker: MarkerBand {
                    center_column: 480.0,
                    width_px: 20.0,
                    period_px: 40.0,
                    mode: MarkerMode::Added,
                },
                texture_slide: TextureSlide::Black,
            }),
        )
    }

    /// Parses and validates a JSON pattern description.
    pub fn from_json(text: &str) -> Result<Self, PatternError> {
        let p: Self = serde_json::from_str(text).map_err(|e| PatternError::Parse(e.to_string()))?;
        p.validate()?;
        Ok(p)
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers and strings to JSON cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Number of frames a capture with this pattern has.
    pub fn frame_count(&self) -> usize {
        match &self.codec {
            Codec::Seed(_) => 2,
            Codec::PhaseShift(ps) => ps
                .axes
                .iter()
                .map(|a| a.steps as usize * a.periods_across.len())
                .sum(),
        }
    }

    /// Checks format, version and parameter ranges.
    pub fn validate(&self) -> Result<(), PatternError> {
        if self.format != PATTERN_FORMAT || self.version != PATTERN_VERSION {
            return Err(PatternError::Format {
                format: self.format.clone(),
                version: self.version,
            });
        }
        let invalid =
            |field: &'static str, reason: String| Err(PatternError::Invalid { field, reason });
        let ProjectorSize { width, height } = self.projector;
        if !(16..=16384).contains(&width) || !(16..=16384).contains(&height) {
            return invalid(
                "projector",
                format!("size {width}x{height} outside 16..16384"),
            );
        }
        match &self.codec {
            Codec::Seed(seed) => {
                let w = f64::from(width);
                if !(seed.period_px.is_finite()
                    && seed.period_px >= 4.0
                    && seed.period_px <= w / 4.0)
                {
                    return invalid(
                        "period_px",
                        format!("{} must be in 4..{}", seed.period_px, w / 4.0),
                    );
                }
                let m = seed.marker;
                if !(m.center_column.is_finite() && m.center_column >= 0.0 && m.center_column < w) {
                    return invalid(
                        "marker.center_column",
                        format!("{} outside 0..{w}", m.center_column),
                    );
                }
                if !(m.width_px.is_finite()
                    && m.width_px > 0.0
                    && m.width_px <= 4.0 * seed.period_px)
                {
                    return invalid(
                        "marker.width_px",
                        format!("{} must be in (0, 4 periods]", m.width_px),
                    );
                }
                if !(m.period_px.is_finite() && m.period_px >= 4.0) {
                    return invalid(
                        "marker.period_px",
                        format!("{} must be at least 4", m.period_px),
                    );
                }
            }
            Codec::PhaseShift(ps) => {
                if ps.axes.is_empty() {
                    return invalid("axes", "at least one coded axis is needed".into());
                }
                for a in &ps.axes {
                    if a.steps < 3 || a.steps > 64 {
                        return invalid("steps", format!("{} must be in 3..64", a.steps));
                    }
                    if a.periods_across.is_empty() {
                        return invalid(
                            "periods_across",
                            "at least one frequency is needed".into(),
                        );
                    }
                    let extent = f64::from(match a.axis {
                        Axis::Columns => width,
                        Axis::Rows => height,
                    });
                    for &p in &a.periods_across {
                        if !(p.is_finite() && p >= 1.0 && extent / p >= 4.0) {
                            return invalid(
                                "periods_across",
                                format!("{p} must be ≥ 1 with a pitch of at least 4 px"),
                            );
                        }
                    }
                    if !a.periods_across.iter().any(|&p| p == 1.0) {
                        return invalid(
                            "periods_across",
                            "one frequency must have exactly 1 period across the axis (the cue)"
                                .into(),
                        );
                    }
                }
            }
        }
        Ok(())
    }
}
