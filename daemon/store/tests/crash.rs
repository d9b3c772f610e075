//! Crash-safety test: a child process (this test binary, role chosen by an env var) commits and
//! deletes captures in a loop, printing each one the API reported as done, and is SIGKILLed at a
//! random moment (after 0–2 reported steps, then 0–30 ms), 50 times. After every kill the store is reopened with
//! checksum verification and must show: every capture reported as committed present and intact,
//! every capture reported as deleted gone, no temporary folder left, nothing quarantined, and the
//! index listing exactly the capture folders.
//!
//! Runs without the libtest harness (`harness = false`) so the child role needs no dummy test.
// A test binary without the libtest harness: panics are its failure reports.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};

use rig_store::{
    CaptureFilter, CaptureId, SessionId, Store, StoreConfig, SubjectId, Timestamp, Verification,
};

const CHILD_ENV: &str = "RIG_STORE_CRASH_CHILD_ROOT";
const ROUNDS: usize = 50;
const MAX_KILL_DELAY_MS: u64 = 30;

fn main() {
    if let Ok(root) = std::env::var(CHILD_ENV) {
        child(Path::new(&root));
    } else {
        parent();
    }
}

fn config(root: &Path, verification: Verification) -> StoreConfig {
    StoreConfig {
        root: root.to_owned(),
        min_free_bytes: 0,
        startup_verification: verification,
    }
}

/// Small xorshift generator; the seed is printed so a failing run can be repeated.
struct XorShift(u64);

impl XorShift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// The child: commit captures forever (at random one step in four deletes the oldest instead),
/// printing `committed <id>`, `deleting <id>` and `deleted <id>` lines.
fn child(root: &Path) {
    let store = Store::open(config(root, Verification::Sizes)).unwrap();
    let seed = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
        | 1;
    let mut rng = XorShift(seed);
    println!("ready");
    let subject = SubjectId::new("crash-subject").unwrap();
    for step in 0u64.. {
        if rng.below(4) == 0 {
            let ids = store.list_all_ids(&CaptureFilter::default()).unwrap();
            if ids.len() > 5 {
                let oldest = ids.last().unwrap().clone();
                println!("deleting {oldest}");
                store.delete(&oldest).unwrap();
                println!("deleted {oldest}");
                continue;
            }
        }
        let now = Timestamp::from_system_time(SystemTime::now()).unwrap();
        let session = SessionId::new(format!("s{}", step / 8)).unwrap();
        let mut staged = store.stage(subject.clone(), session, now).unwrap();
        for f in 0..(2 + rng.below(4)) {
            let len = 1024 + rng.below(400 * 1024) as usize;
            let byte = rng.next() as u8;
            let data: Vec<u8> = (0..len).map(|i| byte.wrapping_add(i as u8)).collect();
            staged
                .write_file(&format!("frames/{f:03}.png"), &data)
                .unwrap();
        }
        staged
            .write_file("depth.tiff", &[step as u8; 4096])
            .unwrap();
        let id = staged
            .commit(serde_json::json!({"codec": "phase-shift", "step": step}))
            .unwrap();
        println!("committed {id}");
    }
}

#[derive(Default)]
struct Ledger {
    committed: BTreeSet<CaptureId>,
    deleting: BTreeSet<CaptureId>,
    deleted: BTreeSet<CaptureId>,
}

fn parent() {
    let seed = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
        | 1;
    println!(
        "crash test: {ROUNDS} SIGKILLs, each after 0-2 steps and 0-{MAX_KILL_DELAY_MS} ms (seed {seed})"
    );
    let mut rng = XorShift(seed);
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("store");
    let exe = std::env::current_exe().unwrap();
    let mut ledger = Ledger::default();
    let mut temporaries_removed = 0usize;
    let started = Instant::now();

    for round in 0..ROUNDS {
        let mut child = Command::new(&exe)
            .env(CHILD_ENV, &root)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = mpsc::channel::<String>();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let first = rx.recv_timeout(Duration::from_secs(30));
        assert_eq!(
            first.as_deref(),
            Ok("ready"),
            "round {round}: child did not start"
        );
        // Let it make 0-2 steps of progress (a commit takes tens of ms with its fsyncs), so the
        // kills land at random points of commits and deletes rather than always in the first.
        let mut early = Vec::new();
        for _ in 0..rng.below(3) {
            match rx.recv_timeout(Duration::from_secs(30)) {
                Ok(line) => early.push(line),
                Err(e) => panic!("round {round}: child made no progress: {e}"),
            }
        }
        std::thread::sleep(Duration::from_millis(rng.below(MAX_KILL_DELAY_MS + 1)));
        if let Some(status) = child.try_wait().unwrap() {
            panic!("round {round}: child exited by itself with {status}");
        }
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        reader.join().unwrap();
        for line in early.into_iter().chain(rx.try_iter()) {
            let (what, id) = line.split_once(' ').unwrap_or((line.as_str(), ""));
            let id: CaptureId = id
                .parse()
                .unwrap_or_else(|e| panic!("bad line {line:?}: {e}"));
            match what {
                "committed" => {
                    ledger.committed.insert(id);
                }
                "deleting" => {
                    ledger.deleting.insert(id);
                }
                "deleted" => {
                    ledger.deleted.insert(id);
                }
                _ => panic!("bad line {line:?}"),
            }
        }
        temporaries_removed += check_after_crash(&root, &ledger, round);
    }
    let in_flight_deletes = ledger.deleting.difference(&ledger.deleted).count();
    println!(
        "crash test passed: {ROUNDS} kills in {:.1} s, {} captures reported committed, {} deleted, \
         {} deletions interrupted, {} temporary folders removed at restart",
        started.elapsed().as_secs_f64(),
        ledger.committed.len(),
        ledger.deleted.len(),
        in_flight_deletes,
        temporaries_removed
    );
}

/// Reopens the store (with full checksum verification) and checks it against the ledger.
/// Returns how many temporary folders the restart removed.
fn check_after_crash(root: &Path, ledger: &Ledger, round: usize) -> usize {
    let store = Store::open(config(root, Verification::Checksums)).unwrap();
    let report = store.startup_report().clone();
    assert!(
        report.quarantined.is_empty(),
        "round {round}: corrupt captures after a crash: {:?}",
        report.quarantined
    );
    let mut folders = BTreeSet::new();
    for entry in std::fs::read_dir(root.join("captures")).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            !name.starts_with('.'),
            "round {round}: temporary folder {name} visible after restart"
        );
        folders.insert(CaptureId::new(name).unwrap());
    }
    let listed: BTreeSet<CaptureId> = store
        .list_all_ids(&CaptureFilter::default())
        .unwrap()
        .into_iter()
        .collect();
    assert_eq!(listed, folders, "round {round}: index and folders disagree");
    assert_eq!(
        store.count(&CaptureFilter::default()).unwrap(),
        folders.len() as u64
    );
    for id in &ledger.committed {
        if ledger.deleting.contains(id) {
            continue;
        }
        assert!(
            listed.contains(id),
            "round {round}: reported capture {id} is lost"
        );
    }
    for id in &ledger.deleted {
        assert!(
            !listed.contains(id),
            "round {round}: deleted capture {id} came back"
        );
    }
    for id in &listed {
        let record = store.verify(id).unwrap();
        assert_eq!(&record.id, id);
    }
    report.removed_temporary.len()
}
