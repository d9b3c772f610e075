//! Integration tests of the store through its public API: commit and read back, listing with
//! filters and pages, delete, export, and every kind of bad input and damaged state the startup
//! reconciliation must repair (corrupt manifests, checksum and size mismatches, leftover temporary
//! folders, missing, corrupt and old-schema indexes, the free-space floor, a full disk).
// Test helpers outside #[test] functions unwrap too: a panic is the test failing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};

use rig_store::{
    CaptureFilter, CaptureId, Defect, IndexState, PageRequest, SessionId, Store, StoreConfig,
    StoreError, SubjectId, Timestamp, Verification,
};
use serde_json::json;

const T0: i64 = 1_797_163_262_345; // 2026-12-13T12:01:02.345Z

fn config(root: &Path) -> StoreConfig {
    StoreConfig {
        root: root.to_owned(),
        min_free_bytes: 0,
        startup_verification: Verification::Sizes,
    }
}

fn open(root: &Path) -> Store {
    Store::open(config(root)).unwrap()
}

fn ts(ms: i64) -> Timestamp {
    Timestamp::from_unix_ms(ms).unwrap()
}

fn subject(s: &str) -> SubjectId {
    SubjectId::new(s).unwrap()
}

fn session(s: &str) -> SessionId {
    SessionId::new(s).unwrap()
}

/// Commits a capture with two files; returns its id.
fn commit_one(store: &Store, subj: &str, sess: &str, created_ms: i64) -> CaptureId {
    let mut staged = store
        .stage(subject(subj), session(sess), ts(created_ms))
        .unwrap();
    staged.write_file("depth.tiff", b"depth data").unwrap();
    staged
        .write_file(
            "frames/000.png",
            format!("frame of {subj} at {created_ms}").as_bytes(),
        )
        .unwrap();
    staged
        .commit(json!({"codec": "phase-shift", "quality": {"coverage": 0.93}}))
        .unwrap()
}

/// The entries of `dir`, sorted by name.
fn sorted_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

/// Commits `N` captures of subject `anna`, session `v`, 1 ms apart from `T0`.
fn commit_anna<const N: usize>(store: &Store) -> [CaptureId; N] {
    std::array::from_fn(|i| commit_one(store, "anna", "v", T0 + i as i64))
}

fn capture_dirs(root: &Path) -> Vec<String> {
    sorted_names(&root.join("captures"))
}

/// A new store in a new temporary folder.
fn fresh() -> (tempfile::TempDir, Store) {
    let dir = tempfile::tempdir().unwrap();
    let store = open(dir.path());
    (dir, store)
}

/// Every listed capture id, newest first.
fn all_ids(store: &Store) -> Vec<CaptureId> {
    store.list_all_ids(&CaptureFilter::default()).unwrap()
}

