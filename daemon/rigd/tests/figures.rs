//! Speed figures of the real daemon (issue 5), printed, never asserted: `rigd serve --simulate`
//! on the 1280×1024 simulated face, driven over loopback HTTP.
//! - `trigger_to_stored_stages`: N captures one after the other; per-stage medians from each
//!   capture's `capture.json` (`timings_ms`: device steps, reconstruction stages, encode,
//!   write) and the trigger → stored time of its `capture_stored` event, with and without the
//!   camera's grab time (the simulated exposure: rendering);
//! - `preview_rate_with_two_sse_clients`: `rigd serve --preview` with two event-stream clients,
//!   the rate of preview depth maps each receives;
//! - `api_under_load`: 50 clients listing and downloading for 30 s while captures run, listing
//!   and download percentiles, errors, and the capture timing against an unloaded baseline.
//!
//! Run on a release build (they spawn the binary cargo built for the test profile):
//! `cargo test --release -p rigd --test figures -- --ignored --nocapture --test-threads 1`.
//! `RIGD_FIGURES_CAPTURES` (default 7) sets the capture count, `RIGD_LOAD_SECONDS` (default 30)
//! the load duration. Every figure comes with the daemon's CPU time and the load average.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed setup is a failed run

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

fn env_number(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// The 1-, 5- and 15-minute load averages, as `/proc/loadavg` has them.
fn load_average() -> String {
    let text = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    text.split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

/// User + system CPU seconds of process `pid` (from `/proc/PID/stat`, 100 ticks a second).
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after_name = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // utime and stime are fields 14 and 15, i.e. 11 and 12 after the name.
    (ticks(11) + ticks(12)) / 100.0
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    percentile(&sorted, 0.5)
}

/// A keep-alive HTTP/1.1 connection (what a browser holds), reconnecting when the server
/// closed it.
struct Client {
    addr: SocketAddr,
    stream: Option<BufReader<TcpStream>>,
}

impl Client {
    fn new(addr: SocketAddr) -> Self {
        Self { addr, stream: None }
    }

    /// One request; status and body, `None` on any transport error.
    fn request(&mut self, method: &str, path: &str, body: &str) -> Option<(u16, Vec<u8>)> {
        for _attempt in 0..2 {
            if self.stream.is_none() {
                let stream = TcpStream::connect_timeout(&self.addr, Duration::from_secs(2)).ok()?;
                stream
                    .set_read_timeout(Some(Duration::from_secs(60)))
                    .ok()?;
                stream.set_nodelay(true).ok()?;
                self.stream = Some(BufReader::new(stream));
            }
            let answer = self.exchange(method, path, body);
            if answer.is_some() {
                return answer;
            }
            self.stream = None;
        }
        None
    }

    fn exchange(&mut self, method: &str, path: &str, body: &str) -> Option<(u16, Vec<u8>)> {
        let reader = self.stream.as_mut()?;
        let request = format!(
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
            self.addr,
            body.len()
        );
        reader.get_mut().write_all(request.as_bytes()).ok()?;
        let mut line = String::new();
        reader.read_line(&mut line).ok()?;
        let status: u16 = line.split(' ').nth(1)?.parse().ok()?;
        let (mut length, mut chunked, mut close) = (None, false, false);
        loop {
            line.clear();
            reader.read_line(&mut line).ok()?;
            let header = line.trim_end();
            if header.is_empty() {
                break;
            }
            let (name, value) = header.split_once(':')?;
            let (name, value) = (name.to_ascii_lowercase(), value.trim());
            match name.as_str() {
                "content-length" => length = value.parse::<usize>().ok(),
                "transfer-encoding" => chunked = value.eq_ignore_ascii_case("chunked"),
                "connection" => close = value.eq_ignore_ascii_case("close"),
                _ => {}
            }
        }
        let mut body = Vec::new();
        if chunked {
            loop {
                line.clear();
                reader.read_line(&mut line).ok()?;
                let size = usize::from_str_radix(line.trim(), 16).ok()?;
                let mut chunk = vec![0u8; size + 2];
                reader.read_exact(&mut chunk).ok()?;
                if size == 0 {
                    break;
                }
                body.extend_from_slice(&chunk[..size]);
            }
        } else if let Some(n) = length {
            body.resize(n, 0);
            reader.read_exact(&mut body).ok()?;
        } else {
            reader.read_to_end(&mut body).ok()?;
            close = true;
        }
        if close {
            self.stream = None;
        }
        Some((status, body))
    }

    fn json(&mut self, method: &str, path: &str, body: &str) -> (u16, serde_json::Value) {
        let (status, bytes) = self
            .request(method, path, body)
            .unwrap_or_else(|| panic!("{method} {path}: no answer"));
        let value = serde_json::from_slice(&bytes).unwrap_or(serde_json::Value::Null);
        (status, value)
    }
}

/// One server-sent event: its name and data.
struct SseEvent {
    name: String,
    data: serde_json::Value,
}

/// Follows `/api/v1/events` on its own thread; events arrive on the returned channel. With
/// `read_delay`, the client sleeps that long after each event (a slow browser).
fn follow_events(addr: SocketAddr, read_delay: Duration) -> mpsc::Receiver<SseEvent> {
    let (tx, rx) = mpsc::channel();
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .write_all(
            format!(
                "GET /api/v1/events HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n"
            )
            .as_bytes(),
        )
        .unwrap();
    std::thread::spawn(move || {
        let mut reader = BufReader::new(stream);
        let (mut name, mut data) = (String::new(), String::new());
        let mut line = String::new();
        loop {
            line.clear();
            match reader.read_line(&mut line) {
                Ok(0) | Err(_) => return,
                Ok(_) => {}
            }
            let text = line.trim_end();
            if let Some(v) = text.strip_prefix("event:") {
                name = v.trim().to_owned();
            } else if let Some(v) = text.strip_prefix("data:") {
                data.push_str(v.trim_start());
            } else if text.is_empty() && !name.is_empty() {
                let event = SseEvent {
                    name: std::mem::take(&mut name),
                    data: serde_json::from_str(&std::mem::take(&mut data))
                        .unwrap_or(serde_json::Value::Null),
                };
                if tx.send(event).is_err() {
                    return;
                }
                if !read_delay.is_zero() {
                    std::thread::sleep(read_delay);
                }
            }
        }
    });
    rx
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The daemon under measurement (killed on drop).
struct Daemon {
    child: Child,
    addr: SocketAddr,
    data: PathBuf,
}

impl Daemon {
    fn start(dir: &Path, config: &str, extra_args: &[&str]) -> Self {
        let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
        let data = dir.join("data");
        let config_path = dir.join("rigd.toml");
        std::fs::write(&config_path, config).unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_rigd"))
            .args(["serve", "--simulate", "--listen", &addr.to_string()])
            .arg("--config")
            .arg(&config_path)
            .arg("--data")
            .arg(&data)
            .args(extra_args)
            .args(["--log", "warn"])
            .env_remove("RUST_LOG")
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("rigd starts");
        let mut daemon = Self { child, addr, data };
        let started = Instant::now();
        let mut client = Client::new(addr);
        while started.elapsed() < Duration::from_secs(300) {
            if let Some((200, _)) = client.request("GET", "/healthz", "") {
                eprintln!(
                    "rigd up in {:.1} s (tracing the scene, building the reconstructor)",
                    started.elapsed().as_secs_f64()
                );
                return daemon;
            }
            if let Some(status) = daemon.child.try_wait().unwrap() {
                panic!("rigd exited early: {status}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("rigd not healthy within 300 s");
    }

    fn cpu_seconds(&self) -> f64 {
        cpu_seconds(self.child.id())
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The booth the figures are taken on: the 1280×1024 face, default pattern and outputs.
const FACE_BOOTH: &str =
    "[devices.simulated]\nscene = \"face\"\nseed = 7\n[store]\nmin_free_mb = 1\n";

/// One capture's figures.
#[derive(Debug, Clone)]
struct CaptureFigures {
    /// Trigger → stored (the `capture_stored` event), ms.
    elapsed_ms: f64,
    /// Stage → ms, from `capture.json`, in the order recorded (repeated stages summed).
    stages: Vec<(String, f64)>,
}

impl CaptureFigures {
    fn stage(&self, name: &str) -> f64 {
        self.stages
            .iter()
            .find(|(stage, _)| stage == name)
            .map_or(0.0, |(_, ms)| *ms)
    }

    /// Trigger → stored without the camera's grabs (the simulated exposure).
    fn excluding_exposure_ms(&self) -> f64 {
        self.elapsed_ms - self.stage("grab")
    }
}

/// Triggers one capture and waits for its end; `None` when it was refused or failed.
fn capture_once(
    client: &mut Client,
    events: &mpsc::Receiver<SseEvent>,
    data: &Path,
) -> Option<CaptureFigures> {
    let (status, body) = client.json("POST", "/api/v1/captures", "{}");
    if status != 202 {
        eprintln!("trigger refused: {status} {body}");
        return None;
    }
    let id = body["id"].as_str()?.to_owned();
    loop {
        let event = events.recv_timeout(Duration::from_secs(120)).ok()?;
        if event.data["id"].as_str() != Some(id.as_str()) {
            continue;
        }
        match event.name.as_str() {
            "capture_stored" => {
                let elapsed_ms = event.data["elapsed_ms"].as_f64()?;
                let record: serde_json::Value = serde_json::from_slice(
                    &std::fs::read(data.join("captures").join(&id).join("capture.json")).ok()?,
                )
                .ok()?;
                let timings = find_key(&record, "timings_ms")?;
                let mut stages: Vec<(String, f64)> = Vec::new();
                for t in timings.as_array()? {
                    let (stage, ms) = (t["stage"].as_str()?, t["ms"].as_f64()?);
                    match stages.iter_mut().find(|(s, _)| s == stage) {
                        Some((_, total)) => *total += ms,
                        None => stages.push((stage.to_owned(), ms)),
                    }
                }
                return Some(CaptureFigures { elapsed_ms, stages });
            }
            "capture_failed" => {
                eprintln!("capture {id} failed: {}", event.data);
                return None;
            }
            _ => {}
        }
    }
}

fn find_key<'a>(value: &'a serde_json::Value, key: &str) -> Option<&'a serde_json::Value> {
    match value {
        serde_json::Value::Object(map) => map
            .get(key)
            .or_else(|| map.values().find_map(|v| find_key(v, key))),
        _ => None,
    }
}

/// `n` captures one after the other (after one warm-up capture, not counted).
fn capture_series(daemon: &Daemon, n: usize) -> (Vec<CaptureFigures>, f64, f64) {
    let events = follow_events(daemon.addr, Duration::ZERO);
    let mut client = Client::new(daemon.addr);
    capture_once(&mut client, &events, &daemon.data).expect("warm-up capture");
    let cpu_start = daemon.cpu_seconds();
    let wall_start = Instant::now();
    let figures: Vec<CaptureFigures> = (0..n)
        .filter_map(|_| capture_once(&mut client, &events, &daemon.data))
        .collect();
    let cpu = daemon.cpu_seconds() - cpu_start;
    (figures, cpu, wall_start.elapsed().as_secs_f64())
}

/// Prints the per-stage medians of a capture series.
fn print_series(label: &str, figures: &[CaptureFigures], cpu_s: f64, wall_s: f64) {
    let n = figures.len().max(1) as f64;
    let mut names: Vec<String> = Vec::new();
    for f in figures {
        for (stage, _) in &f.stages {
            if !names.contains(stage) {
                names.push(stage.clone());
            }
        }
    }
    let column = |get: &dyn Fn(&CaptureFigures) -> f64| -> Vec<f64> {
        figures.iter().map(get).collect::<Vec<_>>()
    };
    let elapsed = column(&|f| f.elapsed_ms);
    let excluding = column(&|f| f.excluding_exposure_ms());
    let accounted = column(&|f| f.stages.iter().map(|(_, ms)| ms).sum::<f64>());
    println!(
        "{label}: {} captures, load average {}; daemon CPU {:.2} s over {:.1} s wall ({:.0} ms CPU per capture)",
        figures.len(),
        load_average(),
        cpu_s,
        wall_s,
        cpu_s * 1e3 / n
    );
    println!(
        "  trigger -> stored median {:.0} ms (min {:.0}, max {:.0}); excluding the grabs (simulated exposure) median {:.0} ms (min {:.0}, max {:.0})",
        median(&elapsed),
        elapsed.iter().copied().fold(f64::INFINITY, f64::min),
        elapsed.iter().copied().fold(0.0, f64::max),
        median(&excluding),
        excluding.iter().copied().fold(f64::INFINITY, f64::min),
        excluding.iter().copied().fold(0.0, f64::max),
    );
    let mut rows: Vec<(String, f64)> = names
        .iter()
        .map(|name| (name.clone(), median(&column(&|f| f.stage(name)))))
        .collect();
    rows.push((
        "commit (fsyncs + rename + index; = elapsed - stages)".into(),
        median(
            &elapsed
                .iter()
                .zip(&accounted)
                .map(|(e, a)| e - a)
                .collect::<Vec<_>>(),
        ),
    ));
    for (name, ms) in rows {
        println!("  {name:<52} {ms:8.1} ms");
    }
}

#[test]
#[ignore = "speed figures: prints, asserts nothing about time"]
fn trigger_to_stored_stages() {
    let n = env_number("RIGD_FIGURES_CAPTURES", 7) as usize;
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(dir.path(), FACE_BOOTH, &[]);
    let (figures, cpu, wall) = capture_series(&daemon, n);
    print_series("trigger -> stored, 1280x1024 face", &figures, cpu, wall);
}
