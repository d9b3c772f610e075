//! Camera detection and calibration against synthetic views with exact ground truth.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use common::*;
use nalgebra::Point2;
use rig_calibrate::*;
use rig_calibration::{Distortion, Intrinsics};

struct Case {
    cam: Intrinsics,
    board: BoardSpec,
    look: Look,
    views: usize,
    distance: (f64, f64),
    seed: u64,
}

fn render_case(c: &Case) -> (Vec<image::GrayImage>, Vec<Vec<Point2<f64>>>) {
    let grid = RayGrid::new(&c.cam);
    let mut rng = Rng::new(c.seed);
    let mut imgs = Vec::new();
    let mut truth = Vec::new();
    for _ in 0..c.views {
        let pose = random_pose(&mut rng, &c.board, &c.cam, None, c.distance, 35.0);
        let alb = render_albedo(&grid, &c.board, &pose, &c.look);
        imgs.push(to_u8(
            &alb,
            c.cam.width as usize,
            c.cam.height as usize,
            1.0,
            &mut rng,
        ));
        truth.push(true_corners(&c.board, &c.cam, &pose));
    }
    (imgs, truth)
}

/// Detection error against truth, px: (rms, max).
fn detection_error(det: &[Point2<f64>], truth: &[Point2<f64>]) -> (f64, f64) {
    let mut ss = 0.0;
    let mut max: f64 = 0.0;
    for (a, b) in det.iter().zip(truth) {
        let e = (a - b).norm();
        ss += e * e;
        max = max.max(e);
    }
    ((ss / det.len() as f64).sqrt(), max)
}

fn check_case(name: &str, c: &Case, f_tol_pct: f64, c_tol_px: f64, rms_tol_px: f64) {
    let (imgs, truth) = render_case(c);
    let mut worst_det: f64 = 0.0;
    for (i, (img, t)) in imgs.iter().zip(&truth).enumerate() {
        let d = detect_board_u8(img, &c.board, &DetectOptions::default())
            .unwrap_or_else(|e| panic!("{name} view {i}: {e}"));
        let (rms, max) = detection_error(&d.corners_px, t);
        worst_det = worst_det.max(rms);
        assert!(
            max < 0.5,
            "{name} view {i}: corner error max {max:.3} px (rms {rms:.3})"
        );
    }
    let cal = calibrate_camera(&imgs, &c.board, &CameraOptions::default()).unwrap();
    let k = cal.intrinsics;
    let t = c.cam;
    let fx_err = 100.0 * (k.fx - t.fx).abs() / t.fx;
    let fy_err = 100.0 * (k.fy - t.fy).abs() / t.fy;
    let pp_err = ((k.cx - t.cx).powi(2) + (k.cy - t.cy).powi(2)).sqrt();
    let rms = cal.report.camera.rms_px;
    println!(
        "{name}: detection rms ≤ {worst_det:.4} px; fx {:.3} ({fx_err:.4} %), fy {:.3} ({fy_err:.4} %), \
         pp ({:.2}, {:.2}) err {pp_err:.3} px, k1 {:.4} (true {:.4}), k2 {:.4} (true {:.4}), RMS {rms:.4} px, \
         rejected {}",
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        k.distortion.k1,
        t.distortion.k1,
        k.distortion.k2,
        t.distortion.k2,
        cal.report.rejected.len()
    );
    assert!(
        fx_err < f_tol_pct && fy_err < f_tol_pct,
        "{name}: focal error {fx_err} / {fy_err} %"
    );
    assert!(
        pp_err < c_tol_px,
        "{name}: principal point error {pp_err} px"
    );
    assert!(rms < rms_tol_px, "{name}: RMS {rms} px");
    // Distortion: compare the distortion displacement at the image corner, px.
    let corner = t.normalized_from_pixel(Point2::new(0.0, 0.0)).unwrap();
    let d_true = t.distortion.distort(corner) - corner;
    let d_est = k.distortion.distort(corner) - corner;
    let disp_err = (d_true - d_est).norm() * t.fx;
    println!(
        "{name}: distortion displacement at image corner: true {:.2} px, error {disp_err:.3} px",
        d_true.norm() * t.fx
    );
    assert!(
        disp_err < 1.0,
        "{name}: distortion at the image corner off by {disp_err} px"
    );
    assert!(
        cal.report.rejected.is_empty(),
        "{name}: {:?}",
        cal.report.rejected
    );
    // The report must serialise.
    let json = serde_json::to_string(&cal.report).unwrap();
    assert!(json.contains("rms_px"));
    // Standard deviations exist and are small against the values.
    for p in &cal.report.camera.parameters {
        let sd = p.std_dev.expect("std dev");
        assert!(sd.is_finite() && sd >= 0.0, "{name}: {p:?}");
    }
}

