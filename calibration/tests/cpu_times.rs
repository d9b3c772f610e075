//! CPU time (user + system, all threads, from `/proc/self/stat`) of the triangulation stages
//! at 1280×1024, for docs/NOTES.md on a loaded machine where criterion's wall-clock figures
//! are inflated: `cargo test --release -p rig-calibration --test cpu_times -- --ignored
//! --nocapture`. Prints only; performance is never asserted.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Point3, Vector3};
use rig_calibration::{Distortion, Triangulator, normals_from_points};
use std::hint::black_box;

mod support {
    pub mod bench_rig;
}
use support::bench_rig::calibration;

/// Process CPU time so far (s): utime + stime of `/proc/self/stat`, in clock ticks of 10 ms.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
    // Fields after the command name's closing parenthesis; utime and stime are fields 14, 15.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    ticks / 100.0
}

fn cpu_ms_per_run(runs: u32, mut f: impl FnMut()) -> f64 {
    f();
    let start = cpu_seconds();
    for _ in 0..runs {
        f();
    }
    (cpu_seconds() - start) * 1e3 / f64::from(runs)
}

#[test]
#[ignore = "prints CPU times for the note"]
fn print_triangulation_cpu_times() {
    let distortion = Distortion {
        k1: -0.03,
        k2: 0.01,
        p1: 0.0002,
        p2: -0.0001,
        k3: 0.0,
    };
    let cal = calibration(distortion);
    let exact = Triangulator::new(&cal).unwrap();
    let normal = Vector3::new(0.1, -0.2, -1.0).normalize();
    let columns: Vec<f32> = (0..1280 * 1024)
        .map(|i| {
            let Some(ray) = exact.camera_ray(i % 1280, i / 1280) else {
                return f32::NAN;
            };
            let z = normal.dot(&Vector3::new(0.0, 0.0, 600.0)) / normal.dot(&ray);
            let p = cal.projector_from_camera.apply(&Point3::from(ray * z));
            cal.projector.project(&p).map_or(f32::NAN, |px| px.x as f32)
        })
        .collect();
    // A face-like coverage: only an ellipse of the image is decoded.
    let partial: Vec<f32> = columns
        .iter()
        .enumerate()
        .map(|(i, &c)| {
            let (x, y) = ((i % 1280) as f64 - 640.0, (i / 1280) as f64 - 512.0);
            if (x / 330.0).powi(2) + (y / 430.0).powi(2) < 1.0 {
                c
            } else {
                f32::NAN
            }
        })
        .collect();
    let start = cpu_seconds();
    let (table, report) = exact.clone().with_column_table();
    let build_ms = (cpu_seconds() - start) * 1e3;
    let runs = 20;
    let exact_ms = cpu_ms_per_run(runs, || {
        black_box(exact.depth_from_columns(&columns).unwrap());
    });
    let table_ms = cpu_ms_per_run(runs, || {
        black_box(table.depth_from_columns(&columns).unwrap());
    });
    let exact_partial_ms = cpu_ms_per_run(runs, || {
        black_box(exact.depth_from_columns(&partial).unwrap());
    });
    let table_partial_ms = cpu_ms_per_run(runs, || {
        black_box(table.depth_from_columns(&partial).unwrap());
    });
    let depth = table.depth_from_columns(&columns).unwrap();
    let points = table.points(&depth);
    let points_ms = cpu_ms_per_run(runs, || {
        black_box(table.points(&depth));
    });
    let normals_ms = cpu_ms_per_run(runs, || {
        black_box(normals_from_points(1280, 1024, &points));
    });
    let pinhole = Triangulator::new(&calibration(Distortion::NONE)).unwrap();
    let pinhole_ms = cpu_ms_per_run(runs, || {
        black_box(pinhole.depth_from_columns(&columns).unwrap());
    });
    println!(
        "1280x1024 CPU ms per run (all threads): depth_from_columns pinhole {pinhole_ms:.1}, \
         distorted exact {exact_ms:.1}, distorted column table {table_ms:.1}; face-sized ellipse (34 % of pixels): exact \
         {exact_partial_ms:.1}, column table {table_partial_ms:.1}; points \
         {points_ms:.1}; normals {normals_ms:.1}; table build {build_ms:.0} ({} px tabulated, \
         {} exact, verified max |Δz| {:.1e} mm)",
        report.tabulated_px, report.exact_px, report.max_verified_error_mm
    );
}
