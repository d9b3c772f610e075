//! Real data: SLStudio's "2x3" phase-shift scan of a plastic skull
//! (`../shared/data/slstudio-skull-procam`, GPL-3.0 data read at test time, never copied),
//! decoded with rig-fringe's phase-shift codec, triangulated with SLStudio's published
//! calibration (`calibration/calibration.xml`, imported by rig-calibration) and compared with SLStudio's own Gray-code reconstruction of the same pose
//! (SOURCE.md "Reference answer 2").
//!
//! Method: for each reference point with 360 < z < 430 mm, project it into the raw camera image
//! (Kc with kc), sample the decoded projector column bilinearly there (all four neighbours must
//! be decoded), intersect that camera ray with the projector column, and compare depths.

use std::path::Path;
use std::time::Instant;

use nalgebra::{Point2, Point3};
use rig_calibration::opencv::{ImportHint, import_xml};
use rig_calibration::triangulate::Triangulator;
use rig_fringe::{DecodeOptions, GrayF32, PatternDescription, StageObserver, decode};
use rig_tests::measure::percentile;

/// SLStudio masks the skull at "shading" > 55, their shading being 3× the fringe amplitude in
/// 8-bit grey levels: an amplitude of 55 / 3 / 255 in normalised grey levels.
const MIN_MODULATION: f32 = 55.0 / 3.0 / 255.0;

/// Reference points compared: only the skull's depth range (98 % of the cloud).
const Z_RANGE_MM: (f64, f64) = (360.0, 430.0);

/// A depth error beyond this (mm) is a gross error: a wrong fringe period (one 114 px period
/// is tens of mm here) or a mismatched pixel, not measurement noise.
const GROSS_MM: f64 = 5.0;

