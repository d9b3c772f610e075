//! The serialisable parts of a calibration result that explain it to a user: reprojection
//! errors per view, parameter estimates with standard deviations, rejected views with their
//! reasons, and coverage; plus the crate's error type.

use crate::board::BoardSpecError;
use crate::detect::DetectFailure;
use serde::{Deserialize, Serialize};

/// One estimated (or fixed) lens or pose parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ParameterEstimate {
    /// Name: `f` (fx with the aspect ratio fixed), `fx`, `fy`, `cx`, `cy`, `skew`, `k1`..`k3`;
    /// for the rig transform `rx`, `ry`, `rz` (rotation vector, degrees) and `tx`, `ty`, `tz`
    /// (mm).
    pub name: String,
    /// Value (px for focal lengths and principal point; unitless for distortion).
    pub value: f64,
    /// One standard deviation from `σ² (JᵀJ)⁻¹`, same unit; `None` if not determined.
    pub std_dev: Option<f64>,
}

/// Reprojection error of one view for one device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewError {
    /// Index of the view in the caller's input.
    pub view: usize,
    /// RMS reprojection error over the view's corners, px.
    pub rms_px: f64,
    /// Largest corner error, px.
    pub max_px: f64,
    /// Corners used.
    pub corners: usize,
    /// Angle between board normal and line of sight, degrees.
    pub obliquity_deg: f64,
    /// Distance from the device to the board centre, mm.
    pub distance_mm: f64,
}

/// Why a view was left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "kebab-case")]
pub enum RejectReason {
    /// The board was not found in the view.
    BoardNotFound {
        /// What the detector saw.
        detail: String,
    },
    /// The board's edges are too soft for precise corners (motion or focus blur).
    TooBlurred {
        /// Median edge width, px.
        edge_width_px: f64,
        /// Limit, px.
        limit_px: f64,
    },
    /// The board is seen too obliquely for reliable corners.
    TooOblique {
        /// Angle between board normal and line of sight, degrees.
        angle_deg: f64,
        /// Limit, degrees.
        limit_deg: f64,
    },
    /// The view's reprojection error is far above the others'.
    Outlier {
        /// Which device's error ("camera" or "projector").
        device: String,
        /// The view's RMS error, px.
        rms_px: f64,
        /// Limit, px.
        limit_px: f64,
    },
    /// The input of the view cannot be used (wrong frame count, size, NaNs…).
    InvalidInput {
        /// What is wrong.
        detail: String,
    },
    /// The phase-shift frames could not be decoded, or too few corners got projector
    /// coordinates.
    ProjectorNotDecoded {
        /// What went wrong.
        detail: String,
    },
}

impl From<DetectFailure> for RejectReason {
    fn from(f: DetectFailure) -> Self {
        match f {
            DetectFailure::TooBlurred {
                edge_width_px,
                limit_px,
            } => RejectReason::TooBlurred {
                edge_width_px,
                limit_px,
            },
            DetectFailure::InvalidImage { detail } => RejectReason::InvalidInput { detail },
            DetectFailure::NotFound { detail } => RejectReason::BoardNotFound { detail },
        }
    }
}

/// A view that was left out and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RejectedView {
    /// Index of the view in the caller's input.
    pub view: usize,
    /// Why.
    pub reason: RejectReason,
}

/// How well the views cover the device's image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageSummary {
    /// Fraction of the image area inside at least one accepted board outline.
    pub covered_fraction: f64,
    /// Corners per ninth of the image, row-major (top-left, top-centre, … bottom-right).
    pub corners_per_ninth: [usize; 9],
    /// Human-readable advice, e.g. "no corners in the bottom-left of the image".
    pub advice: Vec<String>,
}

/// The calibration report of one device (camera, or projector as an inverse camera).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DeviceReport {
    /// Image size, px.
    pub width: u32,
    /// Image size, px.
    pub height: u32,
    /// RMS reprojection error over all used corners, px.
    pub rms_px: f64,
    /// Per accepted view.
    pub views: Vec<ViewError>,
    /// Lens parameters with standard deviations (free ones; fixed ones are in the lens).
    pub parameters: Vec<ParameterEstimate>,
    /// Reciprocal condition number of the scaled normal matrix (≈ 0: under-determined).
    pub reciprocal_condition: f64,
    /// Levenberg–Marquardt iterations of the final solve.
    pub iterations: usize,
    /// Coverage of the image by the accepted views.
    pub coverage: CoverageSummary,
}

/// Why a calibration could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    /// The board description is unusable.
    #[error(transparent)]
    Board(#[from] BoardSpecError),
    /// Options or inputs are invalid (empty, mismatched sizes, NaN levels…).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// Fewer usable views than needed; `rejected` says why each other view was dropped.
    #[error("only {usable} usable views, at least {needed} needed ({} rejected)", rejected.len())]
    TooFewViews {
        /// Views left.
        usable: usize,
        /// Views needed.
        needed: usize,
        /// Every rejected view with its reason.
        rejected: Vec<RejectedView>,
    },
    /// The views do not determine the parameters (e.g. all boards parallel).
    #[error("degenerate views: {0}")]
    Degenerate(String),
    /// The pattern description does not suit calibration.
    #[error("pattern unsuitable for projector calibration: {0}")]
    Pattern(String),
}
