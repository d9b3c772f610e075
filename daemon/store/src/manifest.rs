//! `capture.json`, the manifest the store writes into every capture folder (the truth the index
//! is rebuilt from), and verification of a folder against it: listed files present with their
//! sizes (and, on request, their SHA-256), nothing unlisted, nothing that is not a regular file.

use std::collections::BTreeSet;
use std::fmt;
use std::fs;
use std::io::{self, Read};
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Defect, StoreError};
use crate::ids::{CaptureId, SessionId, SubjectId};
use crate::names::{FileName, MANIFEST_NAME};
use crate::time::Timestamp;

/// The `format` field of every `capture.json`.
pub const MANIFEST_FORMAT: &str = "rigd-capture";
/// The schema version this store writes and reads.
pub const MANIFEST_SCHEMA_VERSION: u32 = 1;

/// A SHA-256 digest, written in `capture.json` as 64 lower-case hex digits.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Sha256Digest(pub [u8; 32]);

impl Sha256Digest {
    /// Lower-case hex.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The digest of `bytes`.
    pub fn of(bytes: &[u8]) -> Self {
        Self(Sha256::digest(bytes).into())
    }
}

impl fmt::Debug for Sha256Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Sha256Digest({})", self.to_hex())
    }
}

impl fmt::Display for Sha256Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_hex())
    }
}

impl TryFrom<String> for Sha256Digest {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        let b = s.as_bytes();
        if b.len() != 64 {
            return Err(format!(
                "sha256 must be 64 hex digits, got {} characters",
                b.len()
            ));
        }
        let mut out = [0u8; 32];
        for (i, pair) in b.chunks_exact(2).enumerate() {
            let hex = |c: u8| match c {
                b'0'..=b'9' => Ok(c - b'0'),
                b'a'..=b'f' => Ok(c - b'a' + 10),
                _ => Err(format!("sha256 must be lower-case hex: {s:?}")),
            };
            out[i] = hex(pair[0])? << 4 | hex(pair[1])?;
        }
        Ok(Self(out))
    }
}

impl From<Sha256Digest> for String {
    fn from(d: Sha256Digest) -> String {
        d.to_hex()
    }
}

/// One file of a capture as recorded in `capture.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    /// Name inside the capture folder.
    pub name: FileName,
    /// Size in bytes.
    pub size: u64,
    /// MIME type.
    pub content_type: String,
    /// SHA-256 of the content.
    pub sha256: Sha256Digest,
}

/// The parsed content of a capture's `capture.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureRecord {
    /// The capture.
    pub id: CaptureId,
    /// Who was captured.
    pub subject: SubjectId,
    /// Which visit.
    pub session: SessionId,
    /// When, as given by the caller at staging.
    pub created: Timestamp,
    /// The caller's metadata: codec and pattern, calibration snapshot or id, timings, quality.
    pub metadata: serde_json::Map<String, serde_json::Value>,
    /// Every file in the folder except `capture.json`, sorted by name.
    pub files: Vec<FileEntry>,
}

impl CaptureRecord {
    /// Sum of the file sizes (without `capture.json`).
    pub fn total_bytes(&self) -> u64 {
        self.files.iter().map(|f| f.size).sum()
    }

    /// The entry for `name`.
    pub fn file(&self, name: &str) -> Option<&FileEntry> {
        self.files.iter().find(|f| f.name.as_str() == name)
    }
}

/// The JSON shape of `capture.json`.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestJson {
    format: String,
    schema_version: u32,
    id: CaptureId,
    subject: SubjectId,
    session: SessionId,
    /// RFC 3339, for people; `created_unix_ms` is authoritative.
    created: String,
    created_unix_ms: i64,
    metadata: serde_json::Map<String, serde_json::Value>,
    files: Vec<FileEntry>,
}

/// Serializes a record as `capture.json` (pretty, trailing newline).
pub(crate) fn to_manifest_bytes(record: &CaptureRecord) -> Result<Vec<u8>, serde_json::Error> {
    let json = ManifestJson {
        format: MANIFEST_FORMAT.to_owned(),
        schema_version: MANIFEST_SCHEMA_VERSION,
        id: record.id.clone(),
        subject: record.subject.clone(),
        session: record.session.clone(),
        created: record.created.to_rfc3339(),
        created_unix_ms: record.created.unix_ms(),
        metadata: record.metadata.clone(),
        files: record.files.clone(),
    };
    let mut bytes = serde_json::to_vec_pretty(&json)?;
    bytes.push(b'\n');
    Ok(bytes)
}