#[test]
fn commit_then_get_verify_and_list() {
    let (dir, store) = fresh();
    let id = commit_one(&store, "anna", "visit-1", T0);
    assert!(id.as_str().starts_with("20261213T120102Z-"));

    let record = store.get(&id).unwrap();
    assert_eq!(record.subject.as_str(), "anna");
    assert_eq!(record.session.as_str(), "visit-1");
    assert_eq!(record.created.unix_ms(), T0);
    assert_eq!(record.metadata["codec"], "phase-shift");
    let names: Vec<&str> = record.files.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["depth.tiff", "frames/000.png"]);
    assert_eq!(record.files[0].content_type, "image/tiff");
    assert_eq!(record.files[0].size, 10);
    assert_eq!(
        record.files[0].sha256,
        rig_store::Sha256Digest::of(b"depth data")
    );
    assert_eq!(store.verify(&id).unwrap(), record);

    // capture.json is on disk with the documented fields.
    let manifest: serde_json::Value =
        serde_json::from_slice(&fs::read(store.capture_dir(&id).join("capture.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["format"], "rigd-capture");
    assert_eq!(manifest["schema_version"], 1);
    assert_eq!(manifest["created"], "2026-12-13T12:01:02.345Z");
    assert_eq!(manifest["files"][1]["name"], "frames/000.png");

    let page = store
        .list(&CaptureFilter::default(), &PageRequest::first(10))
        .unwrap();
    assert_eq!(page.items.len(), 1);
    assert_eq!(page.items[0].id, id);
    assert_eq!(page.items[0].file_count, 2);
    assert_eq!(page.items[0].metadata["quality"]["coverage"], 0.93);
    assert!(page.next.is_none());

    let (mut file, entry) = store.open_file(&id, "depth.tiff").unwrap();
    let mut content = Vec::new();
    file.read_to_end(&mut content).unwrap();
    assert_eq!(content, b"depth data");
    assert_eq!(entry.size, 10);
    assert!(matches!(
        store.open_file(&id, "nope.png"),
        Err(StoreError::FileNotFound { .. })
    ));
    // Only the committed folder is visible; no staging left.
    assert_eq!(capture_dirs(dir.path()), [id.to_string()]);
}

#[test]
fn listing_filters_and_pages() {
    let (_dir, store) = fresh();
    let mut all = Vec::new();
    for i in 0..25i64 {
        let subj = if i % 2 == 0 { "anna" } else { "ben" };
        let sess = format!("visit-{}", i / 10);
        all.push((commit_one(&store, subj, &sess, T0 + i * 60_000), subj, i));
    }
    // Two captures in the same millisecond are still ordered deterministically.
    all.push((
        commit_one(&store, "anna", "visit-2", T0 + 24 * 60_000),
        "anna",
        24,
    ));

    let everything = all_ids(&store);
    assert_eq!(everything.len(), 26);
    // Pages of 7 walk the same sequence, without gaps or repeats.
    let mut paged = Vec::new();
    let mut request = PageRequest::first(7);
    loop {
        let page = store.list(&CaptureFilter::default(), &request).unwrap();
        assert!(page.items.len() <= 7);
        paged.extend(page.items.iter().map(|c| c.id.clone()));
        match page.next {
            Some(c) => request.after = Some(c.to_string().parse().unwrap()),
            None => break,
        }
    }
    assert_eq!(paged, everything);
    // Newest first.
    let created: Vec<i64> = everything
        .iter()
        .map(|id| store.get(id).unwrap().created.unix_ms())
        .collect();
    assert!(created.windows(2).all(|w| w[0] >= w[1]));

    let anna = CaptureFilter {
        subject: Some(subject("anna")),
        ..Default::default()
    };
    assert_eq!(store.count(&anna).unwrap(), 14);
    let range = CaptureFilter {
        subject: Some(subject("ben")),
        created_from: Some(ts(T0 + 5 * 60_000)),
        created_before: Some(ts(T0 + 15 * 60_000)),
        ..Default::default()
    };
    let ids = store.list_all_ids(&range).unwrap();
    let expected: Vec<CaptureId> = {
        let mut v: Vec<_> = all
            .iter()
            .filter(|(_, s, i)| *s == "ben" && (5..15).contains(i))
            .map(|(id, _, _)| id.clone())
            .collect();
        v.reverse();
        v
    };
    assert_eq!(ids, expected);
    assert_eq!(ids.len(), 5);

    let by_session = CaptureFilter {
        session: Some(session("visit-2")),
        ..Default::default()
    };
    assert_eq!(store.count(&by_session).unwrap(), 6);

    let subjects = store.subjects().unwrap();
    assert_eq!(subjects.len(), 2);
    assert_eq!(subjects[0].subject.as_str(), "anna");
    assert_eq!(subjects[0].capture_count, 14);
    assert_eq!(subjects[0].session_count, 3);
    let sessions = store.sessions(&subject("ben")).unwrap();
    let names: Vec<&str> = sessions.iter().map(|s| s.session.as_str()).collect();
    assert_eq!(names, ["visit-2", "visit-1", "visit-0"]);
    assert_eq!(sessions[2].capture_count, 5);

    assert!(matches!(
        store.list(&CaptureFilter::default(), &PageRequest::first(0)),
        Err(StoreError::InvalidPageLimit(0))
    ));
    assert!(matches!(
        store.list(&CaptureFilter::default(), &PageRequest::first(1001)),
        Err(StoreError::InvalidPageLimit(1001))
    ));
}

#[test]
fn store_capture_commits_named_buffers() {
    let (dir, store) = fresh();
    let id = store
        .store_capture(
            subject("anna"),
            session("v"),
            ts(T0),
            [
                ("mask.png", b"m".as_slice()),
                ("truth/depth.tiff", b"dd".as_slice()),
            ],
            json!({"codec": "seed"}),
        )
        .unwrap();
    let record = store.verify(&id).unwrap();
    assert_eq!(record.files.len(), 2);
    assert_eq!(record.total_bytes(), 3);
    assert!(
        store
            .store_capture(
                subject("anna"),
                session("v"),
                ts(T0),
                [("../x.png", b"m".as_slice())],
                json!({}),
            )
            .is_err()
    );
    assert_eq!(capture_dirs(dir.path()), [id.to_string()]);
}

#[test]
fn index_generation_changes_with_every_change_to_the_listing_and_only_then() {
    let (dir, store) = fresh();
    let g0 = store.index_generation();
    let first = commit_one(&store, "anna", "v", T0);
    let g1 = store.index_generation();
    assert_ne!(g1, g0, "a commit changes it");
    // Reads leave it alone.
    all_ids(&store);
    store.get(&first).unwrap();
    store.verify(&first).unwrap();
    assert_eq!(store.index_generation(), g1);
    let second = commit_one(&store, "anna", "v", T0 + 1000);
    let g2 = store.index_generation();
    assert_ne!(g2, g1);
    store.delete(&second).unwrap();
    let g3 = store.index_generation();
    assert_ne!(g3, g2, "a deletion changes it");
    // A capture removed behind the store's back is unlisted by reconciliation: a change.
    fs::remove_dir_all(dir.path().join("captures").join(first.as_str())).unwrap();
    store.reconcile(Verification::Sizes).unwrap();
    assert_ne!(store.index_generation(), g3);
    assert!(all_ids(&store).is_empty());
}

#[test]
fn delete_removes_folder_and_row() {
    let (dir, store) = fresh();
    let keep = commit_one(&store, "anna", "v", T0);
    let gone = commit_one(&store, "anna", "v", T0 + 1000);
    store.delete(&gone).unwrap();
    assert_eq!(capture_dirs(dir.path()), [keep.to_string()]);
    assert_eq!(all_ids(&store), std::slice::from_ref(&keep));
    assert!(matches!(store.get(&gone), Err(StoreError::NotFound(_))));
    assert!(matches!(store.delete(&gone), Err(StoreError::NotFound(_))));
    drop(store);
    // A deletion interrupted after its rename is finished at startup.
    fs::rename(
        dir.path().join("captures").join(keep.as_str()),
        dir.path().join("captures").join(format!(".del-{keep}")),
    )
    .unwrap();
    let store = open(dir.path());
    assert!(capture_dirs(dir.path()).is_empty());
    assert!(all_ids(&store).is_empty());
    assert_eq!(store.startup_report().removed_temporary.len(), 1);
    assert_eq!(store.startup_report().rows_removed, 1);
}

#[test]
fn export_is_a_tar_with_every_file() {
    let (_dir, store) = fresh();
    let id = commit_one(&store, "anna", "v", T0);
    let archive = store.export_tar(&id, Vec::new()).unwrap();
    let mut tar = tar::Archive::new(archive.as_slice());
    let mut seen = Vec::new();
    for entry in tar.entries().unwrap() {
        let mut entry = entry.unwrap();
        let path = entry.path().unwrap().to_string_lossy().into_owned();
        let mut content = Vec::new();
        entry.read_to_end(&mut content).unwrap();
        if path.ends_with("depth.tiff") {
            assert_eq!(content, b"depth data");
        }
        if path.ends_with("capture.json") {
            let v: serde_json::Value = serde_json::from_slice(&content).unwrap();
            assert_eq!(v["id"], id.as_str());
        }
        seen.push(path);
    }
    assert_eq!(
        seen,
        [
            format!("{id}/capture.json"),
            format!("{id}/depth.tiff"),
            format!("{id}/frames/000.png")
        ]
    );

    // A grown file is caught before streaming it.
    let path = store.capture_dir(&id).join("depth.tiff");
    fs::write(&path, b"depth data and more").unwrap();
    assert!(matches!(
        store.export_tar(&id, Vec::new()),
        Err(StoreError::Corrupt {
            defect: Defect::SizeMismatch { .. },
            ..
        })
    ));
    // A flipped byte is caught while exporting.
    let path = store.capture_dir(&id).join("depth.tiff");
    fs::write(&path, b"depth DATA").unwrap();
    assert!(matches!(
        store.export_tar(&id, Vec::new()),
        Err(StoreError::Corrupt {
            defect: Defect::ChecksumMismatch(_),
            ..
        })
    ));
}

#[test]
fn invalid_file_names_are_refused() {
    let (dir, store) = fresh();
    let mut staged = store.stage(subject("anna"), session("v"), ts(T0)).unwrap();
    for bad in [
        "../escape.png",
        "frames/../../escape.png",
        "/etc/passwd",
        "a\0b.png",
        ".hidden",
        "a//b",
        "",
        "back\\slash",
    ] {
        assert!(
            matches!(
                staged.write_file(bad, b"x"),
                Err(StoreError::InvalidFileName { .. })
            ),
            "{bad:?}"
        );
    }
    assert!(matches!(
        staged.write_file("capture.json", b"{}"),
        Err(StoreError::ReservedFileName(_))
    ));
    staged.write_file("truth/depth.tiff", b"x").unwrap();
    assert!(matches!(
        staged.write_file("truth/depth.tiff", b"y"),
        Err(StoreError::DuplicateFile(_))
    ));
    assert!(matches!(
        staged.write_file("truth", b"y"),
        Err(StoreError::DuplicateFile(_))
    ));
    assert!(matches!(
        staged.write_file("truth/depth.tiff/x", b"y"),
        Err(StoreError::DuplicateFile(_))
    ));
    assert!(matches!(
        staged.write_file_typed("a.bin", "not a type", b"y"),
        Err(StoreError::InvalidContentType(_))
    ));
    // Nothing escaped the staging folder.
    assert!(!dir.path().join("escape.png").exists());
    assert!(!dir.path().join("captures").join("escape.png").exists());
    assert!(matches!(
        staged.commit(json!(["not", "an", "object"])),
        Err(StoreError::MetadataNotObject)
    ));
    // The refused commit discarded the staging folder.
    assert!(capture_dirs(dir.path()).is_empty());
    assert!(all_ids(&store).is_empty());
}

#[test]
fn invalid_subject_and_session_ids_are_refused() {
    for bad in ["", "../x", "/abs", "a b", "a\0b", ".dot", "-opt"] {
        assert!(matches!(
            SubjectId::new(bad),
            Err(StoreError::InvalidSubjectId { .. })
        ));
        assert!(matches!(
            SessionId::new(bad),
            Err(StoreError::InvalidSessionId { .. })
        ));
    }
    assert!(matches!(
        "../../etc".parse::<CaptureId>(),
        Err(StoreError::InvalidCaptureId { .. })
    ));
}

#[test]
fn dropped_staged_capture_leaves_nothing() {
    let (dir, store) = fresh();
    let mut staged = store.stage(subject("anna"), session("v"), ts(T0)).unwrap();
    staged.write_file("depth.tiff", b"x").unwrap();
    assert_eq!(capture_dirs(dir.path()).len(), 1);
    drop(staged);
    assert!(capture_dirs(dir.path()).is_empty());
    let staged = store.stage(subject("anna"), session("v"), ts(T0)).unwrap();
    staged.abort().unwrap();
    assert!(capture_dirs(dir.path()).is_empty());
}

#[test]
fn leftover_staging_folder_is_removed_and_never_listed() {
    let (dir, store) = fresh();
    let done = commit_one(&store, "anna", "v", T0);
    let mut staged = store
        .stage(subject("anna"), session("v"), ts(T0 + 5))
        .unwrap();
    staged.write_file("depth.tiff", b"half").unwrap();
    let staging_dir = staged.staging_dir().to_owned();
    assert!(staging_dir.is_dir());
    assert_eq!(all_ids(&store), std::slice::from_ref(&done));
    // Keep a copy of the half-written folder and put it back after the store is closed, as a
    // crash would have left it.
    let saved = dir.path().join("saved-staging");
    fs::create_dir(&saved).unwrap();
    fs::copy(staging_dir.join("depth.tiff"), saved.join("depth.tiff")).unwrap();
    drop(staged);
    drop(store);
    fs::rename(&saved, &staging_dir).unwrap();
    let store = open(dir.path());
    assert!(!staging_dir.exists());
    assert_eq!(store.startup_report().removed_temporary.len(), 1);
    assert_eq!(capture_dirs(dir.path()), [done.to_string()]);
    assert_eq!(all_ids(&store), [done]);
}

fn quarantine_names(root: &Path) -> Vec<String> {
    sorted_names(&root.join("quarantine"))
}

#[test]
fn corrupt_capture_json_is_quarantined() {
    let (dir, store) = fresh();
    let [good, bad, missing] = commit_anna(&store);
    fs::write(
        store.capture_dir(&bad).join("capture.json"),
        b"{\"format\": \"rigd-cap",
    )
    .unwrap();
    fs::remove_file(store.capture_dir(&missing).join("capture.json")).unwrap();
    assert!(matches!(store.get(&bad), Err(StoreError::Corrupt { .. })));
    drop(store);

    let store = open(dir.path());
    let report = store.startup_report();
    assert_eq!(report.quarantined.len(), 2, "{report:?}");
    assert!(
        report
            .quarantined
            .iter()
            .any(|q| q.original_name == bad.as_str()
                && matches!(q.defect, Defect::UnparseableManifest(_)))
    );
    assert!(
        report
            .quarantined
            .iter()
            .any(|q| q.original_name == missing.as_str() && q.defect == Defect::MissingManifest)
    );
    assert_eq!(all_ids(&store), std::slice::from_ref(&good));
    assert_eq!(capture_dirs(dir.path()), [good.to_string()]);
    let q = quarantine_names(dir.path());
    assert!(q.contains(&bad.to_string()));
    assert!(q.contains(&format!("{bad}.reason.txt")));
    let reason = fs::read_to_string(
        dir.path()
            .join("quarantine")
            .join(format!("{bad}.reason.txt")),
    )
    .unwrap();
    assert!(reason.contains("capture.json does not parse"), "{reason}");
}

#[test]
fn checksum_mismatch_is_quarantined() {
    let (dir, store) = fresh();
    let [good, flipped, truncated, extra] = commit_anna(&store);
    // Same size, different content: only a checksum finds it.
    fs::write(
        store.capture_dir(&flipped).join("depth.tiff"),
        b"depth DATA",
    )
    .unwrap();
    fs::write(store.capture_dir(&truncated).join("depth.tiff"), b"depth").unwrap();
    fs::write(store.capture_dir(&extra).join("stray.txt"), b"?").unwrap();
    drop(store);

    // Size-level startup finds the truncated file and the unlisted one, not the flipped bytes.
    let store = open(dir.path());
    let defects: Vec<(String, Defect)> = store
        .startup_report()
        .quarantined
        .iter()
        .map(|q| (q.original_name.clone(), q.defect.clone()))
        .collect();
    assert_eq!(defects.len(), 2, "{defects:?}");
    assert!(defects.contains(&(
        truncated.to_string(),
        Defect::SizeMismatch {
            name: "depth.tiff".into(),
            expected: 10,
            actual: 5
        }
    )));
    assert!(defects.contains(&(extra.to_string(), Defect::UnlistedEntry("stray.txt".into()))));
    // verify() reads the data, quarantines and unlists the flipped one.
    assert!(matches!(
        store.verify(&flipped),
        Err(StoreError::Corrupt { defect: Defect::ChecksumMismatch(ref n), .. }) if n == "depth.tiff"
    ));
    assert_eq!(all_ids(&store), std::slice::from_ref(&good));
    assert!(matches!(
        store.verify(&flipped),
        Err(StoreError::NotFound(_))
    ));
    drop(store);

    // Checksum-level startup catches flipped bytes too.
    let store = open(dir.path());
    let id = commit_one(&store, "ben", "v", T0 + 10);
    fs::write(store.capture_dir(&id).join("depth.tiff"), b"DEPTH data").unwrap();
    drop(store);
    let mut cfg = config(dir.path());
    cfg.startup_verification = Verification::Checksums;
    let store = Store::open(cfg).unwrap();
    let q = &store.startup_report().quarantined;
    assert_eq!(q.len(), 1);
    assert_eq!(q[0].defect, Defect::ChecksumMismatch("depth.tiff".into()));
    assert_eq!(all_ids(&store), [good]);
}

#[test]
fn foreign_entries_in_captures_folder_are_quarantined() {
    let (dir, store) = fresh();
    let good = commit_one(&store, "anna", "v", T0);
    drop(store);
    fs::create_dir(dir.path().join("captures").join("not-a-capture")).unwrap();
    fs::write(dir.path().join("captures").join("notes.txt"), b"hi").unwrap();
    let store = open(dir.path());
    assert_eq!(store.startup_report().quarantined.len(), 2);
    assert_eq!(capture_dirs(dir.path()), [good.to_string()]);
    assert_eq!(all_ids(&store), [good]);
}

fn index_path(root: &Path) -> PathBuf {
    root.join("index.sqlite")
}

/// Removes the index database's files with these suffixes (`""` is the database itself).
fn remove_index_files(root: &Path, suffixes: &[&str]) {
    for suffix in suffixes {
        let _ = fs::remove_file(format!("{}{suffix}", index_path(root).display()));
    }
}

#[test]
fn missing_index_is_rebuilt_from_folders() {
    let (dir, store) = fresh();
    let ids: Vec<CaptureId> = (0..5)
        .map(|i| commit_one(&store, "anna", "v", T0 + i))
        .collect();
    drop(store);
    remove_index_files(dir.path(), &["", "-wal", "-shm"]);
    let store = open(dir.path());
    assert_eq!(store.startup_report().index, IndexState::Created);
    assert_eq!(store.startup_report().rows_written, 5);
    let mut listed = all_ids(&store);
    listed.reverse();
    assert_eq!(listed, ids);
    assert_eq!(store.count(&CaptureFilter::default()).unwrap(), 5);
}

#[test]
fn corrupt_index_is_rebuilt_from_folders() {
    let (dir, store) = fresh();
    let id = commit_one(&store, "anna", "v", T0);
    drop(store);
    remove_index_files(dir.path(), &["-wal", "-shm"]);
    fs::write(index_path(dir.path()), vec![0xA5u8; 8192]).unwrap();
    let store = open(dir.path());
    assert!(matches!(
        store.startup_report().index,
        IndexState::Rebuilt { .. }
    ));
    assert_eq!(all_ids(&store), [id]);
}

#[test]
fn index_of_older_schema_is_rebuilt() {
    let (dir, store) = fresh();
    let id = commit_one(&store, "anna", "v", T0);
    drop(store);
    remove_index_files(dir.path(), &["", "-wal", "-shm"]);
    {
        // An index as an earlier version might have written it: other table, version 0.
        let conn = rusqlite::Connection::open(index_path(dir.path())).unwrap();
        conn.execute_batch(
            "CREATE TABLE captures (id TEXT PRIMARY KEY, folder TEXT);
             INSERT INTO captures VALUES ('20200101T000000Z-000000', 'x');
             PRAGMA application_id = 1919510372; PRAGMA user_version = 0;",
        )
        .unwrap();
    }
    let store = open(dir.path());
    match &store.startup_report().index {
        IndexState::Rebuilt { reason } => assert!(reason.contains("schema version 0"), "{reason}"),
        other => panic!("expected a rebuild, got {other:?}"),
    }
    assert_eq!(all_ids(&store), [id]);
}

#[test]
fn index_rows_are_reconciled_with_folders() {
    let (dir, store) = fresh();
    let [a, b] = commit_anna(&store);
    drop(store);
    // Folder b vanishes behind the store's back; a stale row for a never-existing id appears;
    // row a is altered.
    fs::remove_dir_all(dir.path().join("captures").join(b.as_str())).unwrap();
    {
        let conn = rusqlite::Connection::open(index_path(dir.path())).unwrap();
        conn.execute_batch(
            "INSERT INTO captures VALUES ('20200101T000000Z-000000','x','y',0,0,0,'{}');",
        )
        .unwrap();
        conn.execute(
            "UPDATE captures SET subject = 'mallory' WHERE id = ?1",
            [a.as_str()],
        )
        .unwrap();
    }
    let store = open(dir.path());
    assert_eq!(store.startup_report().index, IndexState::Reused);
    assert_eq!(store.startup_report().rows_removed, 2);
    assert_eq!(store.startup_report().rows_written, 1);
    let page = store
        .list(&CaptureFilter::default(), &PageRequest::first(10))
        .unwrap();
    assert_eq!(page.items.len(), 1);
    assert_eq!(page.items[0].id, a);
    assert_eq!(page.items[0].subject.as_str(), "anna");
    // A runtime reconcile finds nothing more to do.
    let again = store.reconcile(Verification::Checksums).unwrap();
    assert_eq!(
        (again.rows_written, again.rows_removed, again.captures),
        (0, 0, 1)
    );
}

#[test]
fn free_space_floor_refuses_staging_and_commit() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.min_free_bytes = u64::MAX;
    let store = Store::open(cfg).unwrap();
    match store.stage(subject("anna"), session("v"), ts(T0)) {
        Err(StoreError::LowDiskSpace { available, floor }) => {
            assert_eq!(floor, u64::MAX);
            assert!(available < floor);
        }
        other => panic!("expected LowDiskSpace, got {other:?}"),
    }
    assert!(capture_dirs(dir.path()).is_empty());

    // Space runs low between staging and commit.
    store.set_min_free_bytes(0);
    let mut staged = store.stage(subject("anna"), session("v"), ts(T0)).unwrap();
    staged.write_file("depth.tiff", b"x").unwrap();
    store.set_min_free_bytes(store.available_bytes().unwrap() + (1 << 40));
    let err = staged.commit(json!({})).unwrap_err();
    assert!(matches!(err, StoreError::LowDiskSpace { .. }), "{err}");
    assert!(err.is_out_of_space());
    assert!(capture_dirs(dir.path()).is_empty());
    assert!(all_ids(&store).is_empty());
}

#[test]
fn second_open_of_same_store_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let _store = open(dir.path());
    assert!(matches!(
        Store::open(config(dir.path())),
        Err(StoreError::Locked(_))
    ));
}

