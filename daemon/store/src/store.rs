//! The store: a data directory holding one folder per capture, a quarantine for folders that
//! failed verification, and the SQLite index. Opening it takes an exclusive lock, removes
//! half-written (temporary) folders, and reconciles the index with the folders. It is a cheap
//! handle (`Clone`, `Send + Sync`): one writer stages and commits, many readers list and export.
//!
//! Layout under the root:
//! - `captures/<capture id>/` — committed captures, each with its `capture.json`;
//! - `captures/.tmp-<capture id>/` — a capture being staged (never listed, removed at startup);
//! - `captures/.del-<capture id>/` — a capture being deleted (removed at startup);
//! - `quarantine/<name>/` plus `quarantine/<name>.reason.txt` — folders that failed verification;
//! - `index.sqlite` (and its WAL) — the disposable index; `store.lock` — the process lock.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use sha2::{Digest, Sha256};

use crate::error::{Defect, StoreError};
use crate::fsutil::{
    available_bytes, fsync_dir, lock_exclusive, remove_tree, rename_no_replace, write_new,
    write_new_durable,
};
use crate::ids::{CaptureId, SessionId, SubjectId};
use crate::index::{Index, IndexState};
use crate::manifest::{CaptureRecord, FileEntry, Verification, verify_folder};
use crate::names::{FileName, MANIFEST_NAME, check_content_type};
use crate::query::{
    CaptureFilter, MAX_PAGE_LIMIT, Page, PageCursor, PageRequest, SessionSummary, SubjectSummary,
};
use crate::staging::StagedCapture;
use crate::time::Timestamp;

/// Folder of committed captures under the root.
pub const CAPTURES_DIR: &str = "captures";
/// Folder of quarantined folders under the root.
pub const QUARANTINE_DIR: &str = "quarantine";
/// The index database under the root.
pub const INDEX_FILE: &str = "index.sqlite";
/// The lock file under the root.
pub const LOCK_FILE: &str = "store.lock";
/// Prefix of folders being staged.
pub const STAGING_PREFIX: &str = ".tmp-";
/// Prefix of folders being deleted.
pub const DELETING_PREFIX: &str = ".del-";
/// Default free-space floor: 2 GiB.
pub const DEFAULT_MIN_FREE_BYTES: u64 = 2 << 30;

/// How to open a store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StoreConfig {
    /// The data directory (created if missing), e.g. `/var/lib/rigd/store`.
    pub root: PathBuf,
    /// Staging and committing are refused when less than this many bytes are free.
    pub min_free_bytes: u64,
    /// How thoroughly startup reconciliation checks each capture folder. `Sizes` reads only the
    /// manifests and file sizes; `Checksums` reads all data.
    pub startup_verification: Verification,
}

impl StoreConfig {
    /// A config for `root` with the default floor and size-level startup verification.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self {
            root: root.into(),
            min_free_bytes: DEFAULT_MIN_FREE_BYTES,
            startup_verification: Verification::Sizes,
        }
    }
}

/// A folder moved to the quarantine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Quarantined {
    /// Its name in the captures folder.
    pub original_name: String,
    /// Its name in the quarantine folder.
    pub quarantine_name: String,
    /// Why.
    pub defect: Defect,
}

/// What a reconciliation found and did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReconcileReport {
    /// The state of the index when opened (reconciliations after startup say `Reused`).
    pub index: IndexState,
    /// Temporary (staging or deleting) folders removed.
    pub removed_temporary: Vec<String>,
    /// Folders quarantined.
    pub quarantined: Vec<Quarantined>,
    /// Valid capture folders found.
    pub captures: usize,
    /// Index rows added or corrected from the folders.
    pub rows_written: usize,
    /// Index rows removed because their folder is gone or invalid.
    pub rows_removed: usize,
}

impl ReconcileReport {
    /// A report of nothing found yet, on a reused index.
    fn empty() -> Self {
        Self {
            index: IndexState::Reused,
            removed_temporary: Vec::new(),
            quarantined: Vec::new(),
            captures: 0,
            rows_written: 0,
            rows_removed: 0,
        }
    }
}

/// The capture store. Cloning gives another handle to the same store.
#[derive(Clone)]
pub struct Store {
    inner: Arc<Inner>,
}

