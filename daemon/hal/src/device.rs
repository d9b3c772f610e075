//! The device traits and their typed errors.

use crate::clock::MonoTime;
use crate::frame::{Frame, FrameFormat};
use rig_fringe::GrayF32;
use std::sync::Arc;
use std::time::Duration;

/// Which device an error or status is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DeviceKind {
    /// The camera.
    Camera,
    /// The projector.
    Projector,
}

impl std::fmt::Display for DeviceKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DeviceKind::Camera => "camera",
            DeviceKind::Projector => "projector",
        })
    }
}

/// Why a device call failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceError {
    /// The device is gone (unplugged, driver reset): calls fail until it comes back.
    #[error("{0} disconnected")]
    Disconnected(DeviceKind),
    /// The call did not complete in time (no frame, no flip event).
    #[error("{device} timed out after {after:?}")]
    Timeout {
        /// Which device.
        device: DeviceKind,
        /// How long it waited.
        after: Duration,
    },
    /// The device cannot do what was asked (format, size).
    #[error("{device} does not support {what}")]
    Unsupported {
        /// Which device.
        device: DeviceKind,
        /// What was asked.
        what: String,
    },
    /// Any other device failure, with the driver's message.
    #[error("{device}: {message}")]
    Failed {
        /// Which device.
        device: DeviceKind,
        /// What went wrong.
        message: String,
    },
}

impl DeviceError {
    /// The device the error is about.
    pub fn device(&self) -> DeviceKind {
        match self {
            DeviceError::Disconnected(d) => *d,
            DeviceError::Timeout { device, .. }
            | DeviceError::Unsupported { device, .. }
            | DeviceError::Failed { device, .. } => *device,
        }
    }
}

/// A camera delivering grey frames. Blocking: see the crate docs.
pub trait Camera: Send {
    /// Asks for `requested` and reports what the device negotiated (which may differ: the
    /// caller checks).
    fn configure(&mut self, requested: FrameFormat) -> Result<FrameFormat, DeviceError>;
    /// Waits for the next frame, at most `timeout`.
    fn grab(&mut self, timeout: Duration) -> Result<Frame, DeviceError>;
    /// Discards frames already queued (exposed before the last slide change); returns how many.
    fn drain(&mut self) -> Result<usize, DeviceError>;
    /// Whether the device is present now.
    fn is_connected(&self) -> bool;
    /// Checks that the device works again after a failure: by default, grabs one frame within
    /// `timeout` and drops it. Only called while the device is considered down.
    fn probe(&mut self, timeout: Duration) -> Result<(), DeviceError> {
        self.grab(timeout).map(|_| ())
    }
    /// Switches the sensor's binning: `1` is full resolution, `k` divides each side by `k`
    /// with the same field of view (what cameras offer for a live preview). Frames grabbed
    /// after the call have the new size. By default a camera has no binned mode: `1` is
    /// accepted, anything else is [`DeviceError::Unsupported`].
    fn set_binning(&mut self, binning: u32) -> Result<(), DeviceError> {
        if binning == 1 {
            Ok(())
        } else {
            Err(DeviceError::Unsupported {
                device: DeviceKind::Camera,
                what: format!("binning by {binning}"),
            })
        }
    }
}

/// What the projector reports after a slide change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShownSlide {
    /// When the flip to the new image completed (vblank), on the monotonic timeline.
    pub flipped_at: MonoTime,
}

/// A projector showing full-screen grey slides. Blocking: see the crate docs.
pub trait Projector: Send {
    /// The projector's size in pixels `(width, height)`.
    fn size(&self) -> (u32, u32);
    /// Shows `slide` (projector-sized, `[0, 1]`) and waits for the flip, at most `timeout`.
    fn show(&mut self, slide: Arc<GrayF32>, timeout: Duration) -> Result<ShownSlide, DeviceError>;
    /// Shows black.
    fn blank(&mut self) -> Result<(), DeviceError>;
    /// Whether the device is present now.
    fn is_connected(&self) -> bool;
    /// Checks that the device works again after a failure: by default, shows black and waits
    /// for that flip, at most `timeout`. Only called while the device is considered down.
    fn probe(&mut self, timeout: Duration) -> Result<(), DeviceError> {
        let (width, height) = self.size();
        self.show(Arc::new(GrayF32::new(width, height)), timeout)
            .map(|_| ())
    }
}
