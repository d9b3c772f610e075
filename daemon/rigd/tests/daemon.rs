//! The `rigd serve` binary as systemd and users see it, on the simulated booth over loopback
//! HTTP:
//! - the sd_notify protocol on a real `$NOTIFY_SOCKET` datagram socket: `READY=1` only once
//!   the API answers, `STATUS=` on state changes, `WATCHDOG=1` while the capture loop lives,
//!   `STOPPING=1` and exit status 0 on SIGTERM;
//! - `rigd check-config`: exit status and key path of the error;
//! - the kill test: captures with the daemon SIGKILLed at random moments during capture and
//!   store, restarted each time: no corrupt capture, none lost that the API reported stored, no
//!   half-written folder visible after restart. It runs on a 320×256 simulated camera (camera
//!   binning 4) so that each restart and capture takes a fraction of a second.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed setup is a failed run

mod harness;

use harness::{Daemon, FAST_BOOTH, SIX_SLIDES, http, json, write_config};
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn notify_protocol_ready_status_watchdog_stopping() {
    let dir = tempfile::tempdir().unwrap();
    let socket_path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&socket_path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let config = write_config(dir.path(), FAST_BOOTH);
    let mut daemon = Daemon::start(
        &dir.path().join("data"),
        &config,
        &[],
        &[
            ("NOTIFY_SOCKET", socket_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "1000000"),
        ],
    );
    let mut messages: Vec<String> = Vec::new();
    let mut receive_until = |pred: &dyn Fn(&str) -> bool, within: Duration| -> String {
        let deadline = Instant::now() + within;
        let mut buf = [0u8; 4096];
        while Instant::now() < deadline {
            if let Ok(n) = socket.recv(&mut buf) {
                let m = String::from_utf8_lossy(&buf[..n]).into_owned();
                messages.push(m.clone());
                if pred(&m) {
                    return m;
                }
            }
        }
        panic!("no matching notification within {within:?}; got {messages:?}");
    };

    let ready = receive_until(&|m| m.contains("READY=1"), Duration::from_secs(60));
    // READY comes only when the socket is up: the API answers at once.
    assert_eq!(http(daemon.addr, "GET", "/healthz", "").unwrap().0, 200);
    assert!(ready.contains("STATUS=idle"), "{ready}");
    // Watchdog pings at half of WATCHDOG_USEC while the capture loop lives.
    receive_until(&|m| m.contains("WATCHDOG=1"), Duration::from_secs(3));
    receive_until(&|m| m.contains("WATCHDOG=1"), Duration::from_secs(3));

    let (code, body) = http(daemon.addr, "POST", "/api/v1/captures", "{}").unwrap();
    assert_eq!(code, 202, "{body}");
    let stored = receive_until(
        &|m| m.contains("STATUS=") && m.contains("1 stored"),
        Duration::from_secs(60),
    );
    assert!(stored.contains("idle"), "{stored}");

    daemon.signal("TERM");
    receive_until(&|m| m.contains("STOPPING=1"), Duration::from_secs(10));
    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = daemon.child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "rigd did not exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status}");
    // Status lines came before READY too (store, devices).
    let before_ready: Vec<&String> = messages
        .iter()
        .take_while(|m| !m.contains("READY=1"))
        .collect();
    assert!(
        before_ready
            .iter()
            .any(|m| m.contains("STATUS=opening devices")),
        "{messages:?}"
    );
}

#[test]
fn check_config_reports_the_key_path_and_exit_status() {
    let dir = tempfile::tempdir().unwrap();
    let good = write_config(dir.path(), FAST_BOOTH);
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["check-config"])
        .arg(&good)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("camera_binning: 4"));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[capture]\nsettle_ms = -3\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["check-config"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("capture.settle_ms"), "{err}");
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../systemd/rigd.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["check-config"])
        .arg(&example)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Captures in the store as the files say: `(id, folder)` for every visible capture folder,
/// plus names of anything else in `captures/`.
fn visible_folders(store: &Path) -> (Vec<String>, Vec<String>) {
    let mut captures = Vec::new();
    let mut other = Vec::new();
    let Ok(entries) = std::fs::read_dir(store.join("captures")) else {
        return (captures, other);
    };
    for e in entries {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            other.push(name);
        } else {
            captures.push(name);
        }
    }
    (captures, other)
}