struct Inner {
    root: PathBuf,
    captures_dir: PathBuf,
    quarantine_dir: PathBuf,
    index: Mutex<Index>,
    /// The index's change counter ([`Store::index_generation`]).
    index_changes: Arc<AtomicU64>,
    /// Serializes changes to what is visible: commit's rename and index row, delete, reconcile.
    writer: Mutex<()>,
    min_free_bytes: AtomicU64,
    startup: ReconcileReport,
    _lock: File,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding these locks leaves nothing half-done that matters: SQLite rolls back
    // unfinished transactions and the folders are changed only by atomic renames.
    m.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn create_dir_durable(path: &Path) -> Result<(), StoreError> {
    match fs::create_dir(path) {
        Ok(()) => {
            if let Some(parent) = path.parent() {
                fsync_dir(parent)?;
            }
            Ok(())
        }
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Ok(()),
        Err(e) => Err(StoreError::io(path, e)),
    }
}

impl Store {
    /// Opens (creating if needed) the store at `config.root`: locks it, removes temporary
    /// folders, opens or rebuilds the index and reconciles it with the capture folders,
    /// quarantining invalid ones. See [`Store::startup_report`] for what was found.
    pub fn open(config: StoreConfig) -> Result<Self, StoreError> {
        let root = config.root;
        fs::create_dir_all(&root).map_err(|e| StoreError::io(&root, e))?;
        let lock_file = lock_exclusive(&root.join(LOCK_FILE), &root)?;
        let captures_dir = root.join(CAPTURES_DIR);
        let quarantine_dir = root.join(QUARANTINE_DIR);
        create_dir_durable(&captures_dir)?;
        create_dir_durable(&quarantine_dir)?;
        let (index, index_state) = Index::open(&root.join(INDEX_FILE))?;
        let mut inner = Inner {
            root,
            captures_dir,
            quarantine_dir,
            index_changes: index.changes(),
            index: Mutex::new(index),
            writer: Mutex::new(()),
            min_free_bytes: AtomicU64::new(config.min_free_bytes),
            startup: ReconcileReport::empty(),
            _lock: lock_file,
        };
        let mut report = inner.reconcile(config.startup_verification, true)?;
        report.index = index_state;
        inner.startup = report;
        Ok(Self {
            inner: Arc::new(inner),
        })
    }

    /// What opening found: index state, temporary folders removed, folders quarantined.
    pub fn startup_report(&self) -> &ReconcileReport {
        &self.inner.startup
    }

    /// The data directory.
    pub fn root(&self) -> &Path {
        &self.inner.root
    }

    /// The folder of a committed capture (for serving its files; it may vanish if deleted).
    pub fn capture_dir(&self, id: &CaptureId) -> PathBuf {
        self.inner.captures_dir.join(id.as_str())
    }

    /// The free-space floor in bytes.
    pub fn min_free_bytes(&self) -> u64 {
        self.inner.min_free_bytes.load(Ordering::Relaxed)
    }

    /// Changes the free-space floor (e.g. on a config reload).
    pub fn set_min_free_bytes(&self, bytes: u64) {
        self.inner.min_free_bytes.store(bytes, Ordering::Relaxed);
    }

    /// Bytes available on the data filesystem.
    pub fn available_bytes(&self) -> Result<u64, StoreError> {
        available_bytes(&self.inner.captures_dir)
    }

    /// Fails with [`StoreError::LowDiskSpace`] when free space is below the floor.
    pub fn check_free_space(&self) -> Result<(), StoreError> {
        let floor = self.min_free_bytes();
        let available = self.available_bytes()?;
        if available < floor {
            Err(StoreError::LowDiskSpace { available, floor })
        } else {
            Ok(())
        }
    }

    /// Starts a capture of `subject` in `session` created at `created` (the caller's clock): a
    /// temporary folder to write files into. Refused when free space is below the floor. Nothing
    /// becomes visible until [`StagedCapture::commit`]; dropping it discards everything.
    pub fn stage(
        &self,
        subject: SubjectId,
        session: SessionId,
        created: Timestamp,
    ) -> Result<StagedCapture, StoreError> {
        self.check_free_space()?;
        let id = CaptureId::generate(created)?;
        let dir = self
            .inner
            .captures_dir
            .join(format!("{STAGING_PREFIX}{id}"));
        fs::create_dir(&dir).map_err(|e| StoreError::io(&dir, e))?;
        Ok(StagedCapture::new(
            self.clone(),
            id,
            subject,
            session,
            created,
            dir,
        ))
    }

