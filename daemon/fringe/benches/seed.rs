//! Seed decoder speed on a 1280×1024 pair: the whole decode (both unwrapping orders) and each
//! stage on its own (the decoder itself unwraps from the band seeds, stages 6 and 7; the
//! centre-seeded orders of stage 5 are kept for comparison). The frames are the seed slides
//! seen through an analytic camera mapping (a perspective-like stretch plus a face-sized bump,
//! albedo spots, 8-bit quantisation) so the bench needs no simulator.
//!
//! Before the criterion runs it prints a per-stage table of wall-clock and process CPU time
//! (all threads, `CLOCK_PROCESS_CPUTIME_ID`), medians over [`CPU_REPORT_RUNS`] decodes, on the
//! default rayon pool (both cores) and on a one-thread pool; the machine is shared, so read
//! the wall times beside the load average it prints. `SEED_STAGES_ONLY=1` prints only that
//! table (`SEED_STAGE_RUNS=N` decodes N times instead, 1 for a run under callgrind;
//! `SEED_STAGE_PAUSE_MS=T` pauses T ms between them, as the booth does between captures);
//! `RAYON_NUM_THREADS=1` makes the criterion runs one-threaded too.
//!
//! The figure is decode + triangulation; triangulation lives in `rig-recon`, which
//! depends on this crate, so it is not timed here: `seed_accuracy_table` (rig-tests) prints
//! the face's decode and triangulation medians side by side. Measured figures and what
//! changed them: docs/NOTES.md (top, seed decode).

use criterion::{Criterion, criterion_group};

// The daemon's allocator (`rig-alloc`) and the purge delay `rigd serve` sets (in `main`
// below), so the figures are the decode as the booth runs it: under glibc's malloc the same
// decode spends ~10 % more on one thread and ~20 % more on two cores faulting freed planes in
// again; with mimalloc's default 1 s purge delay, 2.5–4 % more wall time on two cores back
// to back and 25–30 % more with 1.5 s between decodes (docs/NOTES.md, sessions 12 and 15).
use rig_alloc as _;
use rig_fringe::seed::filter::{LowPass, Plane};
use rig_fringe::seed::{
    SeedTuning, decode_tuned, difference, frequency, gabor, marker, residues, unwrap,
};
use rig_fringe::slides::seed_intensity;
use rig_fringe::{
    Codec, DecodeOptions, GrayF32, PatternDescription, ProjectorSize, SeedPattern, UnwrapOrder,
};
use std::hint::black_box;
use std::time::{Duration, Instant};

const W: u32 = 1280;
const H: u32 = 1024;

fn frames() -> (PatternDescription, SeedPattern, Vec<GrayF32>) {
    let pattern = PatternDescription::default_seed(ProjectorSize {
        width: 1280,
        height: 1024,
    });
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!("default_seed is a seed pattern")
    };
    let (cx, cy) = (640.0, 512.0);
    let inside = |x: f64, y: f64| ((x - cx) / 330.0).powi(2) + ((y - cy) / 430.0).powi(2) < 1.0;
    let albedo = |x: f64, y: f64| {
        let spot = ((x - 500.0).powi(2) + (y - 400.0).powi(2)).sqrt() < 30.0;
        if spot { 0.3 } else { 0.6 }
    };
    let quantise = |v: f64| ((v.clamp(0.0, 1.0) * 255.0).round() / 255.0) as f32;
    let texture = GrayF32::from_fn(W, H, |x, y| {
        let (x, y) = (f64::from(x), f64::from(y));
        image::Luma([quantise(if inside(x, y) {
            0.12 * albedo(x, y)
        } else {
            0.0
        })])
    });
    let structure = GrayF32::from_fn(W, H, |x, y| {
        let (x, y) = (f64::from(x), f64::from(y));
        if !inside(x, y) {
            return image::Luma([0.0]);
        }
        let r2 = ((x - cx) / 330.0).powi(2) + ((y - cy) / 430.0).powi(2);
        // The marker band (projector column 480) crosses the ellipse near camera column 470.
        // (With an offset of 160 it lay on the ellipse's left silhouette and was masked there;
        // the decode then "found" it at the dark spot's albedo edge, cycles off: the albedo
        // normalisation of session 5 removed that false band.)
        let px = 0.95 * x + 40.0 * (1.0 - r2) + 1e-5 * (x - cx).powi(2);
        let py = 0.97 * y + 10.0;
        let a = albedo(x, y);
        image::Luma([quantise(0.12 * a + 0.8 * a * seed_intensity(&seed, px, py))])
    });
    (pattern, seed, vec![texture, structure])
}

