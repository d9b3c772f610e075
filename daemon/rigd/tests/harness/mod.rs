//! Shared by the daemon tests (`daemon.rs`, `faults.rs`): starting the real `rigd serve
//! --simulate` binary on a free loopback port, one-shot HTTP requests, and an event-stream
//! follower.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Small, fast booth: a sphere (no mesh to load) before a 320×256 camera.
pub const FAST_BOOTH: &str = "[devices.simulated]\nscene = \"sphere\"\ncamera_binning = 4\nseed = 5\n[store]\nmin_free_mb = 1\n";

/// A 6-slide phase-shift pattern (3 steps at 10 and 1 periods across): short captures.
pub const SIX_SLIDES: &str = r#"{"format": "rigd-pattern", "version": 1,
  "projector": {"width": 1280, "height": 1024},
  "codec": {"name": "phase-shift", "axes": [{"axis": "columns", "steps": 3, "periods_across": [10.0, 1.0]}],
            "white_frame": false, "step_sign": "negative", "phase_offset_rad": 0.0, "quantization": "8-bit"}}"#;

/// A free loopback port (bound then released: another process could take it in between,
/// which only makes a test fail loudly).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// One HTTP/1.1 request with `Connection: close`; returns status and body, or `None` if the
/// server is not reachable (or dies mid-answer).
pub fn http(addr: SocketAddr, method: &str, path: &str, body: &str) -> Option<(u16, String)> {
    http_with(addr, method, path, body, &[])
}

/// [`http`] with extra header lines (`("Cookie", "…")`).
pub fn http_with(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &str,
    headers: &[(&str, &str)],
) -> Option<(u16, String)> {
    http_full(addr, method, path, body, headers).map(|(status, _, body)| (status, body))
}

/// [`http_with`] that also returns the response's header block.
pub fn http_full(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &str,
    headers: &[(&str, &str)],
) -> Option<(u16, String, String)> {
    let mut stream = TcpStream::connect_timeout(&addr, Duration::from_millis(500)).ok()?;
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .ok()?;
    let extra: String = headers
        .iter()
        .map(|(k, v)| format!("{k}: {v}\r\n"))
        .collect();
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\n{extra}Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).ok()?;
    let mut response = Vec::new();
    stream.read_to_end(&mut response).ok()?;
    let text = String::from_utf8_lossy(&response).into_owned();
    let status = text.split(' ').nth(1)?.parse().ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    Some((status, head.to_owned(), body.to_owned()))
}

/// Parses a JSON body (panics with the body on error).
pub fn json(body: &str) -> serde_json::Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

/// Writes `body` as `dir/rigd.toml`.
pub fn write_config(dir: &Path, body: &str) -> PathBuf {
    let path = dir.join("rigd.toml");
    std::fs::write(&path, body).unwrap();
    path
}

/// A running `rigd serve --simulate` (killed on drop).
pub struct Daemon {
    /// The process.
    pub child: Child,
    /// Where its API listens.
    pub addr: SocketAddr,
}

impl Daemon {
    /// Starts `rigd serve --simulate --listen 127.0.0.1:FREE --config config --data data`
    /// plus `extra_args`, with `envs` set (no `RUST_LOG`, `NOTIFY_SOCKET` or watchdog from the
    /// caller's environment).
    pub fn start(data: &Path, config: &Path, extra_args: &[&str], envs: &[(&str, &str)]) -> Self {
        let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
        Self::start_on(addr, data, config, extra_args, envs)
    }

    /// [`Daemon::start`] listening on `addr`.
    pub fn start_on(
        addr: SocketAddr,
        data: &Path,
        config: &Path,
        extra_args: &[&str],
        envs: &[(&str, &str)],
    ) -> Self {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_rigd"));
        cmd.args(["serve", "--simulate", "--listen", &addr.to_string()])
            .arg("--config")
            .arg(config)
            .arg("--data")
            .arg(data)
            .args(extra_args)
            .env_remove("RUST_LOG")
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID")
            .args(["--log", "warn"])
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        for (k, v) in envs {
            cmd.env(k, v);
        }
        Self {
            child: cmd.spawn().expect("rigd starts"),
            addr,
        }
    }

    /// Waits until `/healthz` answers 200 (panics if the daemon exits or takes too long).
    pub fn wait_healthy(&mut self, within: Duration) {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if let Some((200, _)) = http(self.addr, "GET", "/healthz", "") {
                return;
            }
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!("rigd exited early: {status}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("rigd not healthy within {within:?}");
    }

    /// Whether the process is still running.
    pub fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Sends signal `name` (`TERM`, `HUP`, …) to the daemon.
    pub fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([format!("-{name}"), self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
    }

    /// SIGKILLs the daemon and reaps it.
    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One server-sent event: its name and data.
#[derive(Debug, Clone)]
pub struct SseEvent {
    /// The event name (`capture_stored`, `device_down`, …).
    pub name: String,
    /// Its JSON data.
    pub data: serde_json::Value,
}

/// Follows `/api/v1/events` on its own thread; events arrive on the returned channel. Returns
/// once the stream's response head is in, so no event published afterwards is missed.
pub fn follow_events(addr: SocketAddr) -> mpsc::Receiver<SseEvent> {
    follow_events_at_pace(addr, Duration::ZERO)
}

/// [`follow_events`] for a slow client: after each event the reader sleeps `read_delay`
/// before reading on, so the server sees the stream drain at that pace.
pub fn follow_events_at_pace(addr: SocketAddr, read_delay: Duration) -> mpsc::Receiver<SseEvent> {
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
    let mut reader = BufReader::new(stream);
    let mut line = String::new();
    // The response head: the subscription exists once it is sent.
    loop {
        line.clear();
        assert!(
            reader.read_line(&mut line).unwrap() > 0,
            "event stream closed"
        );
        if line.trim_end().is_empty() {
            break;
        }
    }
    std::thread::spawn(move || {
        let (mut name, mut data) = (String::new(), String::new());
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

/// An event stream with a backlog: [`Events::expect`] finds events in any order (one that
/// arrived while waiting for another is kept for later).
pub struct Events {
    receiver: mpsc::Receiver<SseEvent>,
    backlog: Vec<SseEvent>,
}

impl Events {
    /// Follows the event stream of the daemon at `addr` ([`follow_events`]).
    pub fn follow(addr: SocketAddr) -> Self {
        Self {
            receiver: follow_events(addr),
            backlog: Vec::new(),
        }
    }

    /// Forgets every event received so far.
    pub fn clear(&mut self) {
        self.backlog.clear();
        while self.receiver.try_recv().is_ok() {}
    }

    /// The first event (oldest first, backlog included) satisfying `wanted`, waiting at most
    /// `within` for it; panics listing the events seen otherwise.
    pub fn expect(
        &mut self,
        within: Duration,
        what: &str,
        wanted: impl Fn(&SseEvent) -> bool,
    ) -> SseEvent {
        if let Some(i) = self.backlog.iter().position(&wanted) {
            return self.backlog.remove(i);
        }
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.receiver.recv_timeout(left) {
                Ok(e) if wanted(&e) => return e,
                Ok(e) => self.backlog.push(e),
                Err(_) => {
                    let seen: Vec<String> = self
                        .backlog
                        .iter()
                        .map(|e| format!("{} {}", e.name, e.data))
                        .collect();
                    panic!("no {what} within {within:?}; events not consumed: {seen:#?}")
                }
            }
        }
    }
}
