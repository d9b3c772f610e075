//! A capture being written: a temporary folder (`captures/.tmp-<id>`) that the caller fills
//! through [`StagedCapture`], each file hashed while written, then committed atomically with its
//! metadata (every file fsynced first). Until the commit nothing is visible; a dropped or failed staged
//! capture removes its folder, and startup removes any left by a crash.
//!
//! Files are written either in one call ([`StagedCapture::write_file`], fsynced by the commit,
//! all together) or through a [`FileSink`] ([`StagedCapture::create_file`]) that may be filled
//! and fsynced on another thread while the capture goes on (a frame encoded while the next
//! slides are grabbed, outputs encoded in parallel) and handed back as a [`WrittenFile`]. The
//! commit refuses while a created file has not been handed back.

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

/// Bytes a [`FileSink`] gathers before hashing and writing them (fewer, larger writes).
const SINK_BUFFER: usize = 256 * 1024;

/// One file of a staged capture being written: hashes and counts what passes through,
/// buffered. `Send`, so it can be filled on another thread; [`FileSink::finish`] fsyncs it
/// and gives the [`WrittenFile`] to hand back with [`StagedCapture::add_written`].
pub struct FileSink {
    file: File,
    path: PathBuf,
    staging: PathBuf,
    name: FileName,
    content_type: String,
    hasher: Sha256,
    size: u64,
    buffer: Vec<u8>,
}

impl std::fmt::Debug for FileSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FileSink")
            .field("path", &self.path)
            .field("size", &self.size)
            .finish_non_exhaustive()
    }
}

impl FileSink {
    /// The file's name inside the capture.
    pub fn name(&self) -> &FileName {
        &self.name
    }

    fn write_through(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.hasher.update(bytes);
        self.file.write_all(bytes)?;
        self.size += bytes.len() as u64;
        Ok(())
    }

    fn drain(&mut self) -> io::Result<()> {
        if !self.buffer.is_empty() {
            let buffer = std::mem::take(&mut self.buffer);
            let written = self.write_through(&buffer);
            self.buffer = buffer;
            self.buffer.clear();
            written?;
        }
        Ok(())
    }

    /// Writes `pieces` (in order, after what is buffered) hashing them on this thread while
    /// a second thread writes them to the file: for large files whose bytes are already in
    /// memory, the two passes over them overlap instead of following each other.
    pub fn write_pieces(&mut self, pieces: &[&[u8]]) -> io::Result<()> {
        self.drain()?;
        let Self {
            file, hasher, size, ..
        } = self;
        std::thread::scope(|scope| {
            let writer = scope.spawn(|| pieces.iter().try_for_each(|piece| file.write_all(piece)));
            for piece in pieces {
                hasher.update(piece);
                *size += piece.len() as u64;
            }
            writer
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("the file writer panicked")))
        })
    }

    /// Writes what is buffered and closes the file without fsyncing it: the commit fsyncs
    /// it, together with the capture's other files not fsynced yet (concurrent fsyncs share
    /// the filesystem's journal commits). For a file finished just before the commit.
    pub fn close(mut self) -> Result<WrittenFile, StoreError> {
        self.drain().map_err(|e| StoreError::io(&self.path, e))?;
        Ok(self.into_written(false))
    }

    /// Writes what is buffered and fsyncs the file: its content is durable, and the commit
    /// does not fsync it again.
    pub fn finish(mut self) -> Result<WrittenFile, StoreError> {
        self.drain()
            .and_then(|()| self.file.sync_all())
            .map_err(|e| StoreError::io(&self.path, e))?;
        Ok(self.into_written(true))
    }

    fn into_written(self, synced: bool) -> WrittenFile {
        WrittenFile {
            staging: self.staging,
            entry: FileEntry {
                name: self.name,
                size: self.size,
                content_type: self.content_type,
                sha256: Sha256Digest(self.hasher.finalize().into()),
            },
            synced,
        }
    }
}

impl Write for FileSink {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        if self.buffer.len() + bytes.len() > SINK_BUFFER {
            self.drain()?;
        }
        if bytes.len() >= SINK_BUFFER {
            self.write_through(bytes)?;
        } else {
            if self.buffer.capacity() == 0 {
                self.buffer.reserve_exact(SINK_BUFFER);
            }
            self.buffer.extend_from_slice(bytes);
        }
        Ok(bytes.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.drain()
    }
}

