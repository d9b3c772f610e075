//! The simulated rig: a camera and a projector (a [`Calibration`]) looking at a scene (plane,
//! sphere, the ICT face mesh, a checkerboard), rendered like a real sensor would see it, with
//! exact ground truth.
//!
//! Rendering is split in two so that "show a new slide, grab a frame" is cheap:
//! 1. [`SimRig::trace`] ray-casts the scene once from the camera into a [`GeometryBuffer`]:
//!    per camera pixel an `n × n` grid of subsamples (each with its own ray, surface point,
//!    normal, albedo, projector coordinates and projector-shadow test), plus the
//!    [`GroundTruth`].
//! 2. [`GeometryBuffer::capture`] lights the precomputed subsamples with any projector slide
//!    (projector gamma, black level, gain, Lambert, inverse-square falloff, ambient light),
//!    averages them, blurs with the camera PSF, applies the camera response, adds seeded
//!    Gaussian noise and quantises to 8 or 16 bits.
//!
//! Ground truth is defined on the **pixel-centre ray** (see [`GroundTruth`]): it is what a
//! decoder that triangulates through pixel centres must reproduce.
//!
//! Conventions are the workspace's (DESIGN.md §7): millimetres, camera frame x right, y down,
//! z forward, pixel centres at integer coordinates, `X_projector = R · X_camera + t`.
//!
//! Pure: no I/O, no clock. The face mesh is embedded in the binary (`include_str!`).

pub mod bvh;
pub mod capture;
pub mod face;
mod grid;
pub mod rig;
pub mod scene;
pub mod trace;

pub use capture::{BitDepth, CameraSignal, EmittedLight, RawFrame, SimFrame};
pub use face::FaceMesh;
pub use rig::{CameraSettings, ProjectorSettings, SimRig, default_booth};
pub use scene::{Albedo, Board, FaceAlbedo, Scene};
pub use trace::{GeometryBuffer, GroundTruth};

pub use rig_calibration::Calibration;
pub use rig_fringe::GrayF32;

/// Why a simulation could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The embedded face mesh could not be parsed (a build defect, never user input).
    #[error("embedded face mesh: {0}")]
    Mesh(String),
    /// A scene or setting parameter is out of range.
    #[error("invalid {field}: {reason}")]
    Invalid {
        /// Which parameter.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
}