/// Records the wall time at the end of each decoder stage.
struct StageTimer {
    last: Instant,
    stages: Vec<(&'static str, f64)>,
}

impl StageObserver for StageTimer {
    fn stage_done(&mut self, stage: &'static str) {
        let now = Instant::now();
        self.stages
            .push((stage, (now - self.last).as_secs_f64() * 1e3));
        self.last = now;
    }
}

fn load_gray(path: &Path) -> GrayF32 {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .into_luma8();
    let (w, h) = img.dimensions();
    let samples = img
        .into_raw()
        .into_iter()
        .map(|v| f32::from(v) / 255.0)
        .collect();
    let Some(gray) = GrayF32::from_raw(w, h, samples) else {
        panic!("{}: sample count does not match {w}x{h}", path.display());
    };
    gray
}

/// Bilinear sample of `img` at `p` (OpenCV pixel centres); `None` unless all four neighbours
/// are finite and decoded.
fn bilinear(img: &GrayF32, mask: &GrayF32, p: Point2<f64>) -> Option<f64> {
    let (w, h) = img.dimensions();
    let (x0, y0) = (p.x.floor(), p.y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= f64::from(w) || y0 + 1.0 >= f64::from(h) {
        return None;
    }
    let (fx, fy) = (p.x - x0, p.y - y0);
    let (x0, y0) = (x0 as u32, y0 as u32);
    let mut acc = 0.0;
    for (dx, dy, weight) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        if mask.get_pixel(x0 + dx, y0 + dy)[0] != 1.0 {
            return None;
        }
        let v = f64::from(img.get_pixel(x0 + dx, y0 + dy)[0]);
        if !v.is_finite() {
            return None;
        }
        acc += weight * v;
    }
    Some(acc)
}

fn percentiles(label: &str, unit: &str, values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let p: Vec<String> = [0.05, 0.25, 0.5, 0.75, 0.95]
        .iter()
        .map(|&q| format!("{:+.3}", percentile(values, q)))
        .collect();
    println!("{label} 5/25/50/75/95 % = {} {unit}", p.join(" / "));
    percentile(values, 0.5)
}

#[test]
fn skull_2x3_phase_shift_matches_slstudio_gray_code_reference() {
    let Some(data) = rig_tests::shared_data() else {
        println!("skipped: ../shared/data not present");
        return;
    };
    let root = data.join("slstudio-skull-procam");
    let frames: Vec<GrayF32> = (0..6)
        .map(|i| load_gray(&root.join(format!("skull_2x3/frameSeq_{i:02}.png"))))
        .collect();
    let pattern =
        PatternDescription::from_json(include_str!("../../examples/slstudio-2x3.pattern.json"))
            .unwrap();
    let options = DecodeOptions {
        min_modulation: MIN_MODULATION,
        ..DecodeOptions::default()
    };
    // Warm up once (thread pool, page faults), then time a decode.
    decode(&pattern, &frames, &options, &mut ()).unwrap();
    let start = Instant::now();
    let mut timer = StageTimer {
        last: start,
        stages: Vec::new(),
    };
    let decoded = decode(&pattern, &frames, &options, &mut timer).unwrap();
    let decode_ms = start.elapsed().as_secs_f64() * 1e3;
    let stages: Vec<String> = timer
        .stages
        .iter()
        .map(|(s, ms)| format!("{s} {ms:.1} ms"))
        .collect();
    println!("stages: {}", stages.join(", "));
    let up = decoded.projector_x.as_ref().unwrap();
    let failures = rig_fringe::phase_shift::unwrap_failure_count(&decoded, MIN_MODULATION);
    println!(
        "decode {decode_ms:.1} ms; valid fraction {:.3}; unwrap failures {failures}",
        decoded.report.valid_fraction
    );

    // SLStudio's calibration of this rig (OpenCV FileStorage XML; it names its image sizes).
    let xml = std::fs::read_to_string(root.join("calibration/calibration.xml")).unwrap();
    let calibration = import_xml(&xml, ImportHint::default()).unwrap().calibration;
    let triangulator = Triangulator::new(&calibration).unwrap();
    let bytes = std::fs::read(root.join("skull_gray/pointCloud_gray_reference.ply")).unwrap();
    let cloud = rig_tests::ply::read_vertices(&bytes).unwrap();
    let (xs, ys, zs) = (
        cloud.column("x").unwrap(),
        cloud.column("y").unwrap(),
        cloud.column("z").unwrap(),
    );
    let mut dz = Vec::new();
    let mut d_column = Vec::new();
    let mut in_range = 0usize;
    for ((&x, &y), &z) in xs.iter().zip(ys).zip(zs) {
        if !(z > Z_RANGE_MM.0 && z < Z_RANGE_MM.1) {
            continue;
        }
        in_range += 1;
        let reference = Point3::new(x, y, z);
        let Some(px) = calibration.camera.project(&reference) else {
            continue;
        };
        let Some(column) = bilinear(up, &decoded.mask, px) else {
            continue;
        };
        let Some(depth) = triangulator.depth_at(px, column) else {
            continue;
        };
        dz.push(depth - z);
        let in_projector = calibration.projector_from_camera.apply(&reference);
        if let Some(pp) = calibration.projector.project(&in_projector) {
            d_column.push(column - pp.x);
        }
    }
    println!(
        "compared {} of {in_range} reference points with {} < z < {} mm",
        dz.len(),
        Z_RANGE_MM.0,
        Z_RANGE_MM.1
    );
    let median_dz = percentiles("dz (decoded − reference)", "mm", &mut dz);
    let mut abs_dz: Vec<f64> = dz.iter().map(|d| d.abs()).collect();
    let median_abs = percentiles("|dz|", "mm", &mut abs_dz);
    let within_1mm = abs_dz.iter().filter(|&&d| d <= 1.0).count() as f64 / abs_dz.len() as f64;
    let gross = abs_dz.iter().filter(|&&d| d > GROSS_MM).count();
    println!(
        "median |dz| {median_abs:.3} mm; within 1 mm {:.1} %; gross (|dz| > {GROSS_MM} mm) {gross}",
        100.0 * within_1mm
    );
    percentiles(
        "projector column (decoded − reprojected reference)",
        "px",
        &mut d_column,
    );

    // SOURCE.md's independent check compared 82,410 points (modulation mask only, nearest
    // pixel). The unwrap consistency check (0.25 fine periods) masks ~5 % more of them — and
    // with them every gross error: without it 85 points are off by more than 5 mm.
    assert!(dz.len() >= 72_000, "only {} points compared", dz.len());
    assert!(
        gross as f64 <= 1e-4 * dz.len() as f64,
        "{gross} gross errors (|dz| > {GROSS_MM} mm)"
    );
    assert!(median_abs <= 0.25, "median |dz| = {median_abs} mm");
    assert!(median_dz.abs() <= 0.05, "median dz = {median_dz} mm");
}
