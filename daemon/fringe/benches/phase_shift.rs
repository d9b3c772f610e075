//! Phase-shift decode speed at the skull scan's size: 6 frames (3 steps × [16, 1] periods) of
//! 1688×1352, the camera seeing the 1824-column projector through a mild affine map.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use criterion::{Criterion, criterion_group};

// The daemon's allocator (`rig-alloc`), so the figures are the decode as rigd runs it; the
// purge delay `rigd serve` sets is set in `main` below.
use rig_alloc as _;
use rig_fringe::{
    Axis, Codec, DecodeOptions, GrayF32, PatternDescription, PhaseShiftAxis, PhaseShiftPattern,
    ProjectorSize, decode,
};
use std::f64::consts::TAU;
use std::hint::black_box;

fn frames(width: u32, height: u32) -> (PatternDescription, Vec<GrayF32>) {
    let pattern = PatternDescription::new(
        ProjectorSize {
            width: 1824,
            height: 1140,
        },
        Codec::PhaseShift(PhaseShiftPattern::new(vec![PhaseShiftAxis {
            axis: Axis::Columns,
            steps: 3,
            periods_across: vec![16.0, 1.0],
        }])),
    );
    let mut out = Vec::new();
    for pitch in [114.0, 1824.0] {
        for k in 0..3 {
            out.push(GrayF32::from_fn(width, height, |x, y| {
                // Projector column seen by camera pixel (x, y), and a dim, uneven albedo.
                let column = 20.0 + 1.05 * f64::from(x) + 0.02 * f64::from(y);
                let albedo = 0.1 + 0.05 * (f64::from(y) / 97.0).sin();
                let v =
                    albedo * (0.5 + 0.5 * (TAU * column / pitch - TAU * f64::from(k) / 3.0).cos());
                image::Luma([v as f32])
            }));
        }
    }
    (pattern, out)
}

fn bench(c: &mut Criterion) {
    let (pattern, frames) = frames(1688, 1352);
    let options = DecodeOptions {
        min_modulation: 0.02,
        ..DecodeOptions::default()
    };
    c.bench_function("phase_shift_decode_3x2_1688x1352", |b| {
        b.iter(|| decode(black_box(&pattern), black_box(&frames), &options, &mut ()))
    });
}

criterion_group!(benches, bench);

fn main() {
    rig_alloc::keep_freed_memory_for(rig_alloc::CAPTURE_PURGE_DELAY);
    benches();
    Criterion::default().configure_from_args().final_summary();
}