    /// Stores a capture given as named byte buffers in one call: stages, writes each
    /// `(name, bytes)` (content type from the extension) and commits with `metadata`.
    pub fn store_capture<'a>(
        &self,
        subject: SubjectId,
        session: SessionId,
        created: Timestamp,
        files: impl IntoIterator<Item = (&'a str, &'a [u8])>,
        metadata: serde_json::Value,
    ) -> Result<CaptureId, StoreError> {
        let mut staged = self.stage(subject, session, created)?;
        for (name, bytes) in files {
            staged.write_file(name, bytes)?;
        }
        staged.commit(metadata)
    }

    /// Makes a staged folder the capture `record.id`: writes `capture.json`, fsyncs the files'
    /// folders, renames the folder to its final name, fsyncs the captures folder, then indexes it.
    pub(crate) fn commit_staged(
        &self,
        staging_dir: &Path,
        record: &CaptureRecord,
        sub_dirs: &BTreeSet<String>,
        synced: &BTreeSet<FileName>,
    ) -> Result<(), StoreError> {
        self.check_free_space()?;
        let manifest = crate::manifest::to_manifest_bytes(record)
            .map_err(|e| StoreError::io(&staging_dir.join(MANIFEST_NAME), io::Error::other(e)))?;
        let manifest_path = staging_dir.join(MANIFEST_NAME);
        let manifest_file = write_new(&manifest_path, &manifest)?;
        // Every entry of the folder exists now: fsync what is not durable yet — the files not
        // fsynced by their writers, `capture.json`, every folder — all at once (concurrent
        // fsyncs share the filesystem's journal commits), then rename.
        let mut syncs: Vec<(PathBuf, Option<File>)> = record
            .files
            .iter()
            .filter(|f| !synced.contains(&f.name))
            .map(|f| (staging_dir.join(f.name.to_relative_path()), None))
            .collect();
        syncs.push((manifest_path, Some(manifest_file)));
        syncs.extend(
            sub_dirs
                .iter()
                .map(|d| (staging_dir.join(d.split('/').collect::<PathBuf>()), None)),
        );
        syncs.push((staging_dir.to_owned(), None));
        fsync_all(syncs)?;

        let _writer = lock(&self.inner.writer);
        let final_dir = self.capture_dir(&record.id);
        rename_no_replace(staging_dir, &final_dir).map_err(|e| {
            if e.kind() == io::ErrorKind::AlreadyExists {
                StoreError::AlreadyExists(record.id.clone())
            } else {
                StoreError::io(&final_dir, e)
            }
        })?;
        fsync_dir(&self.inner.captures_dir)?;
        lock(&self.inner.index)
            .upsert(record)
            .map_err(|source| StoreError::IndexUpdate {
                id: record.id.clone(),
                source,
            })
    }

    /// One page of captures matching `filter`, newest first.
    pub fn list(&self, filter: &CaptureFilter, page: &PageRequest) -> Result<Page, StoreError> {
        if page.limit == 0 || page.limit > MAX_PAGE_LIMIT {
            return Err(StoreError::InvalidPageLimit(page.limit));
        }
        let mut items =
            lock(&self.inner.index).list(filter, page.after.as_ref(), page.limit + 1)?;
        let next = if items.len() > page.limit as usize {
            items.truncate(page.limit as usize);
            items.last().map(|last| PageCursor {
                created: last.created,
                id: last.id.clone(),
            })
        } else {
            None
        };
        Ok(Page { items, next })
    }

    /// A number that changes whenever the index does (a capture committed, deleted,
    /// quarantined or reconciled). Read it before a query: while it stays the same, the
    /// query's result stays current, so a caller may keep what it made of it (the HTTP layer
    /// keeps its serialised listings).
    pub fn index_generation(&self) -> u64 {
        self.inner.index_changes.load(Ordering::Acquire)
    }

    /// Every capture id matching `filter`, newest first (walks all pages).
    pub fn list_all_ids(&self, filter: &CaptureFilter) -> Result<Vec<CaptureId>, StoreError> {
        let mut out = Vec::new();
        let mut request = PageRequest::first(MAX_PAGE_LIMIT);
        loop {
            let page = self.list(filter, &request)?;
            out.extend(page.items.into_iter().map(|c| c.id));
            match page.next {
                Some(cursor) => request.after = Some(cursor),
                None => return Ok(out),
            }
        }
    }

    /// Number of captures matching `filter`.
    pub fn count(&self, filter: &CaptureFilter) -> Result<u64, StoreError> {
        Ok(lock(&self.inner.index).count(filter)?)
    }

