//! The rigd calibration file (JSON, versioned; DESIGN.md §7) and its optional metadata.
//!
//! ```json
//! {"format": "rigd-calibration", "version": 1,
//!  "camera": {"width", "height", "fx", "fy", "cx", "cy", "skew", "distortion": [k1, k2, p1, p2, k3]},
//!  "projector": {...},
//!  "projector_from_camera": {"rotation": [[..], [..], [..]], "translation_mm": [..]},
//!  "id": "...", "comment": "...", "created": "...",
//!  "errors": {"rms_camera_px", "rms_projector_px", "rms_stereo_px"},
//!  "response": {"projector_levels": [..], "camera_levels": [..]},
//!  "projector_latency_ms": 33.4}
//! ```
//! Unknown fields are rejected so typos are caught; everything read or written is validated.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::Calibration;
use crate::model::{Distortion, Intrinsics, RigidTransform};
use crate::response::ResponseCurve;
use crate::validate::{CalibrationError, check_finite};

/// The `format` field of a rigd calibration file.
pub const FORMAT: &str = "rigd-calibration";
/// The file version this code reads and writes.
pub const VERSION: u64 = 1;

/// RMS reprojection errors of the calibration that produced a file, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReprojectionErrors {
    /// Camera calibration RMS (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_camera_px: Option<f64>,
    /// Projector calibration RMS (px, in the projector image).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_projector_px: Option<f64>,
    /// Joint (stereo) refinement RMS (px).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rms_stereo_px: Option<f64>,
}

/// A calibration file: the geometric [`Calibration`] plus what the calibration process records
/// about it.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationFile {
    /// Camera, projector and `projector_from_camera`.
    pub calibration: Calibration,
    /// An identifier (e.g. a content hash or a name), for captures to refer to.
    pub id: Option<String>,
    /// Free text.
    pub comment: Option<String>,
    /// When the calibration was made (the caller's clock; ISO 8601 suggested).
    pub created: Option<String>,
    /// Reprojection errors of the calibration run.
    pub errors: Option<ReprojectionErrors>,
    /// Radiometric response curve.
    pub response: Option<ResponseCurve>,
    /// Measured projector latency (ms): slide change to light.
    pub projector_latency_ms: Option<f64>,
}

impl From<Calibration> for CalibrationFile {
    fn from(calibration: Calibration) -> Self {
        Self {
            calibration,
            id: None,
            comment: None,
            created: None,
            errors: None,
            response: None,
            projector_latency_ms: None,
        }
    }
}

/// JSON shape of one device.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DeviceRepr {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    skew: f64,
    #[serde(default)]
    distortion: Option<Vec<f64>>,
}

/// JSON shape of `projector_from_camera`.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TransformRepr {
    rotation: [[f64; 3]; 3],
    translation_mm: [f64; 3],
}

/// JSON shape of the whole file.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRepr {
    format: String,
    version: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    comment: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    created: Option<String>,
    camera: DeviceRepr,
    projector: DeviceRepr,
    projector_from_camera: TransformRepr,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    errors: Option<ReprojectionErrors>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    response: Option<ResponseCurve>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    projector_latency_ms: Option<f64>,
}

impl DeviceRepr {
    fn from_intrinsics(i: &Intrinsics) -> Self {
        Self {
            width: i.width,
            height: i.height,
            fx: i.fx,
            fy: i.fy,
            cx: i.cx,
            cy: i.cy,
            skew: i.skew,
            distortion: Some(<[f64; 5]>::from(i.distortion).to_vec()),
        }
    }

    fn into_intrinsics(self, device: &str) -> Result<Intrinsics, CalibrationError> {
        let distortion = match self.distortion {
            None => Distortion::NONE,
            Some(c) => {
                let coefficients: [f64; 5] =
                    c.as_slice()
                        .try_into()
                        .map_err(|_| CalibrationError::BadShape {
                            field: format!("{device}.distortion"),
                            reason: format!(
                                "needs 5 coefficients [k1, k2, p1, p2, k3], found {}",
                                c.len()
                            ),
                        })?;
                Distortion::from(coefficients)
            }
        };
        Ok(Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            skew: self.skew,
            distortion,
        })
    }
}

fn parse_error(e: impl std::fmt::Display) -> CalibrationError {
    CalibrationError::Parse {
        format: "JSON",
        message: e.to_string(),
    }
}

