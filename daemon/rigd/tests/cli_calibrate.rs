//! Command-line tests of `rigd calibrate` and `rigd pedal-sim`: run the built binary and check
//! exit codes, messages and the files written (or not written).

// Test helpers outside #[test] functions: a failed setup step should abort the test loudly.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod support;

use support::{rigd, text};

use rig_calibration::CalibrationFile;
use rig_fringe::PatternDescription;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn within(value: f64, expected: f64, percent: f64) -> bool {
    (value - expected).abs() <= expected.abs() * percent / 100.0
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("readable")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn calibrates_the_real_slstudio_set() {
    let root = repo_root();
    let data = root.join("../shared/data/slstudio-skull-procam/calibration");
    if !data.is_dir() {
        println!("skipped: ../shared/data not present");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("calib.json");
    let yaml = tmp.path().join("calib.opencv.yml");
    let pattern = root.join("examples/slstudio-calibration.pattern.json");
    let views: Vec<PathBuf> = [1, 3, 4, 5, 6]
        .iter()
        .map(|i| data.join(format!("calseq{i}")))
        .collect();
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
        &"calibrate",
        &"--pattern",
        &pattern,
        &"--board",
        &"13x9@10mm",
        &"--views",
    ];
    for v in &views {
        args.push(v);
    }
    args.extend([
        &"--model" as &dyn AsRef<std::ffi::OsStr>,
        &"slstudio",
        &"--export-opencv-yaml",
        &yaml,
        &"--out",
        &out,
    ]);
    let o = rigd(&args);
    let stdout = text(&o.stdout);
    println!("{stdout}");
    assert_eq!(o.status.code(), Some(0), "stderr: {}", text(&o.stderr));
    assert!(stdout.contains("RMS"), "summary missing: {stdout}");

    let file = CalibrationFile::from_json(&std::fs::read_to_string(&out).unwrap())
        .expect("a valid rigd calibration file");
    let c = &file.calibration;
    assert!(
        within(c.camera.fx, 2195.12, 0.5),
        "camera f {}",
        c.camera.fx
    );
    assert!(
        within(c.projector.fx, 2601.53, 0.5),
        "projector f {}",
        c.projector.fx
    );
    let errors = file.errors.expect("errors recorded");
    assert!(errors.rms_camera_px.is_some_and(|e| e > 0.0 && e < 1.0));

    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("calib.report.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(report["report"]["views_given"], 5);
    assert!(report["report"]["camera"]["rms_px"].as_f64().unwrap() > 0.0);
    assert_eq!(
        report["report"]["camera"]["views"]
            .as_array()
            .unwrap()
            .len(),
        report["report"]["views_used"].as_u64().unwrap() as usize
    );
    for name in ["calib.coverage.png", "calib.projector-coverage.png"] {
        let img = image::open(tmp.path().join(name)).expect("coverage PNG");
        assert!(img.width() > 0 && img.height() > 0);
    }
    let yaml_text = std::fs::read_to_string(&yaml).unwrap();
    let imported = rig_calibration::load_calibration_text(&yaml_text, Default::default())
        .expect("the YAML export reads back");
    assert!(within(imported.calibration.camera.fx, c.camera.fx, 1e-3));
    // Nothing but the outputs (no temporaries).
    assert_eq!(
        files_in(tmp.path()),
        [
            "calib.coverage.png",
            "calib.json",
            "calib.opencv.yml",
            "calib.projector-coverage.png",
            "calib.report.json"
        ]
    );

    // `rigd calibrate check`: our calibration explains the views it came from (the refit
    // does not move the transform), while SLStudio's published one, whose translation differs
    // from ours by ~2.8 mm, is reported as not holding by the default 1 mm limit.
    let check = |calibration: &Path| {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![
            &"calibrate",
            &"check",
            &"--calibration",
            &calibration,
            &"--pattern",
            &pattern,
            &"--board",
            &"13x9@10mm",
            &"--model",
            &"slstudio",
            &"--views",
        ];
        for v in &views {
            args.push(v);
        }
        rigd(&args)
    };
    let o = check(&out);
    let stdout = text(&o.stdout);
    println!("{stdout}");
    assert_eq!(o.status.code(), Some(0), "stderr: {}", text(&o.stderr));
    assert!(stdout.contains("against 5 views"), "{stdout}");
    assert!(
        stdout.contains("moved 0.0"),
        "the refit stays put: {stdout}"
    );
    let o = check(&data.join("calibration.xml"));
    let err = text(&o.stderr);
    println!("{}{err}", text(&o.stdout));
    assert_eq!(o.status.code(), Some(1), "stderr: {err}");
    assert!(err.contains("refitted translation moved 2."), "{err}");
    assert_eq!(files_in(tmp.path()).len(), 5, "the check writes nothing");
}

#[test]
fn blank_views_fail_with_the_reason_and_write_nothing() {
    let root = repo_root();
    let pattern_path = root.join("examples/slstudio-calibration.pattern.json");
    let pattern =
        PatternDescription::from_json(&std::fs::read_to_string(&pattern_path).unwrap()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let blank = image::GrayImage::from_pixel(320, 240, image::Luma([128]));
    let mut views = Vec::new();
    for v in 0..3 {
        // Both naming schemes: NN.png and frameSeq_NN.png.
        let dir = tmp.path().join(format!("view{v}"));
        std::fs::create_dir(&dir).unwrap();
        for k in 0..pattern.frame_count() {
            let name = if v == 0 {
                format!("{k:02}.png")
            } else {
                format!("frameSeq_{k:02}.png")
            };
            blank.save(dir.join(name)).unwrap();
        }
        views.push(dir);
    }
    let out_dir = tmp.path().join("out");
    std::fs::create_dir(&out_dir).unwrap();
    let out = out_dir.join("calib.json");
    let o = rigd(&[
        &"calibrate",
        &"--pattern",
        &pattern_path,
        &"--board",
        &"13x9@10mm",
        &"--views",
        &views[0],
        &views[1],
        &views[2],
        &"--export-opencv-xml",
        &out_dir.join("calib.xml"),
        &"--out",
        &out,
    ]);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "stderr: {err}");
    assert!(err.contains("usable views"), "{err}");
    // Blank frames carry no fringe, so the rig calibration rejects them before looking for
    // the board; either reason is a correct explanation.
    assert!(
        err.contains("board not found") || err.contains("projector coordinates not decoded"),
        "the rejection reason is given: {err}"
    );
    assert!(err.contains("view0"), "the rejected view is named: {err}");
    assert!(files_in(&out_dir).is_empty(), "{:?}", files_in(&out_dir));

    // A folder with the wrong number of frames is refused before calibrating.
    std::fs::remove_file(views[2].join("frameSeq_00.png")).unwrap();
    let o = rigd(&[
        &"calibrate",
        &"--pattern",
        &pattern_path,
        &"--board",
        &"13x9@10mm",
        &"--views",
        &views[2],
        &"--out",
        &out,
    ]);
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "stderr: {err}");
    assert!(err.contains("frames"), "{err}");
    assert!(files_in(&out_dir).is_empty());

    // Checking a calibration against views without a board fails with the reason, and a
    // calibration file that does not exist is named.
    let lens = |width: u32, height: u32, f: f64| rig_calibration::Intrinsics {
        width,
        height,
        fx: f,
        fy: f,
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
        skew: 0.0,
        distortion: Default::default(),
    };
    let mut moved = rig_calibration::RigidTransform::identity();
    moved.translation_mm.x = -200.0;
    let calibration_file = tmp.path().join("calib.json");
    std::fs::write(
        &calibration_file,
        CalibrationFile::from(rig_calibration::Calibration {
            camera: lens(320, 240, 300.0),
            projector: lens(1280, 800, 1500.0),
            projector_from_camera: moved,
        })
        .to_json()
        .unwrap(),
    )
    .unwrap();
    for (calibration, expected) in [
        (&calibration_file, "usable views"),
        (&tmp.path().join("missing.json"), "missing.json"),
    ] {
        let o = rigd(&[
            &"calibrate",
            &"check",
            &"--calibration",
            calibration,
            &"--pattern",
            &pattern_path,
            &"--board",
            &"13x9@10mm",
            &"--views",
            &views[0],
            &views[1],
        ]);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "stderr: {err}");
        assert!(err.contains(expected), "{err}");
    }

    // A bad board spec.
    let o = rigd(&[
        &"calibrate",
        &"camera",
        &"--board",
        &"13x9",
        &"--images",
        &views[0].join("00.png"),
        &"--out",
        &out,
    ]);
    assert_eq!(o.status.code(), Some(1), "stderr: {}", text(&o.stderr));
    assert!(text(&o.stderr).contains("--board"));
    assert!(files_in(&out_dir).is_empty());
}

