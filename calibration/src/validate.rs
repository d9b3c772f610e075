//! Validation of a calibration: every number finite, proper rotation, positive focal lengths and
//! sizes, lens distortion invertible over the whole image, a non-zero baseline.
//!
//! Errors name the offending field with a path such as `camera.fx` or
//! `projector_from_camera.rotation[1][2]`, so a hand-edited or imported file can be fixed.

use nalgebra::{Point2, Vector2};
use thiserror::Error;

use crate::Calibration;
use crate::model::Intrinsics;

/// Largest allowed deviation of `RᵀR` from the identity (per entry) and of `det R` from +1.
pub const ROTATION_TOLERANCE: f64 = 1e-6;

/// Smallest accepted camera–projector baseline, in mm. Below it the two devices are at the same
/// place and cannot triangulate.
pub const MIN_BASELINE_MM: f64 = 1e-3;

/// Why a calibration (or a calibration file) was rejected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalibrationError {
    /// A number is NaN or infinite.
    #[error("{field} is not a finite number ({value})")]
    NotFinite {
        /// Path of the field, e.g. `camera.distortion[2]`.
        field: String,
        /// The value found.
        value: f64,
    },
    /// A number that must be positive is not.
    #[error("{field} must be positive, found {value}")]
    NotPositive {
        /// Path of the field.
        field: String,
        /// The value found.
        value: f64,
    },
    /// The rotation is not orthonormal (within [`ROTATION_TOLERANCE`]).
    #[error(
        "{field} is not orthonormal: |RᵀR − I| reaches {deviation:e} (tolerance {ROTATION_TOLERANCE:e})"
    )]
    NotOrthonormal {
        /// Path of the field.
        field: String,
        /// Largest entry of `|RᵀR − I|`.
        deviation: f64,
    },
    /// The rotation is a reflection or otherwise has a determinant other than +1.
    #[error("{field} has determinant {determinant}, a proper rotation has +1")]
    NotProperRotation {
        /// Path of the field.
        field: String,
        /// The determinant found.
        determinant: f64,
    },
    /// The lens distortion cannot be inverted over the whole image.
    #[error(
        "{field} is not invertible over the image: undistortion fails or folds at pixel ({x_px}, {y_px})"
    )]
    DistortionNotInvertible {
        /// Path of the field (`camera.distortion` or `projector.distortion`).
        field: String,
        /// Pixel column where it fails.
        x_px: f64,
        /// Pixel row where it fails.
        y_px: f64,
    },
    /// Camera and projector are at the same place.
    #[error(
        "projector_from_camera.translation_mm is (almost) zero ({length_mm} mm): camera and projector at the same place cannot triangulate"
    )]
    ZeroBaseline {
        /// Length of the translation in mm.
        length_mm: f64,
    },
    /// The text is not a well-formed file of the expected format.
    #[error("cannot parse {format} calibration: {message}")]
    Parse {
        /// `JSON`, `OpenCV XML` or `OpenCV YAML`.
        format: &'static str,
        /// What the parser said.
        message: String,
    },
    /// The `format` field is not `rigd-calibration`.
    #[error("not a rigd calibration file: format is {found:?}, expected \"rigd-calibration\"")]
    WrongFormat {
        /// The format string found.
        found: String,
    },
    /// The `version` field is one this code does not read.
    #[error("calibration file version {found} is not supported (this build reads version 1)")]
    UnsupportedVersion {
        /// The version found.
        found: u64,
    },
    /// A field has the wrong shape (length, matrix size).
    #[error("{field}: {reason}")]
    BadShape {
        /// Path of the field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A required entry is missing from an imported file.
    #[error("missing {what}: none of the names {names:?} is present")]
    Missing {
        /// What is missing, e.g. `camera matrix`.
        what: &'static str,
        /// The names that were looked for.
        names: Vec<&'static str>,
    },
    /// An imported distortion vector has non-zero coefficients beyond k3, which the rigd lens
    /// model cannot represent.
    #[error(
        "{field}[{index}] = {value}: distortion terms beyond k1 k2 p1 p2 k3 are not supported by the rigd lens model"
    )]
    UnsupportedDistortion {
        /// Name of the distortion entry.
        field: String,
        /// Index of the first non-zero unsupported coefficient.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The image size of a device is neither in the file nor given by the caller.
    #[error(
        "the {device} image size is not in the file (looked for {names:?}); pass it explicitly"
    )]
    UnknownSize {
        /// `camera` or `projector`.
        device: &'static str,
        /// The names that were looked for.
        names: Vec<&'static str>,
    },
    /// The response curve is invalid.
    #[error("response: {reason}")]
    BadResponse {
        /// What is wrong.
        reason: String,
    },
    /// The text is neither JSON, OpenCV XML nor OpenCV YAML.
    #[error("cannot tell the calibration format: not JSON, OpenCV XML or OpenCV YAML")]
    UnknownFormat,
}