#[test]
fn readers_list_while_the_writer_commits() {
    let (_dir, store) = fresh();
    std::thread::scope(|s| {
        let writer = store.clone();
        s.spawn(move || {
            for i in 0..40 {
                commit_one(&writer, "anna", "v", T0 + i);
            }
        });
        for _ in 0..2 {
            let reader = store.clone();
            s.spawn(move || {
                let mut last = 0;
                while last < 40 {
                    let ids = reader.list_all_ids(&CaptureFilter::default()).unwrap();
                    assert!(ids.len() >= last, "a listed capture disappeared");
                    for id in ids.iter().take(3) {
                        reader.get(id).unwrap();
                    }
                    last = ids.len();
                }
            });
        }
    });
    assert_eq!(store.count(&CaptureFilter::default()).unwrap(), 40);
}

/// A 1 MiB tmpfs, mounted for the test (needs root; skipped otherwise).
struct TinyFs {
    dir: tempfile::TempDir,
}

impl TinyFs {
    fn mount() -> Option<Self> {
        let dir = tempfile::tempdir().ok()?;
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=1m", "rigstore-test"])
            .arg(dir.path())
            .stderr(std::process::Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Self { dir })
    }
}

impl Drop for TinyFs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg(self.dir.path())
            .status();
    }
}

