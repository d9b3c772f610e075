//! Real data: SLStudio's 5-pose camera + projector calibration set (GPL-3.0 data, read at
//! test time only, never copied), compared with SLStudio's published calibration.xml.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use nalgebra::{Matrix3, Rotation3, Vector3};
use rig_calibrate::*;
use rig_fringe::{GrayF32, PatternDescription};

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/slstudio-skull-procam/calibration"
);

fn load_views() -> Option<Vec<Vec<GrayF32>>> {
    let mut views = Vec::new();
    for seq in [1, 3, 4, 5, 6] {
        let mut frames = Vec::new();
        for k in 0..12 {
            let path = format!("{DATA}/calseq{seq}/frameSeq_{k:02}.png");
            let img = image::open(&path).ok()?.to_luma8();
            frames.push(GrayF32::from_fn(img.width(), img.height(), |x, y| {
                image::Luma([f32::from(img.get_pixel(x, y)[0]) / 255.0])
            }));
        }
        views.push(frames);
    }
    Some(views)
}

/// The real calibration set: the five board views, the pattern SLStudio projected and the
/// board it showed. `None`, after saying the test is skipped, when the data is absent.
fn real_set() -> Option<(Vec<Vec<GrayF32>>, PatternDescription, BoardSpec)> {
    let Some(views) = load_views() else {
        println!("SKIPPED: SLStudio calibration data not found at {DATA}");
        return None;
    };
    let pattern = PatternDescription::from_json(include_str!(
        "../../examples/slstudio-calibration.pattern.json"
    ))
    .unwrap();
    Some((views, pattern, "13x9@10mm".parse().unwrap()))
}

fn pct(a: f64, b: f64) -> f64 {
    100.0 * (a - b).abs() / b
}

#[test]
fn slstudio_calibration_matches_published_values() {
    let Some((views, pattern, board)) = real_set() else {
        return;
    };
    // For the record: the full joint refinement (lenses free too) on the same data.
    let full = calibrate_rig(
        &pattern,
        &views,
        &board,
        &RigOptions {
            joint_refinement: JointRefinement::Full,
            ..RigOptions::slstudio()
        },
    )
    .unwrap();
    let f = &full.calibration;
    println!(
        "full joint refinement: camera f {:.2}, projector f {:.2} c ({:.1}, {:.1}), t {:?}, RMS cam {:.3} proj {:.3}",
        f.camera.fx,
        f.projector.fx,
        f.projector.cx,
        f.projector.cy,
        f.projector_from_camera.translation_mm.as_slice(),
        full.report.camera.rms_px,
        full.report.projector.rms_px
    );
    let cal = calibrate_rig(&pattern, &views, &board, &RigOptions::slstudio()).unwrap();
    let c = &cal.calibration;
    let r = &cal.report;
    println!("{}", serde_json::to_string_pretty(r).unwrap());
    // Published (calibration.xml).
    let cam_f = 2195.12036;
    let proj_f = 2601.52563;
    let (proj_cx, proj_cy) = (866.541504, 1109.11121);
    let (rp, tp) = published_rt();
    let rot_err = (c.projector_from_camera.rotation.inverse() * rp)
        .angle()
        .to_degrees();
    let t_err = (c.projector_from_camera.translation_mm - tp).norm();
    let pp_err = ((c.projector.cx - proj_cx).powi(2) + (c.projector.cy - proj_cy).powi(2)).sqrt();
    println!(
        "camera f {:.2} ({:.3} % off 2195.12), k1 {:.5} (-0.05804); projector f {:.2} ({:.3} % off \
         2601.53), c ({:.1}, {:.1}) {pp_err:.1} px off, k1 {:.5} (-0.03149); t {:?} ({t_err:.2} mm \
         off), rotation {rot_err:.3}° off; RMS cam {:.3} proj {:.3} stereo {:.3} px",
        c.camera.fx,
        pct(c.camera.fx, cam_f),
        c.camera.distortion.k1,
        c.projector.fx,
        pct(c.projector.fx, proj_f),
        c.projector.cx,
        c.projector.cy,
        c.projector.distortion.k1,
        c.projector_from_camera.translation_mm.as_slice(),
        r.camera.rms_px,
        r.projector.rms_px,
        r.stereo_rms_px
    );
    println!(
        "separate fits: camera f {:.2} k1 {:.5}; projector f {:.2} c ({:.1}, {:.1}) k1 {:.5}",
        r.camera_only.fx,
        r.camera_only.distortion.k1,
        r.projector_only.fx,
        r.projector_only.cx,
        r.projector_only.cy,
        r.projector_only.distortion.k1
    );
    assert_eq!(r.views_used, 5, "{:?}", r.rejected);
    assert!(
        pct(c.camera.fx, cam_f) < 0.5,
        "camera focal length off by > 0.5 %"
    );
    assert!(
        pct(c.projector.fx, proj_f) < 0.5,
        "projector focal length off by > 0.5 %"
    );
    assert!(
        pp_err < 20.0,
        "projector principal point {pp_err:.1} px off (> 20 px)"
    );
    // Target 3 mm; measured 2.81 mm (z: 70.73 vs 67.92 mm). Leaving one view out moves it
    // by up to 0.6 mm (jackknife σ of t_z ≈ 0.9 mm), and the published lenses held fixed give
    // 2.83 mm too (see `slstudio_procedure_variants`): the published t is not what these
    // corners determine, so the margin is thin and any regression shows here.
    assert!(t_err < 3.0, "translation {t_err:.2} mm off (> 3 mm)");
    assert!(rot_err < 0.5, "rotation {rot_err:.3}° off (> 0.5°)");
    for (name, v) in [
        ("camera", r.camera.rms_px),
        ("projector", r.projector.rms_px),
    ] {
        assert!(
            v > 0.1 && v < 0.5,
            "{name} RMS {v:.3} px outside 0.1..0.5 px"
        );
    }
}

