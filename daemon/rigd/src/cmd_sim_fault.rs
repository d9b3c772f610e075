//! `rigd sim-fault`: rehearses a fault on a running simulated booth (`rigd serve --simulate`)
//! through its HTTP API (`POST /api/v1/sim/faults`), or shows the fault switches (`show`).
//!
//! ```text
//! rigd sim-fault camera-gone --after-grabs 3       # the camera disappears mid-capture
//! rigd sim-fault camera-back
//! rigd sim-fault show --listen 127.0.0.1:8750
//! printf '%s\n' "$PW" | rigd sim-fault clear --user ada   # when accounts exist (role admin)
//! ```
//!
//! Plain HTTP/1.1 over TCP (the API listens on loopback, or behind a TLS proxy elsewhere).

use anyhow::{Context, Result, bail};
use rig_hal::sim::SimFault;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// Arguments of `rigd sim-fault`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// `camera-gone`, `camera-back`, `projector-gone`, `projector-back`, `flip-stall`,
    /// `flip-ok`, `wrong-slide`, `right-slide`, `clear`; or `show` to print the switches.
    pub fault: String,
    /// Apply the fault after this many more camera grabs (lands it mid-capture).
    #[arg(long, value_name = "N")]
    pub after_grabs: Option<u32>,
    /// Address of the daemon's API.
    #[arg(long, default_value = "127.0.0.1:8750")]
    pub listen: SocketAddr,
    /// Log in as this account first (role admin); the password is read from stdin.
    #[arg(long)]
    pub user: Option<String>,
}

/// Runs `rigd sim-fault`.
pub fn run(args: &Args) -> Result<()> {
    let cookie = match &args.user {
        Some(name) => Some(login(args.listen, name)?),
        None => None,
    };
    let (status, body) = if args.fault == "show" {
        request(
            args.listen,
            "GET",
            "/api/v1/sim/faults",
            "",
            cookie.as_deref(),
        )?
    } else {
        let fault: SimFault = args.fault.parse()?;
        let body = serde_json::json!({
            "fault": fault.name(),
            "after_grabs": args.after_grabs.unwrap_or(0),
        })
        .to_string();
        request(
            args.listen,
            "POST",
            "/api/v1/sim/faults",
            &body,
            cookie.as_deref(),
        )?
    };
    if status != 200 {
        bail!(
            "the daemon refused (HTTP {status}): {}",
            error_message(&body)
        );
    }
    println!("{body}");
    Ok(())
}

/// Logs in as `name` with the password from stdin; returns the `Cookie` header value.
fn login(addr: SocketAddr, name: &str) -> Result<String> {
    let password = crate::cmd_user::read_line_from_stdin()?;
    let body = serde_json::json!({"name": name, "password": password}).to_string();
    let (status, head, response) = exchange(addr, "POST", "/api/v1/login", &body, None)?;
    if status != 200 {
        bail!(
            "login refused (HTTP {status}): {}",
            error_message(&response)
        );
    }
    head.lines()
        .filter_map(|l| l.split_once(':'))
        .filter(|(k, _)| k.eq_ignore_ascii_case("set-cookie"))
        .filter_map(|(_, v)| v.trim().split(';').next())
        .find(|c| c.starts_with("rigd_session="))
        .map(str::to_owned)
        .context("the login answer set no session cookie")
}

/// The `message` of an API error body, or the body itself.
fn error_message(body: &str) -> String {
    serde_json::from_str::<serde_json::Value>(body)
        .ok()
        .and_then(|v| v["error"]["message"].as_str().map(str::to_owned))
        .unwrap_or_else(|| body.to_owned())
}

fn request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &str,
    cookie: Option<&str>,
) -> Result<(u16, String)> {
    exchange(addr, method, path, body, cookie).map(|(status, _, body)| (status, body))
}

/// One request with `Connection: close`: status, header block and body.
fn exchange(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &str,
    cookie: Option<&str>,
) -> Result<(u16, String, String)> {
    let mut stream = TcpStream::connect_timeout(&addr, Duration::from_secs(5))
        .with_context(|| format!("cannot reach rigd at {addr} (is `rigd serve` running?)"))?;
    stream.set_read_timeout(Some(Duration::from_secs(30)))?;
    let cookie = cookie
        .map(|c| format!("Cookie: {c}\r\n"))
        .unwrap_or_default();
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\n{cookie}Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes())?;
    let mut response = Vec::new();
    stream
        .read_to_end(&mut response)
        .context("reading the answer")?;
    let text = String::from_utf8_lossy(&response);
    let (head, body) = text
        .split_once("\r\n\r\n")
        .context("malformed HTTP answer")?;
    let status = head
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .context("malformed HTTP status line")?;
    Ok((status, head.to_owned(), body.to_owned()))
}
