//! Faults on the simulated booth, through the real `rigd serve --simulate` binary over loopback
//! HTTP and its event stream: the camera disappears mid-capture, a projector flip never
//! completes, frames show the wrong slide, the pedal is unplugged (a real `rigd pedal-sim` on a
//! pty), the data filesystem falls below the store's free-space floor (a real file filling the
//! disk). For each: the daemon stays up, `/api/v1/status` and the event stream report the fault,
//! the capture in flight fails with its typed reason and is not stored, triggers are refused
//! with a clear error meanwhile, and after the device (or the space) returns a capture is
//! stored. Device faults are injected with `POST /api/v1/sim/faults`, armed to apply after a
//! few camera grabs so that they land in the middle of a capture.
//!
//! The booth is small (320×256 camera by binning 4, a sphere, a 6-slide pattern, 25 ms
//! simulated exposure so a capture lasts long enough to be caught mid-way): the whole run
//! takes seconds.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed setup is a failed run

mod harness;

use harness::{Daemon, Events, SIX_SLIDES, SseEvent, http, json};
use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::time::{Duration, Instant};

const EVENT_WAIT: Duration = Duration::from_secs(30);
const MIB: u64 = 1024 * 1024;
/// How far below the free space at start the test sets the floor, and how far below the floor
/// the filler file then takes it: other processes writing or deleting less than this while
/// the test runs cannot flip the outcome. A quarter of the free space, at most 1 GiB, so the
/// test needs no particular amount of free disk (half of whatever is free at most).
fn space_margin(free_bytes: u64) -> u64 {
    (free_bytes / 4).min(1024 * MIB)
}

struct Booth {
    daemon: Daemon,
    events: Events,
}

impl Booth {
    fn addr(&self) -> SocketAddr {
        self.daemon.addr
    }

    fn status(&self) -> serde_json::Value {
        let (code, body) = http(self.addr(), "GET", "/api/v1/status", "").unwrap();
        assert_eq!(code, 200, "{body}");
        json(&body)
    }

    fn fault(&self, fault: &str, after_grabs: u32) -> serde_json::Value {
        let body = format!("{{\"fault\": \"{fault}\", \"after_grabs\": {after_grabs}}}");
        let (code, body) = http(self.addr(), "POST", "/api/v1/sim/faults", &body).unwrap();
        assert_eq!(code, 200, "{body}");
        json(&body)
    }

    /// `POST /api/v1/captures`: status and body.
    fn trigger(&self) -> (u16, serde_json::Value) {
        let (code, body) = http(self.addr(), "POST", "/api/v1/captures", "").unwrap();
        (code, json(&body))
    }

    /// Triggers and expects the capture to start; returns its id.
    fn started(&self) -> String {
        let (code, body) = self.trigger();
        assert_eq!(code, 202, "{body}");
        body["id"].as_str().unwrap().to_owned()
    }

    /// Waits for the end of capture `id`: `capture_stored` or `capture_failed`.
    fn outcome(&mut self, id: &str) -> SseEvent {
        self.events.expect(EVENT_WAIT, "end of the capture", |e| {
            matches!(e.name.as_str(), "capture_stored" | "capture_failed") && e.data["id"] == id
        })
    }

    /// A capture that is stored (listed, with files).
    fn capture_is_stored(&mut self) -> String {
        let id = self.started();
        let end = self.outcome(&id);
        assert_eq!(end.name, "capture_stored", "{}", end.data);
        let (code, body) = http(self.addr(), "GET", &format!("/api/v1/captures/{id}"), "").unwrap();
        assert_eq!(code, 200, "{body}");
        id
    }

    /// A capture that fails with `code`; it is not stored. Returns the failure message.
    fn capture_fails(&mut self, code: &str) -> String {
        let id = self.started();
        let end = self.outcome(&id);
        assert_eq!(end.name, "capture_failed", "{}", end.data);
        assert_eq!(end.data["code"], code, "{}", end.data);
        self.not_stored(&id);
        assert_eq!(self.status()["last_error"]["code"], code);
        end.data["message"].as_str().unwrap().to_owned()
    }

    fn not_stored(&self, id: &str) {
        let (code, body) = http(self.addr(), "GET", &format!("/api/v1/captures/{id}"), "").unwrap();
        assert_eq!(code, 404, "failed capture {id} must not be stored: {body}");
        let (_, list) = http(self.addr(), "GET", "/api/v1/captures?limit=1000", "").unwrap();
        assert!(!list.contains(id), "failed capture {id} is listed");
    }