    /// All subjects with captures, by id.
    pub fn subjects(&self) -> Result<Vec<SubjectSummary>, StoreError> {
        lock(&self.inner.index).subjects()
    }

    /// The sessions of `subject`, newest first.
    pub fn sessions(&self, subject: &SubjectId) -> Result<Vec<SessionSummary>, StoreError> {
        lock(&self.inner.index).sessions(subject)
    }

    /// The capture's `capture.json`, read from its folder (the truth, not the index).
    pub fn get(&self, id: &CaptureId) -> Result<CaptureRecord, StoreError> {
        let path = self.capture_dir(id).join(MANIFEST_NAME);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(if self.capture_dir(id).is_dir() {
                    StoreError::Corrupt {
                        id: id.clone(),
                        defect: Defect::MissingManifest,
                    }
                } else {
                    StoreError::NotFound(id.clone())
                });
            }
            Err(e) => return Err(StoreError::io(&path, e)),
        };
        let record =
            crate::manifest::parse_manifest(&bytes).map_err(|defect| StoreError::Corrupt {
                id: id.clone(),
                defect,
            })?;
        if &record.id != id {
            return Err(StoreError::Corrupt {
                id: id.clone(),
                defect: Defect::IdMismatch(record.id.to_string()),
            });
        }
        Ok(record)
    }

    /// Opens one file of a capture for reading, with its manifest entry.
    pub fn open_file(&self, id: &CaptureId, name: &str) -> Result<(File, FileEntry), StoreError> {
        let (path, entry) = self.locate_file(id, name)?;
        let file = File::open(&path).map_err(|e| StoreError::io(&path, e))?;
        Ok((file, entry))
    }

    /// Where one file of a capture is, with its manifest entry: the name is looked up in the
    /// capture's manifest and the path built from the manifest's entry, never from `name`.
    pub fn locate_file(
        &self,
        id: &CaptureId,
        name: &str,
    ) -> Result<(PathBuf, FileEntry), StoreError> {
        let record = self.get(id)?;
        let entry = record
            .file(name)
            .cloned()
            .ok_or_else(|| StoreError::FileNotFound {
                id: id.clone(),
                name: name.to_owned(),
            })?;
        let path = self.capture_dir(id).join(entry.name.to_relative_path());
        Ok((path, entry))
    }

    /// Checks every file of the capture against its checksum. A corrupt capture is moved to the
    /// quarantine, removed from the index and reported as [`StoreError::Corrupt`].
    pub fn verify(&self, id: &CaptureId) -> Result<CaptureRecord, StoreError> {
        let dir = self.capture_dir(id);
        if !dir.is_dir() {
            return Err(StoreError::NotFound(id.clone()));
        }
        match verify_folder(&dir, id, Verification::Checksums)? {
            Ok(record) => Ok(record),
            Err(defect) => {
                let _writer = lock(&self.inner.writer);
                self.inner.quarantine(id.as_str(), &defect)?;
                lock(&self.inner.index).remove(id)?;
                Err(StoreError::Corrupt {
                    id: id.clone(),
                    defect,
                })
            }
        }
    }

    /// Deletes a capture: its folder is renamed to a temporary name (durably), its index row is
    /// removed, then the folder's content is removed.
    pub fn delete(&self, id: &CaptureId) -> Result<(), StoreError> {
        let _writer = lock(&self.inner.writer);
        let dir = self.capture_dir(id);
        if !dir.is_dir() {
            return Err(StoreError::NotFound(id.clone()));
        }
        let doomed = self
            .inner
            .captures_dir
            .join(format!("{DELETING_PREFIX}{id}"));
        remove_tree(&doomed)?;
        rename_no_replace(&dir, &doomed).map_err(|e| StoreError::io(&dir, e))?;
        fsync_dir(&self.inner.captures_dir)?;
        lock(&self.inner.index).remove(id)?;
        remove_tree(&doomed)?;
        fsync_dir(&self.inner.captures_dir)
    }

    /// Re-runs reconciliation of the index with the folders while the store is in use (staging
    /// folders of captures in progress are left alone).
    pub fn reconcile(&self, verification: Verification) -> Result<ReconcileReport, StoreError> {
        self.inner.reconcile(verification, false)
    }

    /// Writes the capture as a tar archive to `out`: `<id>/capture.json` then every file, in
    /// manifest order, each checked against its size and SHA-256 while streaming (a mismatch
    /// fails with [`StoreError::Corrupt`] after the bad file was written). Returns `out`.
    pub fn export_tar<W: Write>(&self, id: &CaptureId, out: W) -> Result<W, StoreError> {
        let record = self.get(id)?;
        let dir = self.capture_dir(id);
        let mtime = record.created.unix_ms().div_euclid(1000).unsigned_abs();
        let mut builder = tar::Builder::new(out);
        let export_err = StoreError::Export;
        let manifest_path = dir.join(MANIFEST_NAME);
        let manifest = fs::read(&manifest_path).map_err(|e| StoreError::io(&manifest_path, e))?;
        let mut header = tar_header(manifest.len() as u64, mtime);
        builder
            .append_data(
                &mut header,
                format!("{id}/{MANIFEST_NAME}"),
                manifest.as_slice(),
            )
            .map_err(export_err)?;
        for entry in &record.files {
            let path = dir.join(entry.name.to_relative_path());
            let file = File::open(&path).map_err(|e| StoreError::io(&path, e))?;
            let actual = file.metadata().map_err(|e| StoreError::io(&path, e))?.len();
            if actual != entry.size {
                return Err(StoreError::Corrupt {
                    id: id.clone(),
                    defect: Defect::SizeMismatch {
                        name: entry.name.to_string(),
                        expected: entry.size,
                        actual,
                    },
                });
            }
            let mut reader = HashingReader {
                inner: file.take(entry.size),
                hasher: Sha256::new(),
                read: 0,
            };
            let mut header = tar_header(entry.size, mtime);
            let result =
                builder.append_data(&mut header, format!("{id}/{}", entry.name), &mut reader);
            if reader.read != entry.size {
                return Err(StoreError::Corrupt {
                    id: id.clone(),
                    defect: Defect::SizeMismatch {
                        name: entry.name.to_string(),
                        expected: entry.size,
                        actual: reader.read,
                    },
                });
            }
            result.map_err(export_err)?;
            let digest: [u8; 32] = reader.hasher.finalize().into();
            if digest != entry.sha256.0 {
                return Err(StoreError::Corrupt {
                    id: id.clone(),
                    defect: Defect::ChecksumMismatch(entry.name.to_string()),
                });
            }
        }
        builder.into_inner().map_err(export_err)
    }
}

