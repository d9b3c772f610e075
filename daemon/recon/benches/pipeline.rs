//! Each stage of `rigd reconstruct` on the simulated booth face at 1280×1024 (8-bit, σ 2 DN),
//! for the seed and the phase-shift example patterns: decode, linearise (with a response),
//! triangulate (exact solver and column table: the booth projector is distorted), fill,
//! points + normals, mesh, and the whole `Reconstructor::reconstruct`.
//! `cargo bench -p rig-recon --bench pipeline`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // bench code: a failed setup is a failed run

use criterion::{Criterion, criterion_group};

// The daemon's allocator (`rig-alloc`), so the figures are the pipeline as rigd runs it; the
// purge delay `rigd serve` sets is set in `main` below.
use rig_alloc as _;
use rig_calibration::{ResponseCurve, Triangulator, normals_from_points};
use rig_fringe::{DecodeOptions, GrayF32, PatternDescription, decode, slides};
use rig_recon::{
    FillOptions, FrameLineariser, MeshOptions, ReconOptions, Reconstructor, build_mesh,
    build_mesh_with_point_normals, fill_small_holes,
};
use rig_sim::{Scene, SimRig};
use std::hint::black_box;

const SEED: &str = include_str!("../../../examples/seed-1280x1024.pattern.json");
const PHASE_SHIFT: &str = include_str!("../../../examples/phase-shift-1280x1024.pattern.json");

fn bench(c: &mut Criterion) {
    let rig = SimRig::default_booth();
    let face = rig.trace(&Scene::default_face().unwrap()).unwrap();
    let exact = Triangulator::new(&rig.calibration).unwrap();
    let (table, _) = exact.clone().with_column_table();
    let (w, h) = exact.camera_size();
    // A camera gamma 2.2 response, for the linearisation stage.
    let levels: Vec<f64> = (0..=16).map(|i| f64::from(i) / 16.0).collect();
    let camera: Vec<f64> = levels.iter().map(|l| l.powf(1.0 / 2.2)).collect();
    let lineariser = FrameLineariser::new(&ResponseCurve::new(levels, camera).unwrap());

    for (codec, json) in [("seed", SEED), ("phase-shift", PHASE_SHIFT)] {
        let pattern = PatternDescription::from_json(json).unwrap();
        let frames: Vec<GrayF32> = slides(&pattern)
            .iter()
            .enumerate()
            .map(|(i, s)| face.capture(&s.image, 7 + i as u64).normalized)
            .collect();
        let mut group = c.benchmark_group(format!("{codec} 1280x1024"));
        group.sample_size(10);
        let options = DecodeOptions::default();
        group.bench_function("decode", |b| {
            b.iter(|| decode(&pattern, black_box(&frames), &options, &mut ()).unwrap())
        });
        group.bench_function("linearise frames", |b| {
            b.iter(|| {
                black_box(&frames)
                    .iter()
                    .map(|f| lineariser.frame(f))
                    .collect::<Vec<_>>()
            })
        });
        let decoded = decode(&pattern, &frames, &options, &mut ()).unwrap();
        let columns: Vec<f32> = decoded
            .projector_x
            .as_ref()
            .unwrap()
            .as_raw()
            .iter()
            .zip(decoded.mask.as_raw())
            .map(|(&c, &m)| if m >= 0.5 { c } else { f32::NAN })
            .collect();
        group.bench_function("triangulate (exact solver)", |b| {
            b.iter(|| exact.depth_from_columns(black_box(&columns)).unwrap())
        });
        group.bench_function("triangulate (column table)", |b| {
            b.iter(|| table.depth_from_columns(black_box(&columns)).unwrap())
        });
        let depth = table.depth_from_columns(&columns).unwrap();
        let fill = FillOptions::default();
        group.bench_function("fill", |b| {
            b.iter(|| {
                let mut d = depth.clone();
                fill_small_holes(w as usize, h as usize, &mut d, &fill)
            })
        });
        let mut filled = depth.clone();
        fill_small_holes(w as usize, h as usize, &mut filled, &fill);
        group.bench_function("points + normals", |b| {
            b.iter(|| {
                let points = table.points(black_box(&filled));
                normals_from_points(w, h, &points)
            })
        });
        let points = table.points(&filled);
        let normals = normals_from_points(w, h, &points);
        let mesh = MeshOptions::default();
        group.bench_function("mesh", |b| {
            b.iter(|| build_mesh(w, h, &points, &normals, &decoded.texture, &mesh).unwrap())
        });
        // What the pipeline runs after the points: the mesh with each vertex's normal made
        // where the vertex is (no normal grid).
        group.bench_function("mesh with point normals", |b| {
            b.iter(|| {
                build_mesh_with_point_normals(w, h, &points, &decoded.texture, &mesh).unwrap()
            })
        });
        for (name, column_table) in [
            ("reconstruct (whole)", false),
            ("reconstruct (whole, column table)", true),
        ] {
            let reconstructor = Reconstructor::new(
                &rig.calibration,
                ReconOptions {
                    column_table,
                    ..ReconOptions::default()
                },
            )
            .unwrap();
            group.bench_function(name, |b| {
                b.iter(|| {
                    reconstructor
                        .reconstruct(&pattern, black_box(&frames), &mut ())
                        .unwrap()
                })
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);

fn main() {
    rig_alloc::keep_freed_memory_for(rig_alloc::CAPTURE_PURGE_DELAY);
    benches();
    Criterion::default().configure_from_args().final_summary();
}
