//! The radiometric response applied by the codecs, on the simulated booth with exact ground
//! truth: a grey ramp is captured and fitted (`rig_calibrate::measure_response`), then
//! phase-shift and seed captures of a checker-albedo plane (albedo 0.35 / 0.75, so pixels
//! differ from the ramp's mean lit pixel) are reconstructed with and without the correction:
//! - camera gamma 2.2 (sensor-side response): the frames are linearised
//!   ([`rig_recon::FrameLineariser`]);
//! - projector gamma 2.2 with a 3 % black level (a non-power-law, projector-side response):
//!   the slides are pre-distorted (`rig_fringe::slides::predistort_slides`).
//!
//! Depth error (mm) and projector-column error (projector px) are measured over
//! `both_see_interior(2)` against the simulator's exact answer.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rig_calibrate::{ResponseOptions, measure_response};
use rig_calibration::ResponseCurve;
use rig_fringe::slides::predistort_slides;
use rig_fringe::{GrayF32, PatternDescription, slides};
use rig_recon::{ReconOptions, Reconstructor};
use rig_sim::{Albedo, CameraSettings, GeometryBuffer, ProjectorSettings, Scene, SimRig};

const PHASE_SHIFT: &str = include_str!("../../../examples/phase-shift-1280x1024.pattern.json");

/// A 3-step variant (as the real SLStudio scan uses): three steps alias the second harmonic a
/// gamma creates onto the phase, four do not.
const PHASE_SHIFT_3: &str = r#"{"format": "rigd-pattern", "version": 1,
    "projector": {"width": 1280, "height": 1024},
    "codec": {"name": "phase-shift", "quantization": "8-bit",
              "axes": [{"axis": "columns", "steps": 3, "periods_across": [100.0, 10.0, 1.0]}]}}"#;
const SEED: &str = include_str!("../../../examples/seed-1280x1024.pattern.json");

/// A fronto-parallel plane 600 mm away with a 50 mm checker of albedo 0.35 / 0.75.
fn checker_plane() -> Scene {
    let mut plane = Scene::default_plane();
    if let Scene::Plane { albedo, .. } = &mut plane {
        *albedo = Albedo::Checker {
            square_mm: 50.0,
            dark: 0.35,
            light: 0.75,
        };
    }
    plane
}

/// How the simulated rig departs from linear.
#[derive(Debug, Clone, Copy)]
struct Rig {
    camera: CameraSettings,
    projector: ProjectorSettings,
}

/// The ramp a user captures with `rigd calibrate response` (17 levels), fitted.
fn measured_response(geometry: &GeometryBuffer, rig: Rig) -> ResponseCurve {
    let levels: Vec<f64> = (0..=16).map(|i| f64::from(i) / 16.0).collect();
    let frames: Vec<GrayF32> = levels
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            let slide = GrayF32::from_pixel(1280, 1024, image::Luma([l as f32]));
            geometry
                .capture_with(&slide, 500 + i as u64, &rig.camera, &rig.projector)
                .unwrap()
                .normalized
        })
        .collect();
    measure_response(&frames, &levels, &ResponseOptions::default())
        .unwrap()
        .curve
}

/// How the response is undone.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Correction {
    None,
    LineariseFrames,
    PredistortSlides,
}

/// RMS depth error (mm), RMS projector-column error (px) and coverage over
/// `both_see_interior(2)`.
#[derive(Debug, Clone, Copy)]
struct Errors {
    rms_mm: f64,
    rms_px: f64,
    coverage: f64,
}