/// FNV-1a over the bits of every output plane of a decode (projector columns, modulation,
/// mask, every intermediate by name) and its report's figures: equal digests mean the same
/// result bit for bit, which is what a speed change of the decoder must keep. Printed with the
/// stage table.
fn output_digest(decoded: &rig_fringe::Decoded) -> u64 {
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            hash = (hash ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    };
    let mut eat_image = |name: &str, image: &GrayF32| {
        eat(name.as_bytes());
        for v in image.as_raw() {
            eat(&v.to_bits().to_le_bytes());
        }
    };
    if let Some(px) = &decoded.projector_x {
        eat_image("projector_x", px);
    }
    eat_image("modulation", &decoded.modulation);
    eat_image("mask", &decoded.mask);
    for i in &decoded.intermediates {
        eat_image(i.name, &i.image);
    }
    let report = format!("{:?}", decoded.report);
    eat(report.as_bytes());
    hash
}

/// Decodes timed for the per-stage table.
const CPU_REPORT_RUNS: usize = 15;

/// CPU time of this process so far (user + system, all threads).
fn process_cpu_time() -> Duration {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ProcessCPUTime);
    Duration::new(t.tv_sec as u64, t.tv_nsec as u32)
}

/// Records wall and CPU time between consecutive stage ends.
struct StageClock {
    wall: Instant,
    cpu: Duration,
    stages: Vec<(&'static str, Duration, Duration)>,
}

impl StageClock {
    fn start() -> Self {
        Self {
            wall: Instant::now(),
            cpu: process_cpu_time(),
            stages: Vec::new(),
        }
    }
}

impl rig_fringe::StageObserver for StageClock {
    fn stage_done(&mut self, stage: &'static str) {
        let (wall, cpu) = (Instant::now(), process_cpu_time());
        self.stages
            .push((stage, wall - self.wall, cpu.saturating_sub(self.cpu)));
        (self.wall, self.cpu) = (wall, cpu);
    }
}

fn median_ms(mut v: Vec<Duration>) -> f64 {
    v.sort();
    v.get(v.len() / 2)
        .map_or(f64::NAN, |d| d.as_secs_f64() * 1e3)
}

/// Prints the per-stage wall / CPU table of the default decode.
fn stage_report(label: &str, pattern: &PatternDescription, seed: &SeedPattern, frames: &[GrayF32]) {
    let tuning = SeedTuning::default();
    let options = DecodeOptions::default();
    let mut runs: Vec<Vec<(&'static str, Duration, Duration)>> = Vec::new();
    let mut digests = Vec::new();
    // SEED_STAGE_RUNS overrides the count (1 for a run under callgrind).
    let runs_wanted = std::env::var("SEED_STAGE_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(CPU_REPORT_RUNS);
    // SEED_STAGE_PAUSE_MS pauses between the decodes, untimed: the booth decodes one capture
    // every few seconds, not back to back, and the allocator may give freed memory back to
    // the kernel in between (rig-alloc).
    let pause = std::env::var("SEED_STAGE_PAUSE_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .map(Duration::from_millis);
    for run in 0..runs_wanted {
        if let Some(pause) = pause.filter(|_| run > 0) {
            std::thread::sleep(pause);
        }
        let mut clock = StageClock::start();
        match decode_tuned(pattern, seed, frames, &options, &tuning, &mut clock) {
            Ok(decoded) => digests.push(output_digest(&decoded)),
            // Timing a decode that fails would report the cost of giving up.
            Err(e) => panic!("the synthetic bench pair no longer decodes: {e}"),
        }
        let total = clock
            .stages
            .iter()
            .fold((Duration::ZERO, Duration::ZERO), |(w, c), s| {
                (w + s.1, c + s.2)
            });
        clock.stages.push(("total", total.0, total.1));
        runs.push(clock.stages);
    }
    let load = std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_else(|e| format!("unknown (/proc/loadavg: {e})"));
    // The purge delay in effect: `main` sets rigd serve's, unless MIMALLOC_PURGE_DELAY
    // overrides it (how the sessions compared the two).
    println!(
        "seed decode stages, {label}, median of {runs_wanted} (load average {}; freed memory \
         kept {} ms)",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" "),
        rig_alloc::purge_delay_ms()
    );
    digests.dedup();
    let digests: Vec<String> = digests.iter().map(|d| format!("{d:016x}")).collect();
    println!("output digest {}", digests.join(" "));
    println!("| stage | wall ms | CPU ms |");
    let Some(first) = runs.first() else { return };
    for (k, (name, _, _)) in first.iter().enumerate() {
        let wall = median_ms(runs.iter().filter_map(|r| r.get(k).map(|s| s.1)).collect());
        let cpu = median_ms(runs.iter().filter_map(|r| r.get(k).map(|s| s.2)).collect());
        println!("| {name} | {wall:.1} | {cpu:.1} |");
    }
}

fn bench(c: &mut Criterion) {
    let (pattern, seed, frames) = frames();
    let tuning = SeedTuning::default();
    if let Err(e) = decode_tuned(
        &pattern,
        &seed,
        &frames,
        &DecodeOptions::default(),
        &tuning,
        &mut (),
    ) {
        panic!("the synthetic bench pair no longer decodes: {e}");
    }
    for (name, order) in [
        (
            "seed decode 1280x1024 (quality-guided)",
            UnwrapOrder::QualityGuided,
        ),
        (
            "seed decode 1280x1024 (centre flood)",
            UnwrapOrder::CentreFlood,
        ),
    ] {
        let options = DecodeOptions {
            unwrap_order: order,
            ..DecodeOptions::default()
        };
        c.bench_function(name, |b| {
            b.iter(|| {
                decode_tuned(
                    &pattern,
                    &seed,
                    black_box(&frames),
                    &options,
                    &tuning,
                    &mut (),
                )
            })
        });
    }

    // Stage by stage, on the same data.
    let texture = Plane::from_gray(&frames[0]);
    let structure = Plane::from_gray(&frames[1]);
    let mut g = c.benchmark_group("seed stages");
    g.sample_size(20);
    g.bench_function("1 difference", |b| {
        b.iter(|| difference::difference_image(black_box(&texture), &structure))
    });
    let diff = difference::difference_image(&texture, &structure);
    g.bench_function("2 frequency (row FFT)", |b| {
        b.iter(|| frequency::fringe_period_from_row_spectrum(black_box(&diff)))
    });
    let period = frequency::fringe_period_from_row_spectrum(&diff).unwrap_or(20.0);
    let envelope = LowPass::gaussian(tuning.sigma_x_periods * period, tuning.sigma_y_px);
    let fit_window = LowPass::gaussian(tuning.fit_sigma_x_periods * period, tuning.sigma_y_px);
    let min_modulation = DecodeOptions::default().min_modulation;
    g.bench_function(
        "3a Gabor pass (near the lit blocks, as the decoder runs it)",
        |b| {
            b.iter(|| {
                let lit = difference::lit_spans(black_box(&diff), min_modulation);
                gabor::gabor_wrapped_phase_near(&diff, period, envelope, &lit)
            })
        },
    );
    let gab = gabor::gabor_wrapped_phase_near(
        &diff,
        period,
        envelope,
        &difference::lit_spans(&diff, min_modulation),
    );
    let signal: Vec<bool> = gab
        .modulation
        .data
        .iter()
        .map(|&m| m >= min_modulation)
        .collect();
    let reference = difference::albedo_reference(
        &texture,
        &diff,
        &signal,
        seed.texture_slide,
        Some(LowPass::gaussian(
            tuning.albedo_reference_sigma_px,
            tuning.albedo_reference_sigma_px,
        )),
    );
    let normalised = difference::normalise_by_albedo(&diff, reference.as_ref());
    g.bench_function("3b local fit (one iteration)", |b| {
        b.iter(|| {
            gabor::refine_phase_by_local_fit(
                black_box(&normalised),
                &signal,
                &gab.phase,
                fit_window,
                1,
            )
        })
    });
    let fit = gabor::refine_phase_by_local_fit(
        &normalised,
        &signal,
        &gab.phase,
        fit_window,
        tuning.fit_iterations,
    );
    let valid: Vec<bool> = fit.phase.data.iter().map(|p| p.is_finite()).collect();
    g.bench_function("4 residues + branch cuts", |b| {
        b.iter(|| {
            let r = residues::find_residues(black_box(&fit.phase), &valid);
            residues::branch_cuts(&r, &valid, W as usize, H as usize)
        })
    });
    let cuts = residues::branch_cuts(
        &residues::find_residues(&fit.phase, &valid),
        &valid,
        W as usize,
        H as usize,
    );
    g.bench_function("5 unwrap centre flood", |b| {
        b.iter(|| unwrap::unwrap_centre_flood(black_box(&fit.phase), &valid, &cuts.cut))
    });
    g.bench_function("5 unwrap quality-guided", |b| {
        b.iter(|| {
            unwrap::unwrap_quality_guided(black_box(&fit.phase), &gab.modulation, &valid, &cuts.cut)
        })
    });
    let residual = Plane {
        data: (0..normalised.data.len())
            .map(|i| normalised.data[i] - fit.amplitude.data[i] * fit.phase.data[i].cos())
            .collect(),
        ..normalised.clone()
    };
    g.bench_function("6 marker energy", |b| {
        b.iter(|| {
            marker::marker_energy(
                black_box(&residual),
                &valid,
                &fit.amplitude,
                2.0 * period,
                false,
            )
        })
    });
    let energy = marker::marker_energy(&residual, &valid, &fit.amplitude, 2.0 * period, false);
    let centre_phase = std::f64::consts::TAU * seed.marker.center_column / seed.period_px;
    g.bench_function("6 band seeds", |b| {
        b.iter(|| {
            marker::band_seeds(
                black_box(&fit.phase),
                &valid,
                &energy.relative_amplitude,
                centre_phase,
                2.0 * period,
            )
        })
    });
    let band = marker::band_seeds(
        &fit.phase,
        &valid,
        &energy.relative_amplitude,
        centre_phase,
        2.0 * period,
    );
    g.bench_function("7 unwrap from the band seeds (quality-guided)", |b| {
        b.iter(|| {
            unwrap::unwrap_from_seeds(
                black_box(&fit.phase),
                &valid,
                &cuts.cut,
                &band.seeds,
                Some(&gab.modulation),
            )
        })
    });
    g.finish();
}

criterion_group!(benches, bench);

fn main() {
    rig_alloc::keep_freed_memory_for(rig_alloc::CAPTURE_PURGE_DELAY);
    let (pattern, seed, frames) = frames();
    stage_report("default pool", &pattern, &seed, &frames);
    match rayon::ThreadPoolBuilder::new().num_threads(1).build() {
        Ok(pool) => pool.install(|| stage_report("one thread", &pattern, &seed, &frames)),
        Err(e) => println!("no one-thread pool: {e}"),
    }
    if std::env::var_os("SEED_STAGES_ONLY").is_none() {
        benches();
        Criterion::default().configure_from_args().final_summary();
    }
}
