//! Benchmark of the triangulation hot path: a 1280×1024 depth map from projector columns, with
//! and without projector distortion (exact secant search and the per-pixel column table),
//! plus points and normals.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Point3, Vector3};
use rig_calibration::{Calibration, Distortion, Triangulator, normals_from_points};
use std::hint::black_box;

#[path = "../tests/support/bench_rig.rs"]
mod bench_rig;
use bench_rig::calibration;

/// Projector columns of a plane 600 mm in front of the camera, tilted.
fn columns_of_plane(calibration: &Calibration, triangulator: &Triangulator) -> Vec<f32> {
    let (w, h) = triangulator.camera_size();
    let normal = Vector3::new(0.1, -0.2, -1.0).normalize();
    let on_plane = Point3::new(0.0, 0.0, 600.0);
    let mut columns = vec![f32::NAN; (w * h) as usize];
    for y in 0..h {
        for x in 0..w {
            let Some(ray) = triangulator.camera_ray(x, y) else {
                continue;
            };
            let z = normal.dot(&on_plane.coords) / normal.dot(&ray);
            let point = Point3::from(ray * z);
            let in_projector = calibration.projector_from_camera.apply(&point);
            if let Some(px) = calibration.projector.project(&in_projector) {
                columns[(y * w + x) as usize] = px.x as f32;
            }
        }
    }
    columns
}

fn bench(c: &mut Criterion) {
    for (name, distortion) in [
        ("pinhole projector", Distortion::NONE),
        (
            "distorted projector",
            Distortion {
                k1: -0.03,
                k2: 0.01,
                p1: 0.0002,
                p2: -0.0001,
                k3: 0.0,
            },
        ),
    ] {
        let calibration = calibration(distortion);
        let Ok(triangulator) = Triangulator::new(&calibration) else {
            panic!("benchmark calibration is valid");
        };
        let columns = columns_of_plane(&calibration, &triangulator);
        c.bench_function(&format!("depth_from_columns 1280x1024, {name}"), |b| {
            b.iter(|| triangulator.depth_from_columns(black_box(&columns)))
        });
        if !distortion.is_none() {
            let (tabulated, report) = triangulator.clone().with_column_table();
            println!(
                "column table: {} px tabulated, {} exact, verified max |Δz| {:.2e} mm",
                report.tabulated_px, report.exact_px, report.max_verified_error_mm
            );
            c.bench_function(
                &format!("depth_from_columns 1280x1024, {name}, column table"),
                |b| b.iter(|| tabulated.depth_from_columns(black_box(&columns))),
            );
            let mut group = c.benchmark_group("column table build");
            group.sample_size(10);
            group.bench_function("Triangulator::with_column_table 1280x1024", |b| {
                b.iter(|| triangulator.clone().with_column_table())
            });
            group.finish();
        }
        if distortion.is_none() {
            let Ok(depth) = triangulator.depth_from_columns(&columns) else {
                panic!("lengths match");
            };
            c.bench_function("points 1280x1024", |b| {
                b.iter(|| triangulator.points(black_box(&depth)))
            });
            let points = triangulator.points(&depth);
            c.bench_function("normals_from_points 1280x1024", |b| {
                b.iter(|| normals_from_points(1280, 1024, black_box(&points)))
            });
        }
    }
    let calibration = calibration(Distortion::NONE);
    c.bench_function("Triangulator::new 1280x1024 (camera rays)", |b| {
        b.iter(|| Triangulator::new(black_box(&calibration)))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
