//! Figures: wall and CPU time (all threads) of each reconstruction stage as the daemon runs
//! them (phase-shift booth pattern, simulated face at 1280×1024, column table), plus the
//! GLB encoding, then the depth map again the daemon's way (the early levels, decoded while
//! the later frames are grabbed, then the rest), median over `RECON_STAGE_RUNS` (default 9)
//! runs. Prints, asserts nothing about time:
//! `cargo test --release -p rig-recon --test stage_times -- --ignored --nocapture`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed setup is a failed run

use rig_fringe::{GrayF32, PatternDescription, StageObserver, slides};
use rig_recon::{ReconOptions, Reconstruction, Reconstructor};
use rig_sim::{Scene, SimRig};
use std::time::Instant;

const PHASE_SHIFT: &str = include_str!("../../../examples/phase-shift-1280x1024.pattern.json");

/// CPU nanoseconds this process's threads have run so far (`/proc/self/task/*/schedstat`,
/// nanosecond resolution; threads that already exited are not counted, so the rayon pool
/// must outlive the measurement, which it does).
fn cpu_ns() -> u64 {
    std::fs::read_dir("/proc/self/task")
        .unwrap()
        .map(|task| {
            let text = std::fs::read_to_string(task.unwrap().path().join("schedstat")).unwrap();
            text.split_whitespace()
                .next()
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap()
        })
        .sum()
}

/// Records (stage, wall ms, CPU ms) at every `stage_done`.
struct Stages {
    last: (Instant, u64),
    done: Vec<(&'static str, f64, f64)>,
}

impl Stages {
    fn new() -> Self {
        Self {
            last: (Instant::now(), cpu_ns()),
            done: Vec::new(),
        }
    }
}

impl StageObserver for Stages {
    fn stage_done(&mut self, stage: &'static str) {
        let now = (Instant::now(), cpu_ns());
        self.done.push((
            stage,
            now.0.duration_since(self.last.0).as_secs_f64() * 1e3,
            (now.1 - self.last.1) as f64 / 1e6,
        ));
        self.last = (Instant::now(), cpu_ns());
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
#[ignore = "speed figures: prints, asserts nothing about time"]
fn reconstruction_stage_times() {
    let runs: usize = std::env::var("RECON_STAGE_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(9);
    let rig = SimRig::default_booth();
    let face = rig.trace(&Scene::default_face().unwrap()).unwrap();
    let pattern = PatternDescription::from_json(PHASE_SHIFT).unwrap();
    let frames: Vec<GrayF32> = slides(&pattern)
        .iter()
        .enumerate()
        .map(|(i, s)| face.capture(&s.image, 7 + i as u64).normalized)
        .collect();
    let reconstructor = Reconstructor::new(
        &rig.calibration,
        ReconOptions {
            column_table: true,
            ..ReconOptions::default()
        },
    )
    .unwrap();
    let mut all: Vec<Vec<(&'static str, f64, f64)>> = Vec::new();
    for _ in 0..runs + 1 {
        let mut stages = Stages::new();
        let depth = reconstructor
            .depth_map(&pattern, &frames, &mut stages)
            .unwrap();
        let mesh = reconstructor.mesh(&depth, &mut stages).unwrap();
        let rec = Reconstruction::assemble(depth, mesh);
        let texture = rig_recon::export::texture_png(&rec.decoded.texture).unwrap();
        stages.stage_done("texture_png");
        let pieces = rig_recon::export::gltf::glb_pieces(&rec.mesh, &texture).unwrap();
        stages.stage_done("glb pieces");
        // What the daemon then hashes and writes (SHA-256 here, on one thread).
        let mut hasher = <sha2::Sha256 as sha2::Digest>::new();
        for piece in pieces.pieces() {
            sha2::Digest::update(&mut hasher, piece);
        }
        std::hint::black_box(sha2::Digest::finalize(hasher));
        stages.stage_done("glb sha256");
        // The daemon's way: every level but the last decoded while the later frames are
        // grabbed, then the depth map from the rest (the same, bit for bit).
        let early_decoder = reconstructor.early_decoder(&pattern);
        let early: Vec<_> = early_decoder
            .groups()
            .into_iter()
            .map(|g| early_decoder.decode(g.clone(), &frames[g]).unwrap())
            .collect();
        stages.stage_done("early levels (grabs)");
        let with_early = reconstructor
            .depth_map_with_early(&pattern, &frames, early, &mut stages)
            .unwrap();
        let bits = |img: &GrayF32| img.as_raw().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&with_early.depth_mm), bits(&rec.depth_mm));
        all.push(stages.done);
    }
    all.remove(0); // warm-up
    println!(
        "reconstruction stages, phase-shift 1280x1024 face, {runs} runs, {} threads, load average {}",
        rayon::current_num_threads(),
        std::fs::read_to_string("/proc/loadavg").unwrap().trim()
    );
    println!("  {:<20} {:>10} {:>10}", "stage", "wall ms", "CPU ms");
    let (mut wall_sum, mut cpu_sum) = (0.0, 0.0);
    for (i, (stage, _, _)) in all[0].iter().enumerate() {
        let wall = median(all.iter().map(|r| r[i].1).collect());
        let cpu = median(all.iter().map(|r| r[i].2).collect());
        wall_sum += wall;
        cpu_sum += cpu;
        println!("  {stage:<20} {wall:>10.1} {cpu:>10.1}");
    }
    println!(
        "  {:<20} {wall_sum:>10.1} {cpu_sum:>10.1}",
        "sum of medians"
    );
}
