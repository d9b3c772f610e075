//! `rig-capture`: one capture, from trigger to stored files.
//!
//! - [`framecode`]: the binary frame code stamped into every slide and read back from every
//!   frame (verified projector–camera sync, DESIGN.md §5).
//! - [`machine`]: the sans-IO capture state machine (time passed in, tested with simulated
//!   time).
//! - [`service`]: runs the machine against `rig-hal` devices on a dedicated thread, reconstructs
//!   (`rig-recon`), stores (`rig-store`) and publishes [`ServiceEvent`]s.
//! - [`outputs`]: the files of a stored capture, encoded in memory.

pub mod framecode;
pub mod machine;
pub mod outputs;
pub mod service;
pub mod simulated;

pub use framecode::{FrameCode, FrameCodeBand, FrameCodeError, FrameCodeReader};
pub use machine::{
    Action, CaptureMachine, CaptureNumber, FailReason, Input, MachineConfig, Notice, Refusal,
    State, StepPhase, StepStats, SyncReport,
};
pub use service::{
    BinnedMode, CaptureService, PreviewCamera, PreviewConfig, ServiceConfig, ServiceEvent,
    ServiceStatus, StartError, StoreSpace, TriggerError,
};