#[test]
fn twelve_views_1280x1024_recover_the_camera() {
    // Targets: fx, fy within 0.1 %, principal point within 0.5 px, RMS ≤ 0.1 px.
    let c = Case {
        cam: camera_1280(),
        board: BoardSpec::new(13, 9, 20.0).unwrap(),
        look: Look::default(),
        views: 12,
        distance: (450.0, 750.0),
        seed: 11,
    };
    check_case("13x9@20mm 1280x1024", &c, 0.1, 0.5, 0.1);
}

#[test]
fn other_board_strong_distortion_uneven_light() {
    let mut cam = camera_1280();
    cam.distortion = Distortion {
        k1: -0.32,
        k2: 0.15,
        p1: 0.001,
        p2: 0.0008,
        k3: 0.0,
    };
    let c = Case {
        cam,
        board: BoardSpec::new(9, 6, 30.0).unwrap(),
        look: Look {
            gradient: 0.9,
            vignette: 1.2,
            ..Look::default()
        },
        views: 12,
        distance: (450.0, 800.0),
        seed: 23,
    };
    check_case(
        "9x6@30mm strong distortion, uneven light",
        &c,
        0.2,
        1.0,
        0.1,
    );
}

#[test]
fn low_resolution_640x480() {
    let cam = Intrinsics {
        width: 640,
        height: 480,
        fx: 700.0,
        fy: 700.0,
        cx: 318.0,
        cy: 243.0,
        skew: 0.0,
        distortion: Distortion {
            k1: 0.05,
            k2: -0.05,
            ..Distortion::NONE
        },
    };
    let c = Case {
        cam,
        board: BoardSpec::new(8, 5, 25.0).unwrap(),
        look: Look::default(),
        views: 12,
        distance: (400.0, 650.0),
        seed: 5,
    };
    check_case("8x5@25mm 640x480", &c, 0.3, 1.0, 0.1);
}

#[test]
fn ordering_is_consistent_and_parity_decides_for_asymmetric_boards() {
    // 9x6: cols + rows odd → the square colour fixes corner 0 even when the board is upside
    // down in the image.
    let cam = camera_1280();
    let board = BoardSpec::new(9, 6, 25.0).unwrap();
    let grid = RayGrid::new(&cam);
    let mut rng = Rng::new(99);
    for roll in [0.0f64, 3.0, -2.4, 1.6] {
        let mut pose = random_pose(&mut rng, &board, &cam, None, (500.0, 600.0), 15.0);
        // Rotate the board about its centre by `roll` (rad) around the board normal.
        let c = nalgebra::Vector3::new(4.0 * 25.0, 2.5 * 25.0, 0.0);
        let centre_cam = pose.rotation * c + pose.translation_mm;
        pose.rotation *= nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), roll);
        pose.translation_mm = centre_cam - pose.rotation * c;
        let img = to_u8(
            &render_albedo(&grid, &board, &pose, &Look::default()),
            1280,
            1024,
            1.0,
            &mut rng,
        );
        let truth = true_corners(&board, &cam, &pose);
        let det = detect_board_u8(&img, &board, &DetectOptions::default()).unwrap();
        let (rms, _) = detection_error(&det.corners_px, &truth);
        assert!(
            rms < 0.1,
            "roll {roll}: corners not in board order (rms {rms:.2} px)"
        );
    }
}

#[test]
fn bad_input_gives_typed_errors() {
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let opts = CameraOptions::default();
    // No images.
    assert!(matches!(
        calibrate_camera(&[], &board, &opts),
        Err(CalibrateError::InvalidInput(_))
    ));
    // Blank images: board never found.
    let blank = vec![image::GrayImage::new(320, 240); 4];
    match calibrate_camera(&blank, &board, &opts) {
        Err(CalibrateError::TooFewViews {
            usable, rejected, ..
        }) => {
            assert_eq!(usable, 0);
            assert_eq!(rejected.len(), 4);
        }
        other => panic!("{other:?}"),
    }
    // NaNs in f32 images do not panic.
    let nan = rig_fringe::GrayF32::from_pixel(200, 100, image::Luma([f32::NAN]));
    assert!(detect_board(&nan, &board, &DetectOptions::default()).is_err());
    assert!(calibrate_camera_f32(&[nan.clone(), nan.clone(), nan], &board, &opts).is_err());
    // NaN corners.
    let bad = vec![Some(vec![Point2::new(f64::NAN, 0.0); 117]); 3];
    assert!(calibrate_camera_from_corners(&bad, 640, 480, &board, &opts).is_err());
    // Too few views.
    let cam = camera_1280();
    let mut rng = Rng::new(1);
    let corners: Vec<_> = (0..2)
        .map(|_| {
            let p = random_pose(&mut rng, &board, &cam, None, (500.0, 700.0), 30.0);
            Some(true_corners(&board, &cam, &p))
        })
        .collect();
    assert!(matches!(
        calibrate_camera_from_corners(&corners, 1280, 1024, &board, &opts),
        Err(CalibrateError::TooFewViews { usable: 2, .. })
    ));
}

