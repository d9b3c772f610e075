//! Checks the files in the repository's `systemd/` folder with the systemd tools: the unit passes
//! `systemd-analyze verify` (with `ExecStart=` pointed at an existing executable) and rates 2.0
//! or better ("OK") in `systemd-analyze security --offline=true`; the sysusers and tmpfiles
//! snippets apply cleanly to a scratch root; the udev rules parse. Tests whose tool is not
//! installed say SKIPPED (Debian: package `systemd`) rather than pass silently.

// Test helpers outside #[test] functions unwrap too: a panic is the test failing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Highest acceptable `systemd-analyze security` exposure.
const MAX_EXPOSURE: f64 = 2.0;

fn systemd_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../systemd")
}

/// Runs `tool args`, or `None` when the tool is not installed.
fn run(tool: &str, args: &[&str]) -> Option<Output> {
    match Command::new(tool).args(args).output() {
        Ok(out) => Some(out),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => panic!("running {tool}: {e}"),
    }
}

/// Reports a skip on the real stderr (libtest captures `eprintln!` of passing tests; a direct
/// write is shown in every run).
fn skipped(test: &str, tool: &str) {
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED {test}: {tool} is not installed (Debian package `systemd`)"
    );
}

/// The unit with `ExecStart=` pointing at this test executable (which exists), in a temp dir.
fn unit_with_existing_exec(dir: &Path) -> PathBuf {
    let unit = fs::read_to_string(systemd_dir().join("rigd.service")).unwrap();
    assert!(
        unit.contains("ExecStart=/usr/bin/rigd serve --config /etc/rigd/rigd.toml\n"),
        "rigd.service must start `rigd serve --config /etc/rigd/rigd.toml`"
    );
    let exe = std::env::current_exe().unwrap();
    let rewritten = unit.replace(
        "ExecStart=/usr/bin/rigd ",
        &format!("ExecStart={} ", exe.display()),
    );
    let path = dir.join("rigd.service");
    fs::write(&path, rewritten).unwrap();
    path
}

#[test]
fn unit_passes_systemd_analyze_verify() {
    let dir = tempfile::tempdir().unwrap();
    let unit = unit_with_existing_exec(dir.path());
    let Some(out) = run(
        "systemd-analyze",
        &["verify", "--man=no", unit.to_str().unwrap()],
    ) else {
        return skipped("unit_passes_systemd_analyze_verify", "systemd-analyze");
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "systemd-analyze verify failed:\n{stderr}"
    );
    let complaints: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("rigd.service"))
        .collect();
    assert!(
        complaints.is_empty(),
        "systemd-analyze verify warned:\n{stderr}"
    );
}

#[test]
fn unit_verify_notices_a_missing_executable() {
    // Guards the check above: a unit whose ExecStart does not exist must fail.
    let dir = tempfile::tempdir().unwrap();
    let unit = fs::read_to_string(systemd_dir().join("rigd.service"))
        .unwrap()
        .replace("ExecStart=/usr/bin/rigd ", "ExecStart=/nonexistent/rigd ");
    let path = dir.path().join("rigd.service");
    fs::write(&path, unit).unwrap();
    let Some(out) = run(
        "systemd-analyze",
        &["verify", "--man=no", path.to_str().unwrap()],
    ) else {
        return skipped(
            "unit_verify_notices_a_missing_executable",
            "systemd-analyze",
        );
    };
    assert!(!out.status.success());
}

/// Parses "→ Overall exposure level for rigd.service: 1.5 OK 🙂".
fn overall_exposure(stdout: &str) -> Option<(f64, String)> {
    let line = stdout
        .lines()
        .find(|l| l.contains("Overall exposure level"))?;
    let rest = line.rsplit_once(": ")?.1;
    let mut words = rest.split_whitespace();
    let score = words.next()?.parse().ok()?;
    Some((score, words.next()?.to_owned()))
}

