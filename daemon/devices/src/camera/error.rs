//! [`CameraError`]: every way the V4L2 camera can fail, with the OS error mapped to what it
//! means for a capture device (absent, busy, not a camera, ...).

use super::convert::ConvertError;
use super::format::{FourCc, ModeError};
use std::io;
use std::path::PathBuf;
use std::time::Duration;

/// Why a camera call failed.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// Nothing at the path (`ENOENT`), or no device behind the node (`ENODEV`, `ENXIO`).
    #[error("camera {path}: no such device")]
    Absent {
        /// The device path.
        path: PathBuf,
    },
    /// Another process holds the device (`EBUSY`).
    #[error("camera {path}: device busy (another process is using it)")]
    Busy {
        /// The device path.
        path: PathBuf,
    },
    /// No permission to open it (`EACCES`, `EPERM`).
    #[error("camera {path}: permission denied (is the service in the video group?)")]
    PermissionDenied {
        /// The device path.
        path: PathBuf,
    },
    /// The path opened but is not a V4L2 device (`VIDIOC_QUERYCAP` refused).
    #[error("{path} is not a V4L2 device")]
    NotV4l2 {
        /// The path.
        path: PathBuf,
    },
    /// A V4L2 device, but not single-planar video capture (an output node, a codec, a
    /// metadata node, or a multi-planar-only device).
    #[error(
        "{path} ({driver} \"{card}\") is not a video capture device (device caps {caps:#010x})"
    )]
    NotCapture {
        /// The path.
        path: PathBuf,
        /// Driver name.
        driver: String,
        /// Card name.
        card: String,
        /// `device_caps`.
        caps: u32,
    },
    /// A capture device without streaming I/O.
    #[error("{path} ({driver} \"{card}\") does not support streaming I/O")]
    NoStreaming {
        /// The path.
        path: PathBuf,
        /// Driver name.
        driver: String,
        /// Card name.
        card: String,
    },
    /// The driver does not offer the requested pixel format.
    #[error("camera does not offer {requested}; it offers {}", list(offered))]
    FormatNotOffered {
        /// Asked for.
        requested: FourCc,
        /// What `VIDIOC_ENUM_FMT` listed.
        offered: Vec<FourCc>,
    },
    /// The driver switched to a pixel format this backend cannot convert.
    #[error(
        "camera set pixel format {got} (asked for {requested}), which cannot be converted to grey"
    )]
    FormatUnsupported {
        /// Asked for.
        requested: FourCc,
        /// Set by the driver.
        got: FourCc,
    },
    /// The driver's mode cannot hold a frame.
    #[error("camera mode unusable: {0}")]
    BadMode(#[from] ModeError),
    /// `grab`/`start` before `configure`.
    #[error("camera not configured")]
    NotConfigured,
    /// No frame within the timeout.
    #[error("camera: no frame within {after:?}")]
    Timeout {
        /// How long it waited.
        after: Duration,
    },
    /// The device went away while open (`ENODEV`).
    #[error("camera disconnected")]
    Disconnected,
    /// No control with that name or id.
    #[error("camera has no control {0:?}")]
    ControlNotFound(String),
    /// A control value outside the driver's range.
    #[error("control {name:?}: {value} outside [{minimum}, {maximum}]")]
    ControlOutOfRange {
        /// Control name.
        name: String,
        /// Asked for.
        value: i64,
        /// Minimum.
        minimum: i64,
        /// Maximum.
        maximum: i64,
    },
    /// The driver filled the buffer but flagged it as corrupt.
    #[error("camera: frame {sequence} flagged as corrupt by the driver")]
    CorruptFrame {
        /// Its sequence number.
        sequence: u32,
    },
    /// Pixel conversion failed.
    #[error("camera frame: {0}")]
    Convert(#[from] ConvertError),
    /// Any other ioctl failure.
    #[error("camera {op}: {source}")]
    Io {
        /// The operation.
        op: &'static str,
        /// The OS error.
        source: io::Error,
    },
}

fn list(codes: &[FourCc]) -> String {
    if codes.is_empty() {
        return "nothing".to_owned();
    }
    codes
        .iter()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// `errno` values used to classify failures (Linux, all architectures).
pub(crate) mod errno {
    pub const EPERM: i32 = 1;
    pub const ENOENT: i32 = 2;
    pub const ENXIO: i32 = 6;
    pub const EACCES: i32 = 13;
    pub const EBUSY: i32 = 16;
    pub const ENODEV: i32 = 19;
    pub const EISDIR: i32 = 21;
    pub const EINVAL: i32 = 22;
    pub const ENOTTY: i32 = 25;
}

impl CameraError {
    /// Classifies a failure to open `path`.
    pub(crate) fn from_open(path: &std::path::Path, e: io::Error) -> Self {
        let path = path.to_path_buf();
        match e.raw_os_error() {
            Some(errno::ENOENT | errno::ENODEV | errno::ENXIO) => CameraError::Absent { path },
            Some(errno::EBUSY) => CameraError::Busy { path },
            Some(errno::EACCES | errno::EPERM) => CameraError::PermissionDenied { path },
            Some(errno::EISDIR | errno::ENOTTY | errno::EINVAL) => CameraError::NotV4l2 { path },
            _ => CameraError::Io {
                op: "open",
                source: e,
            },
        }
    }

    /// Classifies a failed ioctl on an open device.
    pub(crate) fn from_ioctl(path: &std::path::Path, op: &'static str, e: io::Error) -> Self {
        match e.raw_os_error() {
            Some(errno::ENODEV | errno::ENXIO) => CameraError::Disconnected,
            // REQBUFS / STREAMON / S_FMT while another file handle streams.
            Some(errno::EBUSY) => CameraError::Busy {
                path: path.to_path_buf(),
            },
            _ => CameraError::Io { op, source: e },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn open_errors_are_classified() {
        let p = Path::new("/dev/video9");
        let e = |n| CameraError::from_open(p, io::Error::from_raw_os_error(n));
        assert!(matches!(e(errno::ENOENT), CameraError::Absent { .. }));
        assert!(matches!(e(errno::ENODEV), CameraError::Absent { .. }));
        assert!(matches!(e(errno::EBUSY), CameraError::Busy { .. }));
        assert!(matches!(
            e(errno::EACCES),
            CameraError::PermissionDenied { .. }
        ));
        assert!(matches!(e(errno::EISDIR), CameraError::NotV4l2 { .. }));
        assert!(matches!(e(5), CameraError::Io { op: "open", .. }));
        let streaming = CameraError::from_ioctl(
            p,
            "VIDIOC_REQBUFS",
            io::Error::from_raw_os_error(errno::EBUSY),
        );
        assert!(matches!(streaming, CameraError::Busy { .. }));
        let gone = CameraError::from_ioctl(
            p,
            "VIDIOC_DQBUF",
            io::Error::from_raw_os_error(errno::ENODEV),
        );
        assert!(matches!(gone, CameraError::Disconnected));
        assert_eq!(
            e(errno::EBUSY).to_string(),
            "camera /dev/video9: device busy (another process is using it)"
        );
    }

    #[test]
    fn offered_list_in_message() {
        let e = CameraError::FormatNotOffered {
            requested: FourCc(*b"Y16 "),
            offered: vec![FourCc(*b"YUYV"), FourCc(*b"MJPG")],
        };
        assert_eq!(
            e.to_string(),
            "camera does not offer Y16 ; it offers YUYV, MJPG"
        );
    }
}
