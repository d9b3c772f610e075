//! `rigd patterns --calib`: slides pre-distorted for the calibration's radiometric response.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod support;

use support::rigd;

use std::path::{Path, PathBuf};

/// A 4-step, 8-period + 1-period phase-shift pattern for a 256×128 projector.
fn pattern(dir: &Path) -> PathBuf {
    let path = dir.join("ps.pattern.json");
    std::fs::write(
        &path,
        r#"{"format": "rigd-pattern", "version": 1,
            "projector": {"width": 256, "height": 128},
            "codec": {"name": "phase-shift",
                      "axes": [{"axis": "columns", "steps": 4, "periods_across": [8.0, 1.0]}]}}"#,
    )
    .unwrap();
    path
}

/// A calibration for a 256×128 projector, with `response` (a JSON fragment) if given.
fn calibration(dir: &Path, response: Option<&str>) -> PathBuf {
    let response = response.map_or(String::new(), |r| format!(r#", "response": {r}"#));
    let text = format!(
        r#"{{"format": "rigd-calibration", "version": 1,
        "camera": {{"width": 320, "height": 240, "fx": 300.0, "fy": 300.0,
                   "cx": 159.5, "cy": 119.5, "skew": 0.0, "distortion": [0, 0, 0, 0, 0]}},
        "projector": {{"width": 256, "height": 128, "fx": 300.0, "fy": 300.0,
                      "cx": 128.0, "cy": 64.0, "skew": 0.0, "distortion": [0, 0, 0, 0, 0]}},
        "projector_from_camera": {{"rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                   "translation_mm": [-100.0, 0.0, 0.0]}}{response}}}"#
    );
    let path = dir.join(if response.is_empty() {
        "plain.json"
    } else {
        "with-response.json"
    });
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn patterns_are_predistorted_for_the_calibrations_response() {
    let tmp = tempfile::tempdir().unwrap();
    let pattern = pattern(tmp.path());
    // camera = projector², tabulated at 33 levels.
    let levels: Vec<f64> = (0..=32).map(|i| f64::from(i) / 32.0).collect();
    let camera: Vec<f64> = levels.iter().map(|p| p * p).collect();
    let curve = rig_calibration::ResponseCurve::new(levels.clone(), camera.clone()).unwrap();
    let response = serde_json::json!({"projector_levels": levels, "camera_levels": camera});
    let calib = calibration(tmp.path(), Some(&response.to_string()));
    let shaped = tmp.path().join("shaped");
    let o = rigd(&[
        &"patterns",
        &"--pattern",
        &pattern,
        &"--calib",
        &calib,
        &"--out",
        &shaped,
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shaped.join("slides.json")).unwrap())
            .unwrap();
    assert_eq!(listing["predistorted_for_response"], true);
    let description =
        rig_fringe::PatternDescription::from_json(&std::fs::read_to_string(&pattern).unwrap())
            .unwrap();
    let rendered = rig_fringe::slides(&description);
    assert_eq!(rendered.len(), 8);
    for (i, slide) in rendered.iter().enumerate() {
        let file = format!("{i:02}.png");
        let shown = image::open(shaped.join(&file)).unwrap().into_luma8();
        for (&u, v) in slide.image.as_raw().iter().zip(shown.pixels()) {
            // The table's pre-distortion of the slide value, rounded to 8 bits by the PNG.
            let got = f64::from(v[0]) / 255.0;
            let want = curve.predistort(f64::from(u));
            assert!(
                (got - want).abs() <= 0.5 / 255.0 + 1e-6,
                "{file}: {u} → {got}, want {want}"
            );
        }
    }
}

#[test]
fn patterns_with_a_calibration_without_response_fail_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let pattern = pattern(tmp.path());
    let calib = calibration(tmp.path(), None);
    let out = tmp.path().join("slides");
    let o = rigd(&[
        &"patterns",
        &"--pattern",
        &pattern,
        &"--calib",
        &calib,
        &"--out",
        &out,
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no radiometric response"), "{err}");
    assert!(!out.exists());
}
