//! Store benchmarks: commit of a capture with 10 MiB of files (on the data disk, with its
//! fsyncs), one page of 50 out of 10 000 captures (plain, by subject, by date range, deep page),
//! and a rebuild of the index from 1 000 capture folders. The 10 000 and 1 000 capture stores are
//! filled through the normal API on tmpfs (`/dev/shm`) when available, where fsync is free, so
//! filling takes seconds instead of minutes; listing and rebuilding read from the page cache
//! either way.
#![allow(clippy::unwrap_used, clippy::expect_used)] // a benchmark binary: panics are its errors

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use rig_store::{
    CaptureFilter, PageRequest, SessionId, Store, StoreConfig, SubjectId, Timestamp, Verification,
};

const T0: i64 = 1_797_163_262_345;

fn config(root: &Path) -> StoreConfig {
    StoreConfig {
        root: root.to_owned(),
        min_free_bytes: 0,
        startup_verification: Verification::Sizes,
    }
}

fn fast_tempdir() -> tempfile::TempDir {
    match tempfile::tempdir_in("/dev/shm") {
        Ok(d) => d,
        Err(_) => tempfile::tempdir().unwrap(),
    }
}

/// Fills `store` with `n` small captures of 40 subjects, one per minute.
fn fill(store: &Store, n: i64) {
    for i in 0..n {
        let subject = SubjectId::new(format!("subject-{:02}", i % 40)).unwrap();
        let session = SessionId::new(format!("visit-{}", i / 200)).unwrap();
        let mut staged = store
            .stage(
                subject,
                session,
                Timestamp::from_unix_ms(T0 + i * 60_000).unwrap(),
            )
            .unwrap();
        staged.write_file("depth.tiff", &[i as u8; 512]).unwrap();
        staged.write_file("frames/000.png", &[1u8; 256]).unwrap();
        staged
            .commit(serde_json::json!({"codec": "phase-shift", "quality": {"coverage": 0.9}}))
            .unwrap();
    }
}

fn commit_10mib(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(config(dir.path())).unwrap();
    let frame = vec![0x5au8; 1 << 20];
    let subject = SubjectId::new("bench").unwrap();
    let session = SessionId::new("visit").unwrap();
    let mut group = c.benchmark_group("commit");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8));
    group.bench_function("10 files x 1 MiB, data disk", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for i in 0..iters {
                let created = Timestamp::from_unix_ms(T0 + i as i64).unwrap();
                let start = Instant::now();
                let mut staged = store
                    .stage(subject.clone(), session.clone(), created)
                    .unwrap();
                for f in 0..10 {
                    staged
                        .write_file(&format!("frames/{f:03}.png"), &frame)
                        .unwrap();
                }
                let id = staged
                    .commit(serde_json::json!({"codec": "bench"}))
                    .unwrap();
                total += start.elapsed();
                store.delete(&id).unwrap();
            }
            total
        });
    });
    group.finish();
}

fn list_page(c: &mut Criterion) {
    let dir = fast_tempdir();
    let store = Store::open(config(dir.path())).unwrap();
    fill(&store, 10_000);
    let all = CaptureFilter::default();
    let by_subject = CaptureFilter {
        subject: Some(SubjectId::new("subject-07").unwrap()),
        ..Default::default()
    };
    let by_range = CaptureFilter {
        created_from: Some(Timestamp::from_unix_ms(T0 + 2_000 * 60_000).unwrap()),
        created_before: Some(Timestamp::from_unix_ms(T0 + 3_000 * 60_000).unwrap()),
        ..Default::default()
    };
    // A cursor 9 000 captures deep.
    let deep = {
        let mut request = PageRequest::first(1000);
        for _ in 0..9 {
            request.after = store.list(&all, &request).unwrap().next;
        }
        PageRequest {
            limit: 50,
            after: request.after,
        }
    };
    let mut group = c.benchmark_group("list 50 of 10000");
    for (name, filter, request) in [
        ("newest", &all, PageRequest::first(50)),
        ("by subject", &by_subject, PageRequest::first(50)),
        ("by date range", &by_range, PageRequest::first(50)),
        ("page after 9000", &all, deep),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| {
                let page = store.list(black_box(filter), black_box(&request)).unwrap();
                assert_eq!(page.items.len(), 50);
                page
            })
        });
    }
    group.bench_function("count all", |b| b.iter(|| store.count(&all).unwrap()));
    group.finish();
}

fn rebuild_index(c: &mut Criterion) {
    let dir = fast_tempdir();
    let root = dir.path().to_owned();
    fill(&Store::open(config(&root)).unwrap(), 1_000);
    let mut group = c.benchmark_group("rebuild index of 1000");
    group.sample_size(10);
    for (name, level) in [
        ("sizes", Verification::Sizes),
        ("checksums", Verification::Checksums),
    ] {
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    for suffix in ["", "-wal", "-shm"] {
                        let _ = std::fs::remove_file(root.join(format!("index.sqlite{suffix}")));
                    }
                    let start = Instant::now();
                    let store = Store::open(StoreConfig {
                        startup_verification: level,
                        ..config(&root)
                    })
                    .unwrap();
                    total += start.elapsed();
                    assert_eq!(store.startup_report().rows_written, 1_000);
                }
                total
            });
        });
    }
    group.finish();
}

criterion_group!(benches, commit_10mib, list_page, rebuild_index);
criterion_main!(benches);
