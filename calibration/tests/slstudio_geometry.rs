//! Triangulation on the real SLStudio rig geometry (GPL-3.0 data read at test time from
//! `shared/data`, never copied): the reference skull cloud's points, projected into the camera
//! and the projector with the imported calibration (both lenses distorted), triangulate back to
//! their own depth; and the imported camera matrix follows SLStudio's pixel convention.

// Test helpers outside `#[test]` functions panic on broken fixtures by design.
#![allow(clippy::expect_used)]

use nalgebra::{Point2, Point3};
use rig_calibration::{ImportHint, Triangulator, load_calibration_text};

const DATA: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/slstudio-skull-procam"
);

/// Reference points `(x, y, z, u, v)` from the binary PLY (float x y z, ushort u v, uchar gray).
fn reference_points(bytes: &[u8]) -> Vec<([f32; 3], u16, u16)> {
    let marker = b"end_header\n";
    let start = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .expect("PLY header")
        + marker.len();
    let header = std::str::from_utf8(&bytes[..start]).expect("ASCII header");
    assert!(header.contains("binary_little_endian"));
    assert!(header.contains("property float x\nproperty float y\nproperty float z\nproperty ushort u\nproperty ushort v\nproperty uchar gray"));
    let count: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .expect("vertex count")
        .trim()
        .parse()
        .expect("count");
    const RECORD: usize = 12 + 2 + 2 + 1;
    let body = &bytes[start..];
    assert_eq!(body.len(), count * RECORD);
    body.chunks_exact(RECORD)
        .map(|r| {
            let f = |i: usize| f32::from_le_bytes([r[i], r[i + 1], r[i + 2], r[i + 3]]);
            let u = u16::from_le_bytes([r[12], r[13]]);
            let v = u16::from_le_bytes([r[14], r[15]]);
            ([f(0), f(4), f(8)], u, v)
        })
        .collect()
}

#[test]
fn reference_cloud_triangulates_back_within_1e_6_mm_on_the_real_rig() {
    let (Ok(xml), Ok(ply)) = (
        std::fs::read_to_string(format!("{DATA}/calibration/calibration.xml")),
        std::fs::read(format!("{DATA}/skull_gray/pointCloud_gray_reference.ply")),
    ) else {
        eprintln!("SKIPPED: SLStudio data not found under {DATA}");
        return;
    };
    let calibration = load_calibration_text(&xml, ImportHint::default())
        .expect("imports")
        .calibration;
    let triangulator = Triangulator::new(&calibration).expect("valid");
    let points = reference_points(&ply);
    assert_eq!(points.len(), 93_876);
    let mut pinhole = calibration.camera;
    pinhole.distortion = rig_calibration::Distortion::NONE;
    let (mut compared, mut worst_mm, mut worst_row_px) = (0usize, 0.0_f64, 0.0_f64);
    for ([x, y, z], u, v) in points {
        let p = Point3::new(f64::from(x), f64::from(y), f64::from(z));
        if !(360.0..430.0).contains(&p.z) {
            continue;
        }
        // SOURCE.md: the pinhole Kc gives back the grid row exactly, the column within 0..1 px.
        let grid = pinhole.project(&p).expect("in front");
        worst_row_px = worst_row_px.max((grid.y - f64::from(v)).abs());
        let du = grid.x - f64::from(u);
        assert!(
            (-0.01..=1.01).contains(&du),
            "column offset {du} px at ({u}, {v})"
        );
        // Camera pixel with distortion, projector column with distortion, back to depth.
        let px: Point2<f64> = calibration.camera.project(&p).expect("in front of camera");
        let in_projector = calibration.projector_from_camera.apply(&p);
        let column = calibration
            .projector
            .project(&in_projector)
            .expect("in front of projector")
            .x;
        let depth = triangulator.depth_at(px, column).expect("triangulates");
        worst_mm = worst_mm.max((depth - p.z).abs());
        compared += 1;
    }
    eprintln!(
        "{compared} points: max |dz| = {worst_mm:.2e} mm, max pinhole row offset = {worst_row_px:.2e} px"
    );
    assert!(compared > 80_000, "{compared}");
    assert!(worst_row_px < 0.01, "row offset {worst_row_px} px");
    assert!(worst_mm <= 1e-6, "max |dz| = {worst_mm} mm");
}

#[test]
fn full_depth_map_of_a_plane_on_the_real_rig_matches_ground_truth() {
    let Ok(xml) = std::fs::read_to_string(format!("{DATA}/calibration/calibration.xml")) else {
        eprintln!("SKIPPED: SLStudio data not found under {DATA}");
        return;
    };
    let calibration = load_calibration_text(&xml, ImportHint::default())
        .expect("imports")
        .calibration;
    let triangulator = Triangulator::new(&calibration).expect("valid");
    let (w, h) = triangulator.camera_size();
    assert_eq!((w, h), (1688, 1352));
    // A tilted plane through (0, 0, 400) mm, like the skull's distance.
    let normal = nalgebra::Vector3::new(0.2, -0.1, -1.0).normalize();
    let through = nalgebra::Vector3::new(0.0, 0.0, 400.0);
    let n = (w * h) as usize;
    let (mut columns, mut depth_true) = (vec![f32::NAN; n], vec![f64::NAN; n]);
    for y in 0..h {
        for x in 0..w {
            let ray = triangulator.camera_ray(x, y).expect("ray");
            let z = normal.dot(&through) / normal.dot(&ray);
            let in_projector = calibration
                .projector_from_camera
                .apply(&Point3::from(ray * z));
            let px = calibration
                .projector
                .project(&in_projector)
                .expect("in front");
            if calibration.projector.contains(px) {
                let i = (y * w + x) as usize;
                columns[i] = px.x as f32;
                depth_true[i] = z;
            }
        }
    }
    let depth = triangulator
        .depth_from_columns(&columns)
        .expect("lengths match");
    // Bound: f32 rounding of the column (≤ 6.1e-5 px at 1824 px, × ∂z/∂x' ≈ 0.4 mm/px here)
    // plus f32 rounding of z (≤ 2.5e-5 mm at 400 mm): 2e-4 mm leaves a factor of 3.
    let (mut compared, mut worst) = (0usize, 0.0_f64);
    for (z, z_true) in depth.iter().zip(&depth_true) {
        if z_true.is_nan() {
            assert!(z.is_nan());
            continue;
        }
        let error = (f64::from(*z) - z_true).abs();
        worst = worst.max(error);
        compared += 1;
    }
    eprintln!("{compared} pixels: max |dz| = {worst:.2e} mm");
    assert!(compared > 1_000_000, "{compared}");
    assert!(worst <= 2e-4, "max |dz| = {worst} mm");
}