    /// Triggers are refused with `status` and error `code`; returns the message.
    fn refused(&self, status: u16, code: &str) -> String {
        let (got, body) = self.trigger();
        assert_eq!(got, status, "{body}");
        assert_eq!(body["error"]["code"], code, "{body}");
        body["error"]["message"].as_str().unwrap().to_owned()
    }

    fn device_event(&mut self, name: &str, device: &str) {
        self.events
            .expect(EVENT_WAIT, &format!("{name} {device}"), |e| {
                e.name == name && e.data["device"] == device
            });
    }

    fn still_up(&mut self) {
        assert!(self.daemon.running(), "rigd died");
        assert_eq!(http(self.addr(), "GET", "/healthz", "").unwrap().0, 200);
    }
}

/// Bytes available on the filesystem holding `path` (`df`, as an unprivileged writer sees it).
fn free_bytes(path: &Path) -> u64 {
    let out = Command::new("df")
        .args(["--output=avail", "-B1"])
        .arg(path)
        .output()
        .unwrap();
    assert!(out.status.success(), "df failed");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .nth(1)
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

/// Takes `bytes` of real disk space at `path` (`fallocate`, else written zeros).
fn fill(path: &Path, bytes: u64) {
    let allocated = Command::new("fallocate")
        .args(["-l", &bytes.to_string()])
        .arg(path)
        .status()
        .is_ok_and(|s| s.success());
    if !allocated {
        let mut file = std::fs::File::create(path).unwrap();
        let chunk = vec![0u8; 8 * MIB as usize];
        let mut left = bytes;
        while left > 0 {
            let n = left.min(chunk.len() as u64);
            file.write_all(&chunk[..n as usize]).unwrap();
            left -= n;
        }
        file.sync_all().unwrap();
    }
}

/// The simulated pedal box (`rigd pedal-sim`) on a pty linked at `link`, driven through its
/// standard input (Enter = click, `unplug`, `replug`).
struct Pedal {
    child: Child,
    stdin: ChildStdin,
}

impl Pedal {
    fn start(link: &Path) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_rigd"))
            .args(["pedal-sim", "--quiet", "--link"])
            .arg(link)
            .env_remove("RUST_LOG")
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("pedal-sim starts");
        let stdin = child.stdin.take().unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        while !link.exists() {
            assert!(Instant::now() < deadline, "pedal-sim made no pty link");
            std::thread::sleep(Duration::from_millis(10));
        }
        Self { child, stdin }
    }

    fn command(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.stdin.flush().unwrap();
    }
}

impl Drop for Pedal {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Once the daemon reports the pedal up, a press (Enter in `rigd pedal-sim`) starts a capture
/// that is stored.
fn pedal_press_is_stored(booth: &mut Booth, pedal: &mut Pedal) {
    wait_status(booth, "the pedal up", |s| {
        s["devices"]["pedal"]["up"] == true
    });
    booth.events.clear();
    pedal.command("");
    let press = booth.events.expect(EVENT_WAIT, "a pedal capture", |e| {
        e.name == "capture_started"
    });
    let end = booth.outcome(press.data["id"].as_str().unwrap());
    assert_eq!(end.name, "capture_stored", "{}", end.data);
}

fn wait_status(booth: &Booth, what: &str, ok: impl Fn(&serde_json::Value) -> bool) {
    let deadline = Instant::now() + EVENT_WAIT;
    loop {
        let status = booth.status();
        if ok(&status) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "status never showed {what}: {status}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn faults_are_reported_refused_never_stored_and_recovered_from() {
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let pattern = dir.path().join("six.pattern.json");
    std::fs::write(&pattern, SIX_SLIDES).unwrap();
    // The floor sits a margin below today's free space: reachable by a file of twice that.
    let free_at_start = free_bytes(&data);
    let margin = space_margin(free_at_start);
    let floor_mb = (free_at_start - margin) / MIB;
    let config = harness::write_config(
        dir.path(),
        &format!(
            "[devices.simulated]\nscene = \"sphere\"\ncamera_binning = 4\nseed = 5\n\
             exposure_ms = 25\n[store]\nmin_free_mb = {floor_mb}\n[capture]\npattern = {:?}\n\
             flip_timeout_ms = 200\n",
            pattern.to_str().unwrap()
        ),
    );
    let link = dir.path().join("pedal");
    let mut pedal = Pedal::start(&link);
    let mut daemon = Daemon::start(&data, &config, &["--pedal", link.to_str().unwrap()], &[]);
    daemon.wait_healthy(Duration::from_secs(60));
    let events = Events::follow(daemon.addr);
    let mut booth = Booth { daemon, events };
    let status = booth.status();
    assert_eq!(status["devices"]["camera"]["up"], true, "{status}");
    assert_eq!(status["store"]["full"], false, "{status}");
    assert_eq!(status["store"]["floor_bytes"], floor_mb * MIB, "{status}");
    let (code, body) = http(booth.addr(), "GET", "/api/v1/sim/faults", "").unwrap();
    assert_eq!(code, 200, "{body}");
    assert_eq!(json(&body)["camera_gone"], false);
    booth.capture_is_stored();

    // Unknown faults are refused with a typed error naming the known ones, by the command
    // before it reaches the daemon and by the API.
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["sim-fault", "camera-on-fire", "--listen"])
        .arg(booth.addr().to_string())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("camera_gone"));
    let (code, body) = http(
        booth.addr(),
        "POST",
        "/api/v1/sim/faults",
        r#"{"fault": "camera_on_fire"}"#,
    )
    .unwrap();
    assert_eq!(code, 400, "{body}");
    assert_eq!(json(&body)["error"]["code"], "invalid_fault");