impl CalibrationFile {
    /// Parses and validates a rigd calibration file.
    pub fn from_json(text: &str) -> Result<Self, CalibrationError> {
        // Check format and version first, so an old or foreign file gets that error rather than
        // one about its fields.
        let value: serde_json::Value = serde_json::from_str(text).map_err(parse_error)?;
        let Some(object) = value.as_object() else {
            return Err(parse_error("the top level is not an object"));
        };
        match object.get("format").and_then(|f| f.as_str()) {
            Some(FORMAT) => {}
            Some(other) => {
                return Err(CalibrationError::WrongFormat {
                    found: other.into(),
                });
            }
            None => {
                return Err(CalibrationError::WrongFormat {
                    found: String::new(),
                });
            }
        }
        match object.get("version").and_then(|v| v.as_u64()) {
            Some(VERSION) => {}
            Some(found) => return Err(CalibrationError::UnsupportedVersion { found }),
            None => {
                return Err(parse_error(
                    "`version` is missing or not a non-negative integer",
                ));
            }
        }
        let repr: FileRepr = serde_json::from_value(value).map_err(parse_error)?;
        let m = Matrix3::from_fn(|i, j| repr.projector_from_camera.rotation[i][j]);
        let t = repr.projector_from_camera.translation_mm;
        let file = CalibrationFile {
            calibration: Calibration {
                camera: repr.camera.into_intrinsics("camera")?,
                projector: repr.projector.into_intrinsics("projector")?,
                projector_from_camera: RigidTransform {
                    // Checked to be a proper rotation by `validate` below.
                    rotation: Rotation3::from_matrix_unchecked(m),
                    translation_mm: Vector3::new(t[0], t[1], t[2]),
                },
            },
            id: repr.id,
            comment: repr.comment,
            created: repr.created,
            errors: repr.errors,
            response: repr.response,
            projector_latency_ms: repr.projector_latency_ms,
        };
        file.validate()?;
        Ok(file)
    }

    /// Validates and writes the file as pretty-printed JSON. Numbers are written so that they
    /// read back bit-exactly.
    pub fn to_json(&self) -> Result<String, CalibrationError> {
        self.validate()?;
        let c = &self.calibration;
        let m = c.projector_from_camera.rotation.matrix();
        let t = c.projector_from_camera.translation_mm;
        let repr = FileRepr {
            format: FORMAT.into(),
            version: VERSION,
            id: self.id.clone(),
            comment: self.comment.clone(),
            created: self.created.clone(),
            camera: DeviceRepr::from_intrinsics(&c.camera),
            projector: DeviceRepr::from_intrinsics(&c.projector),
            projector_from_camera: TransformRepr {
                rotation: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
                translation_mm: [t.x, t.y, t.z],
            },
            errors: self.errors,
            response: self.response.clone(),
            projector_latency_ms: self.projector_latency_ms,
        };
        let mut text = serde_json::to_string_pretty(&repr).map_err(parse_error)?;
        text.push('\n');
        Ok(text)
    }

    /// Validates the calibration and the metadata (finite, non-negative errors and latency; the
    /// response curve is validated when it is built).
    pub fn validate(&self) -> Result<(), CalibrationError> {
        self.calibration.validate()?;
        let non_negative = |field: &str, v: Option<f64>| -> Result<(), CalibrationError> {
            if let Some(v) = v {
                check_finite(|| field.to_string(), v)?;
                if v < 0.0 {
                    return Err(CalibrationError::NotPositive {
                        field: field.to_string(),
                        value: v,
                    });
                }
            }
            Ok(())
        };
        if let Some(e) = &self.errors {
            non_negative("errors.rms_camera_px", e.rms_camera_px)?;
            non_negative("errors.rms_projector_px", e.rms_projector_px)?;
            non_negative("errors.rms_stereo_px", e.rms_stereo_px)?;
        }
        non_negative("projector_latency_ms", self.projector_latency_ms)
    }
}

impl Calibration {
    /// Parses and validates a rigd calibration file, keeping only the geometry (see
    /// [`CalibrationFile::from_json`] for the metadata).
    pub fn from_json(text: &str) -> Result<Calibration, CalibrationError> {
        CalibrationFile::from_json(text).map(|f| f.calibration)
    }

    /// Validates and writes a rigd calibration file without metadata.
    pub fn to_json(&self) -> Result<String, CalibrationError> {
        CalibrationFile::from(self.clone()).to_json()
    }
}