/// A file finished through a [`FileSink`]: what the capture's `capture.json` will list.
#[derive(Debug, Clone)]
pub struct WrittenFile {
    staging: PathBuf,
    entry: FileEntry,
    synced: bool,
}

impl WrittenFile {
    /// Name, size, content type and checksum.
    pub fn entry(&self) -> &FileEntry {
        &self.entry
    }
}

/// A capture being written. Create with [`Store::stage`]; finish with [`StagedCapture::commit`].
pub struct StagedCapture {
    store: Store,
    id: CaptureId,
    subject: SubjectId,
    session: SessionId,
    created: Timestamp,
    dir: PathBuf,
    files: BTreeMap<FileName, FileEntry>,
    /// Files already fsynced (finished through a [`FileSink`]).
    synced: BTreeSet<FileName>,
    /// Files created with [`StagedCapture::create_file`] and not yet handed back.
    pending: BTreeSet<FileName>,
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
            synced: BTreeSet::new(),
            pending: BTreeSet::new(),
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
        self.write_with(name, content_type, |sink| sink.write_all(bytes))
    }

    /// Copies everything `reader` yields into file `name` (content type guessed when `None`).
    pub fn write_from_reader(
        &mut self,
        name: &str,
        content_type: Option<&str>,
        mut reader: impl Read,
    ) -> Result<&FileEntry, StoreError> {
        let guessed = FileName::new(name)?.guess_content_type();
        self.write_with(name, content_type.unwrap_or(guessed), |sink| {
            io::copy(&mut reader, sink).map(|_| ())
        })
    }

    /// Creates file `name` (content type guessed when `None`) and returns its sink, to be
    /// filled (on any thread), [finished](FileSink::finish) and handed back with
    /// [`add_written`](Self::add_written) before the commit.
    pub fn create_file(
        &mut self,
        name: &str,
        content_type: Option<&str>,
    ) -> Result<FileSink, StoreError> {
        let guessed = FileName::new(name)?.guess_content_type();
        let content_type = content_type.unwrap_or(guessed);
        let name = check_new_name(
            name,
            content_type,
            |f| self.files.contains_key(f) || self.pending.contains(f),
            &self.dirs,
        )?;
        self.store.check_free_space()?;
        for parent in name.parent_dirs() {
            if !self.dirs.contains(parent) {
                let path = self.dir.join(parent.split('/').collect::<PathBuf>());
                fs::create_dir(&path).map_err(|e| StoreError::io(&path, e))?;
                self.dirs.insert(parent.to_owned());
            }
        }
        let path = self.dir.join(name.to_relative_path());
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| StoreError::io(&path, e))?;
        self.pending.insert(name.clone());
        Ok(FileSink {
            file,
            path,
            staging: self.dir.clone(),
            name,
            content_type: content_type.to_owned(),
            hasher: Sha256::new(),
            size: 0,
            buffer: Vec::new(),
        })
    }

    /// Records a file finished through a sink this capture created.
    pub fn add_written(&mut self, written: WrittenFile) -> Result<&FileEntry, StoreError> {
        let name = written.entry.name.clone();
        if written.staging != self.dir || !self.pending.remove(&name) {
            return Err(StoreError::ForeignFile(name.into()));
        }
        if written.synced {
            self.synced.insert(name.clone());
        }
        Ok(self.files.entry(name).or_insert(written.entry))
    }

    fn write_with(
        &mut self,
        name: &str,
        content_type: &str,
        fill: impl FnOnce(&mut FileSink) -> io::Result<()>,
    ) -> Result<&FileEntry, StoreError> {
        let mut sink = self.create_file(name, Some(content_type))?;
        // Not fsynced here: commit fsyncs all such files together, in parallel, which lets
        // the filesystem share journal commits between them.
        let filled = fill(&mut sink).map_err(|e| StoreError::io(&sink.path, e));
        let (path, name) = (sink.path.clone(), sink.name.clone());
        match filled.and_then(|()| sink.close()) {
            Ok(written) => self.add_written(written),
            Err(e) => {
                // Best effort: the whole staging folder goes when this capture is dropped.
                let _ = fs::remove_file(&path);
                self.pending.remove(&name);
                Err(e)
            }
        }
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
        if let Some(unfinished) = self.pending.first() {
            return Err(StoreError::UnfinishedFile(unfinished.as_str().to_owned()));
        }
        let result = self
            .store
            .commit_staged(&self.dir, &record, &self.dirs, &self.synced);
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