/// Parses `capture.json` bytes, checking format, schema and internal consistency.
pub(crate) fn parse_manifest(bytes: &[u8]) -> Result<CaptureRecord, Defect> {
    #[derive(Deserialize)]
    struct Head {
        format: Option<String>,
        schema_version: Option<u32>,
    }
    let head: Head =
        serde_json::from_slice(bytes).map_err(|e| Defect::UnparseableManifest(e.to_string()))?;
    if head.format.as_deref() != Some(MANIFEST_FORMAT) {
        return Err(Defect::UnparseableManifest(format!(
            "format is {:?}, expected {MANIFEST_FORMAT:?}",
            head.format
        )));
    }
    match head.schema_version {
        Some(MANIFEST_SCHEMA_VERSION) => {}
        Some(v) => return Err(Defect::UnsupportedSchema(v)),
        None => return Err(Defect::UnparseableManifest("no schema_version".into())),
    }
    let json: ManifestJson =
        serde_json::from_slice(bytes).map_err(|e| Defect::UnparseableManifest(e.to_string()))?;
    let created = Timestamp::from_unix_ms(json.created_unix_ms)
        .map_err(|e| Defect::UnparseableManifest(e.to_string()))?;
    if created.to_rfc3339() != json.created {
        return Err(Defect::UnparseableManifest(
            "created and created_unix_ms disagree".into(),
        ));
    }
    let mut names = BTreeSet::new();
    for f in &json.files {
        if f.name.as_str() == MANIFEST_NAME {
            return Err(Defect::UnparseableManifest(
                "lists capture.json itself".into(),
            ));
        }
        if !names.insert(f.name.as_str()) {
            return Err(Defect::UnparseableManifest(format!(
                "lists {} twice",
                f.name
            )));
        }
    }
    Ok(CaptureRecord {
        id: json.id,
        subject: json.subject,
        session: json.session,
        created,
        metadata: json.metadata,
        files: json.files,
    })
}

/// How thoroughly to check a capture folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Verification {
    /// Manifest parses; exactly the listed files exist, as regular files of the listed sizes.
    #[default]
    Sizes,
    /// As `Sizes`, and every file's SHA-256 matches (reads all data).
    Checksums,
}

/// Outcome of checking a folder: its record, or why it is not a valid capture. The outer error is
/// for I/O failures that say nothing about the capture itself.
pub(crate) type FolderCheck = Result<Result<CaptureRecord, Defect>, StoreError>;

/// Checks the capture folder `dir` named `id`.
pub(crate) fn verify_folder(dir: &Path, id: &CaptureId, level: Verification) -> FolderCheck {
    let manifest_path = dir.join(MANIFEST_NAME);
    let bytes = match fs::read(&manifest_path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Err(Defect::MissingManifest)),
        Err(e) => return Err(StoreError::io(&manifest_path, e)),
    };
    let record = match parse_manifest(&bytes) {
        Ok(r) => r,
        Err(d) => return Ok(Err(d)),
    };
    if &record.id != id {
        return Ok(Err(Defect::IdMismatch(record.id.to_string())));
    }
    // Every entry on disk must be the manifest, a listed file or a parent folder of one.
    let mut expected_dirs = BTreeSet::new();
    for f in &record.files {
        expected_dirs.extend(f.name.parent_dirs().into_iter().map(str::to_owned));
    }
    let mut found_files = BTreeSet::new();
    if let Some(defect) = walk(dir, "", &expected_dirs, &mut found_files)? {
        return Ok(Err(defect));
    }
    for f in &record.files {
        if !found_files.remove(f.name.as_str()) {
            return Ok(Err(Defect::MissingFile(f.name.to_string())));
        }
    }
    found_files.remove(MANIFEST_NAME);
    if let Some(extra) = found_files.into_iter().next() {
        return Ok(Err(Defect::UnlistedEntry(extra)));
    }
    for f in &record.files {
        let path = dir.join(f.name.to_relative_path());
        let meta = fs::symlink_metadata(&path).map_err(|e| StoreError::io(&path, e))?;
        if meta.len() != f.size {
            return Ok(Err(Defect::SizeMismatch {
                name: f.name.to_string(),
                expected: f.size,
                actual: meta.len(),
            }));
        }
        if level == Verification::Checksums && hash_file(&path)? != f.sha256 {
            return Ok(Err(Defect::ChecksumMismatch(f.name.to_string())));
        }
    }
    Ok(Ok(record))
}