/// Published `projector_from_camera` (calibration.xml).
fn published_rt() -> (Rotation3<f64>, Vector3<f64>) {
    let rp = Matrix3::new(
        0.964402318,
        -0.120346159,
        0.235467508,
        0.153437316,
        0.979882836,
        -0.127619177,
        -0.215372086,
        0.159205735,
        0.963466883,
    );
    (
        Rotation3::from_matrix_unchecked(rp),
        Vector3::new(-145.282562, -36.4983406, 67.9231644),
    )
}

fn summary(name: &str, cal: &RigCalibration) {
    let c = &cal.calibration;
    let r = &cal.report;
    let (rp, tp) = published_rt();
    let t = c.projector_from_camera.translation_mm;
    let rot_err = (c.projector_from_camera.rotation.inverse() * rp)
        .angle()
        .to_degrees();
    let pp_err =
        ((c.projector.cx - 866.541504).powi(2) + (c.projector.cy - 1109.11121).powi(2)).sqrt();
    println!(
        "{name:<44} views {} cam f {:+.3} % k1 {:.4} | proj f {:+.3} % c ({:.1}, {:.1}) {pp_err:.1} px | \
         t ({:.2}, {:.2}, {:.2}) {:.2} mm | rot {rot_err:.3}° | RMS {:.3} / {:.3} / {:.3}",
        r.views_used,
        100.0 * (c.camera.fx / 2195.12036 - 1.0),
        c.camera.distortion.k1,
        100.0 * (c.projector.fx / 2601.52563 - 1.0),
        c.projector.cx,
        c.projector.cy,
        t.x,
        t.y,
        t.z,
        (t - tp).norm(),
        r.camera.rms_px,
        r.projector.rms_px,
        r.stereo_rms_px,
    );
}

/// SLStudio's board image: the 8-bit "shading" `|(2I0 − I1 − I2, √3(I1 − I2))|` of frames
/// 00–02 in grey levels (3× the fringe amplitude), rounded and saturated at 255.
fn slstudio_shading(frames: &[GrayF32]) -> GrayF32 {
    let (w, h) = frames[0].dimensions();
    GrayF32::from_fn(w, h, |x, y| {
        let i0 = 255.0 * frames[0].get_pixel(x, y)[0];
        let i1 = 255.0 * frames[1].get_pixel(x, y)[0];
        let i2 = 255.0 * frames[2].get_pixel(x, y)[0];
        let m = (2.0 * i0 - i1 - i2).hypot(3f32.sqrt() * (i1 - i2));
        image::Luma([m.round().min(255.0) / 255.0])
    })
}

