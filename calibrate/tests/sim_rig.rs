//! Camera + projector calibration against synthetic rig views with exact ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use common::*;
use rig_calibrate::*;
use rig_calibration::RigidTransform;
use rig_fringe::{Codec, GrayF32, PatternDescription};

fn pattern(white_frame: bool) -> PatternDescription {
    calibration_pattern(&projector_1280(), 20.0, white_frame)
}

fn render_views(
    n: usize,
    seed: u64,
    white_frame: bool,
    look: Look,
) -> (Vec<Vec<GrayF32>>, Vec<RigidTransform>) {
    let cam = camera_1280();
    let proj = projector_1280();
    let pfc = projector_from_camera();
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let grid = RayGrid::new(&cam);
    let mut rng = Rng::new(seed);
    let mut groups = Vec::new();
    if white_frame {
        groups.push((true, 0.0, 1));
    }
    groups.extend([
        (true, 32.0, 4),
        (true, 1.0, 4),
        (false, 20.0, 4),
        (false, 1.0, 4),
    ]);
    let mut views = Vec::new();
    let mut poses = Vec::new();
    for _ in 0..n {
        let pose = random_pose(
            &mut rng,
            &board,
            &cam,
            Some((&proj, &pfc)),
            (450.0, 750.0),
            35.0,
        );
        views.push(render_rig_view(
            &grid, &board, &cam, &proj, &pfc, &pose, &look, &groups, 1.0, &mut rng,
        ));
        poses.push(pose);
    }
    (views, poses)
}

#[test]
fn twelve_simulated_views_recover_camera_projector_and_transform() {
    // Targets: camera fx, fy within 0.1 %, principal point within 0.5 px, camera RMS ≤ 0.1 px;
    // projector focal lengths within 0.2 %; translation within 0.3 mm, rotation within 0.03°.
    let (views, _) = render_views(12, 42, true, Look::default());
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let cal = calibrate_rig(&pattern(true), &views, &board, &RigOptions::default()).unwrap();
    let (cam, proj, pfc) = (camera_1280(), projector_1280(), projector_from_camera());
    let c = &cal.calibration;
    let r = &cal.report;
    let pct = |a: f64, b: f64| 100.0 * (a - b).abs() / b;
    let t_err = (c.projector_from_camera.translation_mm - pfc.translation_mm).norm();
    let r_err = (c.projector_from_camera.rotation.inverse() * pfc.rotation)
        .angle()
        .to_degrees();
    let cpp = ((c.camera.cx - cam.cx).powi(2) + (c.camera.cy - cam.cy).powi(2)).sqrt();
    let ppp = ((c.projector.cx - proj.cx).powi(2) + (c.projector.cy - proj.cy).powi(2)).sqrt();
    println!(
        "camera fx {:.4} % fy {:.4} % pp {cpp:.3} px k1 {:.4} ({:.4}) RMS {:.4} px | projector fx {:.4} % \
         fy {:.4} % pp {ppp:.3} px k1 {:.4} ({:.4}) RMS {:.4} px | t {t_err:.4} mm, R {r_err:.4}° | \
         corner fit residual {:.3} px, rejected {:?}",
        pct(c.camera.fx, cam.fx),
        pct(c.camera.fy, cam.fy),
        c.camera.distortion.k1,
        cam.distortion.k1,
        r.camera.rms_px,
        pct(c.projector.fx, proj.fx),
        pct(c.projector.fy, proj.fy),
        c.projector.distortion.k1,
        proj.distortion.k1,
        r.projector.rms_px,
        r.corner_fit_residual_px,
        r.rejected
    );
    assert_eq!(r.views_used, 12);
    assert!(pct(c.camera.fx, cam.fx) < 0.1 && pct(c.camera.fy, cam.fy) < 0.1);
    assert!(cpp < 0.5, "camera principal point {cpp} px off");
    assert!(r.camera.rms_px <= 0.1, "camera RMS {} px", r.camera.rms_px);
    assert!(pct(c.projector.fx, proj.fx) < 0.2 && pct(c.projector.fy, proj.fy) < 0.2);
    assert!(t_err < 0.3, "translation {t_err} mm off");
    assert!(r_err < 0.03, "rotation {r_err}° off");
    assert!((c.camera.distortion.k1 - cam.distortion.k1).abs() < 0.01);
    assert!((c.projector.distortion.k1 - proj.distortion.k1).abs() < 0.01);
    // Report serialises, coverage images exist, std devs are present.
    let json = serde_json::to_string(r).unwrap();
    assert!(json.contains("stereo_rms_px"));
    assert!(cal.camera_coverage.width() > 0 && cal.projector_coverage.width() > 0);
    assert!(r.projector_from_camera.iter().all(|p| p.std_dev.is_some()));

    // Checking calibrations against the same corners: the truth explains them to the corner
    // noise; a transform moved by 2 mm along z does not, and refitting it with the (true)
    // lenses fixed brings it back.
    let truth = rig_calibration::Calibration {
        camera: cam,
        projector: proj,
        projector_from_camera: pfc,
    };
    let check = |c: &rig_calibration::Calibration| {
        check_rig_calibration(c, &board, &cal.corners_px, &cal.corners_in_projector, 100).unwrap()
    };
    // The corners the check is given are those `measure_rig_corners` measures alone.
    let measured =
        measure_rig_corners(&pattern(true), &views, &board, &RigOptions::default()).unwrap();
    assert_eq!(measured.corners_px, cal.corners_px);
    assert_eq!(measured.corners_in_projector, cal.corners_in_projector);
    assert!(measured.rejected.is_empty(), "{:?}", measured.rejected);
    let at_truth = check(&truth);
    let mut moved = truth.clone();
    moved.projector_from_camera.translation_mm.z += 2.0;
    let at_moved = check(&moved);
    println!("check, truth: {at_truth:?}\ncheck, t_z + 2 mm: {at_moved:?}");
    assert_eq!((at_truth.camera_views, at_truth.projector_views), (12, 12));
    assert!(at_truth.stereo_rms_px <= 0.1, "{at_truth:?}");
    assert!(at_truth.refit_translation_change_mm < 0.3, "{at_truth:?}");
    assert!(
        at_moved.stereo_rms_px > 3.0 * at_truth.stereo_rms_px,
        "{at_moved:?}"
    );
    let refitted = at_moved.refitted_projector_from_camera.unwrap();
    let back = (refitted.translation_mm - pfc.translation_mm).norm();
    assert!(back < 0.3, "refitted translation {back} mm from the truth");
    assert!((at_moved.refit_translation_change_mm - 2.0).abs() < 0.3);

    // The staged procedure (lenses from the separate fits, then only the transform) on the
    // same views, for the record: the default refines everything jointly.
    let staged = calibrate_rig(
        &pattern(true),
        &views,
        &board,
        &RigOptions {
            joint_refinement: JointRefinement::TransformOnly,
            ..RigOptions::default()
        },
    )
    .unwrap();
    // SLStudio's corner measurement (±5 px camera refinement, every decoded pixel within
    // 10 px for the projector) with this rig's lens model and the joint refinement.
    let slstudio = RigOptions::slstudio();
    let slstudio_corners = calibrate_rig(
        &pattern(true),
        &views,
        &board,
        &RigOptions {
            detect: slstudio.detect,
            min_modulation: slstudio.min_modulation,
            corner_fit_radius_px: slstudio.corner_fit_radius_px,
            corner_fit_pixels: slstudio.corner_fit_pixels,
            ..RigOptions::default()
        },
    )
    .unwrap();
    let mut slstudio_t_err = f64::NAN;
    for (name, s) in [
        ("staged", &staged.calibration),
        (
            "SLStudio's corner measurement",
            &slstudio_corners.calibration,
        ),
    ] {
        let t_err = (s.projector_from_camera.translation_mm - pfc.translation_mm).norm();
        println!(
            "{name}: camera fx {:.4} %, projector fx {:.4} %, t {t_err:.4} mm, R {:.4}°",
            pct(s.camera.fx, cam.fx),
            pct(s.projector.fx, proj.fx),
            (s.projector_from_camera.rotation.inverse() * pfc.rotation)
                .angle()
                .to_degrees()
        );
        slstudio_t_err = t_err;
    }
    assert!(
        slstudio_t_err < 0.3,
        "SLStudio's corner measurement: translation {slstudio_t_err} mm off"
    );
}

