//! Command-line tests: run the built `rigd` binary on temporary folders and check exit codes,
//! messages and outputs.

// Test helpers outside #[test] functions: a failed setup step should abort the test loudly.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod support;

use support::{rigd, stderr};

use rig_fringe::{DecodeOptions, GrayF32, PatternDescription};
use std::path::{Path, PathBuf};
use std::process::Output;

/// Asserts exit code 1, a message containing every `needle`, and no output folder (nor any
/// leftover partial folder next to it).
fn assert_fails_cleanly(o: &Output, out: &Path, needles: &[&str]) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(1), "stderr: {err}");
    for needle in needles {
        assert!(err.contains(needle), "expected {needle:?} in: {err}");
    }
    assert!(!out.exists(), "{} must not exist", out.display());
    let parent = out.parent().expect("has parent");
    let leftovers: Vec<_> = std::fs::read_dir(parent)
        .expect("readable")
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().contains(".partial"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "leftover partial folders: {leftovers:?}"
    );
}

/// A small phase-shift pattern (columns, 4 steps, 8 periods + 1-period cue) for a 256×128
/// projector.
fn small_phase_shift_pattern(dir: &Path) -> PathBuf {
    let text = r#"{
      "format": "rigd-pattern", "version": 1,
      "projector": {"width": 256, "height": 128},
      "codec": {"name": "phase-shift",
                "axes": [{"axis": "columns", "steps": 4, "periods_across": [8.0, 1.0]}]}
    }"#;
    let path = dir.join("ps.pattern.json");
    std::fs::write(&path, text).expect("write pattern");
    path
}

fn pattern_frames(dir: &Path, count: usize) -> Vec<PathBuf> {
    (0..count)
        .map(|i| dir.join(format!("{i:02}.png")))
        .collect()
}

/// A plausible calibration JSON with the given camera size.
fn calibration_file(dir: &Path, width: u32, height: u32) -> PathBuf {
    let text = format!(
        r#"{{"format": "rigd-calibration", "version": 1,
        "camera": {{"width": {width}, "height": {height}, "fx": 300.0, "fy": 300.0,
                   "cx": {cx}, "cy": {cy}, "skew": 0.0, "distortion": [0, 0, 0, 0, 0]}},
        "projector": {{"width": 256, "height": 128, "fx": 300.0, "fy": 300.0,
                      "cx": 128.0, "cy": 64.0, "skew": 0.0, "distortion": [0, 0, 0, 0, 0]}},
        "projector_from_camera": {{"rotation": [[0.984807753012208, 0.0, 0.17364817766693], [0.0, 1.0, 0.0],
                                                 [-0.17364817766693, 0.0, 0.984807753012208]],
                                   "translation_mm": [-100.0, 0.0, 10.0]}}}}"#,
        cx = f64::from(width - 1) / 2.0,
        cy = f64::from(height - 1) / 2.0
    );
    let path = dir.join(format!("calib-{width}x{height}.json"));
    std::fs::write(&path, text).expect("write calibration");
    path
}

#[test]
fn patterns_round_trip_through_the_decoder() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let pattern_path = small_phase_shift_pattern(tmp.path());
    let out = tmp.path().join("slides");
    let o = rigd(&[&"patterns", &"--pattern", &pattern_path, &"--out", &out]);
    assert!(o.status.success(), "{}", stderr(&o));

    let pattern = PatternDescription::from_json(
        &std::fs::read_to_string(&pattern_path).expect("read pattern"),
    )
    .expect("valid pattern");
    let listing: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("slides.json")).expect("slides.json"),
    )
    .expect("json");
    let slides = listing["slides"].as_array().expect("slides array");
    assert_eq!(slides.len(), pattern.frame_count());
    assert_eq!(slides[0]["file"], "00.png");
    assert_eq!(slides[0]["role"], "phase-shift");

    // The PNGs are 8-bit and exactly the slides' images rounded to 8 bits.
    let rendered = rig_fringe::slides(&pattern);
    let frames: Vec<GrayF32> = pattern_frames(&out, slides.len())
        .iter()
        .map(|p| rig_recon::output::read_frame(p).expect("frame"))
        .collect();
    for (slide, frame) in rendered.iter().zip(&frames) {
        assert_eq!(slide.image.dimensions(), frame.dimensions());
        for (a, b) in slide.image.as_raw().iter().zip(frame.as_raw()) {
            assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6);
        }
    }

    // Decoding the projector's own images gives back each pixel's projector column.
    let decoded =
        rig_fringe::decode(&pattern, &frames, &DecodeOptions::default(), &mut ()).expect("decodes");
    let px = decoded.projector_x.expect("columns coded");
    let mut worst = 0.0f32;
    let mut count = 0usize;
    for (x, _, v) in px.enumerate_pixels() {
        if v.0[0].is_finite() {
            worst = worst.max((v.0[0] - x as f32).abs());
            count += 1;
        }
    }
    assert!(count > 256 * 128 * 9 / 10, "only {count} pixels decoded");
    assert!(worst < 0.2, "worst projector column error {worst} px");
}

