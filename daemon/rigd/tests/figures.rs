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
//! the load duration, `RIGD_FIGURES_PATTERN=seed` (or `phase-shift`, the default) the seed pattern
//! (`examples/seed-1280x1024.pattern.json`) instead of the default phase-shift one for
//! `trigger_to_stored_stages`, `RIGD_FIGURES_PAUSE_MS` (default 0) a pause before each of its
//! captures. Every figure comes with the daemon's CPU time and the load
//! average.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed setup is a failed run

mod harness;

use harness::{FAST_BOOTH, SseEvent, follow_events, follow_events_at_pace, free_port};

use rig_tests::measure::{load_average, median, percentile, process_cpu_seconds, status_kib};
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
        // `RIGD_FIGURES_NICE=N` starts the daemon as a unit with `Nice=N` would (`nice` execs
        // it: the child's pid is the daemon's).
        let mut command = match std::env::var("RIGD_FIGURES_NICE") {
            Ok(nice) => {
                let mut c = Command::new("nice");
                c.args(["-n", &nice]).arg(env!("CARGO_BIN_EXE_rigd"));
                c
            }
            Err(_) => Command::new(env!("CARGO_BIN_EXE_rigd")),
        };
        let child = command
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
        process_cpu_seconds(self.child.id())
    }

    /// The daemon's resident set now and at its peak (`VmRSS`, `VmHWM`), as printed text.
    /// Panics when `/proc` does not have them: a measuring run must not print a made-up figure.
    fn memory(&self) -> String {
        let mib = |field: &str| {
            let kb = status_kib(self.child.id(), field)
                .unwrap_or_else(|| panic!("/proc/{}/status: no {field}", self.child.id()));
            kb as f64 / 1024.0
        };
        format!(
            "resident {:.0} MiB (peak {:.0} MiB)",
            mib("VmRSS"),
            mib("VmHWM")
        )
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
    /// Daemon CPU time between the `frames_grabbed` and `capture_stored` events (ms): the
    /// processing after the exposure, whatever the machine's load.
    cpu_after_grab_ms: f64,
    /// Stage → ms, from `capture.json`, in the order recorded (repeated stages summed).
    stages: Vec<(String, f64)>,
    /// Per file, from `capture.json` (`files_ms`; written on background threads, overlapping
    /// the stages).
    files: Vec<FileFigures>,
}

