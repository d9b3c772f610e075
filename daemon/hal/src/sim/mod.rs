//! Simulated devices on the simulated rig (`rig-sim`): a [`SimProjector`] that records the
//! slide on screen and a [`SimCamera`] that renders the [`SimWorld`] under it.
//!
//! Like a real HDMI projector, the camera keeps seeing the *previous* slide for
//! [`SimDeviceConfig::latency_frames`] grabs after a change. [`SimFaults`] injects failures at
//! run time: camera or projector unplugged, flips that never complete, stale (wrong-slide)
//! frames.

mod devices;
mod world;

pub use devices::{SimCamera, SimDeviceConfig, SimDevices, SimFaults, SimProjector, sim_devices};
pub use world::{Backdrop, SimWorld};