#[test]
fn unit_security_exposure_is_ok() {
    let dir = tempfile::tempdir().unwrap();
    let unit = unit_with_existing_exec(dir.path());
    let Some(out) = run(
        "systemd-analyze",
        &[
            "security",
            "--offline=true",
            "--threshold=20",
            "--no-pager",
            unit.to_str().unwrap(),
        ],
    ) else {
        return skipped("unit_security_exposure_is_ok", "systemd-analyze");
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let (score, verdict) = overall_exposure(&stdout).unwrap_or_else(|| {
        panic!(
            "no overall exposure in:\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    eprintln!("systemd-analyze security: rigd.service exposure {score} {verdict}");
    assert!(
        out.status.success(),
        "exposure {score} is above the threshold 2.0:\n{stdout}"
    );
    assert!(score <= MAX_EXPOSURE, "exposure {score} > {MAX_EXPOSURE}");
    assert_eq!(verdict, "OK");
}

#[test]
fn unit_has_the_required_settings() {
    let unit = fs::read_to_string(systemd_dir().join("rigd.service")).unwrap();
    for line in [
        "Type=notify",
        "NotifyAccess=main",
        "Restart=on-failure",
        "StateDirectory=rigd",
        "User=rigd",
        "SupplementaryGroups=video dialout",
        "DevicePolicy=closed",
        "DeviceAllow=char-video4linux rw",
        "DeviceAllow=char-drm rw",
        "DeviceAllow=char-ttyACM rw",
        "DeviceAllow=char-ttyUSB rw",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "PrivateTmp=yes",
        "NoNewPrivileges=yes",
        "CapabilityBoundingSet=",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK",
        "SystemCallFilter=@system-service",
        "MemoryDenyWriteExecute=yes",
    ] {
        assert!(
            unit.lines().any(|l| l == line),
            "rigd.service lacks {line:?}"
        );
    }
    assert!(unit.lines().any(|l| l.starts_with("WatchdogSec=")));
}

#[test]
fn sysusers_and_tmpfiles_apply_to_a_scratch_root() {
    let root = tempfile::tempdir().unwrap();
    fs::create_dir_all(root.path().join("etc")).unwrap();
    let root_arg = format!("--root={}", root.path().display());
    let sysusers = systemd_dir().join("rigd.sysusers");
    let Some(out) = run("systemd-sysusers", &[&root_arg, sysusers.to_str().unwrap()]) else {
        return skipped(
            "sysusers_and_tmpfiles_apply_to_a_scratch_root",
            "systemd-sysusers",
        );
    };
    assert!(
        out.status.success(),
        "systemd-sysusers failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let passwd = fs::read_to_string(root.path().join("etc/passwd")).unwrap();
    assert!(passwd.lines().any(|l| l.starts_with("rigd:")), "{passwd}");
    let group = fs::read_to_string(root.path().join("etc/group")).unwrap();
    for g in ["video", "dialout"] {
        let line = group
            .lines()
            .find(|l| l.starts_with(&format!("{g}:")))
            .unwrap_or_else(|| panic!("no group {g}"));
        assert!(line.ends_with(":rigd") || line.contains(",rigd"), "{line}");
    }

    let tmpfiles = systemd_dir().join("rigd.tmpfiles");
    let Some(out) = run(
        "systemd-tmpfiles",
        &[&root_arg, "--create", tmpfiles.to_str().unwrap()],
    ) else {
        return skipped(
            "sysusers_and_tmpfiles_apply_to_a_scratch_root",
            "systemd-tmpfiles",
        );
    };
    assert!(
        out.status.success(),
        "systemd-tmpfiles failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(root.path().join("var/lib/rigd/calibration").is_dir());
}

/// Splits a udev rule into `(key, operator, value)` triples, or says what is wrong.
fn parse_rule(rule: &str) -> Result<Vec<(String, String, String)>, String> {
    let mut out = Vec::new();
    let mut rest = rule.trim();
    while !rest.is_empty() {
        let op_at = rest
            .find(['=', '!', '+', '-', ':'])
            .ok_or_else(|| format!("no operator in {rest:?}"))?;
        let key = rest[..op_at].trim();
        let after = &rest[op_at..];
        let op = ["==", "!=", "+=", "-=", ":=", "="]
            .into_iter()
            .find(|op| after.starts_with(op))
            .ok_or_else(|| format!("bad operator in {rest:?}"))?;
        let valid_key = !key.is_empty()
            && key.chars().all(|c| {
                c.is_ascii_uppercase()
                    || c == '_'
                    || c == '{'
                    || c == '}'
                    || c.is_ascii_alphanumeric()
            });
        if !valid_key {
            return Err(format!("bad key {key:?}"));
        }
        let after = after[op.len()..].trim_start();
        let value_body = after
            .strip_prefix('"')
            .ok_or_else(|| format!("value of {key} is not quoted"))?;
        let end = value_body
            .find('"')
            .ok_or_else(|| format!("unterminated value of {key}"))?;
        out.push((key.to_owned(), op.to_owned(), value_body[..end].to_owned()));
        rest = value_body[end + 1..].trim_start();
        if let Some(r) = rest.strip_prefix(',') {
            rest = r.trim_start();
        } else if !rest.is_empty() {
            return Err(format!("missing comma before {rest:?}"));
        }
    }
    Ok(out)
}

#[test]
fn udev_rules_parse_and_make_the_symlinks() {
    let text = fs::read_to_string(systemd_dir().join("99-rig.rules")).unwrap();
    let joined = text.replace("\\\n", " ");
    let rules: Vec<Vec<(String, String, String)>> = joined
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| parse_rule(l).unwrap_or_else(|e| panic!("{e} in rule {l:?}")))
        .collect();
    let symlinks: Vec<&str> = rules
        .iter()
        .flatten()
        .filter(|(k, op, _)| k == "SYMLINK" && op == "+=")
        .map(|(_, _, v)| v.as_str())
        .collect();
    assert_eq!(symlinks, ["rig-camera", "rig-pedal"]);
    for rule in &rules {
        let has = |key: &str| rule.iter().any(|(k, op, _)| k == key && op == "==");
        assert!(
            has("ENV{ID_VENDOR_ID}") && has("ENV{ID_MODEL_ID}"),
            "{rule:?}"
        );
        assert!(rule.iter().any(|(k, _, _)| k == "GROUP"), "{rule:?}");
        assert!(!rule.iter().any(|(k, _, v)| k == "TAG" && v == "uaccess"));
    }
    assert!(parse_rule(r#"KERNEL=="x" SYMLINK+="y""#).is_err());
    assert!(parse_rule(r#"KERNEL=="x", SYMLINK+=y"#).is_err());
}
