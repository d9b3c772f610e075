//! The V4L2 camera backend: [`V4l2Camera`] plus its plain-data parts ([`format`] negotiation,
//! [`convert`] pixel conversion, [`drain`] stale-buffer logic).

pub mod convert;
pub mod device;
pub mod drain;
pub mod error;
pub mod format;

pub use convert::ConvertError;
pub use device::{
    CameraInfo, CapturedFrame, ControlInfo, ControlKind, ExposureSettings, TimestampClock,
    TimestampSource, V4l2Camera,
};
pub use drain::DrainReport;
pub use error::CameraError;
pub use format::{
    Adjustment, CaptureMode, CaptureRequest, FourCc, FrameInterval, ModeError, Negotiation,
    SourceFormat,
};
