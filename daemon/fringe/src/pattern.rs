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
///
/// Default black, chosen by measurement (simulated face at 600 mm, σ 2 DN, seed decoder
/// defaults, `tests/tests/seed_accuracy.rs`): black gives median |Δz| 0.074 mm, RMS 0.89 mm,
/// 0.98 % of pixels off by > 2 mm over 77.9 % of the both-see pixels; white gives 0.075 mm,
/// 1.76 mm, 1.82 % over 83.9 %. White's albedo-normalised difference keeps more fringe in dark
/// and grazing areas, but what it adds there is mostly wrong (eyebrows, silhouette), and gross
/// errors cost more than holes.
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
///
/// Default added, chosen by measurement: the seed decoder anchors the absolute phase on the
/// band's own pixels (`seed::marker::band_seeds`), which needs the main phase inside the band.
/// With a replacing band the simulated face decodes to "marker band not found" (black or white
/// texture slide) — and the band itself would be a one-period hole across the face; DESIGN.md
/// §2 records the older failure mode too (unwrapping across a replacing band one period off).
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
    /// slides of frequency 0 come first), e.g. `[16, 1]` for SLStudio's 2x3. The coarsest
    /// frequency must have at most one period across the axis (the *cue*: its phase is
    /// absolute); the decoder unwraps the others from coarse to fine, each from the next
    /// coarser one, whatever their capture order.
    pub periods_across: Vec<f64>,
}

impl PhaseShiftAxis {
    /// `steps` phase steps per frequency along `axis`, with `periods_across` periods for each
    /// frequency in capture order (see the fields).
    pub fn new(axis: Axis, steps: u32, periods_across: &[f64]) -> Self {
        Self {
            axis,
            steps,
            periods_across: periods_across.to_vec(),
        }
    }

    /// Extent of the coded axis on the given projector, in projector pixels.
    pub fn extent_px(&self, projector: ProjectorSize) -> f64 {
        f64::from(match self.axis {
            Axis::Columns => projector.width,
            Axis::Rows => projector.height,
        })
    }

    /// Frequency indices (into `periods_across`) ordered coarse → fine, the order of
    /// temporal unwrapping.
    pub fn coarse_to_fine(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.periods_across.len()).collect();
        order.sort_by(|&a, &b| self.periods_across[a].total_cmp(&self.periods_across[b]));
        order
    }
}

/// Direction of the phase step between consecutive slides of a frequency.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PhaseStepSign {
    /// Slide k is `cos(θ − 2πk/N)`: each slide is the previous one moved towards +x by
    /// pitch/N (SLStudio, most of the literature).
    #[default]
    Negative,
    /// Slide k is `cos(θ + 2πk/N)`: each slide moves towards −x.
    Positive,
}

impl PhaseStepSign {
    /// +1 for [`PhaseStepSign::Positive`], −1 for [`PhaseStepSign::Negative`].
    pub fn signum(self) -> f64 {
        match self {
            PhaseStepSign::Negative => -1.0,
            PhaseStepSign::Positive => 1.0,
        }
    }
}

/// How slide intensities are quantised before they are shown.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SlideQuantization {
    /// Exact `f32` values (the projector driver quantises as it likes).
    #[default]
    None,
    /// Rounded to the nearest of 256 levels, `round(255 v) / 255`, as an 8-bit projector
    /// shows them (SLStudio renders its slides this way).
    #[serde(rename = "8-bit")]
    EightBit,
}

impl SlideQuantization {
    /// Quantises an intensity in `[0, 1]`.
    pub fn apply(self, value: f64) -> f64 {
        match self {
            SlideQuantization::None => value,
            SlideQuantization::EightBit => (value.clamp(0.0, 1.0) * 255.0).round() / 255.0,
        }
    }
}

/// Most frequencies per axis a phase-shift pattern may have.
pub const MAX_PHASE_SHIFT_FREQUENCIES: usize = 8;

