//! A capture being written: a temporary folder (`captures/.tmp-<id>`) that the caller fills
//! through [`StagedCapture`], each file hashed while written, then committed atomically with its
//! metadata (every file fsynced first). Until the commit nothing is visible; a dropped or failed staged
//! capture removes its folder, and startup removes any left by a crash.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::error::StoreError;
use crate::fsutil::remove_tree;
use crate::ids::{CaptureId, SessionId, SubjectId};
use crate::manifest::{CaptureRecord, FileEntry, Sha256Digest};
use crate::names::FileName;
use crate::store::{Store, check_new_name};
use crate::time::Timestamp;

/// A capture being written. Create with [`Store::stage`]; finish with [`StagedCapture::commit`].
pub struct StagedCapture {
    store: Store,
    id: CaptureId,
    subject: SubjectId,
    session: SessionId,
    created: Timestamp,
    dir: PathBuf,
    files: BTreeMap<FileName, FileEntry>,
    dirs: BTreeSet<String>,
    /// Set once the folder has been committed or removed; stops `Drop` from removing it.
    finished: bool,
}

impl std::fmt::Debug for StagedCapture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StagedCapture")
            .field("id", &self.id)
            .field("subject", &self.subject)
            .field("session", &self.session)
            .field("dir", &self.dir)
            .field("files", &self.files.len())
            .finish()
    }
}

impl StagedCapture {
    pub(crate) fn new(
        store: Store,
        id: CaptureId,
        subject: SubjectId,
        session: SessionId,
        created: Timestamp,
        dir: PathBuf,
    ) -> Self {
        Self {
            store,
            id,
            subject,
            session,
            created,
            dir,
            files: BTreeMap::new(),
            dirs: BTreeSet::new(),
            finished: false,
        }
    }

    /// The id the capture will have once committed.
    pub fn id(&self) -> &CaptureId {
        &self.id
    }

    /// The temporary folder (for diagnostics; write through this API, not directly).
    pub fn staging_dir(&self) -> &Path {
        &self.dir
    }

    /// Files written so far, by name.
    pub fn files(&self) -> impl Iterator<Item = &FileEntry> {
        self.files.values()
    }

    /// Writes `bytes` as file `name` (content type guessed from the extension).
    pub fn write_file(&mut self, name: &str, bytes: &[u8]) -> Result<&FileEntry, StoreError> {
        let content_type = FileName::new(name)?.guess_content_type();
        self.write_file_typed(name, content_type, bytes)
    }

    /// Writes `bytes` as file `name` with an explicit content type.
    pub fn write_file_typed(
        &mut self,
        name: &str,
        content_type: &str,
        bytes: &[u8],
    ) -> Result<&FileEntry, StoreError> {
        self.write_with(name, content_type, |file, hasher| {
            hasher.update(bytes);
            file.write_all(bytes)?;
            Ok(bytes.len() as u64)
        })
    }

    /// Copies everything `reader` yields into file `name` (content type guessed when `None`).
    pub fn write_from_reader(
        &mut self,
        name: &str,
        content_type: Option<&str>,
        mut reader: impl Read,
    ) -> Result<&FileEntry, StoreError> {
        let guessed = FileName::new(name)?.guess_content_type();
        self.write_with(name, content_type.unwrap_or(guessed), |file, hasher| {
            let mut buf = vec![0u8; 256 * 1024];
            let mut total = 0u64;
            loop {
                let n = match reader.read(&mut buf) {
                    Ok(0) => return Ok(total),
                    Ok(n) => n,
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                    Err(e) => return Err(e),
                };
                hasher.update(&buf[..n]);
                file.write_all(&buf[..n])?;
                total += n as u64;
            }
        })
    }

    fn write_with(
        &mut self,
        name: &str,
        content_type: &str,
        fill: impl FnOnce(&mut File, &mut Sha256) -> io::Result<u64>,
    ) -> Result<&FileEntry, StoreError> {
        let name = check_new_name(name, content_type, &self.files, &self.dirs)?;
        self.store.check_free_space()?;
        for parent in name.parent_dirs() {
            if !self.dirs.contains(parent) {
                let path = self.dir.join(parent.split('/').collect::<PathBuf>());
                fs::create_dir(&path).map_err(|e| StoreError::io(&path, e))?;
                self.dirs.insert(parent.to_owned());
            }
        }
        let path = self.dir.join(name.to_relative_path());
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| StoreError::io(&path, e))?;
        let mut hasher = Sha256::new();
        // Not fsynced here: commit fsyncs all files together, in parallel, which lets the
        // filesystem share journal commits between them.
        let size = match fill(&mut file, &mut hasher) {
            Ok(n) => n,
            Err(e) => {
                drop(file);
                // Best effort: the whole staging folder goes when this capture is dropped.
                let _ = fs::remove_file(&path);
                return Err(StoreError::io(&path, e));
            }
        };
        let entry = FileEntry {
            name: name.clone(),
            size,
            content_type: content_type.to_owned(),
            sha256: Sha256Digest(hasher.finalize().into()),
        };
        Ok(self.files.entry(name).or_insert(entry))
    }

    /// Commits the capture with `metadata` (a JSON object: codec and pattern, calibration
    /// snapshot or id, timings, quality figures …). Returns only once every file, `capture.json`
    /// and the rename to the final name are durable. On error nothing of the capture is visible,
    /// except for [`StoreError::IndexUpdate`], which means stored but not yet indexed.
    pub fn commit(mut self, metadata: serde_json::Value) -> Result<CaptureId, StoreError> {
        let serde_json::Value::Object(metadata) = metadata else {
            return Err(StoreError::MetadataNotObject);
        };
        let record = CaptureRecord {
            id: self.id.clone(),
            subject: self.subject.clone(),
            session: self.session.clone(),
            created: self.created,
            metadata,
            files: self.files.values().cloned().collect(),
        };
        let result = self.store.commit_staged(&self.dir, &record, &self.dirs);
        // After the rename the folder belongs to the store; before it, Drop removes it.
        let renamed = !self.dir.exists();
        if renamed {
            self.finished = true;
        }
        match result {
            Ok(()) => Ok(record.id),
            Err(e) => Err(e),
        }
    }

    /// Discards the capture, removing its temporary folder.
    pub fn abort(mut self) -> Result<(), StoreError> {
        self.finished = true;
        remove_tree(&self.dir)
    }
}

impl Drop for StagedCapture {
    fn drop(&mut self) {
        if !self.finished {
            // Best effort; a folder left behind is removed by the next startup.
            let _ = remove_tree(&self.dir);
        }
    }
}
