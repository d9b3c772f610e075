//! [`ProjectorError`]: every way the KMS projector can fail.

use super::select::SelectError;
use super::slide::SlideError;
use std::io;
use std::path::PathBuf;
use std::time::Duration;

/// Why a projector call failed.
#[derive(Debug, thiserror::Error)]
pub enum ProjectorError {
    /// Nothing at the path, or no device behind it.
    #[error("display card {path}: no such device")]
    Absent {
        /// The path.
        path: PathBuf,
    },
    /// No permission to open it.
    #[error("display card {path}: permission denied (is the service in the video group?)")]
    PermissionDenied {
        /// The path.
        path: PathBuf,
    },
    /// The file is not a DRM device.
    #[error("{path} is not a DRM device")]
    NotDrm {
        /// The path.
        path: PathBuf,
    },
    /// A DRM device without mode setting (a render node, or a GPU without display).
    #[error(
        "{path} ({driver}) has no mode-setting resources (a render node or a display-less GPU?)"
    )]
    NoModesetting {
        /// The path.
        path: PathBuf,
        /// Driver name.
        driver: String,
    },
    /// Another process (a compositor, a display manager, another rigd) is DRM master.
    #[error(
        "{path}: cannot become DRM master ({source}); another process owns the display (a compositor or display manager?)"
    )]
    NotMaster {
        /// The path.
        path: PathBuf,
        /// The error from `DRM_IOCTL_SET_MASTER`.
        source: io::Error,
    },
    /// No card under a directory has the connector.
    #[error("no display card in {dir} has connector {name:?} (seen: {})", seen.join(", "))]
    NoCardWithConnector {
        /// The directory searched.
        dir: PathBuf,
        /// The connector asked for.
        name: String,
        /// `card: connectors` or `card: error` per card tried.
        seen: Vec<String>,
    },
    /// Connector or mode selection failed.
    #[error("{0}")]
    Select(#[from] SelectError),
    /// No CRTC can drive the connector.
    #[error("no CRTC can drive connector {connector}")]
    NoCrtc {
        /// Connector name.
        connector: String,
    },
    /// The slide does not fit.
    #[error("{0}")]
    Slide(#[from] SlideError),
    /// The page flip did not complete in time.
    #[error("page flip did not complete within {after:?} (display not scanning out?)")]
    FlipTimeout {
        /// How long it waited.
        after: Duration,
    },
    /// The device went away.
    #[error("display card disconnected")]
    Disconnected,
    /// Any other ioctl failure.
    #[error("display {op}: {source}")]
    Io {
        /// The operation.
        op: &'static str,
        /// The OS error.
        source: io::Error,
    },
}

const ENOENT: i32 = 2;
const ENXIO: i32 = 6;
const EACCES: i32 = 13;
const EPERM: i32 = 1;
const ENODEV: i32 = 19;
const ENOTTY: i32 = 25;
const EINVAL: i32 = 22;

impl ProjectorError {
    pub(crate) fn from_open(path: &std::path::Path, e: io::Error) -> Self {
        let path = path.to_path_buf();
        match e.raw_os_error() {
            Some(ENOENT | ENODEV | ENXIO) => ProjectorError::Absent { path },
            Some(EACCES | EPERM) => ProjectorError::PermissionDenied { path },
            _ => ProjectorError::Io {
                op: "open",
                source: e,
            },
        }
    }

    /// Whether a `DRM_IOCTL_VERSION` failure means "not a DRM device".
    pub(crate) fn is_not_drm(e: &io::Error) -> bool {
        matches!(e.raw_os_error(), Some(ENOTTY | EINVAL))
    }

    pub(crate) fn from_ioctl(op: &'static str, e: io::Error) -> Self {
        match e.raw_os_error() {
            Some(ENODEV | ENXIO) => ProjectorError::Disconnected,
            _ => ProjectorError::Io { op, source: e },
        }
    }
}
