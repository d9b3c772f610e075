//! Peak memory of `rigd reconstruct` (issue 2: at most 300 MB), measured on the built binary:
//! its resident high-water mark (`VmHWM`) while it reconstructs the simulated booth face
//! (1280×1024, seed pattern) and, when `../shared/data` is present, the SLStudio skull scan
//! (1688×1352, six phase-shift frames: the largest input the repository has), as the README
//! runs it. The limit is read strictly, 300·10⁶ bytes (286 MiB). The daemon's pool is two
//! threads here (`RAYON_NUM_THREADS=2`, the development machine's cores): each worker's
//! per-thread buffers and allocator pages add to the peak on a larger machine.
#![allow(clippy::expect_used, clippy::unwrap_used)] // test code: a failed setup is a failed run

mod support;

use rig_tests::measure::wait_with_peak_rss;
use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Stdio};
use support::{rigd, stderr};

/// The limit, bytes.
const LIMIT_BYTES: u64 = 300_000_000;

/// Runs `rigd reconstruct ARGS --out OUT` on two threads and returns its peak resident set.
fn reconstruct_peak(args: &[&dyn AsRef<OsStr>], out: &Path) -> u64 {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_rigd"));
    cmd.arg("reconstruct");
    for a in args {
        cmd.arg(a);
    }
    cmd.arg("--out").arg(out);
    cmd.env_remove("RUST_LOG")
        .env("RAYON_NUM_THREADS", "2")
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let child = cmd.spawn().expect("rigd runs");
    let (status, peak) = wait_with_peak_rss(child);
    assert!(status.success(), "rigd reconstruct failed: {status}");
    assert!(out.join("report.json").exists(), "no report.json");
    peak
}

fn assert_within_limit(what: &str, peak: u64) {
    println!("{what}: peak resident {:.1} MiB", peak as f64 / 1048576.0);
    assert!(
        peak <= LIMIT_BYTES,
        "{what}: peak resident set {:.1} MB > 300 MB",
        peak as f64 / 1e6
    );
}

#[test]
fn reconstructing_the_booth_face_stays_under_300_mb() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cap = tmp.path().join("cap");
    let o = rigd(&[&"simulate", &"--scene", &"face", &"--out", &cap]);
    assert!(o.status.success(), "{}", stderr(&o));
    let peak = reconstruct_peak(
        &[
            &"--calib",
            &cap.join("calib.json"),
            &"--pattern",
            &cap.join("pattern.json"),
            &"--frames",
            &cap.join("texture.png"),
            &cap.join("structure.png"),
        ],
        &tmp.path().join("rec"),
    );
    assert_within_limit("face, 1280x1024 seed", peak);
}

#[test]
fn reconstructing_the_skull_scan_stays_under_300_mb() {
    let Some(data) = rig_tests::shared_data() else {
        println!("skipped: ../shared/data not present");
        return;
    };
    let root = data.join("slstudio-skull-procam");
    let pattern =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/slstudio-2x3.pattern.json");
    let frames: Vec<_> = (0..6)
        .map(|i| root.join(format!("skull_2x3/frameSeq_{i:02}.png")))
        .collect();
    let calib = root.join("calibration/calibration.xml");
    let mut args: Vec<&dyn AsRef<OsStr>> = vec![&"--calib", &calib, &"--pattern", &pattern];
    args.push(&"--frames");
    for f in &frames {
        args.push(f);
    }
    args.extend([&"--min-modulation" as &dyn AsRef<OsStr>, &"0.072"]);
    let tmp = tempfile::tempdir().expect("tempdir");
    let peak = reconstruct_peak(&args, &tmp.path().join("skull"));
    assert_within_limit("skull, 1688x1352 phase shift", peak);
}
