//! Calibration solvers for the rig: checkerboard detection, camera calibration (Zhang's
//! closed form + Levenberg–Marquardt), projector calibration from decoded phase, joint
//! camera–projector refinement, and the radiometric response.
//!
//! Pure: images in (`image::GrayImage`, [`rig_fringe::GrayF32`]), results and serialisable
//! reports out; no file I/O, no clock.
//!
//! Entry points:
//! - [`detect_board`] / [`detect_board_u8`]: one image → row-major sub-pixel corners.
//! - [`calibrate_camera`] / [`calibrate_camera_f32`] / [`calibrate_camera_from_corners`]:
//!   photos of a board → [`CameraCalibration`] (lens, poses, [`CameraReport`], coverage map).
//! - [`calibrate_rig`]: per view the frames of a phase-shift pattern coding both projector
//!   axes → [`RigCalibration`] (a [`rig_calibration::Calibration`], [`RigReport`], coverage
//!   maps of camera and projector); [`calibrate_rig_decoded`] for views decoded elsewhere.
//! - [`check_rig_calibration`]: reprojection errors of a given calibration (a file, another
//!   tool's result) over board views, only the board poses fitted.
//! - [`measure_response`] / [`fit_response`]: grey-ramp capture → monotone
//!   [`rig_calibration::ResponseCurve`] with a [`ResponseReport`].

pub mod board;
pub mod camera;
mod check;
mod coverage;
pub mod detect;
mod device;
mod geometry;
pub mod lens;
mod lm;
mod projector;
mod raster;
pub mod report;
pub mod response;
pub mod rig;

pub use board::{BoardSpec, BoardSpecError};
pub use camera::{
    CameraCalibration, CameraOptions, CameraReport, calibrate_camera, calibrate_camera_f32,
    calibrate_camera_from_corners,
};
pub use check::{CalibrationCheck, check_rig_calibration};
pub use detect::{BoardDetection, DetectFailure, DetectOptions, detect_board, detect_board_u8};
pub use lens::{LensConstraints, PrincipalPoint};
pub use report::{
    CalibrateError, CoverageSummary, DeviceReport, ParameterEstimate, RejectReason, RejectedView,
    ViewError,
};
pub use response::{ResponseFit, ResponseOptions, ResponseReport, fit_response, measure_response};
pub use rig::{
    CornerFitPixels, DecodedView, JointRefinement, RigCalibration, RigCorners, RigOptions,
    RigReport, calibrate_rig, calibrate_rig_decoded, measure_rig_corners,
};