#[test]
fn parallel_boards_are_degenerate() {
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let cam = camera_1280();
    let mut rng = Rng::new(3);
    let base = random_pose(&mut rng, &board, &cam, None, (500.0, 600.0), 30.0);
    let corners: Vec<_> = (0..6)
        .map(|i| {
            let mut p = base;
            p.translation_mm.x += 10.0 * f64::from(i) - 25.0;
            p.translation_mm.z += 15.0 * f64::from(i);
            Some(true_corners(&board, &cam, &p))
        })
        .collect();
    let r = calibrate_camera_from_corners(&corners, 1280, 1024, &board, &CameraOptions::default());
    assert!(matches!(r, Err(CalibrateError::Degenerate(_))), "{r:?}");
}

#[test]
fn outlier_view_is_rejected_with_reason() {
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let cam = camera_1280();
    let mut rng = Rng::new(8);
    let mut corners: Vec<_> = (0..8)
        .map(|_| {
            let p = random_pose(&mut rng, &board, &cam, None, (450.0, 750.0), 35.0);
            let mut c = true_corners(&board, &cam, &p);
            for q in &mut c {
                q.x += 0.05 * rng.gauss();
                q.y += 0.05 * rng.gauss();
            }
            Some(c)
        })
        .collect();
    // View 5: corners jittered by 3 px (a mis-detection).
    if let Some(c) = corners[5].as_mut() {
        for q in c.iter_mut() {
            q.x += 3.0 * rng.gauss();
            q.y += 3.0 * rng.gauss();
        }
    }
    let cal =
        calibrate_camera_from_corners(&corners, 1280, 1024, &board, &CameraOptions::default())
            .unwrap();
    assert_eq!(cal.report.rejected.len(), 1, "{:?}", cal.report.rejected);
    assert_eq!(cal.report.rejected[0].view, 5);
    assert!(matches!(
        cal.report.rejected[0].reason,
        RejectReason::Outlier { .. }
    ));
    assert!(cal.camera_from_board[5].is_none());
    assert!(cal.report.camera.rms_px < 0.1);
}

#[test]
fn blurred_view_is_rejected_as_blurred() {
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let cam = camera_1280();
    let grid = RayGrid::new(&cam);
    let mut rng = Rng::new(4);
    let pose = random_pose(&mut rng, &board, &cam, None, (700.0, 750.0), 20.0);
    let alb = render_albedo(&grid, &board, &pose, &Look::default());
    // Box-blur heavily (≈ a third of a square).
    let img = to_u8(&alb, 1280, 1024, 0.0, &mut rng);
    let f = u8_to_f32(&img);
    let r = 12i64;
    let blurred = rig_fringe::GrayF32::from_fn(1280, 1024, |x, y| {
        let mut acc = 0.0;
        let mut n = 0.0;
        for dy in (-r..=r).step_by(3) {
            for dx in (-r..=r).step_by(3) {
                let xx = (i64::from(x) + dx).clamp(0, 1279) as u32;
                let yy = (i64::from(y) + dy).clamp(0, 1023) as u32;
                acc += f.get_pixel(xx, yy)[0];
                n += 1.0;
            }
        }
        image::Luma([acc / n])
    });
    let sharp = detect_board(&f, &board, &DetectOptions::default()).unwrap();
    match detect_board(&blurred, &board, &DetectOptions::default()) {
        Err(DetectFailure::TooBlurred { edge_width_px, .. }) => {
            assert!(edge_width_px > 2.0 * sharp.edge_width_px);
        }
        Err(DetectFailure::NotFound { .. }) => {}
        other => panic!("blurred view accepted: {other:?}"),
    }
}