/// Tiny deterministic generator (xorshift) for kill delays.
struct Rng(u64);
impl Rng {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n
    }
}

#[test]
fn sigkill_during_capture_and_store_loses_nothing_reported_and_leaves_no_half_folder() {
    let kills: usize = std::env::var("RIGD_KILL_TEST_KILLS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200);
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let pattern = dir.path().join("six.pattern.json");
    std::fs::write(&pattern, SIX_SLIDES).unwrap();
    let config = write_config(
        dir.path(),
        &format!(
            "{FAST_BOOTH}[capture]\npattern = {:?}\n",
            pattern.to_str().unwrap()
        ),
    );
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    // Ids the API reported stored (listed, or `capture_stored` seen) before a kill.
    let mut reported: Vec<String> = Vec::new();
    let mut triggered = 0usize;
    let mut killed_mid_capture = 0usize;
    let started = Instant::now();
    for round in 0..kills {
        let mut daemon = Daemon::start(&data, &config, &[], &[]);
        daemon.wait_healthy(Duration::from_secs(60));
        // After every restart: nothing half-written is visible, every reported capture is
        // listed and verifies.
        let (_, hidden) = visible_folders(&data);
        assert!(
            hidden.is_empty(),
            "round {round}: staging folders visible: {hidden:?}"
        );
        let (code, body) = http(daemon.addr, "GET", "/api/v1/captures?limit=200", "").unwrap();
        assert_eq!(code, 200, "{body}");
        let listed: Vec<String> = json(&body)["items"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["id"].as_str().unwrap().to_owned())
            .collect();
        for id in &reported {
            assert!(
                listed.contains(id),
                "round {round}: reported capture {id} lost"
            );
        }
        reported = listed;

        let (code, body) = http(daemon.addr, "POST", "/api/v1/captures", "{}").unwrap();
        assert!(code == 202 || code == 507 || code == 503, "{code} {body}");
        if code == 202 {
            triggered += 1;
        }
        // Kill somewhere in 0..500 ms after the trigger (a capture takes 250–500 ms here under
        // load): during grabs, decoding, writing, committing or after storing.
        let delay = Duration::from_millis(rng.below(500));
        std::thread::sleep(delay);
        if let Some((200, status)) = http(daemon.addr, "GET", "/api/v1/status", "") {
            let s = json(&status);
            if s["state"] != "idle" {
                killed_mid_capture += 1;
            }
            // What the API says is stored right before the kill must survive it.
            if let Some((200, list)) = http(daemon.addr, "GET", "/api/v1/captures?limit=200", "") {
                reported = json(&list)["items"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|c| c["id"].as_str().unwrap().to_owned())
                    .collect();
            }
        }
        daemon.kill();
    }
    // Final restart: every capture folder verifies (checksums) through a fresh store.
    let mut daemon = Daemon::start(&data, &config, &[], &[]);
    daemon.wait_healthy(Duration::from_secs(60));
    let (_, hidden) = visible_folders(&data);
    assert!(hidden.is_empty(), "staging folders visible: {hidden:?}");
    daemon.kill();
    let store = rig_store::Store::open(rig_store::StoreConfig {
        min_free_bytes: 0,
        startup_verification: rig_store::Verification::Checksums,
        ..rig_store::StoreConfig::new(&data)
    })
    .unwrap();
    let report = store.startup_report();
    assert!(
        report.quarantined.is_empty(),
        "corrupt captures: {:?}",
        report.quarantined
    );
    for id in &reported {
        let parsed = rig_store::CaptureId::new(id.clone()).unwrap();
        store.verify(&parsed).unwrap();
    }
    let (folders, _) = visible_folders(&data);
    eprintln!(
        "kill test: {kills} SIGKILLs ({killed_mid_capture} while not idle), {triggered} triggers, \
         {} captures stored and verified, {} reported before the last kill, 0 lost, 0 corrupt; \
         {:.1} s",
        folders.len(),
        reported.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(folders.len() >= reported.len());
}