pub(crate) fn check_finite(
    field: impl FnOnce() -> String,
    value: f64,
) -> Result<(), CalibrationError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(CalibrationError::NotFinite {
            field: field(),
            value,
        })
    }
}

fn check_positive(field: impl Fn() -> String, value: f64) -> Result<(), CalibrationError> {
    check_finite(&field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(CalibrationError::NotPositive {
            field: field(),
            value,
        })
    }
}

/// Samples along the segments from the principal point to the image corners and edge midpoints at
/// which the distortion must be invertible and unfolded.
const DISTORTION_SAMPLES_PER_SEGMENT: u32 = 32;

impl Intrinsics {
    /// Checks this device's intrinsics; `device` prefixes field names in errors
    /// (`camera`, `projector`).
    pub fn validate(&self, device: &str) -> Result<(), CalibrationError> {
        for (name, size) in [("width", self.width), ("height", self.height)] {
            if size == 0 {
                return Err(CalibrationError::NotPositive {
                    field: format!("{device}.{name}"),
                    value: 0.0,
                });
            }
        }
        check_positive(|| format!("{device}.fx"), self.fx)?;
        check_positive(|| format!("{device}.fy"), self.fy)?;
        // The principal point may lie outside the image (projectors often have it near an
        // edge or beyond), it only has to be a number.
        check_finite(|| format!("{device}.cx"), self.cx)?;
        check_finite(|| format!("{device}.cy"), self.cy)?;
        check_finite(|| format!("{device}.skew"), self.skew)?;
        let coefficients: [f64; 5] = self.distortion.into();
        for (i, c) in coefficients.iter().enumerate() {
            check_finite(|| format!("{device}.distortion[{i}]"), *c)?;
        }
        self.check_distortion_invertible(device)
    }

    /// Undistortion must converge at every image corner and edge midpoint, and the distortion
    /// must not fold (Jacobian determinant > 0) anywhere on the way there from the centre.
    fn check_distortion_invertible(&self, device: &str) -> Result<(), CalibrationError> {
        if self.distortion.is_none() {
            return Ok(());
        }
        let w = f64::from(self.width) - 1.0;
        let h = f64::from(self.height) - 1.0;
        // Half a pixel beyond the outermost pixel centres: the image's true border.
        let (x0, y0, x1, y1) = (-0.5, -0.5, w + 0.5, h + 0.5);
        let targets = [
            (x0, y0),
            (x1, y0),
            (x0, y1),
            (x1, y1),
            (0.5 * w, y0),
            (0.5 * w, y1),
            (x0, 0.5 * h),
            (x1, 0.5 * h),
        ];
        let fail = |x_px: f64, y_px: f64| CalibrationError::DistortionNotInvertible {
            field: format!("{device}.distortion"),
            x_px,
            y_px,
        };
        for (x_px, y_px) in targets {
            let px = Point2::new(x_px, y_px);
            let Some(normalized) = self.normalized_from_pixel(px) else {
                return Err(fail(x_px, y_px));
            };
            if (self.pixel_from_normalized(normalized) - px).norm() > 1e-6 {
                return Err(fail(x_px, y_px));
            }
            // Walk the undistorted segment from the optical axis to this point: the distortion
            // must stay locally invertible (no fold) all along it.
            for k in 1..=DISTORTION_SAMPLES_PER_SEGMENT {
                let s = f64::from(k) / f64::from(DISTORTION_SAMPLES_PER_SEGMENT);
                let p: Vector2<f64> = normalized * s;
                if self.distortion.jacobian(p).determinant() <= 0.0 {
                    let at = self.pixel_from_normalized(p);
                    return Err(fail(at.x, at.y));
                }
            }
        }
        Ok(())
    }
}