/// Parameters of the phase-shift codec. Slide `k` of a group of `N` is
///
/// `0.5 + 0.5 cos(2π x / pitch + phase_offset_rad + s · 2π k / N)`,
///
/// `pitch = extent / periods_across`, `s = −1` for [`PhaseStepSign::Negative`] (the default,
/// SLStudio's) and `+1` for [`PhaseStepSign::Positive`], `x` the projector column (or row) with
/// 0 the centre of the first one. Captured in this order: the white frame if any, then each axis
/// in `axes` order, within an axis each frequency in `periods_across` order, within a
/// frequency steps 0..N.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseShiftPattern {
    /// Coded axes in capture order (each axis at most once).
    pub axes: Vec<PhaseShiftAxis>,
    /// A full-white slide captured first: calibration detects the board in it, and it is the
    /// capture's texture.
    #[serde(default)]
    pub white_frame: bool,
    /// Direction of the phase steps.
    #[serde(default)]
    pub step_sign: PhaseStepSign,
    /// Phase of every grating at coordinate 0, in radians (0: a bright fringe centred on the
    /// first column/row).
    #[serde(default)]
    pub phase_offset_rad: f64,
    /// Quantisation of the slide intensities.
    #[serde(default)]
    pub quantization: SlideQuantization,
}

impl PhaseShiftPattern {
    /// A pattern over the given axes with no white frame, negative phase steps, no phase offset
    /// and unquantised slides.
    pub fn new(axes: Vec<PhaseShiftAxis>) -> Self {
        Self {
            axes,
            white_frame: false,
            step_sign: PhaseStepSign::Negative,
            phase_offset_rad: 0.0,
            quantization: SlideQuantization::None,
        }
    }

    /// Phase shift added to the grating of step `step` of `steps`, in radians (`s · 2π k / N`).
    pub fn step_shift_rad(&self, step: u32, steps: u32) -> f64 {
        self.step_sign.signum() * std::f64::consts::TAU * f64::from(step) / f64::from(steps)
    }

    /// Unquantised intensity in `[0, 1]` of a slide at coordinate `coord` (projector px along
    /// the coded axis), for a grating of `pitch_px` shifted by `shift_rad`.
    pub fn intensity(&self, coord: f64, pitch_px: f64, shift_rad: f64) -> f64 {
        0.5 + 0.5
            * (std::f64::consts::TAU * coord / pitch_px + self.phase_offset_rad + shift_rad).cos()
    }

    /// Index of the first frame of each axis's slides in the capture (after the white frame).
    pub fn axis_first_frames(&self) -> Vec<usize> {
        let mut next = usize::from(self.white_frame);
        self.axes
            .iter()
            .map(|a| {
                let first = next;
                next += a.steps as usize * a.periods_across.len();
                first
            })
            .collect()
    }

    /// Number of frames a capture has.
    pub fn frame_count(&self) -> usize {
        usize::from(self.white_frame)
            + self
                .axes
                .iter()
                .map(|a| a.steps as usize * a.periods_across.len())
                .sum::<usize>()
    }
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
            Codec::PhaseShift(ps) => ps.frame_count(),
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
            Codec::PhaseShift(ps) => validate_phase_shift(ps, self.projector)?,
        }
        Ok(())
    }
}

