//! Camera and projector models of a structured-light rig, and the geometry between them.
//!
//! This crate is pure: no I/O, no clock. It holds
//! - [`model`]: the pinhole + skew + Brown–Conrady lens model shared by camera and projector
//!   (projection, distortion, undistortion, pixel rays, the same device binned:
//!   [`Intrinsics::binned`]),
//! - [`Calibration`]: a calibrated camera–projector pair with `projector_from_camera` (and
//!   its camera binned for a reduced-resolution mode: [`Calibration::with_binned_camera`]),
//! - [`validate`]: checks of a calibration with typed errors naming the field,
//! - [`file`](mod@file): the rigd calibration file (JSON, versioned) with its metadata,
//! - [`response`]: the radiometric response curve,
//! - [`opencv`]: OpenCV FileStorage XML/YAML import and export, and format detection
//!   ([`load_calibration_text`], what `--calib` reads),
//! - [`triangulate`]: depth, points and normals from decoded projector coordinates.
//!
//! Conventions (DESIGN.md §7): millimetres; camera frame x right, y down, z forward; pixel
//! centres at integer coordinates, (0, 0) the centre of the top-left pixel (OpenCV's
//! convention); `X_projector = R · X_camera + t`.

pub mod file;
pub mod model;
pub mod opencv;
pub mod response;
pub mod triangulate;
pub mod validate;

pub use file::{CalibrationFile, ReprojectionErrors};
pub use opencv::{ImportHint, Naming, TextFormat, export_xml, export_yaml, load_calibration_text};
pub use response::ResponseCurve;

pub use model::{BinningError, Distortion, Intrinsics, RigidTransform};
pub use triangulate::{
    COLUMN_TABLE_TOLERANCE_MM, ColumnTableReport, TriangulationError, Triangulator, normal_at,
    normals_from_points,
};
pub use validate::CalibrationError;

use serde::{Deserialize, Serialize};

/// A calibrated camera–projector pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// The camera's lens model.
    pub camera: Intrinsics,
    /// The projector's lens model (an inverse camera; its "image" is the slide).
    pub projector: Intrinsics,
    /// Maps points from camera coordinates to projector coordinates (mm).
    pub projector_from_camera: RigidTransform,
}

impl Calibration {
    /// The same rig with its camera binned by `k` ([`Intrinsics::binned`]: same field of view,
    /// each side divided by `k`); projector and pose are unchanged.
    pub fn with_binned_camera(&self, k: u32) -> Result<Calibration, BinningError> {
        Ok(Calibration {
            camera: self.camera.binned(k)?,
            ..self.clone()
        })
    }
}
