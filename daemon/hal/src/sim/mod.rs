//! Simulated devices on the simulated rig (`rig-sim`): a [`SimProjector`] that records the
//! slide on screen and a [`SimCamera`] that renders the [`SimWorld`] under it.
//!
//! Like a real HDMI projector, the camera keeps seeing the *previous* slide for
//! [`SimDeviceConfig::latency_frames`] grabs after a change. [`SimFaults`] injects failures at
//! run time: camera or projector unplugged, flips that never complete, stale (wrong-slide)
//! frames. Faults can be armed to apply after a number of grabs, to land in the middle of a
//! capture.

mod devices;
mod world;

pub use devices::{
    SimCamera, SimDeviceConfig, SimDevices, SimFault, SimFaultState, SimFaults, SimProjector,
    UnknownSimFault, sim_devices,
};
pub use world::{Backdrop, SimWorld, WorldSignal};
