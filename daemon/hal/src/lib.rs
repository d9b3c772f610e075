//! `rig-hal`: the device traits rigd's capture loop talks to, and the plain data they exchange.
//!
//! - [`Camera`]: configure (reports the negotiated [`FrameFormat`]), [`Camera::grab`] one
//!   [`Frame`], [`Camera::drain`] stale buffers.
//! - [`Projector`]: [`Projector::show`] a slide (returns the flip time), [`Projector::blank`].
//! - [`Clock`]: monotonic time ([`MonoTime`]) for the pure state machine, plus wall time for
//!   capture records.
//!
//! **Blocking by design.** V4L2 (`VIDIOC_DQBUF`) and DRM/KMS (page flip + vblank event) are
//! blocking kernel interfaces with timeouts; a capture is a strict sequence show → drain → grab
//! → check. The traits are therefore plain blocking methods and the capture service runs them on
//! one dedicated thread that owns the devices; the async world (HTTP, events) talks to that thread
//! over channels. This keeps the capture loop a simple sequential loop, needs no `async` trait
//! objects, and a stuck device can never stall the tokio runtime.
//!
//! Backends: [`sim`] (simulated rig, used by `rigd serve --simulate` and the tests). Real V4L2
//! and KMS backends belong in a `v4l2` / `kms` module (or the `rig-devices` crate) implementing
//! the same traits.
//!
//! This crate does no I/O of its own except in the backends.

pub mod clock;
pub mod device;
pub mod frame;
pub mod sim;

pub use clock::{Clock, MonoTime, SystemClock};
pub use device::{Camera, DeviceError, DeviceKind, Projector, ShownSlide};
pub use frame::{Frame, FrameFormat, PixelFormat, Pixels};