/// Collects the regular files under `dir` (relative names with `/`), reporting the first entry
/// that is neither a regular file nor an expected folder.
fn walk(
    dir: &Path,
    prefix: &str,
    expected_dirs: &BTreeSet<String>,
    files: &mut BTreeSet<String>,
) -> Result<Option<Defect>, StoreError> {
    let entries = fs::read_dir(dir).map_err(|e| StoreError::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| StoreError::io(dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else {
            return Ok(Some(Defect::UnlistedEntry(
                name.to_string_lossy().into_owned(),
            )));
        };
        let rel = if prefix.is_empty() {
            name.to_owned()
        } else {
            format!("{prefix}/{name}")
        };
        let kind = entry
            .file_type()
            .map_err(|e| StoreError::io(&entry.path(), e))?;
        if kind.is_dir() {
            if !expected_dirs.contains(&rel) {
                return Ok(Some(Defect::UnlistedEntry(rel)));
            }
            if let Some(d) = walk(&entry.path(), &rel, expected_dirs, files)? {
                return Ok(Some(d));
            }
        } else if kind.is_file() {
            files.insert(rel);
        } else {
            return Ok(Some(Defect::NotARegularFile(rel)));
        }
    }
    Ok(None)
}

/// SHA-256 of a file's content.
pub(crate) fn hash_file(path: &Path) -> Result<Sha256Digest, StoreError> {
    let mut file = fs::File::open(path).map_err(|e| StoreError::io(path, e))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 256 * 1024];
    loop {
        let n = match file.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(StoreError::io(path, e)),
        };
        hasher.update(&buf[..n]);
    }
    Ok(Sha256Digest(hasher.finalize().into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> CaptureRecord {
        let created = Timestamp::from_unix_ms(1_797_163_262_345).unwrap();
        CaptureRecord {
            id: CaptureId::from_parts(created, 7),
            subject: SubjectId::new("anna").unwrap(),
            session: SessionId::new("visit-1").unwrap(),
            created,
            metadata: serde_json::json!({"codec": "phase-shift"})
                .as_object()
                .unwrap()
                .clone(),
            files: vec![FileEntry {
                name: FileName::new("depth.tiff").unwrap(),
                size: 3,
                content_type: "image/tiff".into(),
                sha256: Sha256Digest::of(b"abc"),
            }],
        }
    }

    #[test]
    fn manifest_round_trips() {
        let r = record();
        let bytes = to_manifest_bytes(&r).unwrap();
        assert_eq!(parse_manifest(&bytes).unwrap(), r);
        let text = String::from_utf8(bytes).unwrap();
        assert!(text.contains("\"format\": \"rigd-capture\""));
        assert!(text.contains(
            "\"sha256\": \"ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad\""
        ));
    }

    #[test]
    fn bad_manifests_are_defects() {
        assert!(matches!(
            parse_manifest(b"{"),
            Err(Defect::UnparseableManifest(_))
        ));
        assert!(matches!(
            parse_manifest(br#"{"format":"other","schema_version":1}"#),
            Err(Defect::UnparseableManifest(_))
        ));
        assert_eq!(
            parse_manifest(br#"{"format":"rigd-capture","schema_version":9}"#),
            Err(Defect::UnsupportedSchema(9))
        );
        let good = String::from_utf8(to_manifest_bytes(&record()).unwrap()).unwrap();
        let traversal = good.replace("\"depth.tiff\"", "\"../depth.tiff\"");
        assert!(matches!(
            parse_manifest(traversal.as_bytes()),
            Err(Defect::UnparseableManifest(_))
        ));
        let bad_hash = good.replace("ba7816bf", "BA7816BF");
        assert!(parse_manifest(bad_hash.as_bytes()).is_err());
        let bad_time = good.replace("12:01:02.345Z", "12:01:03.345Z");
        assert!(parse_manifest(bad_time.as_bytes()).is_err());
    }
}