impl Calibration {
    /// Checks the whole calibration: both devices' intrinsics, a proper rotation, finite
    /// translation and a non-zero baseline.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        self.camera.validate("camera")?;
        self.projector.validate("projector")?;
        let m = self.projector_from_camera.rotation.matrix();
        for i in 0..3 {
            for j in 0..3 {
                check_finite(
                    || format!("projector_from_camera.rotation[{i}][{j}]"),
                    m[(i, j)],
                )?;
            }
        }
        let t = self.projector_from_camera.translation_mm;
        for i in 0..3 {
            check_finite(
                || format!("projector_from_camera.translation_mm[{i}]"),
                t[i],
            )?;
        }
        let deviation = (m.transpose() * m - nalgebra::Matrix3::identity())
            .abs()
            .max();
        if deviation > ROTATION_TOLERANCE {
            return Err(CalibrationError::NotOrthonormal {
                field: "projector_from_camera.rotation".into(),
                deviation,
            });
        }
        let determinant = m.determinant();
        if (determinant - 1.0).abs() > ROTATION_TOLERANCE {
            return Err(CalibrationError::NotProperRotation {
                field: "projector_from_camera.rotation".into(),
                determinant,
            });
        }
        let length_mm = t.norm();
        if length_mm < MIN_BASELINE_MM {
            return Err(CalibrationError::ZeroBaseline { length_mm });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Distortion, RigidTransform};
    use nalgebra::{Matrix3, Rotation3, Vector3};