#[test]
fn full_disk_while_writing_leaves_nothing_visible() {
    let Some(fs_) = TinyFs::mount() else {
        // Written to the real stderr so the skip shows without --nocapture.
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr().lock(),
            "SKIPPED full_disk_while_writing_leaves_nothing_visible: cannot mount a tmpfs (needs root)"
        );
        return;
    };
    let root = fs_.dir.path().join("store");
    let store = open(&root);
    let kept = commit_one(&store, "anna", "v", T0);
    let mut staged = store
        .stage(subject("anna"), session("v"), ts(T0 + 1))
        .unwrap();
    let big = vec![7u8; 2 << 20];
    let err = staged.write_file("frames/000.png", &big).unwrap_err();
    assert!(matches!(err, StoreError::DiskFull { .. }), "{err}");
    drop(staged);
    assert_eq!(capture_dirs(&root), [kept.to_string()]);
    assert_eq!(all_ids(&store), std::slice::from_ref(&kept));
    // The space is back and the store still works.
    let again = commit_one(&store, "anna", "v", T0 + 2);
    drop(store);
    let store = open(&root);
    assert!(store.startup_report().quarantined.is_empty());
    assert_eq!(all_ids(&store), [again, kept]);
}

#[test]
fn files_written_through_sinks_on_other_threads_are_stored_and_checksummed() {
    let (dir, store) = fresh();
    let mut staged = store.stage(subject("anna"), session("v"), ts(T0)).unwrap();
    // Two frames filled and fsynced on their own threads (as the capture service does while
    // later slides are grabbed), one file the ordinary way.
    let sinks = vec![
        staged.create_file("frames/000.png", None).unwrap(),
        staged.create_file("frames/001.png", None).unwrap(),
    ];
    // A name already created is taken, even before it is finished.
    assert!(matches!(
        staged.create_file("frames/000.png", None),
        Err(StoreError::DuplicateFile(_))
    ));
    let written: Vec<_> = sinks
        .into_iter()
        .enumerate()
        .map(|(i, mut sink)| {
            std::thread::spawn(move || {
                use std::io::Write;
                // More than the sink's buffer, in small and large pieces.
                let big = vec![i as u8; 300_000];
                sink.write_all(b"frame ").unwrap();
                if i == 0 {
                    sink.write_all(&big).unwrap();
                    sink.write_all(&big[..1000]).unwrap();
                } else {
                    // Hashed and written on two threads, after what is buffered.
                    sink.write_pieces(&[&big, &big[..1000]]).unwrap();
                }
                sink.finish().unwrap()
            })
        })
        .map(|h| h.join().unwrap())
        .collect();
    for w in written {
        assert_eq!(w.entry().size, 6 + 300_000 + 1000);
        staged.add_written(w).unwrap();
    }
    staged.write_file("depth.tiff", b"depth").unwrap();
    let id = staged.commit(json!({"codec": "phase-shift"})).unwrap();
    // A fresh look at the folder: every checksum and size matches what was written.
    let record = store.verify(&id).unwrap();
    assert_eq!(record.files.len(), 3);
    let frame = fs::read(
        dir.path()
            .join("captures")
            .join(id.as_str())
            .join("frames")
            .join("001.png"),
    )
    .unwrap();
    assert_eq!(&frame[..6], b"frame ");
    assert!(frame[6..].iter().all(|&b| b == 1));
}

#[test]
fn a_created_file_never_handed_back_refuses_the_commit() {
    let (dir, store) = fresh();
    let mut staged = store.stage(subject("anna"), session("v"), ts(T0)).unwrap();
    let mut other = store
        .stage(subject("anna"), session("v"), ts(T0 + 1))
        .unwrap();
    let foreign = other
        .create_file("mesh.glb", None)
        .unwrap()
        .finish()
        .unwrap();
    // A file of another staged capture is refused.
    assert!(matches!(
        staged.add_written(foreign),
        Err(StoreError::ForeignFile(_))
    ));
    let _unfinished = staged.create_file("mesh.glb", None).unwrap();
    staged.write_file("depth.tiff", b"depth").unwrap();
    assert!(matches!(
        staged.commit(json!({})),
        Err(StoreError::UnfinishedFile(name)) if name == "mesh.glb"
    ));
    drop(other);
    // Nothing was stored, and the staging folders are gone.
    assert!(capture_dirs(dir.path()).is_empty());
    assert!(all_ids(&store).is_empty());
}