#[test]
fn rig_without_white_frame_detects_in_modulation_under_uneven_light() {
    let look = Look {
        gradient: 0.7,
        vignette: 0.8,
        ..Look::default()
    };
    let (views, _) = render_views(6, 7, false, look);
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let cal = calibrate_rig(&pattern(false), &views, &board, &RigOptions::default()).unwrap();
    let c = &cal.calibration;
    let pfc = projector_from_camera();
    let t_err = (c.projector_from_camera.translation_mm - pfc.translation_mm).norm();
    println!(
        "6 views, no white frame: t {t_err:.3} mm, cam f {:.2}, proj f {:.2}, rejected {:?}",
        c.camera.fx, c.projector.fx, cal.report.rejected
    );
    assert_eq!(cal.report.views_used, 6);
    assert!(t_err < 1.0, "translation {t_err} mm off");
}

#[test]
fn rig_bad_input_gives_typed_errors() {
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let p = pattern(false);
    // No views.
    assert!(matches!(
        calibrate_rig(&p, &[], &board, &RigOptions::default()),
        Err(CalibrateError::InvalidInput(_))
    ));
    // Wrong frame count and NaN frames: every view rejected with a reason, no panic.
    let nan = GrayF32::from_pixel(64, 48, image::Luma([f32::NAN]));
    let views = vec![vec![nan.clone(); 3], vec![nan.clone(); 16], vec![nan; 16]];
    match calibrate_rig(&p, &views, &board, &RigOptions::default()) {
        Err(CalibrateError::TooFewViews {
            usable, rejected, ..
        }) => {
            assert_eq!(usable, 0);
            assert_eq!(rejected.len(), 3);
        }
        other => panic!("{other:?}"),
    }
    // A pattern that codes one axis only.
    let mut one = pattern(false);
    if let Codec::PhaseShift(ps) = &mut one.codec {
        ps.axes.pop();
    }
    assert!(matches!(
        calibrate_rig(&one, &[vec![]], &board, &RigOptions::default()),
        Err(CalibrateError::Pattern(_))
    ));
}