    fn good() -> Calibration {
        let device = |width, height, fx, cx, cy| Intrinsics {
            width,
            height,
            fx,
            fy: fx,
            cx,
            cy,
            skew: 0.0,
            distortion: Distortion {
                k1: -0.05,
                k2: 0.01,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        };
        Calibration {
            camera: device(1688, 1352, 2195.0, 843.5, 675.5),
            projector: device(1824, 1140, 2601.5, 866.5, 1109.1),
            projector_from_camera: RigidTransform {
                rotation: Rotation3::from_euler_angles(0.1, 0.25, -0.05),
                translation_mm: Vector3::new(-145.0, -36.5, 67.9),
            },
        }
    }

    fn field_of(e: CalibrationError) -> String {
        match e {
            CalibrationError::NotFinite { field, .. }
            | CalibrationError::NotPositive { field, .. }
            | CalibrationError::NotOrthonormal { field, .. }
            | CalibrationError::NotProperRotation { field, .. }
            | CalibrationError::DistortionNotInvertible { field, .. } => field,
            other => panic!("unexpected {other}"),
        }
    }

    #[test]
    fn a_good_calibration_passes() {
        good().validate().expect("valid");
    }

    #[test]
    fn nan_anywhere_is_named() {
        type Edit = fn(&mut Calibration);
        let cases: [(Edit, &str); 8] = [
            (|c| c.camera.fx = f64::NAN, "camera.fx"),
            (|c| c.camera.cy = f64::INFINITY, "camera.cy"),
            (|c| c.projector.skew = f64::NAN, "projector.skew"),
            (
                |c| c.projector.distortion.p2 = f64::NAN,
                "projector.distortion[3]",
            ),
            (
                |c| c.camera.distortion.k3 = f64::NAN,
                "camera.distortion[4]",
            ),
            (
                |c| {
                    let mut m = *c.projector_from_camera.rotation.matrix();
                    m[(1, 2)] = f64::NAN;
                    c.projector_from_camera.rotation = Rotation3::from_matrix_unchecked(m);
                },
                "projector_from_camera.rotation[1][2]",
            ),
            (
                |c| c.projector_from_camera.translation_mm.z = f64::NAN,
                "projector_from_camera.translation_mm[2]",
            ),
            (|c| c.projector.cx = f64::NEG_INFINITY, "projector.cx"),
        ];
        for (edit, field) in cases {
            let mut c = good();
            edit(&mut c);
            let e = c.validate().expect_err("NaN must be rejected");
            assert!(matches!(e, CalibrationError::NotFinite { .. }), "{e}");
            assert_eq!(field_of(e), field);
        }
    }

    #[test]
    fn sizes_and_focal_lengths_must_be_positive_principal_point_may_be_outside() {
        let mut c = good();
        c.projector.width = 0;
        assert_eq!(
            field_of(c.validate().expect_err("zero width")),
            "projector.width"
        );
        let mut c = good();
        c.camera.fy = -1.0;
        assert_eq!(
            field_of(c.validate().expect_err("negative fy")),
            "camera.fy"
        );
        let mut c = good();
        c.projector.distortion = Distortion::NONE;
        c.projector.cy = 1500.0; // beyond the bottom edge (1140 rows): allowed
        c.validate()
            .expect("principal point outside the image is fine");
    }

    #[test]
    fn rotation_must_be_proper_and_orthonormal() {
        let mut c = good();
        let m = *c.projector_from_camera.rotation.matrix();
        c.projector_from_camera.rotation = Rotation3::from_matrix_unchecked(m * 1.00001);
        assert!(
            matches!(c.validate(), Err(CalibrationError::NotOrthonormal { deviation, .. }) if deviation > 1e-5)
        );
        let mut c = good();
        let reflection = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        c.projector_from_camera.rotation = Rotation3::from_matrix_unchecked(m * reflection);
        assert!(
            matches!(c.validate(), Err(CalibrationError::NotProperRotation { determinant, .. }) if (determinant + 1.0).abs() < 1e-9)
        );
        let mut c = good();
        let tiny = Rotation3::from_matrix_unchecked(m + Matrix3::repeat(2e-7));
        c.projector_from_camera.rotation = tiny;
        c.validate().expect("within 1e-6 is accepted");
    }

    #[test]
    fn distortion_that_folds_inside_the_image_is_rejected() {
        // k1 = −0.5 on a wide lens: r_d = r (1 − 0.5 r²) turns back at r = 0.816, inside the
        // image corners (r ≈ 0.98).
        let mut c = good();
        c.camera.distortion = Distortion {
            k1: -0.5,
            ..Distortion::NONE
        };
        c.camera.fx = 1100.0;
        c.camera.fy = 1100.0;
        assert_eq!(
            field_of(c.validate().expect_err("folds")),
            "camera.distortion"
        );
        // The same coefficient on a narrow lens (corners at r ≈ 0.49) is fine.
        let mut c = good();
        c.camera.distortion = Distortion {
            k1: -0.5,
            ..Distortion::NONE
        };
        c.validate().expect("no fold within the image");
    }

    #[test]
    fn zero_baseline_is_rejected() {
        let mut c = good();
        c.projector_from_camera.translation_mm = Vector3::new(0.0, 1e-4, 0.0);
        assert!(matches!(
            c.validate(),
            Err(CalibrationError::ZeroBaseline { .. })
        ));
    }
}