fn measure(
    geometry: &GeometryBuffer,
    sim: &SimRig,
    rig: Rig,
    pattern: &PatternDescription,
    curve: &ResponseCurve,
    correction: Correction,
) -> Result<Errors, String> {
    let mut shown = slides(pattern);
    if correction == Correction::PredistortSlides {
        predistort_slides(&mut shown, |v| curve.predistort(v));
    }
    let frames: Vec<GrayF32> = shown
        .iter()
        .enumerate()
        .map(|(i, s)| {
            geometry
                .capture_with(&s.image, 11 + i as u64, &rig.camera, &rig.projector)
                .unwrap()
                .normalized
        })
        .collect();
    let options = ReconOptions {
        linearise_with: (correction == Correction::LineariseFrames).then(|| curve.clone()),
        ..ReconOptions::default()
    };
    let reconstructor = Reconstructor::new(&sim.calibration, options).unwrap();
    let rec = reconstructor
        .reconstruct(pattern, &frames, &mut ())
        .map_err(|e| {
            format!(
                "{e}: {}",
                std::error::Error::source(&e).map_or(String::new(), |s| s.to_string())
            )
        })?;
    let gt = geometry.ground_truth();
    let mask = gt.both_see_interior(2);
    let px = rec.decoded.projector_x.as_ref().unwrap().as_raw();
    let (mut sum_mm, mut sum_px, mut n, mut pixels) = (0.0, 0.0, 0usize, 0usize);
    for (i, &inside) in mask.iter().enumerate() {
        if !inside {
            continue;
        }
        pixels += 1;
        if rec.measured(i) {
            let dz = f64::from(rec.depth_mm.as_raw()[i]) - gt.depth_mm[i];
            let dpx = f64::from(px[i]) - gt.projector_x[i];
            sum_mm += dz * dz;
            sum_px += dpx * dpx;
            n += 1;
        }
    }
    Ok(Errors {
        rms_mm: (sum_mm / n.max(1) as f64).sqrt(),
        rms_px: (sum_px / n.max(1) as f64).sqrt(),
        coverage: n as f64 / pixels.max(1) as f64,
    })
}

struct Case {
    label: &'static str,
    rig: Rig,
    correction: Correction,
}

/// The linear rig and the two non-linear ones, read noise `noise_dn`.
fn cases(noise_dn: f64) -> [Case; 3] {
    let camera = CameraSettings {
        noise_dn,
        ..CameraSettings::default()
    };
    [
        Case {
            label: "linear",
            rig: Rig {
                camera,
                projector: ProjectorSettings::default(),
            },
            correction: Correction::None,
        },
        Case {
            label: "camera gamma 2.2",
            rig: Rig {
                camera: CameraSettings {
                    response_gamma: 2.2,
                    ..camera
                },
                projector: ProjectorSettings::default(),
            },
            correction: Correction::LineariseFrames,
        },
        Case {
            label: "projector gamma 2.2, black 3 %",
            rig: Rig {
                camera,
                projector: ProjectorSettings {
                    gamma: 2.2,
                    black_level: 0.03,
                    ..ProjectorSettings::default()
                },
            },
            correction: Correction::PredistortSlides,
        },
    ]
}

/// Uncorrected and corrected errors of one case.
struct Outcome {
    raw: Result<Errors, String>,
    fixed: Result<Errors, String>,
}

fn run_case(
    geometry: &GeometryBuffer,
    sim: &SimRig,
    pattern: &PatternDescription,
    case: &Case,
) -> Outcome {
    let curve = measured_response(geometry, case.rig);
    Outcome {
        raw: measure(geometry, sim, case.rig, pattern, &curve, Correction::None),
        fixed: measure(geometry, sim, case.rig, pattern, &curve, case.correction),
    }
}

fn cell(e: &Result<Errors, String>) -> String {
    match e {
        Ok(e) => format!(
            "{:.4} mm, {:.4} px, {:.1} %",
            e.rms_mm,
            e.rms_px,
            100.0 * e.coverage
        ),
        Err(e) => format!("failed: {e}"),
    }
}

fn print_row(codec: &str, scene: &str, noise_dn: f64, case: &Case, o: &Outcome) {
    println!(
        "| {codec} | {scene} | {noise_dn} | {} | {:?} | {} | {} |",
        case.label,
        case.correction,
        cell(&o.raw),
        cell(&o.fixed)
    );
}

const HEADER: &str = "| codec | scene | σ DN | rig | correction | uncorrected RMS (depth, column, coverage) | corrected |\n|---|---|---|---|---|---|---|";

