//! Calibration on views rendered by the project's simulated rig (`rig-sim`: ray-cast board,
//! 3×3 subsamples, PSF σ 0.6 px, 2 DN noise, 8-bit), an independent renderer from the one in
//! `tests/common`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use common::calibration_pattern;
use nalgebra::Rotation3;
use rig_calibrate::*;
use rig_fringe::GrayF32;
use rig_sim::{Scene, SimRig};

#[test]
fn rig_sim_booth_is_recovered() {
    let rig = SimRig::default_booth();
    let truth = rig.calibration.clone();
    let pattern = calibration_pattern(&truth.projector, 32.0, true);
    let slides = rig_fringe::slides(&pattern);
    // 10 poses: tilts of up to ±30° about x and y at 520–680 mm.
    let tilts: [(f64, f64, f64, f64); 10] = [
        (0.0, 25.0, 0.0, 600.0),
        (25.0, 0.0, 5.0, 620.0),
        (-20.0, 15.0, -5.0, 560.0),
        (15.0, -25.0, 10.0, 640.0),
        (-25.0, -10.0, 0.0, 580.0),
        (10.0, 30.0, -10.0, 660.0),
        (30.0, 10.0, 3.0, 600.0),
        (-10.0, -30.0, -3.0, 620.0),
        (20.0, 20.0, 8.0, 540.0),
        (-15.0, 25.0, -8.0, 680.0),
    ];
    let board = BoardSpec::new(11, 8, 15.0).unwrap();
    let mut views = Vec::new();
    for (k, &(ax, ay, az, d)) in tilts.iter().enumerate() {
        let rot = Rotation3::from_euler_angles(ax.to_radians(), ay.to_radians(), az.to_radians());
        let pose = Scene::board_pose(11, 8, 15.0, d, rot);
        let buffer = rig.trace(&Scene::board(11, 8, 15.0, pose)).unwrap();
        let frames: Vec<GrayF32> = slides
            .iter()
            .enumerate()
            .map(|(i, s)| buffer.capture(&s.image, (k * 100 + i) as u64).normalized)
            .collect();
        views.push(frames);
    }
    let whites: Vec<GrayF32> = views.iter().map(|v| v[0].clone()).collect();
    match calibrate_camera_f32(&whites, &board, &CameraOptions::default()) {
        Ok(c) => println!(
            "camera only: {:?} rms {:.3} rejected {:?}",
            c.intrinsics, c.report.camera.rms_px, c.report.rejected
        ),
        Err(e) => println!("camera only failed: {e:?}"),
    }
    let cal = calibrate_rig(&pattern, &views, &board, &RigOptions::default()).unwrap();
    let c = &cal.calibration;
    let r = &cal.report;
    let pct = |a: f64, b: f64| 100.0 * (a - b).abs() / b;
    let t_err = (c.projector_from_camera.translation_mm
        - truth.projector_from_camera.translation_mm)
        .norm();
    let r_err = (c.projector_from_camera.rotation.inverse() * truth.projector_from_camera.rotation)
        .angle()
        .to_degrees();
    let cpp =
        ((c.camera.cx - truth.camera.cx).powi(2) + (c.camera.cy - truth.camera.cy).powi(2)).sqrt();
    println!(
        "rig-sim booth: camera fx {:.3} % fy {:.3} % pp {cpp:.2} px RMS {:.3} px | projector fx {:.3} % fy {:.3} % \
         RMS {:.3} px | t {t_err:.3} mm, R {r_err:.4}° | rejected {:?}",
        pct(c.camera.fx, truth.camera.fx),
        pct(c.camera.fy, truth.camera.fy),
        r.camera.rms_px,
        pct(c.projector.fx, truth.projector.fx),
        pct(c.projector.fy, truth.projector.fy),
        r.projector.rms_px,
        r.rejected
    );
    assert_eq!(r.views_used, 10, "{:?}", r.rejected);
    // Looser than the 12-view targets: 10 views, 2 DN noise and a PSF.
    assert!(pct(c.camera.fx, truth.camera.fx) < 0.3);
    assert!(pct(c.projector.fx, truth.projector.fx) < 0.5);
    assert!(t_err < 1.0, "translation {t_err} mm off");
    assert!(r_err < 0.1, "rotation {r_err}° off");
}