/// Threads used to fsync a capture's files and folders at its commit.
const FSYNC_THREADS: usize = 8;

/// Fsyncs every path (files and folders; an already open file is synced through its handle), a
/// few at a time in parallel (concurrent fsyncs share journal commits; measured about twice
/// as fast as one after the other on ext4).
fn fsync_all(paths: Vec<(PathBuf, Option<File>)>) -> Result<(), StoreError> {
    let sync_one = |(path, file): &(PathBuf, Option<File>)| -> Result<(), StoreError> {
        match file {
            Some(file) => file.sync_all(),
            None => File::open(path).and_then(|f| f.sync_all()),
        }
        .map_err(|e| StoreError::io(path, e))
    };
    if paths.len() <= 1 {
        return paths.iter().try_for_each(sync_one);
    }
    let chunk = paths.len().div_ceil(FSYNC_THREADS);
    std::thread::scope(|scope| {
        let workers: Vec<_> = paths
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().try_for_each(sync_one)))
            .collect();
        let mut result = Ok(());
        for worker in workers {
            let outcome = worker
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            if result.is_ok() {
                result = outcome;
            }
        }
        result
    })
}

fn tar_header(size: u64, mtime: u64) -> tar::Header {
    let mut header = tar::Header::new_gnu();
    header.set_entry_type(tar::EntryType::Regular);
    header.set_size(size);
    header.set_mode(0o644);
    header.set_mtime(mtime);
    header.set_uid(0);
    header.set_gid(0);
    header
}

/// Counts and hashes what passes through.
struct HashingReader<R> {
    inner: R,
    hasher: Sha256,
    read: u64,
}

impl<R: Read> Read for HashingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        self.read += n as u64;
        Ok(n)
    }
}