/// Noise-free, so the response's systematic error is not hidden by noise: 3-step phase
/// shift on the checker plane and the seed codec on a uniform plane (the seed decoder's own
/// bias at albedo edges would dominate a checker). The correction must bring the RMS depth
/// error within 0.01 mm of the linear rig's. For the phase-shift codec the uncorrected error
/// must also be clearly worse (so the test fails if the correction does nothing); the seed
/// codec's Gabor filter passes almost none of the harmonics a gamma creates (the second
/// harmonic lies at half the fringe period), so there the test only checks the correction
/// does no harm.
#[test]
fn response_correction_removes_the_response_error_for_both_codecs() {
    let sim = SimRig::default_booth();
    let checker = sim.trace(&checker_plane()).unwrap();
    let uniform = sim.trace(&Scene::default_plane()).unwrap();
    let runs = [
        (
            "phase-shift 3-step",
            "checker plane",
            &checker,
            PatternDescription::from_json(PHASE_SHIFT_3).unwrap(),
            true,
        ),
        (
            "seed",
            "uniform plane",
            &uniform,
            PatternDescription::from_json(SEED).unwrap(),
            false,
        ),
    ];
    println!("{HEADER}");
    for (codec, scene, geometry, pattern, response_matters) in &runs {
        let [linear, camera, projector] = cases(0.0);
        let floor = measure(
            geometry,
            &sim,
            linear.rig,
            pattern,
            &ResponseCurve::identity(),
            Correction::None,
        )
        .unwrap();
        println!(
            "| {codec} | {scene} | 0 | linear | none | {} | |",
            cell(&Ok(floor))
        );
        for case in [camera, projector] {
            let o = run_case(geometry, &sim, pattern, &case);
            print_row(codec, scene, 0.0, &case, &o);
            let fixed = o.fixed.unwrap();
            assert!(
                fixed.rms_mm <= floor.rms_mm + 0.01,
                "{codec}, {}: corrected RMS {:.4} mm vs linear rig {:.4} mm (want ≤ +0.01 mm)",
                case.label,
                fixed.rms_mm,
                floor.rms_mm
            );
            assert!(
                fixed.coverage >= floor.coverage - 0.005,
                "{codec}, {}: coverage {:.3} vs {:.3}",
                case.label,
                fixed.coverage,
                floor.coverage
            );
            if let (true, Ok(raw)) = (response_matters, o.raw) {
                assert!(
                    raw.rms_mm >= fixed.rms_mm + 0.02,
                    "{codec}, {}: uncorrected RMS {:.4} mm is not clearly worse than corrected {:.4} mm",
                    case.label,
                    raw.rms_mm,
                    fixed.rms_mm
                );
            }
        }
    }
}

/// The full table for the note (σ 0 and 2 DN, both phase-shift patterns, seed):
/// `cargo test -p rig-recon --test response_correction -- --ignored --nocapture`.
#[test]
#[ignore = "prints the figures for docs/NOTES.md (about a minute)"]
fn response_correction_table() {
    let sim = SimRig::default_booth();
    let checker = sim.trace(&checker_plane()).unwrap();
    let uniform = sim.trace(&Scene::default_plane()).unwrap();
    let runs = [
        (
            "phase-shift 4-step",
            "checker plane",
            &checker,
            PatternDescription::from_json(PHASE_SHIFT).unwrap(),
        ),
        (
            "phase-shift 3-step",
            "checker plane",
            &checker,
            PatternDescription::from_json(PHASE_SHIFT_3).unwrap(),
        ),
        (
            "seed",
            "uniform plane",
            &uniform,
            PatternDescription::from_json(SEED).unwrap(),
        ),
        (
            "seed",
            "checker plane",
            &checker,
            PatternDescription::from_json(SEED).unwrap(),
        ),
    ];
    println!("{HEADER}");
    for noise_dn in [0.0, 2.0] {
        for (codec, scene, geometry, pattern) in &runs {
            for case in cases(noise_dn) {
                let o = run_case(geometry, &sim, pattern, &case);
                print_row(codec, scene, noise_dn, &case, &o);
            }
        }
    }
}
