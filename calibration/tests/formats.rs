//! Calibration file formats: the rigd JSON file, OpenCV FileStorage XML/YAML import/export, the
//! real SLStudio calibration, and format detection.

// Test helpers outside `#[test]` functions panic on broken fixtures by design.
#![allow(clippy::expect_used)]

use nalgebra::{Rotation3, Vector3};
use rig_calibration::opencv::{import_xml, import_yaml};
use rig_calibration::{
    Calibration, CalibrationError, CalibrationFile, Distortion, ImportHint, Intrinsics, Naming,
    ReprojectionErrors, ResponseCurve, RigidTransform, TextFormat, export_xml, export_yaml,
    load_calibration_text,
};

const SLSTUDIO_XML: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/slstudio-skull-procam/calibration/calibration.xml"
);

fn slstudio_text() -> Option<String> {
    match std::fs::read_to_string(SLSTUDIO_XML) {
        Ok(text) => Some(text),
        Err(e) => {
            eprintln!("SKIPPED: SLStudio calibration not found at {SLSTUDIO_XML}: {e}");
            None
        }
    }
}

fn calibration() -> Calibration {
    Calibration {
        camera: Intrinsics {
            width: 1280,
            height: 1024,
            fx: 1502.123456789,
            fy: 1498.5,
            cx: 640.25,
            cy: 511.75,
            skew: 0.125,
            distortion: Distortion {
                k1: -0.1234567,
                k2: 0.0812,
                p1: 0.0011,
                p2: -0.00073,
                k3: -0.0105,
            },
        },
        projector: Intrinsics {
            width: 1920,
            height: 1080,
            fx: 2300.75,
            fy: 2301.0,
            cx: 955.5,
            cy: 1050.0,
            skew: 0.0,
            distortion: Distortion {
                k1: -0.031,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
        },
        projector_from_camera: RigidTransform {
            rotation: Rotation3::from_euler_angles(0.1, 0.3, -0.02),
            translation_mm: Vector3::new(-145.282562, -36.4983406, 67.9231644),
        },
    }
}

fn file_with_metadata() -> CalibrationFile {
    let mut file = CalibrationFile::from(calibration());
    file.id = Some("booth-1/2026-12-13".into());
    file.comment = Some("test \"rig\" <1>".into());
    file.created = Some("2026-12-13T12:00:00Z".into());
    file.errors = Some(ReprojectionErrors {
        rms_camera_px: Some(0.28),
        rms_projector_px: Some(0.46),
        rms_stereo_px: None,
    });
    file.response = Some(
        ResponseCurve::new(
            vec![0.0, 0.25, 0.5, 0.75, 1.0],
            vec![0.0, 0.05, 0.22, 0.53, 1.0],
        )
        .expect("monotone"),
    );
    file.projector_latency_ms = Some(33.5);
    file
}

#[test]
fn json_round_trip_is_exact_with_metadata() {
    let file = file_with_metadata();
    let text = file.to_json().expect("valid");
    assert!(text.contains("\"format\": \"rigd-calibration\""));
    assert!(text.contains("\"version\": 1"));
    let back = CalibrationFile::from_json(&text).expect("reads back");
    assert_eq!(back, file);
    // Without metadata, through `Calibration`'s own entry points.
    let plain = Calibration::from_json(&calibration().to_json().expect("valid")).expect("reads");
    assert_eq!(plain, calibration());
}

#[test]
fn json_shape_matches_design_section_7() {
    let text = calibration().to_json().expect("valid");
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(v["camera"]["distortion"].as_array().map(Vec::len), Some(5));
    assert_eq!(v["camera"]["width"], 1280);
    assert_eq!(
        v["projector_from_camera"]["rotation"]
            .as_array()
            .map(Vec::len),
        Some(3)
    );
    assert_eq!(v["projector_from_camera"]["translation_mm"][0], -145.282562);
    let rotation = calibration().projector_from_camera.rotation;
    assert_eq!(
        v["projector_from_camera"]["rotation"][0][2],
        rotation.matrix()[(0, 2)]
    );
}

fn edit_json(edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut v: serde_json::Value =
        serde_json::from_str(&file_with_metadata().to_json().expect("valid")).expect("json");
    edit(&mut v);
    v.to_string()
}

#[test]
fn json_unknown_fields_wrong_format_and_version_are_rejected() {
    let typo = edit_json(|v| v["camera"]["fxx"] = 1.0.into());
    let e = CalibrationFile::from_json(&typo).expect_err("typo");
    assert!(
        matches!(&e, CalibrationError::Parse { format: "JSON", message } if message.contains("fxx")),
        "{e}"
    );
    let top = edit_json(|v| v["projector_latency"] = 3.into());
    assert!(CalibrationFile::from_json(&top).is_err());
    let errors = edit_json(|v| v["errors"]["rms_cam_px"] = 3.into());
    assert!(CalibrationFile::from_json(&errors).is_err());
    let format = edit_json(|v| v["format"] = "other".into());
    assert_eq!(
        CalibrationFile::from_json(&format),
        Err(CalibrationError::WrongFormat {
            found: "other".into()
        })
    );
    let version = edit_json(|v| v["version"] = 2.into());
    assert_eq!(
        CalibrationFile::from_json(&version),
        Err(CalibrationError::UnsupportedVersion { found: 2 })
    );
    let short = edit_json(|v| v["projector"]["distortion"] = serde_json::json!([0.1, 0.0, 0.0]));
    assert!(matches!(
        CalibrationFile::from_json(&short),
        Err(CalibrationError::BadShape { field, .. }) if field == "projector.distortion"
    ));
}

#[test]
fn json_values_are_validated() {
    let rotation = edit_json(|v| v["projector_from_camera"]["rotation"][0][0] = 1.5.into());
    assert!(matches!(
        CalibrationFile::from_json(&rotation),
        Err(CalibrationError::NotOrthonormal { .. })
    ));
    let focal = edit_json(|v| v["camera"]["fx"] = 0.into());
    assert!(matches!(
        CalibrationFile::from_json(&focal),
        Err(CalibrationError::NotPositive { field, .. }) if field == "camera.fx"
    ));
    let baseline =
        edit_json(|v| v["projector_from_camera"]["translation_mm"] = serde_json::json!([0, 0, 0]));
    assert!(matches!(
        CalibrationFile::from_json(&baseline),
        Err(CalibrationError::ZeroBaseline { .. })
    ));
    let response = edit_json(|v| v["response"]["camera_levels"][2] = 0.01.into());
    assert!(CalibrationFile::from_json(&response).is_err());
    let latency = edit_json(|v| v["projector_latency_ms"] = (-1.0).into());
    assert!(matches!(
        CalibrationFile::from_json(&latency),
        Err(CalibrationError::NotPositive { field, .. }) if field == "projector_latency_ms"
    ));
    // A NaN cannot be written: JSON has no NaN, and `to_json` validates first.
    let mut nan = calibration();
    nan.projector.fy = f64::NAN;
    assert!(matches!(
        nan.to_json(),
        Err(CalibrationError::NotFinite { field, .. }) if field == "projector.fy"
    ));
}

/// The metadata an OpenCV file can carry: everything numeric.
fn opencv_subset(file: &CalibrationFile) -> CalibrationFile {
    let mut expected = CalibrationFile::from(file.calibration.clone());
    expected.errors = file.errors;
    expected.projector_latency_ms = file.projector_latency_ms;
    expected
}

#[test]
fn round_trips_json_xml_yaml_are_exact() {
    let file = file_with_metadata();
    let expected = opencv_subset(&file);
    for naming in [Naming::SlStudio, Naming::StereoCalibrate] {
        let xml = export_xml(&file, naming).expect("valid");
        let from_xml = load_calibration_text(&xml, ImportHint::default()).expect("xml reads back");
        assert_eq!(from_xml, expected, "{naming:?} XML:\n{xml}");
        let yaml = export_yaml(&from_xml, naming).expect("valid");
        assert!(yaml.starts_with("%YAML:1.0\n"));
        let from_yaml =
            load_calibration_text(&yaml, ImportHint::default()).expect("yaml reads back");
        assert_eq!(from_yaml, expected, "{naming:?} YAML:\n{yaml}");
        let json = from_yaml.to_json().expect("valid");
        assert_eq!(
            load_calibration_text(&json, ImportHint::default()).expect("json"),
            expected
        );
    }
}

#[test]
fn slstudio_calibration_imports_with_the_values_of_its_source_md() {
    let Some(text) = slstudio_text() else { return };
    let file = load_calibration_text(&text, ImportHint::default()).expect("imports");
    let c = &file.calibration;
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 1e-6 * b.abs().max(1.0),
            "{what}: {a} vs {b}"
        )
    };
    // Camera Kc, kc (SOURCE.md "Reference answer 1").
    assert_eq!((c.camera.width, c.camera.height), (1688, 1352));
    close(c.camera.fx, 2195.12036, "camera fx");
    close(c.camera.fy, 2195.12036, "camera fy");
    close(c.camera.cx, 843.5, "camera cx");
    close(c.camera.cy, 675.5, "camera cy");
    assert_eq!(c.camera.skew, 0.0);
    close(c.camera.distortion.k1, -0.0580352657, "camera k1");
    assert_eq!(
        [
            c.camera.distortion.k2,
            c.camera.distortion.p1,
            c.camera.distortion.p2,
            c.camera.distortion.k3
        ],
        [0.0; 4]
    );
    // Projector Kp, kp on a 1824 × 1140 screen.
    assert_eq!((c.projector.width, c.projector.height), (1824, 1140));
    close(c.projector.fx, 2601.52563, "projector fx");
    close(c.projector.fy, 2601.52563, "projector fy");
    close(c.projector.cx, 866.541504, "projector cx");
    close(c.projector.cy, 1109.11121, "projector cy");
    close(c.projector.distortion.k1, -0.0314900056, "projector k1");
    // Rp (row-major) and Tp.
    let rp = [
        [0.964402318, -0.120346159, 0.235467508],
        [0.153437316, 0.979882836, -0.127619177],
        [-0.215372086, 0.159205735, 0.963466883],
    ];
    let m = c.projector_from_camera.rotation.matrix();
    for (i, row) in rp.iter().enumerate() {
        for (j, &v) in row.iter().enumerate() {
            assert!(
                (m[(i, j)] - v).abs() < 1e-6,
                "Rp[{i}][{j}] = {} vs {v}",
                m[(i, j)]
            );
        }
    }
    let t = c.projector_from_camera.translation_mm;
    close(t.x, -145.282562, "Tp x");
    close(t.y, -36.4983406, "Tp y");
    close(t.z, 67.9231644, "Tp z");
    // Baseline 164.5 mm, rotation 17.5°.
    assert!((t.norm() - 164.5).abs() < 0.05, "baseline {} mm", t.norm());
    let angle = c.projector_from_camera.rotation.angle().to_degrees();
    assert!((angle - 17.5).abs() < 0.05, "rotation {angle}°");
    let e = file.errors.expect("errors present");
    assert_eq!(e.rms_camera_px, Some(0.282_136_525_996_723_9));
    assert_eq!(e.rms_projector_px, Some(0.462_641_357_680_498_8));
    assert_eq!(e.rms_stereo_px, Some(0.421_997_497_399_745));
    // It survives export in either syntax and reads back identically.
    let yaml = export_yaml(&file, Naming::StereoCalibrate).expect("valid");
    assert_eq!(
        import_yaml(&yaml, ImportHint::default()).expect("yaml"),
        file
    );
    let xml = export_xml(&file, Naming::SlStudio).expect("valid");
    assert_eq!(import_xml(&xml, ImportHint::default()).expect("xml"), file);
}