impl Inner {
    fn reconcile(&self, level: Verification, startup: bool) -> Result<ReconcileReport, StoreError> {
        let _writer = lock(&self.writer);
        let mut report = ReconcileReport::empty();
        let mut folders = Vec::new();
        let entries =
            fs::read_dir(&self.captures_dir).map_err(|e| StoreError::io(&self.captures_dir, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| StoreError::io(&self.captures_dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let is_dir = entry
                .file_type()
                .map_err(|e| StoreError::io(&entry.path(), e))?
                .is_dir();
            if name.starts_with(STAGING_PREFIX) || name.starts_with(DELETING_PREFIX) {
                if startup {
                    remove_tree(&entry.path())?;
                    report.removed_temporary.push(name);
                }
                continue;
            }
            match CaptureId::new(name.as_str()) {
                Ok(id) if is_dir => folders.push(id),
                Ok(_) => {
                    let q = self.quarantine(&name, &Defect::NotADirectory)?;
                    report.quarantined.push(q);
                }
                Err(_) => {
                    let defect = if is_dir {
                        Defect::UnexpectedName
                    } else {
                        Defect::NotADirectory
                    };
                    let q = self.quarantine(&name, &defect)?;
                    report.quarantined.push(q);
                }
            }
        }
        if !report.removed_temporary.is_empty() {
            fsync_dir(&self.captures_dir)?;
        }

        let rows = lock(&self.index).all_rows()?;
        let mut rows: BTreeMap<String, crate::index::IndexRow> =
            rows.into_iter().map(|r| (r.id.clone(), r)).collect();
        let mut upserts = Vec::new();
        let mut removals = Vec::new();
        for id in folders {
            let row = rows.remove(id.as_str());
            match verify_folder(&self.captures_dir.join(id.as_str()), &id, level)? {
                Ok(record) => {
                    report.captures += 1;
                    if !row.is_some_and(|r| r.matches(&record)) {
                        upserts.push(record);
                    }
                }
                Err(defect) => {
                    let q = self.quarantine(id.as_str(), &defect)?;
                    report.quarantined.push(q);
                    if row.is_some() {
                        removals.push(id.to_string());
                    }
                }
            }
        }
        removals.extend(rows.into_keys());
        report.rows_written = upserts.len();
        report.rows_removed = removals.len();
        if !upserts.is_empty() || !removals.is_empty() {
            lock(&self.index).apply(&upserts, &removals)?;
        }
        Ok(report)
    }

    /// Moves `captures/<name>` to the quarantine with a reason file beside it.
    fn quarantine(&self, name: &str, defect: &Defect) -> Result<Quarantined, StoreError> {
        let from = self.captures_dir.join(name);
        let base = name.trim_start_matches('.');
        let base = if base.is_empty() { "unnamed" } else { base };
        for n in 0u32..10_000 {
            let target = if n == 0 {
                base.to_owned()
            } else {
                format!("{base}.{n}")
            };
            let to = self.quarantine_dir.join(&target);
            let reason_path = self.quarantine_dir.join(format!("{target}.reason.txt"));
            if fs::symlink_metadata(&to).is_ok() || fs::symlink_metadata(&reason_path).is_ok() {
                continue;
            }
            let reason = format!("{name}: {defect}\n");
            write_new_durable(&reason_path, reason.as_bytes())?;
            match rename_no_replace(&from, &to) {
                Ok(()) => {}
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    let _ = fs::remove_file(&reason_path);
                    continue;
                }
                Err(e) => return Err(StoreError::io(&from, e)),
            }
            fsync_dir(&self.quarantine_dir)?;
            fsync_dir(&self.captures_dir)?;
            return Ok(Quarantined {
                original_name: name.to_owned(),
                quarantine_name: target,
                defect: defect.clone(),
            });
        }
        Err(StoreError::io(
            &from,
            io::Error::other("no free name in the quarantine folder"),
        ))
    }
}

/// Checks what a staged write may be called: a valid name, not the manifest, not already written
/// and not clashing with a folder or file of the capture.
pub(crate) fn check_new_name(
    name: &str,
    content_type: &str,
    is_file: impl Fn(&FileName) -> bool,
    dirs: &BTreeSet<String>,
) -> Result<FileName, StoreError> {
    let name = FileName::new(name)?;
    if name.as_str() == MANIFEST_NAME {
        return Err(StoreError::ReservedFileName(name.into()));
    }
    check_content_type(content_type)?;
    let clashes = is_file(&name)
        || dirs.contains(name.as_str())
        || name
            .parent_dirs()
            .iter()
            .any(|d| FileName::new(*d).is_ok_and(|d| is_file(&d)));
    if clashes {
        return Err(StoreError::DuplicateFile(name.into()));
    }
    Ok(name)
}
