//! Time of a full camera calibration: 15 synthetic 1280×1024 views, detection + solve.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use common::*;
use criterion::{Criterion, criterion_group, criterion_main};
use rig_calibrate::{BoardSpec, CameraOptions, calibrate_camera};

fn bench(c: &mut Criterion) {
    let cam = camera_1280();
    let board = BoardSpec::new(13, 9, 20.0).unwrap();
    let grid = RayGrid::new(&cam);
    let mut rng = Rng::new(77);
    let images: Vec<image::GrayImage> = (0..15)
        .map(|_| {
            let pose = random_pose(&mut rng, &board, &cam, None, (450.0, 750.0), 35.0);
            to_u8(
                &render_albedo(&grid, &board, &pose, &Look::default()),
                1280,
                1024,
                1.0,
                &mut rng,
            )
        })
        .collect();
    let mut group = c.benchmark_group("calibrate");
    group.sample_size(10);
    group.bench_function("camera_15_views_1280x1024", |b| {
        b.iter(|| calibrate_camera(&images, &board, &CameraOptions::default()).unwrap())
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