/// A stereoCalibrate-style YAML as OpenCV's FileStorage writes it (no sizes, Rodrigues R,
/// 8 distortion coefficients, `1.` style numbers).
const STEREO_YAML: &str = "%YAML:1.0
---
K1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.5e+03, 0., 6.395e+02, 0., 1.5e+03, 5.115e+02, 0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 8
   dt: d
   data: [ -1.0e-01, 5.0e-02, 0., 0., 1.0e-03, 0., 0., 0. ]
K2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.8e+03, 0., 640., 0., 1.8e+03, 780., 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ -3.0e-02, 0., 0., 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.02, 0.25, 0.01 ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -180., 5., 30. ]
rms: 0.35
";

#[test]
fn stereo_calibrate_yaml_needs_sizes_and_reads_rodrigues() {
    assert_eq!(
        TextFormat::detect(STEREO_YAML),
        Some(TextFormat::OpenCvYaml)
    );
    let without_directive = STEREO_YAML.replace("%YAML:1.0\n---\n", "# stereo rig\n\n");
    assert_eq!(
        TextFormat::detect(&without_directive),
        Some(TextFormat::OpenCvYaml)
    );
    let e = load_calibration_text(STEREO_YAML, ImportHint::default()).expect_err("no sizes");
    assert!(
        matches!(
            e,
            CalibrationError::UnknownSize {
                device: "camera",
                ..
            }
        ),
        "{e}"
    );
    let hint = ImportHint {
        camera_size: Some((1280, 1024)),
        projector_size: Some((1280, 800)),
    };
    let file = load_calibration_text(STEREO_YAML, hint).expect("imports");
    assert_eq!(
        load_calibration_text(&without_directive, hint).as_ref(),
        Ok(&file)
    );
    let c = &file.calibration;
    assert_eq!((c.camera.width, c.projector.height), (1280, 800));
    assert_eq!(c.camera.cx, 639.5);
    assert_eq!(c.camera.distortion.k3, 1e-3);
    assert_eq!(c.projector.distortion.k1, -0.03);
    let expected = Rotation3::new(Vector3::new(0.02, 0.25, 0.01));
    assert!(
        (c.projector_from_camera.rotation.matrix() - expected.matrix())
            .abs()
            .max()
            < 1e-15
    );
    assert_eq!(file.errors.and_then(|e| e.rms_stereo_px), Some(0.35));
    // Sizes in the file take precedence over the hint.
    let with_sizes = format!(
        "{STEREO_YAML}image_width: 640\nimage_height: 480\nprojector_width: 800\nprojector_height: 600\n"
    );
    let file = load_calibration_text(&with_sizes, hint).expect("imports");
    assert_eq!(
        (
            file.calibration.camera.width,
            file.calibration.projector.width
        ),
        (640, 800)
    );
}