#[test]
fn patterns_refuses_an_existing_output_and_bad_patterns() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let pattern_path = small_phase_shift_pattern(tmp.path());
    let out = tmp.path().join("exists");
    std::fs::create_dir(&out).expect("mkdir");
    let o = rigd(&[&"patterns", &"--pattern", &pattern_path, &"--out", &out]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("already exists"), "{}", stderr(&o));

    let bad = tmp.path().join("bad.json");
    std::fs::write(&bad, r#"{"format": "rigd-pattern", "version": 7}"#).expect("write");
    let out = tmp.path().join("never");
    let o = rigd(&[&"patterns", &"--pattern", &bad, &"--out", &out]);
    assert_fails_cleanly(&o, &out, &["bad.json"]);
}

#[test]
fn usage_errors_exit_2() {
    let o = rigd(&[&"reconstruct", &"--calib", &"c.json"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = rigd(&[&"no-such-command"]);
    assert_eq!(o.status.code(), Some(2));
    let o = rigd(&[
        &"reconstruct",
        &"--calib",
        &"c",
        &"--pattern",
        &"p",
        &"--frames",
        &"a",
        &"--out",
        &"o",
        &"--unwrap",
        &"sideways",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

/// Writes the slides of the small pattern as "captured" frames (the projector seen head-on).
fn captured_frames(tmp: &Path) -> (PathBuf, Vec<PathBuf>) {
    let pattern_path = small_phase_shift_pattern(tmp);
    let slides = tmp.join("frames");
    let o = rigd(&[&"patterns", &"--pattern", &pattern_path, &"--out", &slides]);
    assert!(o.status.success(), "{}", stderr(&o));
    (pattern_path, pattern_frames(&slides, 8))
}

fn reconstruct(calib: &Path, pattern: &Path, frames: &[PathBuf], out: &Path) -> Output {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"reconstruct",
        &"--calib",
        &calib,
        &"--pattern",
        &pattern,
        &"--frames",
    ];
    for f in frames {
        args.push(f);
    }
    args.push(&"--out");
    args.push(&out);
    rigd(&args)
}

#[test]
fn calibration_of_another_camera_size_is_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (pattern, frames) = captured_frames(tmp.path());
    let calib = calibration_file(tmp.path(), 640, 480);
    let out = tmp.path().join("rec");
    let o = reconstruct(&calib, &pattern, &frames, &out);
    assert_fails_cleanly(&o, &out, &["640x480", "256x128"]);
}

#[test]
fn mismatched_frame_sizes_are_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (pattern, mut frames) = captured_frames(tmp.path());
    let small = tmp.path().join("small.png");
    image::GrayImage::new(200, 100).save(&small).expect("save");
    frames[3] = small;
    let calib = calibration_file(tmp.path(), 256, 128);
    let out = tmp.path().join("rec");
    let o = reconstruct(&calib, &pattern, &frames, &out);
    assert_fails_cleanly(&o, &out, &["small.png", "200x100", "same size"]);
}

#[test]
fn unreadable_and_truncated_frames_are_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (pattern, mut frames) = captured_frames(tmp.path());
    let calib = calibration_file(tmp.path(), 256, 128);
    let out = tmp.path().join("rec");

    let truncated = tmp.path().join("truncated.png");
    let bytes = std::fs::read(&frames[2]).expect("read");
    std::fs::write(&truncated, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let original = std::mem::replace(&mut frames[2], truncated);
    let o = reconstruct(&calib, &pattern, &frames, &out);
    assert_fails_cleanly(&o, &out, &["truncated.png"]);

    frames[2] = tmp.path().join("missing.png");
    let o = reconstruct(&calib, &pattern, &frames, &out);
    assert_fails_cleanly(&o, &out, &["missing.png"]);

    frames[2] = original;
    frames.pop();
    let o = reconstruct(&calib, &pattern, &frames, &out);
    assert_fails_cleanly(&o, &out, &["needs 8 frames, 7 given"]);
}

#[test]
fn frames_without_fringes_are_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let pattern = small_phase_shift_pattern(tmp.path());
    let flat = tmp.path().join("flat.png");
    image::GrayImage::from_pixel(256, 128, image::Luma([120]))
        .save(&flat)
        .expect("save");
    let frames = vec![flat; 8];
    let calib = calibration_file(tmp.path(), 256, 128);
    let out = tmp.path().join("rec");
    let o = reconstruct(&calib, &pattern, &frames, &out);
    assert_fails_cleanly(&o, &out, &["reconstruction failed"]);
}

/// Simulates `scene`, reconstructs it, and returns (median |error| mm, fraction of the
/// ground-truth mask with depth) plus the reconstruction folder.
fn simulate_and_reconstruct(tmp: &Path, scene: &str) -> (f32, f64, PathBuf) {
    let cap = tmp.join(format!("cap-{scene}"));
    let o = rigd(&[
        &"simulate",
        &"--scene",
        &scene,
        &"--out",
        &cap,
        &"--seed",
        &"7",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["calib.json", "pattern.json", "texture.png", "structure.png"] {
        assert!(cap.join(f).exists(), "{f}");
    }
    let rec = tmp.join(format!("rec-{scene}"));
    let frames = [cap.join("texture.png"), cap.join("structure.png")];
    let o = reconstruct(
        &cap.join("calib.json"),
        &cap.join("pattern.json"),
        &frames,
        &rec,
    );
    assert!(o.status.success(), "{}", stderr(&o));

    let depth = rig_recon::output::read_f32_tiff(&rec.join("depth.tiff")).expect("depth");
    let truth = rig_recon::output::read_f32_tiff(&cap.join("truth/depth.tiff")).expect("truth");
    let mask = image::open(cap.join("truth/mask.png"))
        .expect("mask")
        .to_luma8();
    assert_eq!(depth.dimensions(), truth.dimensions());
    let mut errors = Vec::new();
    let mut in_mask = 0usize;
    for (i, (z, t)) in depth.as_raw().iter().zip(truth.as_raw()).enumerate() {
        if mask.as_raw()[i] == 255 {
            in_mask += 1;
            if z.is_finite() && t.is_finite() {
                errors.push((z - t).abs());
            }
        }
    }
    assert!(in_mask > 10_000, "truth mask has {in_mask} px");
    let coverage = errors.len() as f64 / in_mask as f64;
    errors.sort_by(f32::total_cmp);
    (errors[errors.len() / 2], coverage, rec)
}

#[test]
fn simulate_then_reconstruct_a_sphere_within_a_few_mm() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (median_mm, coverage, rec) = simulate_and_reconstruct(tmp.path(), "sphere");
    assert!(median_mm < 2.0, "median depth error {median_mm} mm");
    assert!(
        coverage > 0.8,
        "depth on only {:.0} % of the sphere",
        coverage * 100.0
    );
    for f in [
        "depth.tiff",
        "mask.png",
        "filled.png",
        "points.ply",
        "mesh.ply",
        "mesh.obj",
        "mesh.mtl",
        "texture.png",
        "mesh.wrl",
        "mesh.glb",
        "report.json",
    ] {
        assert!(rec.join(f).exists(), "{f} missing");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("report.json")).expect("read"))
            .expect("json");
    assert_eq!(report["codec"], "seed");
    assert!(report["vertices"].as_u64().expect("vertices") > 10_000);
    assert!(report["triangles"].as_u64().expect("triangles") > 10_000);
    let stages: Vec<&str> = report["timings_ms"]
        .as_array()
        .expect("timings")
        .iter()
        .map(|t| t["stage"].as_str().expect("stage"))
        .collect();
    for s in ["triangulate", "fill", "points", "mesh"] {
        assert!(stages.contains(&s), "stage {s} not timed: {stages:?}");
    }
}

#[test]
fn simulate_then_reconstruct_a_plane_within_a_few_mm() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (median_mm, coverage, _) = simulate_and_reconstruct(tmp.path(), "plane");
    assert!(median_mm < 2.0, "median depth error {median_mm} mm");
    assert!(
        coverage > 0.8,
        "depth on only {:.0} % of the plane",
        coverage * 100.0
    );
}