    // 1. The camera disappears mid-capture (after 3 of the capture's grabs), armed with the
    // operator's command.
    let t = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["sim-fault", "camera-gone", "--after-grabs", "3", "--listen"])
        .arg(booth.addr().to_string())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let armed = json(&String::from_utf8_lossy(&out.stdout));
    assert_eq!(armed["armed"][0]["fault"], "camera_gone", "{armed}");
    assert_eq!(armed["armed"][0]["after_grabs"], 3, "{armed}");
    let message = booth.capture_fails("device");
    assert!(message.contains("camera disconnected"), "{message}");
    booth.device_event("device_down", "camera");
    booth.still_up();
    let status = booth.status();
    assert_eq!(status["devices"]["camera"]["up"], false, "{status}");
    assert!(
        status["devices"]["camera"]["fault"]
            .as_str()
            .unwrap()
            .contains("disconnected"),
        "{status}"
    );
    let refusal = booth.refused(503, "device_down");
    assert!(refusal.contains("camera"), "{refusal}");
    booth.fault("camera_back", 0);
    booth.device_event("device_up", "camera");
    assert_eq!(booth.status()["devices"]["camera"]["up"], true);
    booth.capture_is_stored();
    eprintln!("camera gone: {:.1} s", t.elapsed().as_secs_f64());

    // 2. A projector flip never completes (from the capture's third slide on).
    let t = Instant::now();
    booth.fault("flip_stall", 2);
    let message = booth.capture_fails("device");
    assert!(message.contains("projector timed out"), "{message}");
    booth.device_event("device_down", "projector");
    booth.still_up();
    let status = booth.status();
    assert_eq!(status["devices"]["projector"]["up"], false, "{status}");
    let refusal = booth.refused(503, "device_down");
    assert!(refusal.contains("projector"), "{refusal}");
    booth.fault("flip_ok", 0);
    booth.device_event("device_up", "projector");
    booth.capture_is_stored();
    eprintln!("flip stall: {:.1} s", t.elapsed().as_secs_f64());

    // 3. Frames show the wrong slide (from the second grab on): sync is lost, nothing stored.
    // Sync can only be checked by capturing, so triggers are accepted and each fails the same
    // way while the fault lasts.
    let t = Instant::now();
    booth.fault("wrong_slide", 2);
    let message = booth.capture_fails("sync_lost");
    assert!(message.contains("did not show its frame code"), "{message}");
    booth.capture_fails("sync_lost");
    booth.still_up();
    booth.fault("right_slide", 0);
    booth.capture_is_stored();
    eprintln!("wrong slide: {:.1} s", t.elapsed().as_secs_f64());

    // 4. The pedal is unplugged: reported, the API still captures; replugged, presses capture.
    let t = Instant::now();
    pedal_press_is_stored(&mut booth, &mut pedal);
    pedal.command("unplug");
    booth.device_event("device_down", "pedal");
    booth.still_up();
    assert_eq!(booth.status()["devices"]["pedal"]["up"], false);
    booth.capture_is_stored();
    pedal.command("replug");
    booth.device_event("device_up", "pedal");
    pedal_press_is_stored(&mut booth, &mut pedal);
    eprintln!("pedal unplugged: {:.1} s", t.elapsed().as_secs_f64());

    // 5. The disk floor is reached while a capture runs: it fails storing, is not stored, the
    // stream gets `store_full`, triggers get 507 until the space returns.
    let t = Instant::now();
    let filler: PathBuf = dir.path().join("filler");
    let id = booth.started();
    let floor = floor_mb * MIB;
    fill(&filler, free_bytes(&data).saturating_sub(floor) + margin);
    let end = booth.outcome(&id);
    assert_eq!(end.name, "capture_failed", "{}", end.data);
    assert_eq!(end.data["code"], "store", "{}", end.data);
    assert!(
        end.data["message"]
            .as_str()
            .unwrap()
            .contains("below the floor"),
        "{}",
        end.data
    );
    booth.not_stored(&id);
    let full = booth
        .events
        .expect(EVENT_WAIT, "store_full", |e| e.name == "store_full");
    assert_eq!(full.data["floor_bytes"], floor, "{}", full.data);
    booth.still_up();
    let status = booth.status();
    assert_eq!(status["store"]["full"], true, "{status}");
    let refusal = booth.refused(507, "store_full");
    assert!(refusal.contains("below the floor"), "{refusal}");
    std::fs::remove_file(&filler).unwrap();
    booth
        .events
        .expect(EVENT_WAIT, "store_ok", |e| e.name == "store_ok");
    assert_eq!(booth.status()["store"]["full"], false);
    booth.capture_is_stored();
    eprintln!("disk floor: {:.1} s", t.elapsed().as_secs_f64());

    // Everything listed is a complete capture; the daemon never restarted.
    let (_, list) = http(booth.addr(), "GET", "/api/v1/captures?limit=1000", "").unwrap();
    let stored = json(&list)["items"].as_array().unwrap().len();
    let status = booth.status();
    assert_eq!(status["stored"], stored as u64, "{status}");
    eprintln!(
        "faults test: {stored} stored, {} failed, {:.1} s wall",
        status["failed"],
        started.elapsed().as_secs_f64()
    );
}