#[test]
fn higher_distortion_terms_are_rejected_unless_zero() {
    let yaml = STEREO_YAML.replace("1.0e-03, 0., 0., 0. ]", "1.0e-03, 2.0e-04, 0., 0. ]");
    let hint = ImportHint {
        camera_size: Some((1280, 1024)),
        projector_size: Some((1280, 800)),
    };
    assert_eq!(
        load_calibration_text(&yaml, hint),
        Err(CalibrationError::UnsupportedDistortion {
            field: "D1".into(),
            index: 5,
            value: 2e-4
        })
    );
}

#[test]
fn opencv_names_camera_matrix_and_distortion_coefficients_are_understood() {
    let yaml = STEREO_YAML
        .replace("K1:", "camera_matrix:")
        .replace("D1:", "distortion_coefficients:")
        .replace("K2:", "projector_matrix:")
        .replace("D2:", "projector_distortion_coefficients:");
    let hint = ImportHint {
        camera_size: Some((1280, 1024)),
        projector_size: Some((1280, 800)),
    };
    let file = load_calibration_text(&yaml, hint).expect("imports");
    assert_eq!(file.calibration.projector.fx, 1800.0);
    let missing = STEREO_YAML.replace("K2:", "Kx:");
    assert!(matches!(
        load_calibration_text(&missing, hint),
        Err(CalibrationError::Missing {
            what: "projector matrix",
            ..
        })
    ));
}

#[test]
fn malformed_inputs_give_parse_errors() {
    let hint = ImportHint::default();
    assert!(matches!(
        load_calibration_text(
            "<opencv_storage><Kc type_id=\"opencv-matrix\"><rows>3</rows><cols>3</cols><dt>f</dt><data>1 2</data></Kc></opencv_storage>",
            hint
        ),
        Err(CalibrationError::Parse {
            format: "OpenCV XML",
            ..
        })
    ));
    assert!(matches!(
        load_calibration_text("<other/>", hint),
        Err(CalibrationError::Parse {
            format: "OpenCV XML",
            ..
        })
    ));
    assert!(matches!(
        load_calibration_text("{\"format\": ", hint),
        Err(CalibrationError::Parse { format: "JSON", .. })
    ));
    assert!(matches!(
        load_calibration_text("K1: [1, 2\n", hint),
        Err(CalibrationError::Parse {
            format: "OpenCV YAML",
            ..
        })
    ));
    assert_eq!(
        load_calibration_text("just words", hint),
        Err(CalibrationError::UnknownFormat)
    );
}
