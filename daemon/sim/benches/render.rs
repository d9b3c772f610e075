//! Rendering speed of the simulated rig: tracing the default face once, and capturing one
//! frame of the seed pattern's fringe slide from the traced geometry (what the simulated
//! camera does for every frame).

// A benchmark has no caller to hand errors to: setup failures abort it.
#![allow(clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use rig_fringe::{PatternDescription, ProjectorSize, slides};
use rig_sim::{Scene, SimRig};
use std::hint::black_box;

fn render(c: &mut Criterion) {
    let rig = SimRig::default_booth();
    let face = Scene::default_face().expect("embedded face");
    let pattern = PatternDescription::default_seed(ProjectorSize {
        width: 1280,
        height: 1024,
    });
    let fringe = slides(&pattern)
        .into_iter()
        .nth(1)
        .expect("seed pattern has a structure slide")
        .image;

    let mut group = c.benchmark_group("sim");
    group.sample_size(10);
    group.bench_function("trace_face_1280x1024_3x3", |b| {
        b.iter(|| rig.trace(black_box(&face)).expect("trace"))
    });
    let geometry = rig.trace(&face).expect("trace");
    group.bench_function("capture_face_fringe_8bit", |b| {
        b.iter(|| geometry.capture(black_box(&fringe), 1))
    });
    let plane = rig.trace(&Scene::default_plane()).expect("trace");
    group.bench_function("capture_full_plane_fringe_8bit", |b| {
        b.iter(|| plane.capture(black_box(&fringe), 1))
    });
    group.finish();
}

criterion_group!(benches, render);
criterion_main!(benches);