/// Runs `rigd ARGS` with `stdin` piped in; returns exit code, stdout and stderr.
fn rigd_with_stdin(args: &[&str], stdin: &str) -> (Option<i32>, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn accounts_added_while_running_guard_fault_injection_and_logins_back_off() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let config = harness::write_config(dir.path(), harness::FAST_BOOTH);
    let mut daemon = Daemon::start(&data, &config, &[], &[]);
    daemon.wait_healthy(Duration::from_secs(60));
    let addr = daemon.addr.to_string();
    let data_arg = data.to_str().unwrap();
    assert_eq!(
        http(daemon.addr, "GET", "/api/v1/status", "").unwrap().0,
        200
    );

    // The first accounts take effect without a restart.
    for (name, role, password) in [
        ("ada", "admin", "ada's long password\n"),
        ("otto", "operator", "otto's long password\n"),
    ] {
        let (code, _, err) = rigd_with_stdin(
            &[
                "user",
                "add",
                name,
                "--role",
                role,
                "--password-stdin",
                "--data",
                data_arg,
            ],
            password,
        );
        assert_eq!(code, Some(0), "{err}");
    }
    let (code, body) = http(daemon.addr, "GET", "/api/v1/status", "").unwrap();
    assert_eq!(code, 401, "{body}");
    assert_eq!(http(daemon.addr, "GET", "/healthz", "").unwrap().0, 200);

    // Fault injection needs a login, and the admin role.
    let (code, _, err) = rigd_with_stdin(&["sim-fault", "show", "--listen", &addr], "");
    assert_eq!(code, Some(1));
    assert!(err.contains("log in"), "{err}");
    let (code, _, err) = rigd_with_stdin(
        &[
            "sim-fault",
            "camera-gone",
            "--user",
            "otto",
            "--listen",
            &addr,
        ],
        "otto's long password\n",
    );
    assert_eq!(code, Some(1));
    assert!(err.contains("admin"), "{err}");
    let (code, out, err) = rigd_with_stdin(
        &[
            "sim-fault",
            "flip-stall",
            "--user",
            "ada",
            "--listen",
            &addr,
        ],
        "ada's long password\n",
    );
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(json(&out)["flip_stalls"], true, "{out}");

    // Password guessing against the real daemon: 5 free failures, then 429 + Retry-After.
    let guess = r#"{"name": "ada", "password": "guess"}"#;
    for _ in 0..5 {
        let (code, body) = http(daemon.addr, "POST", "/api/v1/login", guess).unwrap();
        assert_eq!(code, 401, "{body}");
    }
    let right = r#"{"name": "ada", "password": "ada's long password"}"#;
    let (code, head, body) =
        harness::http_full(daemon.addr, "POST", "/api/v1/login", right, &[]).unwrap();
    assert_eq!(code, 429, "{body}");
    assert_eq!(json(&body)["error"]["code"], "too_many_attempts");
    assert!(
        head.to_ascii_lowercase().contains("retry-after: 1"),
        "{head}"
    );
    assert!(daemon.running());
}