#[test]
fn pedal_sim_script_creates_the_link_while_running_and_exits_0() {
    let tmp = tempfile::tempdir().unwrap();
    let link = tmp.path().join("rig-pedal");
    let mut child = Command::new(env!("CARGO_BIN_EXE_rigd"))
        .args(["pedal-sim", "--heartbeat-ms", "100", "--script"])
        .arg("click; wait 1500ms; click; quit")
        .arg("--link")
        .arg(&link)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut seen = false;
    while start.elapsed() < Duration::from_secs(10) {
        if std::fs::symlink_metadata(&link).is_ok() {
            seen = true;
            break;
        }
        if child.try_wait().unwrap().is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let target = std::fs::read_link(&link);
    let o = child.wait_with_output().unwrap();
    let stdout = text(&o.stdout);
    assert!(
        seen,
        "link never appeared; stdout {stdout} stderr {}",
        text(&o.stderr)
    );
    let target = target.expect("the link is a symlink");
    assert!(target.to_string_lossy().starts_with("/dev/"), "{target:?}");
    assert_eq!(o.status.code(), Some(0), "stderr: {}", text(&o.stderr));
    assert!(stdout.contains("pedal-sim: device"), "{stdout}");
    assert!(stdout.contains(&target.display().to_string()), "{stdout}");
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "the link is removed on exit"
    );

    // A bad script is a usage error reported with the line.
    let o = rigd(&[&"pedal-sim", &"--script", &"click; frobnicate"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("frobnicate"),
        "{}",
        text(&o.stderr)
    );
}