/// Checks the parameters of a phase-shift pattern on the given projector.
fn validate_phase_shift(
    ps: &PhaseShiftPattern,
    projector: ProjectorSize,
) -> Result<(), PatternError> {
    let invalid =
        |field: &'static str, reason: String| Err(PatternError::Invalid { field, reason });
    if ps.axes.is_empty() {
        return invalid("axes", "at least one coded axis is needed".into());
    }
    if ps.axes.len() > 2 || (ps.axes.len() == 2 && ps.axes[0].axis == ps.axes[1].axis) {
        return invalid(
            "axes",
            "each projector axis may be coded at most once".into(),
        );
    }
    if !ps.phase_offset_rad.is_finite() {
        return invalid(
            "phase_offset_rad",
            format!("{} is not finite", ps.phase_offset_rad),
        );
    }
    for a in &ps.axes {
        if a.steps < 3 || a.steps > 64 {
            return invalid("steps", format!("{} must be in 3..64", a.steps));
        }
        let count = a.periods_across.len();
        if count == 0 || count > MAX_PHASE_SHIFT_FREQUENCIES {
            return invalid(
                "periods_across",
                format!("{count} frequencies; 1..{MAX_PHASE_SHIFT_FREQUENCIES} are allowed"),
            );
        }
        let extent = a.extent_px(projector);
        for &p in &a.periods_across {
            if !(p.is_finite() && p > 0.0 && extent / p >= 4.0) {
                return invalid(
                    "periods_across",
                    format!("{p} must be > 0 with a pitch of at least 4 px"),
                );
            }
        }
        let order = a.coarse_to_fine();
        let coarsest = a.periods_across[order[0]];
        if coarsest > 1.0 {
            return invalid(
                "periods_across",
                format!(
                    "the coarsest frequency has {coarsest} periods across; it must have at \
                     most 1 (the cue) for the phase to be absolute"
                ),
            );
        }
        if order
            .windows(2)
            .any(|w| a.periods_across[w[0]] == a.periods_across[w[1]])
        {
            return invalid("periods_across", "frequencies must be distinct".into());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn columns_16_1() -> PhaseShiftPattern {
        PhaseShiftPattern {
            quantization: SlideQuantization::EightBit,
            ..PhaseShiftPattern::new(vec![PhaseShiftAxis {
                axis: Axis::Columns,
                steps: 3,
                periods_across: vec![16.0, 1.0],
            }])
        }
    }

    fn slstudio_2x3() -> PatternDescription {
        PatternDescription::new(
            ProjectorSize {
                width: 1824,
                height: 1140,
            },
            Codec::PhaseShift(columns_16_1()),
        )
    }

    fn invalid_field(p: &PatternDescription) -> &'static str {
        match p.validate() {
            Err(PatternError::Invalid { field, .. }) => field,
            other => panic!("expected an invalid field, got {other:?}"),
        }
    }

    #[test]
    fn examples_parse_validate_and_equal_the_built_patterns() {
        let seed = PatternDescription::from_json(include_str!(
            "../../../examples/seed-1280x1024.pattern.json"
        ))
        .unwrap();
        assert_eq!(
            seed,
            PatternDescription::default_seed(ProjectorSize {
                width: 1280,
                height: 1024
            })
        );
        let ps = PatternDescription::from_json(include_str!(
            "../../../examples/slstudio-2x3.pattern.json"
        ))
        .unwrap();
        assert_eq!(ps, slstudio_2x3());
        assert_eq!(ps.frame_count(), 6);
    }

    #[test]
    fn json_round_trip_keeps_every_field() {
        let mut ps = columns_16_1();
        ps.white_frame = true;
        ps.step_sign = PhaseStepSign::Positive;
        ps.phase_offset_rad = 0.25;
        ps.axes.push(PhaseShiftAxis {
            axis: Axis::Rows,
            steps: 4,
            periods_across: vec![1.0, 4.0, 20.0],
        });
        let p = PatternDescription::new(
            ProjectorSize {
                width: 800,
                height: 600,
            },
            Codec::PhaseShift(ps),
        );
        let back = PatternDescription::from_json(&p.to_json()).unwrap();
        assert_eq!(back, p);
        assert_eq!(back.frame_count(), 1 + 3 * 2 + 4 * 3);
        let seed = PatternDescription::default_seed(ProjectorSize {
            width: 640,
            height: 480,
        });
        assert_eq!(
            PatternDescription::from_json(&seed.to_json()).unwrap(),
            seed
        );
    }

    #[test]
    fn optional_phase_shift_fields_default_when_absent() {
        let text = r#"{"format":"rigd-pattern","version":1,"projector":{"width":1824,"height":1140},
            "codec":{"name":"phase-shift","axes":[{"axis":"columns","steps":3,"periods_across":[16,1]}]}}"#;
        let p = PatternDescription::from_json(text).unwrap();
        let Codec::PhaseShift(ps) = &p.codec else {
            panic!("phase-shift expected")
        };
        assert!(!ps.white_frame);
        assert_eq!(ps.step_sign, PhaseStepSign::Negative);
        assert_eq!(ps.phase_offset_rad, 0.0);
        assert_eq!(ps.quantization, SlideQuantization::None);
        assert!(text.contains("phase-shift"));
    }

    #[test]
    fn json_errors_are_typed() {
        assert!(matches!(
            PatternDescription::from_json("{"),
            Err(PatternError::Parse(_))
        ));
        let mut p = slstudio_2x3();
        p.format = "other".into();
        assert!(matches!(
            PatternDescription::from_json(&p.to_json()),
            Err(PatternError::Format { .. })
        ));
        let unknown = slstudio_2x3()
            .to_json()
            .replace("\"white_frame\"", "\"whiteframe\"");
        assert!(matches!(
            PatternDescription::from_json(&unknown),
            Err(PatternError::Parse(_))
        ));
    }

    #[test]
    fn validation_rejects_bad_phase_shift_parameters() {
        let with = |f: &dyn Fn(&mut PhaseShiftPattern)| {
            let mut p = slstudio_2x3();
            let Codec::PhaseShift(ps) = &mut p.codec else {
                unreachable!()
            };
            f(ps);
            p
        };
        assert!(slstudio_2x3().validate().is_ok());
        assert_eq!(invalid_field(&with(&|ps| ps.axes.clear())), "axes");
        assert_eq!(invalid_field(&with(&|ps| ps.axes[0].steps = 2)), "steps");
        assert_eq!(
            invalid_field(&with(&|ps| ps.axes[0].periods_across.clear())),
            "periods_across"
        );
        // No cue: the coarsest frequency has 2 periods.
        assert_eq!(
            invalid_field(&with(&|ps| ps.axes[0].periods_across = vec![16.0, 2.0])),
            "periods_across"
        );
        // Duplicate frequency.
        assert_eq!(
            invalid_field(&with(&|ps| ps.axes[0].periods_across = vec![1.0, 8.0, 8.0])),
            "periods_across"
        );
        // Pitch below 4 px: 1824 / 500 = 3.6 px.
        assert_eq!(
            invalid_field(&with(&|ps| ps.axes[0].periods_across = vec![500.0, 1.0])),
            "periods_across"
        );
        assert_eq!(
            invalid_field(&with(&|ps| ps.axes[0].periods_across = vec![f64::NAN, 1.0])),
            "periods_across"
        );
        assert_eq!(
            invalid_field(&with(&|ps| ps.axes[0].periods_across = vec![1.0; 9])),
            "periods_across"
        );
        assert_eq!(
            invalid_field(&with(&|ps| ps.phase_offset_rad = f64::INFINITY)),
            "phase_offset_rad"
        );
        let duplicate_axis = with(&|ps| {
            let again = ps.axes[0].clone();
            ps.axes.push(again);
        });
        assert_eq!(invalid_field(&duplicate_axis), "axes");
        // A cue of less than one period is allowed.
        assert!(
            with(&|ps| ps.axes[0].periods_across = vec![0.9, 8.0])
                .validate()
                .is_ok()
        );
        let mut tiny = slstudio_2x3();
        tiny.projector.width = 8;
        assert_eq!(invalid_field(&tiny), "projector");
    }

    #[test]
    fn validation_rejects_bad_seed_parameters() {
        let base = PatternDescription::default_seed(ProjectorSize {
            width: 1280,
            height: 1024,
        });
        assert!(base.validate().is_ok());
        let with = |f: &dyn Fn(&mut SeedPattern)| {
            let mut p = base.clone();
            let Codec::Seed(s) = &mut p.codec else {
                unreachable!()
            };
            f(s);
            p
        };
        assert_eq!(invalid_field(&with(&|s| s.period_px = 2.0)), "period_px");
        assert_eq!(
            invalid_field(&with(&|s| s.marker.center_column = 1280.0)),
            "marker.center_column"
        );
        assert_eq!(
            invalid_field(&with(&|s| s.marker.width_px = 0.0)),
            "marker.width_px"
        );
        assert_eq!(
            invalid_field(&with(&|s| s.marker.period_px = f64::NAN)),
            "marker.period_px"
        );
    }

    #[test]
    fn coarse_to_fine_orders_by_periods_and_frames_are_laid_out_in_capture_order() {
        let mut ps = columns_16_1();
        ps.white_frame = true;
        ps.axes.push(PhaseShiftAxis {
            axis: Axis::Rows,
            steps: 4,
            periods_across: vec![4.0, 1.0, 32.0],
        });
        assert_eq!(ps.axes[0].coarse_to_fine(), vec![1, 0]);
        assert_eq!(ps.axes[1].coarse_to_fine(), vec![1, 0, 2]);
        assert_eq!(ps.axis_first_frames(), vec![1, 7]);
        assert_eq!(ps.frame_count(), 1 + 6 + 12);
    }

    #[test]
    fn eight_bit_quantization_rounds_to_255_levels() {
        let q = SlideQuantization::EightBit;
        assert_eq!(q.apply(0.0), 0.0);
        assert_eq!(q.apply(1.0), 1.0);
        assert_eq!(q.apply(0.5), 128.0 / 255.0);
        assert_eq!(q.apply(100.4 / 255.0), 100.0 / 255.0);
        assert_eq!(q.apply(1.2), 1.0);
        assert_eq!(SlideQuantization::None.apply(0.123), 0.123);
    }
}
