//! The store's typed errors, and the defects that make a capture folder invalid (which are also
//! the reasons written next to quarantined folders).

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};

use crate::ids::CaptureId;

/// Everything a store operation can fail with.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// A file name given to the staging API is not acceptable.
    #[error("invalid file name {name:?}: {reason}")]
    InvalidFileName {
        /// The name as given.
        name: String,
        /// Which rule it broke.
        reason: &'static str,
    },
    /// `capture.json` is written by the store itself.
    #[error("file name {0:?} is reserved for the store's manifest")]
    ReservedFileName(String),
    /// A file of that name was already written into this staged capture.
    #[error("file {0:?} was already written into this capture")]
    DuplicateFile(String),
    /// A file was opened with [`crate::StagedCapture::create_file`] but never finished and
    /// added: committing would store a capture without it.
    #[error("file {0:?} of this capture was started but never finished")]
    UnfinishedFile(String),
    /// A [`crate::WrittenFile`] handed to a staged capture that did not create it.
    #[error("file {0:?} was not created by this staged capture")]
    ForeignFile(String),
    /// A content type that is not `type/subtype` in printable ASCII.
    #[error("invalid content type {0:?}")]
    InvalidContentType(String),
    /// A subject id that breaks the rules of [`crate::SubjectId`].
    #[error("invalid subject id {value:?}: {reason}")]
    InvalidSubjectId {
        /// The id as given.
        value: String,
        /// Which rule it broke.
        reason: &'static str,
    },
    /// A session id that breaks the rules of [`crate::SessionId`].
    #[error("invalid session id {value:?}: {reason}")]
    InvalidSessionId {
        /// The id as given.
        value: String,
        /// Which rule it broke.
        reason: &'static str,
    },
    /// A string that is not a capture id.
    #[error("invalid capture id {value:?}: {reason}")]
    InvalidCaptureId {
        /// The id as given.
        value: String,
        /// Which rule it broke.
        reason: &'static str,
    },
    /// A page cursor string that does not parse.
    #[error("invalid page cursor {0:?}")]
    InvalidCursor(String),
    /// The metadata passed to `commit` is not a JSON object.
    #[error("capture metadata must be a JSON object")]
    MetadataNotObject,
    /// A page size outside `1..=1000`.
    #[error("page limit {0} is outside 1..=1000")]
    InvalidPageLimit(u32),
    /// A timestamp before 1970 or after 9999 (milliseconds since the epoch given).
    #[error("timestamp {0} ms is outside 1970..=9999")]
    TimestampOutOfRange(i64),
    /// A string that is neither a date `YYYY-MM-DD` nor an instant `YYYY-MM-DDTHH:MM:SS[.mmm]Z`.
    #[error("invalid timestamp {0:?}: expected YYYY-MM-DD or YYYY-MM-DDTHH:MM:SS[.mmm]Z (UTC)")]
    InvalidTimestamp(String),
    /// The operating system's random source failed.
    #[error("random source failed: {0}")]
    Random(String),
    /// Free space on the data filesystem is below the configured floor; nothing was written.
    #[error(
        "free space on the data filesystem is {available} bytes, below the floor of {floor} bytes"
    )]
    LowDiskSpace {
        /// Bytes available to the daemon.
        available: u64,
        /// The configured floor.
        floor: u64,
    },
    /// The filesystem filled up (ENOSPC or EDQUOT) while writing; the staged capture is discarded
    /// and nothing of it is visible.
    #[error("data filesystem is full while writing {path}")]
    DiskFull {
        /// The file being written.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// Any other I/O failure.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or folder involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The SQLite index failed.
    #[error("capture index: {0}")]
    Index(#[from] rusqlite::Error),
    /// The capture was committed and is durable on disk, but its index row could not be written;
    /// it will be indexed by the next reconciliation.
    #[error("capture {id} is stored, but indexing it failed: {source}")]
    IndexUpdate {
        /// The stored capture.
        id: CaptureId,
        /// What the index said.
        #[source]
        source: rusqlite::Error,
    },
    /// No capture of that id.
    #[error("capture {0} not found")]
    NotFound(CaptureId),
    /// No file of that name in the capture.
    #[error("capture {id} has no file {name:?}")]
    FileNotFound {
        /// The capture.
        id: CaptureId,
        /// The file asked for.
        name: String,
    },
    /// A capture folder failed verification (it has been quarantined when found by
    /// reconciliation or [`crate::Store::verify`]).
    #[error("capture {id} is corrupt: {defect}")]
    Corrupt {
        /// The capture.
        id: CaptureId,
        /// What is wrong with it.
        defect: Defect,
    },
    /// A capture folder of this id already exists (random suffix collision).
    #[error("capture {0} already exists")]
    AlreadyExists(CaptureId),
    /// Writing an export archive to its destination failed.
    #[error("writing the export archive failed: {0}")]
    Export(#[source] io::Error),
    /// Another process holds the store's lock file.
    #[error("store at {0} is in use by another process")]
    Locked(PathBuf),
}

impl StoreError {
    /// Wraps an I/O error on `path`, turning ENOSPC/EDQUOT into [`StoreError::DiskFull`].
    pub(crate) fn io(path: &Path, source: io::Error) -> Self {
        let full = source.kind() == io::ErrorKind::StorageFull
            || source.kind() == io::ErrorKind::QuotaExceeded
            || matches!(source.raw_os_error(), Some(code) if code == rustix::io::Errno::NOSPC.raw_os_error()
                || code == rustix::io::Errno::DQUOT.raw_os_error());
        if full {
            Self::DiskFull {
                path: path.to_owned(),
                source,
            }
        } else {
            Self::Io {
                path: path.to_owned(),
                source,
            }
        }
    }

    /// True for [`StoreError::DiskFull`] and [`StoreError::LowDiskSpace`].
    pub fn is_out_of_space(&self) -> bool {
        matches!(self, Self::DiskFull { .. } | Self::LowDiskSpace { .. })
    }
}

/// Why a capture folder is not a valid capture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Defect {
    /// The entry in the captures folder is not a directory.
    NotADirectory,
    /// The folder name is neither a capture id nor a known temporary name.
    UnexpectedName,
    /// `capture.json` is missing.
    MissingManifest,
    /// `capture.json` does not parse as this store's manifest.
    UnparseableManifest(String),
    /// `capture.json` has a schema version this store does not know.
    UnsupportedSchema(u32),
    /// `capture.json` names another capture id than the folder.
    IdMismatch(String),
    /// A file listed in `capture.json` is missing.
    MissingFile(String),
    /// A file or folder is present that `capture.json` does not list.
    UnlistedEntry(String),
    /// A listed file has another size than recorded.
    SizeMismatch {
        /// The file.
        name: String,
        /// Size in `capture.json`.
        expected: u64,
        /// Size on disk.
        actual: u64,
    },
    /// A listed file's SHA-256 differs from `capture.json`.
    ChecksumMismatch(String),
    /// A symlink, device or other non-regular entry inside the folder.
    NotARegularFile(String),
}

impl fmt::Display for Defect {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotADirectory => write!(f, "not a directory"),
            Self::UnexpectedName => write!(f, "folder name is not a capture id"),
            Self::MissingManifest => write!(f, "capture.json is missing"),
            Self::UnparseableManifest(e) => write!(f, "capture.json does not parse: {e}"),
            Self::UnsupportedSchema(v) => write!(f, "capture.json schema version {v} is unknown"),
            Self::IdMismatch(id) => write!(f, "capture.json is for capture {id}"),
            Self::MissingFile(n) => write!(f, "file {n} is missing"),
            Self::UnlistedEntry(n) => write!(f, "{n} is not listed in capture.json"),
            Self::SizeMismatch {
                name,
                expected,
                actual,
            } => write!(
                f,
                "file {name} has {actual} bytes, capture.json says {expected}"
            ),
            Self::ChecksumMismatch(n) => write!(f, "file {n} fails its SHA-256 checksum"),
            Self::NotARegularFile(n) => write!(f, "{n} is not a regular file"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enospc_maps_to_disk_full() {
        let e = StoreError::io(Path::new("x"), io::Error::from_raw_os_error(28));
        assert!(matches!(e, StoreError::DiskFull { .. }));
        assert!(e.is_out_of_space());
        let e = StoreError::io(Path::new("x"), io::Error::from_raw_os_error(5));
        assert!(matches!(e, StoreError::Io { .. }));
        assert!(!e.is_out_of_space());
    }
}
