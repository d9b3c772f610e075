//! `rig-store`: where captures live on disk (DESIGN.md §7 "Capture on disk").
//!
//! One folder per capture, written under a temporary name, every file fsynced, then renamed to
//! its final name and the parent folder fsynced: a capture is either fully there or not visible.
//! Each folder holds `capture.json` ([`CaptureRecord`]: schema version, id, subject, session,
//! created time, the caller's metadata, and name, size, content type and SHA-256 of every file).
//! An SQLite index makes listing fast; the folders stay the truth — the index is rebuilt from
//! them when missing, corrupt or of another schema, and reconciled with them at startup, when
//! half-written folders are removed and invalid ones quarantined.
//!
//! Operator accounts live beside the index in `users.json` ([`UsersFile`]), never in it.
//!
//! The store knows files only by name, size, content type and checksum. Time is always passed in.
//!
//! ```no_run
//! # fn main() -> Result<(), rig_store::StoreError> {
//! use rig_store::{Store, StoreConfig, SubjectId, SessionId, Timestamp};
//! let store = Store::open(StoreConfig::new("/var/lib/rigd/store"))?;
//! let now = Timestamp::from_system_time(std::time::SystemTime::now())?;
//! let mut staged = store.stage(SubjectId::new("S-0001")?, SessionId::generate(now)?, now)?;
//! staged.write_file("depth.tiff", b"...")?;
//! staged.write_file("frames/000.png", b"...")?;
//! let id = staged.commit(serde_json::json!({"codec": "phase-shift"}))?;
//! let mut archive = Vec::new();
//! store.export_tar(&id, &mut archive)?;
//! # Ok(()) }
//! ```

mod error;
mod fsutil;
mod ids;
mod index;
mod manifest;
mod names;
mod query;
mod staging;
mod store;
mod time;
mod users;

pub use error::{Defect, StoreError};
pub use ids::{CaptureId, SessionId, SubjectId};
pub use index::{INDEX_SCHEMA_VERSION, IndexState};
pub use manifest::{
    CaptureRecord, FileEntry, MANIFEST_FORMAT, MANIFEST_SCHEMA_VERSION, Sha256Digest, Verification,
};
pub use names::{FileName, MANIFEST_NAME};
pub use query::{
    CaptureFilter, CaptureSummary, MAX_PAGE_LIMIT, Page, PageCursor, PageRequest, SessionSummary,
    SubjectSummary,
};
pub use staging::{FileSink, StagedCapture, WrittenFile};
pub use store::{
    CAPTURES_DIR, DEFAULT_MIN_FREE_BYTES, DELETING_PREFIX, INDEX_FILE, LOCK_FILE, QUARANTINE_DIR,
    Quarantined, ReconcileReport, STAGING_PREFIX, Store, StoreConfig,
};
pub use time::Timestamp;
pub use users::{
    USERS_FILE, USERS_LOCK_FILE, UserAccount, UserName, UserRole, UsersError, UsersFile,
};

#[cfg(test)]
mod tests {
    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn store_types_are_send_and_sync() {
        assert_send_sync::<crate::Store>();
        assert_send_sync::<crate::StagedCapture>();
    }
}
