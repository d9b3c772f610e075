//! `rig-devices`: rigd's real device backends.
//!
//! - [`camera::V4l2Camera`]: a V4L2 capture device (mmap streaming) delivering 8- or 16-bit grey
//!   frames from GREY, Y16, YUYV or MJPEG, with format negotiation that reports what the driver
//!   changed ([`camera::Negotiation`]), exposure and gain controls, buffer timestamps and sequence
//!   numbers, and [`camera::V4l2Camera::drain`] for buffers exposed before a slide change.
//! - [`projector::KmsProjector`]: a DRM/KMS output (connector by name, mode by preference or
//!   size/refresh) with two XRGB8888 dumb buffers; [`projector::KmsProjector::show`] page-flips
//!   and returns the flip's completion timestamp from the kernel's event.
//! - [`hal`]: adapters implementing [`rig_hal::Camera`] and [`rig_hal::Projector`].
//!
//! The device-independent parts (format negotiation, pixel conversion, stale-buffer draining,
//! connector/mode/CRTC selection, slide packing) are plain functions on plain data and are unit
//! tested without devices.
//!
//! Timestamps: V4L2 buffer timestamps and DRM page-flip event timestamps are both
//! `CLOCK_MONOTONIC` (the backends check the flags/capability that say so), so a frame's
//! timestamp can be compared directly with the flip that preceded it.
//!
//! This crate reads no environment variables or configuration files: callers pass paths and
//! names.

pub mod camera;
pub mod hal;
pub mod projector;