/// Prints the calibration under variants of the procedure (corner windows, board image,
/// joint refinement, left-out views) next to the published values. Run with
/// `cargo test -p rig-calibrate --test real_slstudio -- --ignored --nocapture`.
#[test]
#[ignore = "diagnostic: prints figures, asserts nothing beyond success"]
fn slstudio_procedure_variants() {
    let Some((views, pattern, board)) = real_set() else {
        return;
    };
    let base = RigOptions::slstudio();
    let mut variants: Vec<(&str, RigOptions)> = vec![("slstudio()", base.clone())];
    let mut o = base.clone();
    o.detect.refine_half_window_px = None;
    variants.push(("camera refine window 0.25 squares (<= 12 px)", o));
    let mut o = base.clone();
    o.corner_fit_radius_px = None;
    variants.push(("projector fit radius 0.4 squares", o));
    let mut o = base.clone();
    o.corner_fit_pixels = CornerFitPixels::WellModulated;
    variants.push(("projector fit: well-modulated pixels", o));
    let mut o = base.clone();
    o.detect.refine_half_window_px = None;
    o.corner_fit_radius_px = None;
    o.corner_fit_pixels = CornerFitPixels::WellModulated;
    o.min_modulation = RigOptions::default().min_modulation;
    variants.push(("all three (slstudio() before 2026-12-14)", o));
    let mut o = base.clone();
    o.camera.principal_point = PrincipalPoint::Fixed {
        cx: 844.0,
        cy: 676.0,
    };
    variants.push(("camera centre at (W/2, H/2): +0.5 px", o));
    let mut o = base.clone();
    o.joint_refinement = JointRefinement::Full;
    variants.push(("full joint refinement", o));
    for (name, o) in &variants {
        match calibrate_rig(&pattern, &views, &board, o) {
            Ok(cal) => summary(name, &cal),
            Err(e) => println!("{name}: {e}"),
        }
    }
    // The published calibration and ours, checked on the same corners (ours, slstudio()):
    // only the board poses are fitted.
    let ours = calibrate_rig(&pattern, &views, &board, &base).unwrap();
    let published = rig_calibration::load_calibration_text(
        &std::fs::read_to_string(format!("{DATA}/calibration.xml")).unwrap(),
        rig_calibration::ImportHint::default(),
    )
    .unwrap()
    .calibration;
    for (name, cal) in [("published", &published), ("ours", &ours.calibration)] {
        let check = check_rig_calibration(
            cal,
            &board,
            &ours.corners_px,
            &ours.corners_in_projector,
            100,
        )
        .unwrap();
        println!(
            "{name:<10} calibration on our corners: RMS camera {:.3} projector {:.3} stereo {:.3} px \
             (published claims 0.282 / 0.463 / 0.422); transform refitted with its lenses: \
             stereo {:.3} px, t {:?} ({:.2} mm, {:.3}° from the given one)",
            check.camera_rms_px,
            check.projector_rms_px,
            check.stereo_rms_px,
            check.refitted_stereo_rms_px,
            check
                .refitted_projector_from_camera
                .map(|r| r.translation_mm.as_slice().to_vec()),
            check.refit_translation_change_mm,
            check.refit_rotation_change_deg,
        );
    }
    // Our projector corners moved by the principal-point difference (a uniform shift of the
    // projector coordinates changes nothing but the principal point).
    let (dx, dy) = (
        published.projector.cx - ours.calibration.projector.cx,
        published.projector.cy - ours.calibration.projector.cy,
    );
    let shifted: Vec<Option<Vec<Option<nalgebra::Point2<f64>>>>> = ours
        .corners_in_projector
        .iter()
        .map(|v| {
            v.as_ref().map(|c| {
                c.iter()
                    .map(|p| p.map(|p| nalgebra::Point2::new(p.x + dx, p.y + dy)))
                    .collect()
            })
        })
        .collect();
    let check = check_rig_calibration(&published, &board, &ours.corners_px, &shifted, 100).unwrap();
    println!(
        "published  calibration on our corners moved by ({dx:.1}, {dy:.1}) px in the projector: RMS \
         camera {:.3} projector {:.3} stereo {:.3} px",
        check.camera_rms_px, check.projector_rms_px, check.stereo_rms_px
    );
    for left_out in 0..views.len() {
        let subset: Vec<Vec<GrayF32>> = views
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != left_out)
            .map(|(_, v)| v.clone())
            .collect();
        let name = format!("view {left_out} left out");
        match calibrate_rig(&pattern, &subset, &board, &base) {
            Ok(cal) => summary(&name, &cal),
            Err(e) => println!("{name}: {e}"),
        }
    }
    // SLStudio's 8-bit saturated shading as the board image.
    let decode_opts = rig_fringe::DecodeOptions {
        min_modulation: base.min_modulation,
        smooth_coarse_levels: false,
        mask_discontinuities: false,
        smooth_fine_level: false,
        ..rig_fringe::DecodeOptions::default()
    };
    let decoded: Vec<DecodedView> = views
        .iter()
        .map(|frames| {
            let d = rig_fringe::decode(&pattern, frames, &decode_opts, &mut ()).unwrap();
            DecodedView {
                board_image: slstudio_shading(frames),
                projector_x: d.projector_x.unwrap(),
                projector_y: d.projector_y.unwrap(),
                modulation: d.modulation,
                mask: d.mask,
            }
        })
        .collect();
    // A uniform shift of the decoded projector coordinates moves only the projector's
    // principal point (and so its rotation): what the published c would need.
    let shifted: Vec<DecodedView> = decoded
        .iter()
        .map(|d| {
            let mut d = d.clone();
            d.projector_x.iter_mut().for_each(|u| *u += 866.54 - 850.9);
            d.projector_y
                .iter_mut()
                .for_each(|v| *v += 1109.11 - 1114.2);
            d
        })
        .collect();
    match calibrate_rig_decoded(&shifted, (1824, 1140), &board, &base) {
        Ok(cal) => summary("projector coordinates + (15.6, -5.1) px", &cal),
        Err(e) => println!("shifted: {e}"),
    }
    match calibrate_rig_decoded(&decoded, (1824, 1140), &board, &base) {
        Ok(cal) => summary("board found in SLStudio's 8-bit shading", &cal),
        Err(e) => println!("8-bit shading: {e}"),
    }
}