/// One file's cost in one capture.
#[derive(Debug, Clone)]
struct FileFigures {
    file: String,
    bytes: f64,
    /// Encoding, hashing and writing (ms).
    write_ms: f64,
    fsync_ms: f64,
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
    daemon: &Daemon,
) -> Option<CaptureFigures> {
    let (status, body) = client.json("POST", "/api/v1/captures", "{}");
    if status != 202 {
        eprintln!("trigger refused: {status} {body}");
        return None;
    }
    let id = body["id"].as_str()?.to_owned();
    let mut cpu_at_grab = daemon.cpu_seconds();
    loop {
        let event = events.recv_timeout(Duration::from_secs(120)).ok()?;
        if event.data["id"].as_str() != Some(id.as_str()) {
            continue;
        }
        match event.name.as_str() {
            "frames_grabbed" => cpu_at_grab = daemon.cpu_seconds(),
            "capture_stored" => {
                let cpu_after_grab_ms = (daemon.cpu_seconds() - cpu_at_grab) * 1e3;
                let elapsed_ms = event.data["elapsed_ms"].as_f64()?;
                let record: serde_json::Value = serde_json::from_slice(
                    &std::fs::read(daemon.data.join("captures").join(&id).join("capture.json"))
                        .ok()?,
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
                let files = find_key(&record, "files_ms")
                    .and_then(|f| f.as_array())
                    .map(|files| {
                        files
                            .iter()
                            .filter_map(|f| {
                                Some(FileFigures {
                                    file: f["file"].as_str()?.to_owned(),
                                    bytes: f["bytes"].as_f64()?,
                                    write_ms: f["write_ms"].as_f64()?,
                                    fsync_ms: f["fsync_ms"].as_f64()?,
                                })
                            })
                            .collect()
                    })
                    .unwrap_or_default();
                return Some(CaptureFigures {
                    elapsed_ms,
                    cpu_after_grab_ms,
                    stages,
                    files,
                });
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
    let events = follow_events(daemon.addr);
    let mut client = Client::new(daemon.addr);
    capture_once(&mut client, &events, daemon).expect("warm-up capture");
    let cpu_start = daemon.cpu_seconds();
    let wall_start = Instant::now();
    // RIGD_FIGURES_PAUSE_MS: the time between one capture's stored event and the next
    // trigger (default 0, back to back; a booth's subjects are seconds apart).
    let pause = Duration::from_millis(env_number("RIGD_FIGURES_PAUSE_MS", 0));
    let figures: Vec<CaptureFigures> = (0..n)
        .filter_map(|_| {
            std::thread::sleep(pause);
            capture_once(&mut client, &events, daemon)
        })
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
    let cpu_after_grab = column(&|f| f.cpu_after_grab_ms);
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
    println!(
        "  daemon CPU from frames grabbed to stored: median {:.0} ms (/proc, 10 ms ticks)",
        median(&cpu_after_grab)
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
    let mut files: Vec<String> = Vec::new();
    for f in figures {
        for file in &f.files {
            if !files.contains(&file.file) {
                files.push(file.file.clone());
            }
        }
    }
    if !files.is_empty() {
        println!(
            "  files (background threads, overlapping the stages above): median bytes, encode + hash + write, fsync"
        );
    }
    let file_median = |name: &str, get: &dyn Fn(&FileFigures) -> f64| {
        median(
            &figures
                .iter()
                .filter_map(|f| f.files.iter().find(|x| x.file == name).map(get))
                .collect::<Vec<_>>(),
        )
    };
    for name in files {
        println!(
            "    {name:<20} {:>10.0} B {:8.1} ms {:6.1} ms",
            file_median(&name, &|f| f.bytes),
            file_median(&name, &|f| f.write_ms),
            file_median(&name, &|f| f.fsync_ms),
        );
    }
}

#[test]
#[ignore = "speed figures: prints, asserts nothing about time"]
fn trigger_to_stored_stages() {
    let n = env_number("RIGD_FIGURES_CAPTURES", 7) as usize;
    let dir = tempfile::tempdir().unwrap();
    let seed = match std::env::var("RIGD_FIGURES_PATTERN").as_deref() {
        Err(_) | Ok("phase-shift") => false,
        Ok("seed") => true,
        Ok(other) => panic!("RIGD_FIGURES_PATTERN={other}: expected seed or phase-shift"),
    };
    let config = if seed {
        let pattern = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../examples/seed-1280x1024.pattern.json");
        format!(
            "{FACE_BOOTH}[capture]\npattern = {:?}\n",
            pattern.display().to_string()
        )
    } else {
        FACE_BOOTH.to_owned()
    };
    let daemon = Daemon::start(dir.path(), &config, &[]);
    let (figures, cpu, wall) = capture_series(&daemon, n);
    let title = if seed {
        "trigger -> stored, 1280x1024 face, seed pattern"
    } else {
        "trigger -> stored, 1280x1024 face"
    };
    print_series(title, &figures, cpu, wall);
    println!("  daemon memory after the captures: {}", daemon.memory());
}

/// `rigd serve --preview` with two event-stream clients reading as fast as they can and a
/// third that takes 0.5 s per event (a slow browser: it must lose frames, not slow the
/// others): preview depth maps per second each receives over `RIGD_PREVIEW_SECONDS`
/// (default 20) after a 3 s warm-up.
#[test]
#[ignore = "speed figures: prints, asserts nothing about time"]
fn preview_rate_with_two_sse_clients() {
    let seconds = env_number("RIGD_PREVIEW_SECONDS", 20);
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(dir.path(), FACE_BOOTH, &["--preview"]);
    let clients = [
        follow_events(daemon.addr),
        follow_events(daemon.addr),
        follow_events_at_pace(daemon.addr, Duration::from_millis(500)),
    ];
    std::thread::sleep(Duration::from_secs(3));
    for c in &clients {
        while c.try_recv().is_ok() {}
    }
    let cpu_start = daemon.cpu_seconds();
    let start = Instant::now();
    let stop = start + Duration::from_secs(seconds);
    let results: Vec<(usize, Vec<f64>, usize, u64)> = std::thread::scope(|scope| {
        let handles: Vec<_> = clients
            .into_iter()
            .map(|rx| {
                scope.spawn(move || {
                    let (mut n, mut elapsed, mut bytes, mut lagged) = (0, Vec::new(), 0, 0);
                    while let Some(left) = stop.checked_duration_since(Instant::now()) {
                        let Ok(event) = rx.recv_timeout(left) else {
                            break;
                        };
                        match event.name.as_str() {
                            "preview_depth" => {
                                n += 1;
                                elapsed.push(event.data["elapsed_ms"].as_f64().unwrap_or(0.0));
                                bytes += event.data["png_base64"].as_str().map_or(0, str::len);
                            }
                            "lagged" => lagged += event.data["missed"].as_u64().unwrap_or(0),
                            _ => {}
                        }
                    }
                    (n, elapsed, bytes, lagged)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let wall = start.elapsed().as_secs_f64();
    let cpu = daemon.cpu_seconds() - cpu_start;
    println!(
        "preview, 1280x1024 face: {seconds} s, load average {}; daemon CPU {cpu:.1} s over {wall:.1} s wall",
        load_average()
    );
    for (i, (n, elapsed, bytes, lagged)) in results.iter().enumerate() {
        let kind = if i < 2 {
            "fast"
        } else {
            "slow (0.5 s per event)"
        };
        println!(
            "  client {i} ({kind}): {n} depth maps, {:.2} per s; trigger -> depth map median {:.0} ms; {:.0} kB per map; {lagged} events dropped for it",
            *n as f64 / wall,
            median(elapsed),
            *bytes as f64 / (*n).max(1) as f64 / 1e3,
        );
    }
}

/// Fills `data` with `count` small captures (40 subjects) before the daemon starts, so that
/// listing works on an index of realistic size.
fn populate_store(data: &Path, count: u64) {
    let store = rig_store::Store::open(rig_store::StoreConfig {
        min_free_bytes: 0,
        ..rig_store::StoreConfig::new(data)
    })
    .unwrap();
    let start_ms: i64 = 1_764_547_200_000; // 2025-12-01
    let session =
        rig_store::SessionId::generate(rig_store::Timestamp::from_unix_ms(start_ms).unwrap())
            .unwrap();
    for i in 0..count {
        let created = rig_store::Timestamp::from_unix_ms(start_ms + i as i64 * 1000).unwrap();
        let subject = rig_store::SubjectId::new(format!("S-{}", i % 40)).unwrap();
        let mut staged = store.stage(subject, session.clone(), created).unwrap();
        staged.write_file("depth.png", &[0u8; 4096]).unwrap();
        staged
            .commit(serde_json::json!({"codec": "phase-shift", "depth_fraction": 0.4}))
            .unwrap();
    }
}

/// 50 clients on keep-alive connections listing (`limit=50`, by subject) and downloading a
/// capture's `depth.png` back to back for `RIGD_LOAD_SECONDS` (default 30) while captures run
/// one after the other; against the same captures without load. 1000 captures are indexed.
#[test]
#[ignore = "speed figures: prints, asserts nothing about time"]
fn api_under_load() {
    let seconds = env_number("RIGD_LOAD_SECONDS", 30);
    let n = env_number("RIGD_FIGURES_CAPTURES", 7) as usize;
    let dir = tempfile::tempdir().unwrap();
    populate_store(&dir.path().join("data"), 1000);
    let daemon = Daemon::start(dir.path(), FACE_BOOTH, &[]);
    let (baseline, cpu, wall) = capture_series(&daemon, n);
    print_series("without load", &baseline, cpu, wall);
    let (status, list) = Client::new(daemon.addr).json("GET", "/api/v1/captures?limit=1", "");
    assert_eq!(status, 200, "{list}");
    let newest = list["items"][0]["id"].as_str().unwrap().to_owned();
    let file = format!("/api/v1/captures/{newest}/files/depth.png");

    let cpu_start = daemon.cpu_seconds();
    let start = Instant::now();
    let stop = start + Duration::from_secs(seconds);
    // Per client: listing latencies, download latencies (ms), errors.
    type ClientFigures = (Vec<f64>, Vec<f64>, u32);
    let (loaded, clients): (Vec<CaptureFigures>, Vec<ClientFigures>) =
        std::thread::scope(|scope| {
            let clients: Vec<_> = (0..50u32)
                .map(|c| {
                    let file = file.clone();
                    let addr = daemon.addr;
                    scope.spawn(move || {
                        let mut client = Client::new(addr);
                        let (mut list_ms, mut file_ms, mut errors) = (Vec::new(), Vec::new(), 0);
                        let mut i = 0u32;
                        while Instant::now() < stop {
                            let listing = c.is_multiple_of(2) || i.is_multiple_of(2);
                            let path = if listing {
                                format!("/api/v1/captures?limit=50&subject=S-{}", (c + i) % 40)
                            } else {
                                file.clone()
                            };
                            let t = Instant::now();
                            let ok = matches!(client.request("GET", &path, ""), Some((200, _)));
                            let ms = t.elapsed().as_secs_f64() * 1e3;
                            match (ok, listing) {
                                (false, _) => errors += 1,
                                (true, true) => list_ms.push(ms),
                                (true, false) => file_ms.push(ms),
                            }
                            i += 1;
                        }
                        (list_ms, file_ms, errors)
                    })
                })
                .collect();
            let events = follow_events(daemon.addr);
            let mut client = Client::new(daemon.addr);
            let mut loaded = Vec::new();
            while Instant::now() < stop {
                if let Some(f) = capture_once(&mut client, &events, &daemon) {
                    loaded.push(f);
                }
            }
            let clients = clients.into_iter().map(|h| h.join().unwrap()).collect();
            (loaded, clients)
        });
    let wall = start.elapsed().as_secs_f64();
    let cpu = daemon.cpu_seconds() - cpu_start;
    let (mut list_ms, mut file_ms, mut errors) = (Vec::new(), Vec::new(), 0);
    for (l, f, e) in clients {
        list_ms.extend(l);
        file_ms.extend(f);
        errors += e;
    }
    list_ms.sort_by(f64::total_cmp);
    file_ms.sort_by(f64::total_cmp);
    println!(
        "API under load, {seconds} s, 50 clients, 1000+ captures indexed, load average {}: listing n={} p50 {:.1} ms p99 {:.1} ms; depth.png download n={} p50 {:.1} ms p99 {:.1} ms; errors {errors}",
        load_average(),
        list_ms.len(),
        percentile(&list_ms, 0.5),
        percentile(&list_ms, 0.99),
        file_ms.len(),
        percentile(&file_ms, 0.5),
        percentile(&file_ms, 0.99),
    );
    print_series("captures under load", &loaded, cpu, wall);
    let ratio = |get: &dyn Fn(&CaptureFigures) -> f64| {
        median(&loaded.iter().map(get).collect::<Vec<_>>())
            / median(&baseline.iter().map(get).collect::<Vec<_>>())
    };
    println!(
        "  capture timing under load / without: trigger -> stored x{:.2}, excluding the grabs x{:.2}",
        ratio(&|f| f.elapsed_ms),
        ratio(&|f| f.excluding_exposure_ms()),
    );
}

/// Not a figure: preview mode streams depth maps of the scene (a sphere at 600 mm on a
/// 320×256 camera, so it runs in seconds) and a trigger pre-empts it for a full, stored
/// capture.
#[test]
fn preview_streams_depth_maps_and_a_trigger_preempts_it() {
    // 320×256 has no binned mode left: previews decoded at 320×256, shrunk by 4.
    preview_then_capture(FAST_BOOTH, (80, 64), (320, 256));
}

/// Not a figure: on a 640×512 camera the preview grabs binned by 2 (decoded at 320×256,
/// shrunk by 2 to the same quarter of the camera), and the capture a trigger makes meanwhile
/// is grabbed at full resolution again.
#[test]
fn the_preview_grabs_binned_and_a_capture_at_full_resolution() {
    let booth = FAST_BOOTH.replace("camera_binning = 4", "camera_binning = 2");
    preview_then_capture(&booth, (160, 128), (640, 512));
}

/// Width and height of a PNG file (its IHDR chunk).
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    let word = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    assert_eq!(&bytes[12..16], b"IHDR", "{}", path.display());
    (word(16), word(20))
}

fn preview_then_capture(booth: &str, preview_size: (u64, u64), frame_size: (u32, u32)) {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(dir.path(), booth, &["--preview"]);
    let events = follow_events(daemon.addr);
    let mut previews = 0;
    while previews < 3 {
        let event = events
            .recv_timeout(Duration::from_secs(120))
            .expect("preview depth maps arrive");
        if event.name == "preview_depth" {
            previews += 1;
            let d = &event.data;
            assert_eq!(
                (d["width"].as_u64(), d["height"].as_u64()),
                (Some(preview_size.0), Some(preview_size.1))
            );
            // The sphere's front is 520 mm away, its silhouette 600 mm, the backdrop strip
            // (where the code band is seen) 750 mm: the colour scale starts on the sphere
            // (within 30 mm of its front) and ends before the backdrop's far side.
            let (lo, hi) = (
                d["z_min_mm"].as_f64().unwrap(),
                d["z_max_mm"].as_f64().unwrap(),
            );
            assert!(
                lo > 490.0 && lo < 600.0 && hi < 800.0 && lo < hi,
                "{lo}..{hi}"
            );
            assert!(d["depth_fraction"].as_f64().unwrap() > 0.05, "{d}");
            assert!(d["png_base64"].as_str().unwrap().starts_with("iVBORw0KGgo"));
        }
    }
    // Previews are not stored.
    let mut client = Client::new(daemon.addr);
    let (status, list) = client.json("GET", "/api/v1/captures", "");
    assert_eq!(status, 200);
    assert_eq!(list["items"].as_array().map(Vec::len), Some(0), "{list}");
    let figures = capture_once(&mut client, &events, &daemon).expect("a full capture is stored");
    assert!(figures.stage("triangulate") > 0.0);
    let (_, list) = client.json("GET", "/api/v1/captures", "");
    assert_eq!(list["items"].as_array().map(Vec::len), Some(1), "{list}");
    let id = list["items"][0]["id"].as_str().unwrap();
    let capture = daemon.data.join("captures").join(id);
    assert_eq!(
        png_size(&capture.join("frames").join("000.png")),
        frame_size
    );
    assert_eq!(png_size(&capture.join("depth.png")), frame_size);
}
