//! Shared by the command-line tests: running the built `rigd` binary and reading its output.
#![allow(dead_code, clippy::expect_used)]

use std::ffi::OsStr;
use std::process::{Command, Output};

/// Runs `rigd` with `args` (no `RUST_LOG` from the caller's environment) and waits for it.
pub fn rigd(args: &[&dyn AsRef<OsStr>]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_rigd"));
    for a in args {
        cmd.arg(a);
    }
    cmd.env_remove("RUST_LOG");
    cmd.output().expect("rigd runs")
}

/// Bytes from a child's pipe as text (lossy).
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// The child's standard error as text.
pub fn stderr(o: &Output) -> String {
    text(&o.stderr)
}
