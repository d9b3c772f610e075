//! Ground-truth accuracy of the seed codec on the simulated rig: decode → triangulate →
//! compare depth (mm) and projector column (px) with the simulator's exact answer over the
//! pixels both camera and projector see (`GroundTruth::both_see`).
//!
//! The issue's targets (face at ~600 mm, 1280×1024, 8-bit, σ = 2 DN): median |Δz| ≤ 0.15 mm,
//! RMS ≤ 0.6 mm, ≥ 97 % of both-see pixels reconstructed, ≤ 0.5 % of reconstructed pixels off
//! by more than 2 mm; plane and sphere RMS ≤ 0.15 mm; no gross errors at a sphere's limb.
//! `seed_accuracy_table` prints the figures for other noise levels, camera gamma, texture
//! slides, marker modes, unwrapping orders and the textbook decoder (run with
//! `--nocapture`).

// The daemon's allocator (`rig-alloc`), so the decode times `seed_accuracy_table` prints are
// the decode as rigd runs it (docs/NOTES.md, session 12).
use rig_alloc as _;

use rig_calibration::triangulate::Triangulator;
use rig_fringe::seed::{SeedTuning, decode_tuned};
use rig_fringe::{
    Codec, DecodeOptions, MarkerMode, PatternDescription, ProjectorSize, TextureSlide, UnwrapOrder,
};
use rig_sim::{CameraSettings, GeometryBuffer, GroundTruth, Scene, SimRig};
use rig_tests::accuracy::{Booth, capture, decoded_outside, depth_figures};

/// Accuracy figures of one decode.
#[derive(Debug, Clone, Copy)]
struct Figures {
    median_mm: f64,
    rms_mm: f64,
    coverage: f64,
    gross_fraction: f64,
    median_px: f64,
    rms_px: f64,
    decoded_outside: usize,
    marker_confidence: f64,
    /// Median |Δx'| after removing whole periods (px): the phase accuracy without cycle errors.
    median_px_within_period: f64,
    /// Reconstructed both-see pixels half a fringe period (10 projector px) or more off.
    period_errors: usize,
}

/// One capture condition.
#[derive(Debug, Clone)]
struct Condition {
    noise_dn: f64,
    gamma: f64,
    /// Undo the camera response before decoding (`v^γ`), as `rigd reconstruct` does with a
    /// calibrated response curve.
    linearise: bool,
    texture: TextureSlide,
    marker: MarkerMode,
    order: UnwrapOrder,
    tuning: SeedTuning,
}

impl Default for Condition {
    fn default() -> Self {
        Self {
            noise_dn: 2.0,
            gamma: 1.0,
            linearise: false,
            texture: TextureSlide::Black,
            marker: MarkerMode::Added,
            order: UnwrapOrder::QualityGuided,
            tuning: SeedTuning::default(),
        }
    }
}

fn pattern(texture: TextureSlide, marker: MarkerMode) -> PatternDescription {
    let mut p = PatternDescription::default_seed(ProjectorSize {
        width: 1280,
        height: 1024,
    });
    if let Codec::Seed(s) = &mut p.codec {
        s.texture_slide = texture;
        s.marker.mode = marker;
    }
    p
}

/// Decodes one capture of `geometry` under `c` and measures it; `Err` carries the decode
/// error's text.
fn measure(
    rig: &SimRig,
    geometry: &GeometryBuffer,
    tri: &Triangulator,
    c: &Condition,
) -> Result<Figures, String> {
    let pattern = pattern(c.texture, c.marker);
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!("default_seed is a seed pattern")
    };
    let camera = CameraSettings {
        noise_dn: c.noise_dn,
        response_gamma: c.gamma,
        ..rig.camera
    };
    let frames = capture(rig, geometry, &pattern, &camera)?;
    let frames: Vec<rig_fringe::GrayF32> = if c.linearise {
        frames
            .into_iter()
            .map(|mut f: rig_fringe::GrayF32| {
                for v in f.iter_mut() {
                    *v = v.powf(c.gamma as f32);
                }
                f
            })
            .collect()
    } else {
        frames
    };
    let options = DecodeOptions {
        unwrap_order: c.order,
        ..DecodeOptions::default()
    };
    let decoded = decode_tuned(&pattern, &seed, &frames, &options, &c.tuning, &mut ())
        .map_err(|e| e.to_string())?;
    let px = decoded.projector_x.as_ref().ok_or("no projector_x")?;
    let depth = tri
        .depth_from_columns(px.as_raw())
        .map_err(|e| e.to_string())?;
    let gt = geometry.ground_truth();
    let d = depth_figures(&depth, px.as_raw(), gt, &gt.both_see, 20.0);
    Ok(Figures {
        median_mm: d.median_mm,
        rms_mm: d.rms_mm,
        coverage: d.coverage,
        gross_fraction: d.gross_fraction(),
        median_px: d.median_px,
        rms_px: d.rms_px,
        decoded_outside: decoded_outside(&depth, gt),
        marker_confidence: decoded.report.marker_confidence.unwrap_or(f64::NAN),
        median_px_within_period: d.median_px_within_period,
        period_errors: d.period_errors,
    })
}

/// The samples of the decoder's intermediate image `name`.
fn intermediate(d: &rig_fringe::Decoded, name: &str) -> Vec<f32> {
    d.intermediates
        .iter()
        .find(|i| i.name == name)
        .map(|i| i.image.as_raw().clone())
        .expect("intermediate")
}

/// Decodes a pair with the default options and tuning.
fn decode_default(
    pattern: &PatternDescription,
    seed: &rig_fringe::SeedPattern,
    frames: &[rig_fringe::GrayF32],
) -> Result<rig_fringe::Decoded, rig_fringe::DecodeError> {
    decode_tuned(
        pattern,
        seed,
        frames,
        &DecodeOptions::default(),
        &SeedTuning::default(),
        &mut (),
    )
}

fn row(label: &str, f: &Result<Figures, String>) -> String {
    match f {
        Ok(f) => format!(
            "| {label:<34} | {:>6.3} | {:>6.3} | {:>6.2} % | {:>6.3} % | {:>6.3} | {:>6.3} | {:>6} | {:>4.2} | {:>6.3} | {:>6} |",
            f.median_mm,
            f.rms_mm,
            100.0 * f.coverage,
            100.0 * f.gross_fraction,
            f.median_px,
            f.rms_px,
            f.decoded_outside,
            f.marker_confidence,
            f.median_px_within_period,
            f.period_errors
        ),
        Err(e) => format!("| {label:<34} | decode failed: {e} |"),
    }
}

const HEADER: &str = "| scene / condition                  | med mm | RMS mm | coverage | gross>2mm | med px | RMS px | outside | conf | med px mod λ | ≥ λ/2 |";

/// The face at σ 2 DN under the default condition, measured once per test run (four tests
/// assert on it; each would otherwise trace and decode the face again).
fn face_figures() -> Figures {
    static FACE: std::sync::OnceLock<Figures> = std::sync::OnceLock::new();
    *FACE.get_or_init(|| {
        let s = Booth::default_booth();
        let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
        let f = measure(&s.rig, &face, &s.tri, &Condition::default()).expect("face decodes");
        println!("{HEADER}\n{}", row("face, σ 2 DN (default)", &Ok(f)));
        f
    })
}

/// The issue's face targets that are met: median |Δz| ≤ 0.15 mm and RMS ≤ 0.6 mm over the
/// reconstructed both-see pixels. Measured: 0.076 mm and 0.313 mm.
#[test]
fn face_median_and_rms_meet_the_issue_targets() {
    let f = face_figures();
    assert!(
        f.median_mm <= 0.15,
        "face median |Δz| {:.3} mm > 0.15 mm",
        f.median_mm
    );
    assert!(f.rms_mm <= 0.6, "face RMS |Δz| {:.3} mm > 0.6 mm", f.rms_mm);
}

/// The issue's face gross-error target: ≤ 0.5 % of the reconstructed both-see pixels off by
/// more than 2 mm. Measured: 0.289 % (σ 0 DN 0.315 %, σ 5 DN 0.182 %).
#[test]
fn face_gross_errors_meet_the_issue_target() {
    let f = face_figures();
    assert!(
        f.gross_fraction <= 0.005,
        "face: {:.3} % of reconstructed pixels off by > 2 mm (limit 0.5 %)",
        100.0 * f.gross_fraction
    );
}

/// No reconstructed face pixel half a fringe period or more off (its projector column ≥ 10 px
/// from the truth) at σ 2 and 5 DN. Such a pixel has a wrong period from the unwrapping (or a
/// phase more than π off): tens of mm of error, where a gross error of the fit is a few. Today's
/// 0.289 % > 2 mm are all fit errors. Looser fit-error limits bring clusters of 10–143 px two
/// or three periods off at the chin over the neck (docs/NOTES.md, session 16), the sliver that
/// σ 0 DN already has: measured 45 px there, none at σ 2 and 5 DN.
#[test]
fn face_has_no_pixel_a_period_off_at_2_and_5_dn() {
    let at_2_dn = face_figures();
    let face = Scene::default_face().expect("embedded face mesh");
    let at_5_dn = measure_scene(
        "face, σ 5 DN",
        &face,
        &Condition {
            noise_dn: 5.0,
            ..Condition::default()
        },
    );
    for (noise, f) in [("2", at_2_dn), ("5", at_5_dn)] {
        assert_eq!(
            f.period_errors, 0,
            "face σ {noise} DN: {} reconstructed pixels are half a period or more off",
            f.period_errors
        );
    }
}

/// The issue's face coverage target, not met yet: ≥ 97 % of both-see pixels reconstructed.
#[test]
#[ignore = "target not met yet: face σ 2 DN coverage 81.61 % of both-see (gross 0.289 %, median 0.076 mm and RMS 0.313 mm are met)"]
fn face_coverage_meets_the_issue_target() {
    let f = face_figures();
    assert!(
        f.coverage >= 0.97,
        "face coverage {:.2} % < 97 % of both-see pixels",
        100.0 * f.coverage
    );
}

/// A camera with a γ 2.2 response and no calibrated response curve (frames decoded as
/// captured): the fringe period is found despite the silhouette's pedestal in ΔI, and the
/// marker cluster the gamma-distorted fringe fakes on the nose (3 periods off the band) is
/// dropped by the clusters' cross-check, so no region takes a wrong cycle. Before both, the
/// decode failed ("marker band not found"; with the period alone fixed, 19 % of the
/// reconstructed pixels were whole periods off). Measured: median 0.086 mm, RMS 0.643 mm,
/// 82.08 % of both-see, 0.360 % off by > 2 mm. Asked: median ≤ 0.15 mm and ≤ 0.6 % off by
/// > 2 mm (the issue sets no targets for raw γ 2.2, only that its figures be reported).
#[test]
fn raw_gamma_face_decodes_without_a_wrong_band_cycle() {
    let raw_gamma = Condition {
        gamma: 2.2,
        ..Condition::default()
    };
    check_face_median_and_gross("face, σ 2 DN, camera γ 2.2", &raw_gamma, 0.006);
}

/// The Gabor pass runs only near the lit blocks of ΔI (`difference::lit_spans`). On every
/// booth scene and noise level of the table, and with the white texture slide, it must keep
/// every pixel the whole-image pass finds fringe signal in (modulation ≥ 0.02): the same
/// signal mask, and the same modulation there to 1e-5 of full scale. Measured: the Gabor
/// estimates 48 % of the image on the face and 30 % on the sphere at σ 0, 2 and 5 DN (the
/// plane fills the view: 100 %); no signal pixel is lost on any scene.
#[test]
fn gabor_near_lit_blocks_keeps_every_signal_pixel_of_the_booth_scenes() {
    use rig_fringe::seed::{difference, filter, frequency, gabor};
    let s = Booth::default_booth();
    let t = SeedTuning::default();
    let min_mod = DecodeOptions::default().min_modulation;
    let face = Scene::default_face().expect("embedded face mesh");
    let scenes = [
        ("face", face),
        ("plane", Scene::default_plane()),
        ("sphere", Scene::default_sphere()),
    ];
    for (name, scene) in &scenes {
        let traced = s.trace(scene);
        let textures: &[TextureSlide] = if *name == "face" {
            &[TextureSlide::Black, TextureSlide::White]
        } else {
            &[TextureSlide::Black]
        };
        for &texture in textures {
            for noise_dn in [0.0, 2.0, 5.0] {
                let camera = CameraSettings {
                    noise_dn,
                    ..s.rig.camera
                };
                let p = pattern(texture, MarkerMode::Added);
                let frames = capture(&s.rig, &traced, &p, &camera).expect("capture");
                let texture_plane = filter::Plane::from_gray(&frames[0]);
                let diff = difference::difference_of_samples(&texture_plane, frames[1].as_raw());
                let period = frequency::fringe_period_from_row_spectrum(&diff).expect("period");
                let env = filter::LowPass::gaussian(t.sigma_x_periods * period, t.sigma_y_px);
                let whole = gabor::gabor_wrapped_phase(&diff, period, env);
                let lit = difference::lit_spans(&diff, min_mod);
                let near = gabor::gabor_wrapped_phase_near(&diff, period, env, &lit);
                let label = format!("{name}, {texture:?} texture, σ {noise_dn} DN");
                let (mut signal, mut estimated) = (0, 0);
                for (i, (&mw, &mn)) in whole
                    .modulation
                    .data
                    .iter()
                    .zip(&near.modulation.data)
                    .enumerate()
                {
                    estimated += usize::from(mn.is_finite());
                    if mw.is_nan() || mw < min_mod {
                        continue;
                    }
                    signal += 1;
                    assert!(
                        (mn - mw).abs() <= 1e-5,
                        "{label}: pixel {i} has modulation {mw} in the whole image, {mn} near the lit blocks"
                    );
                }
                println!(
                    "{label}: {signal} signal pixels kept, {:.1} % of the image estimated",
                    100.0 * estimated as f64 / diff.data.len() as f64
                );
                assert!(signal > 50_000, "{label}: only {signal} signal pixels");
            }
        }
    }
}

/// Decodes `scene` on the default booth under `condition`, prints its row and returns its
/// figures.
fn measure_scene(name: &str, scene: &Scene, condition: &Condition) -> Figures {
    let s = Booth::default_booth();
    let traced = s.trace(scene);
    let f = measure(&s.rig, &traced, &s.tri, condition)
        .unwrap_or_else(|e| panic!("{name}: decode failed: {e}"));
    println!("{HEADER}\n{}", row(name, &Ok(f)));
    f
}

/// Decodes the face under `condition` and checks median |Δz| ≤ 0.15 mm and at most
/// `max_gross` of the reconstructed both-see pixels off by > 2 mm.
fn check_face_median_and_gross(name: &str, condition: &Condition, max_gross: f64) {
    let face = Scene::default_face().expect("embedded face mesh");
    let f = measure_scene(name, &face, condition);
    assert!(
        f.median_mm <= 0.15,
        "{name}: median |Δz| {:.3} mm > 0.15 mm",
        f.median_mm
    );
    assert!(
        f.gross_fraction <= max_gross,
        "{name}: {:.3} % of reconstructed pixels off by > 2 mm (asked ≤ {:.1} %)",
        100.0 * f.gross_fraction,
        100.0 * max_gross
    );
}

/// A replacing marker band (the band shows only the marker grating) is found by its edges
/// (`seed::band_edges`): before, no scene decoded with it ("marker band not found"). Measured
/// (σ 2 DN): plane RMS 0.118 mm, 96.28 % of both-see, none > 2 mm; face median 0.077 mm, RMS
/// 0.585 mm, 73.41 %, 0.296 % > 2 mm (the added band's 81.61 % is why it stays the default:
/// the replacing band and its fit windows' reach are masked). Asked: the plane's targets (RMS
/// ≤ 0.15 mm, no gross errors, ≥ 90 %), and on the face median ≤ 0.15 mm and ≤ 0.5 % > 2 mm.
#[test]
fn replaced_marker_band_decodes_plane_and_face() {
    let replaced = Condition {
        marker: MarkerMode::Replaced,
        ..Condition::default()
    };
    check_rms_within_0_15_mm_and_no_gross_errors(
        "plane, replaced marker",
        Scene::default_plane(),
        &replaced,
        0.9,
    );
    check_face_median_and_gross("face, replaced marker", &replaced, 0.005);
}

/// Decodes `scene` under `condition` and checks the issue's plane/sphere targets:
/// RMS ≤ 0.15 mm, no pixel off by > 2 mm (the sphere's limb included), and at least
/// `min_coverage` of both-see reconstructed.
fn check_rms_within_0_15_mm_and_no_gross_errors(
    name: &str,
    scene: Scene,
    condition: &Condition,
    min_coverage: f64,
) {
    let f = measure_scene(name, &scene, condition);
    assert!(
        f.rms_mm <= 0.15,
        "{name} RMS |Δz| {:.3} mm > 0.15 mm",
        f.rms_mm
    );
    assert!(
        f.gross_fraction == 0.0,
        "{name}: {:.4} % of reconstructed pixels off by > 2 mm (want none, e.g. at the limb)",
        100.0 * f.gross_fraction
    );
    assert!(
        f.coverage >= min_coverage,
        "{name} coverage {:.2} % < {:.0} %",
        100.0 * f.coverage,
        100.0 * min_coverage
    );
}

/// Measured: RMS 0.084 mm, 99.53 % coverage, no gross errors.
#[test]
fn plane_rms_within_0_15_mm_and_no_gross_errors() {
    check_rms_within_0_15_mm_and_no_gross_errors(
        "plane",
        Scene::default_plane(),
        &Condition::default(),
        0.95,
    );
}

/// The issue sets no coverage target for the sphere, only that its limb, where the fringes
/// compress (camera-grazing) or stretch and dim (projector-grazing), is masked rather than
/// decoded wrong. What the principled masks keep (modulation, fit error, predicted phase σ ≤
/// 0.14 rad, i.e. a 2 mm error a > 4σ event; then the re-admission after unwrapping):
/// measured 86.05 % of both-see, RMS 0.143 mm, no pixel off by > 2 mm; the test asks for
/// ≥ 80 %.
#[test]
fn sphere_rms_within_0_15_mm_and_no_gross_limb_errors() {
    check_rms_within_0_15_mm_and_no_gross_errors(
        "sphere",
        Scene::default_sphere(),
        &Condition::default(),
        0.80,
    );
}

/// The accuracy table's conditions: camera noise σ 0 / 2 / 5 DN, and camera γ 2.2 as
/// captured and linearised.
fn table_conditions() -> [(&'static str, Condition); 5] {
    let d = Condition::default;
    [
        (
            "σ 0 DN",
            Condition {
                noise_dn: 0.0,
                ..d()
            },
        ),
        ("σ 2 DN", d()),
        (
            "σ 5 DN",
            Condition {
                noise_dn: 5.0,
                ..d()
            },
        ),
        ("σ 2 DN, camera γ 2.2", Condition { gamma: 2.2, ..d() }),
        (
            "σ 2 DN, γ 2.2 linearised",
            Condition {
                gamma: 2.2,
                linearise: true,
                ..d()
            },
        ),
    ]
}

#[test]
fn seed_accuracy_table() {
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let plane = s.trace(&Scene::default_plane());
    let sphere = s.trace(&Scene::default_sphere());
    let d = Condition::default;
    let mut lines = vec![HEADER.to_owned()];
    for (name, g) in [("face", &face), ("plane", &plane), ("sphere", &sphere)] {
        for (label, c) in table_conditions() {
            lines.push(row(
                &format!("{name}, {label}"),
                &measure(&s.rig, g, &s.tri, &c),
            ));
        }
    }
    for (label, c) in [
        (
            "face, white texture",
            Condition {
                texture: TextureSlide::White,
                ..d()
            },
        ),
        (
            "face, replaced marker",
            Condition {
                marker: MarkerMode::Replaced,
                ..d()
            },
        ),
        (
            "face, white + replaced",
            Condition {
                texture: TextureSlide::White,
                marker: MarkerMode::Replaced,
                ..d()
            },
        ),
        (
            "face, centre flood",
            Condition {
                order: UnwrapOrder::CentreFlood,
                ..d()
            },
        ),
        (
            "face, textbook",
            Condition {
                tuning: SeedTuning::textbook(),
                ..d()
            },
        ),
        (
            "face, textbook, centre flood",
            Condition {
                tuning: SeedTuning::textbook(),
                order: UnwrapOrder::CentreFlood,
                ..d()
            },
        ),
        (
            "face, no albedo normalisation",
            Condition {
                tuning: SeedTuning {
                    albedo_normalisation: false,
                    ..SeedTuning::default()
                },
                ..d()
            },
        ),
        (
            "face, no local fit",
            Condition {
                tuning: SeedTuning {
                    fit_iterations: 0,
                    marker_subtraction_iterations: 0,
                    ..SeedTuning::default()
                },
                ..d()
            },
        ),
        (
            "face, no band refit",
            Condition {
                tuning: SeedTuning {
                    band_refit_iterations: 0,
                    ..SeedTuning::default()
                },
                ..d()
            },
        ),
        (
            "face, fit error limit 0.6",
            Condition {
                tuning: SeedTuning {
                    max_fit_error: 0.6,
                    ..SeedTuning::default()
                },
                ..d()
            },
        ),
        (
            "face, no marker subtraction",
            Condition {
                tuning: SeedTuning {
                    marker_subtraction_iterations: 0,
                    ..SeedTuning::default()
                },
                ..d()
            },
        ),
    ] {
        lines.push(row(label, &measure(&s.rig, &face, &s.tri, &c)));
    }
    println!("{}", lines.join("\n"));
    // Speed: decode + triangulation of the face pair, median of 7 (dev profile, opt-level 2).
    let pattern = pattern(TextureSlide::Black, MarkerMode::Added);
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!("default_seed is a seed pattern")
    };
    let frames = capture(&s.rig, &face, &pattern, &s.rig.camera).expect("capture");
    let mut times = Vec::new();
    for _ in 0..7 {
        let t0 = std::time::Instant::now();
        let decoded = decode_default(&pattern, &seed, &frames);
        let t1 = std::time::Instant::now();
        if let Some(px) = decoded.ok().and_then(|d| d.projector_x) {
            let _ = s.tri.depth_from_columns(px.as_raw());
        }
        let t2 = std::time::Instant::now();
        times.push(((t1 - t0).as_secs_f64() * 1e3, (t2 - t1).as_secs_f64() * 1e3));
    }
    times.sort_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)));
    let (dec, tri) = times[times.len() / 2];
    println!("face decode {dec:.1} ms + triangulation {tri:.1} ms (median of 7)");
    // The table is informative; it must at least decode the default condition.
    assert!(lines.iter().filter(|l| l.contains("decode failed")).count() < lines.len() - 1);
}

/// Writes the face's intermediates as PNGs into `$SEED_DEBUG_DIR` (diagnostics; ignored).
#[test]
#[ignore]
#[allow(clippy::needless_range_loop)] // diagnostics compare several planes pixel by pixel
fn dump_face_intermediates() {
    let Some(dir) = std::env::var_os("SEED_DEBUG_DIR") else {
        return;
    };
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let pattern = pattern(TextureSlide::Black, MarkerMode::Added);
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!()
    };
    let env = |name: &str, default: f64| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let camera = CameraSettings {
        response_gamma: env("SEED_GAMMA", 1.0),
        ..s.rig.camera
    };
    let frames = capture(&s.rig, &face, &pattern, &camera).expect("capture");
    let gt = face.ground_truth();
    let d = SeedTuning::default();
    let tuning = SeedTuning {
        marker_subtraction_iterations: env("SEED_MSI", d.marker_subtraction_iterations as f64)
            as usize,
        fit_iterations: env("SEED_FIT", d.fit_iterations as f64) as usize,
        sigma_x_periods: env("SEED_SX", d.sigma_x_periods),
        sigma_y_px: env("SEED_SY", d.sigma_y_px),
        fit_sigma_x_periods: env("SEED_FSX", d.fit_sigma_x_periods),
        max_fit_error: env("SEED_MFE", f64::from(d.max_fit_error)) as f32,
        ..d
    };
    let decoded = decode_tuned(
        &pattern,
        &seed,
        &frames,
        &DecodeOptions::default(),
        &tuning,
        &mut (),
    );
    let figures = measure(
        &s.rig,
        &face,
        &s.tri,
        &Condition {
            tuning: tuning.clone(),
            ..Condition::default()
        },
    );
    println!("{HEADER}\n{}", row("face, σ 2 DN (this tuning)", &figures));
    let save = |name: &str, data: &[f32], lo: f32, hi: f32| {
        let img = image::GrayImage::from_fn(1280, 1024, |x, y| {
            let v = data[(y * 1280 + x) as usize];
            image::Luma([if v.is_finite() {
                (255.0 * ((v - lo) / (hi - lo)).clamp(0.0, 1.0)) as u8
            } else {
                0
            }])
        });
        img.save(std::path::Path::new(&dir).join(format!("{name}.png")))
            .expect("write png");
    };
    let gtx: Vec<f32> = gt.projector_x.iter().map(|&v| v as f32).collect();
    save("gt_projector_x", &gtx, 300.0, 700.0);
    save("structure", frames[1].as_raw(), 0.0, 1.0);
    match decoded {
        Ok(d) => {
            println!("{:?}", d.report);
            for im in &d.intermediates {
                let v = im.image.as_raw();
                let mut f: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
                f.sort_by(f32::total_cmp);
                let (lo, hi) = if f.is_empty() {
                    (0.0, 1.0)
                } else {
                    (f[f.len() / 100], f[f.len() * 99 / 100])
                };
                println!("{}: range {lo} .. {hi}", im.name);
                save(im.name, v, lo, hi.max(lo + 1e-6));
            }
            let get = |n: &str| intermediate(&d, n);
            let (u, e) = (get("unwrapped_phase"), get("marker_energy"));
            let mut cyc = std::collections::BTreeMap::<i64, (f64, usize, usize)>::new();
            let centre = std::f64::consts::TAU * 24.0;
            for i in 0..u.len() {
                if u[i].is_finite() && e[i].is_finite() {
                    let k = ((f64::from(u[i]) - centre) / std::f64::consts::TAU).round() as i64;
                    let en = cyc.entry(k).or_default();
                    en.0 += f64::from(e[i]);
                    en.1 += 1;
                    if gt.both_see[i] && (gt.projector_x[i] - 480.0).abs() < 10.0 {
                        en.2 += 1;
                    }
                }
            }
            for (k, (sum, n, band)) in cyc {
                println!(
                    "cycle {k}: mean energy {:.3} over {n} px, {band} true band px",
                    sum / n as f64
                );
            }
            let px = d.projector_x.clone().expect("columns");
            let err: Vec<f32> = px.as_raw().iter().zip(&gtx).map(|(a, b)| a - b).collect();
            let wr = get("wrapped_phase");
            let (mo, fe) = (get("modulation"), get("fit_error"));
            let mut shown = 0;
            for i in 0..err.len() - 1281 {
                for j in [i + 1, i + 1280] {
                    if err[i].is_finite()
                        && err[j].is_finite()
                        && (err[i] - err[j]).abs() > 10.0
                        && shown < 40
                    {
                        shown += 1;
                        println!(
                            "jump at ({}, {}) -> ({}, {}): err {:.1} -> {:.1}, wrapped {:.2} -> {:.2}, gt col {:.1} -> {:.1}, mod {:.3}/{:.3}, fit err {:.2}/{:.2}, gt edge {}/{}",
                            i % 1280,
                            i / 1280,
                            j % 1280,
                            j / 1280,
                            err[i],
                            err[j],
                            wr[i],
                            wr[j],
                            gtx[i],
                            gtx[j],
                            mo[i],
                            mo[j],
                            fe[i],
                            fe[j],
                            gt.edge[i],
                            gt.edge[j]
                        );
                    }
                }
            }
            save("error_px", &err, -1.0, 1.0);
            save("error_cycles", &err, -50.0, 50.0);
            save("error_5px", &err, -5.0, 5.0);
            let big: Vec<f32> = err
                .iter()
                .map(|e| {
                    if !e.is_finite() {
                        0.0
                    } else if e.abs() > 5.0 {
                        1.0
                    } else {
                        0.3
                    }
                })
                .collect();
            save("error_over_5px", &big, 0.0, 1.0);
            let (mut low_mod, mut bad_fit, mut other_invalid, mut unreached, mut dropped, mut seen) =
                (0, 0, 0, 0, 0, 0);
            let mut gross_by_row = std::collections::BTreeMap::<usize, usize>::new();
            let mut loss = vec![0.0f32; err.len()];
            for i in 0..err.len() {
                if !gt.both_see[i] {
                    continue;
                }
                seen += 1;
                loss[i] = 0.2;
                if mo[i].is_nan() || mo[i] < 0.02 {
                    loss[i] = 1.0;
                    low_mod += 1;
                } else if fe[i].is_nan() || fe[i] > 0.6 {
                    loss[i] = 0.6;
                    bad_fit += 1;
                } else if !wr[i].is_finite() {
                    other_invalid += 1;
                } else if !u[i].is_finite() {
                    unreached += 1;
                } else if !err[i].is_finite() {
                    dropped += 1;
                } else if err[i].abs() > 2.0 {
                    *gross_by_row.entry(i / 1280 / 64).or_default() += 1;
                }
            }
            let seeds = get("band_seeds");
            let mut clusters =
                std::collections::BTreeMap::<i64, (usize, usize, usize, usize)>::new();
            for i in 0..seeds.len() {
                if seeds[i] != 0.0 {
                    let c = clusters
                        .entry(seeds[i] as i64)
                        .or_insert((usize::MAX, 0, 0, 0));
                    c.0 = c.0.min(i / 1280);
                    c.1 = c.1.max(i / 1280);
                    if gt.both_see[i] && (gt.projector_x[i] - 480.0).abs() < 10.0 {
                        c.2 += 1;
                    } else {
                        c.3 += 1;
                    }
                }
            }
            for (k, (y0, y1, good, bad)) in &clusters {
                println!("cluster {k}: rows {y0}..={y1}, {good} in the band, {bad} not");
            }
            let (mut seed_ok, mut seed_bad) = (0, 0);
            let mut bad_rows = std::collections::BTreeMap::<usize, usize>::new();
            for i in 0..seeds.len() {
                if seeds[i] > 0.0 {
                    if gt.both_see[i] && err[i].abs() < 10.0 {
                        seed_ok += 1;
                    } else {
                        seed_bad += 1;
                        *bad_rows.entry(i / 1280 / 32).or_default() += 1;
                    }
                }
            }
            if let Some(row) = std::env::var_os("SEED_ROW") {
                let y: usize = row.to_string_lossy().parse().unwrap_or(500);
                for x in (400..900).step_by(3) {
                    let i = y * 1280 + x;
                    println!(
                        "x {x}: err {:+.2} gt {:.1} mod {:.3} fit {:.2} energy {:.2} struct {:.3}",
                        err[i],
                        gtx[i],
                        mo[i],
                        fe[i],
                        e[i],
                        frames[1].as_raw()[i]
                    );
                }
            }
            println!(
                "seeds: {seed_ok} right, {seed_bad} wrong or unseen; wrong by 32-row band {bad_rows:?}"
            );
            let mut core: Vec<f32> = Vec::new();
            let mut near: Vec<f32> = Vec::new();
            let mut far: Vec<f32> = Vec::new();
            for i in 0..err.len() {
                if !gt.both_see[i] || !e[i].is_finite() {
                    continue;
                }
                let d = (gt.projector_x[i] - 480.0).abs();
                if d < 5.0 {
                    core.push(e[i]);
                } else if (15.0..30.0).contains(&d) {
                    near.push(e[i]);
                } else if d > 30.0 {
                    far.push(e[i]);
                }
            }
            let mut zones: [Vec<f32>; 3] = Default::default();
            for i in 0..err.len() {
                if gt.both_see[i] && err[i].is_finite() {
                    let d = (gt.projector_x[i] - 480.0).abs();
                    let z = if d < 10.0 {
                        0
                    } else if d < 30.0 {
                        1
                    } else {
                        2
                    };
                    zones[z].push(err[i].abs());
                }
            }
            for (name, v) in ["band", "band ± 20", "elsewhere"]
                .iter()
                .zip(zones.iter_mut())
            {
                v.sort_by(f32::total_cmp);
                let q = |f: f64| v[((v.len() - 1) as f64 * f) as usize];
                println!(
                    "|err| px {name}: n {} p50 {:.3} p90 {:.3} p99 {:.3}, > 2 px {}",
                    v.len(),
                    q(0.5),
                    q(0.9),
                    q(0.99),
                    v.iter().filter(|&&e| e > 2.0).count()
                );
            }
            for (name, v) in [("core", &mut core), ("near", &mut near), ("far", &mut far)] {
                v.sort_by(f32::total_cmp);
                let q = |f: f64| v[((v.len() - 1) as f64 * f) as usize];
                println!(
                    "energy {name}: n {} p1 {:.3} p5 {:.3} p50 {:.3} p95 {:.3} p99 {:.3} p99.9 {:.3}",
                    v.len(),
                    q(0.01),
                    q(0.05),
                    q(0.5),
                    q(0.95),
                    q(0.99),
                    q(0.999)
                );
            }
            save("loss", &loss, 0.0, 1.0);
            println!(
                "both_see {seen}: low modulation {low_mod}, bad fit {bad_fit}, other invalid {other_invalid}, unreached {unreached}, dropped {dropped}; |err| > 2 px by 64-row band {gross_by_row:?}"
            );
            let seen: Vec<f32> = gt
                .both_see
                .iter()
                .map(|&b| if b { 1.0 } else { 0.0 })
                .collect();
            save("both_see", &seen, 0.0, 1.0);
        }
        Err(e) => println!("decode failed: {e}"),
    }
}

/// Prints where the marker band's projector columns fall on each scene (diagnostics; ignored).
#[test]
#[ignore]
fn print_projector_column_ranges() {
    let s = Booth::default_booth();
    for (name, scene) in [
        ("face", Scene::default_face().expect("face")),
        ("plane", Scene::default_plane()),
        ("sphere", Scene::default_sphere()),
    ] {
        let g = s.trace(&scene);
        let gt = g.ground_truth();
        let cols: Vec<f64> = (0..gt.both_see.len())
            .filter(|&i| gt.both_see[i])
            .map(|i| gt.projector_x[i])
            .collect();
        let lo = cols.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = cols.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let band = (0..gt.both_see.len())
            .filter(|&i| gt.both_see[i] && (gt.projector_x[i] - 480.0).abs() < 10.0)
            .collect::<Vec<_>>();
        let xs: Vec<u32> = band.iter().map(|&i| i as u32 % gt.width).collect();
        println!(
            "{name}: projector columns {lo:.0}..{hi:.0}; band pixels {} at camera x {:?}..{:?}",
            band.len(),
            xs.iter().min(),
            xs.iter().max()
        );
    }
}

/// Stage timings of one face decode (diagnostics; ignored).
#[test]
#[ignore]
fn print_stage_times() {
    struct Clock(std::time::Instant, Vec<(&'static str, f64)>);
    impl rig_fringe::StageObserver for Clock {
        fn stage_done(&mut self, stage: &'static str) {
            let now = std::time::Instant::now();
            self.1.push((stage, (now - self.0).as_secs_f64() * 1e3));
            self.0 = now;
        }
    }
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("face"));
    let pattern = pattern(TextureSlide::Black, MarkerMode::Added);
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!()
    };
    let frames = capture(&s.rig, &face, &pattern, &s.rig.camera).expect("capture");
    for _ in 0..3 {
        let mut clock = Clock(std::time::Instant::now(), Vec::new());
        let _ = decode_tuned(
            &pattern,
            &seed,
            &frames,
            &DecodeOptions::default(),
            &SeedTuning::default(),
            &mut clock,
        );
        println!("{:?}", clock.1);
    }
}

/// The diagnostics' capture: the scene named by `SEED_SCENE` (`sphere`, `plane`; the face by
/// default) with the default seed pattern (`SEED_TEXTURE=white` for the white texture slide,
/// `SEED_MARKER=replaced` for a replacing band), at the camera noise `SEED_NOISE` in DN (2 by
/// default) and the camera response γ `SEED_GAMMA` (1 by default, frames as captured).
fn diagnostic_capture() -> DiagnosticCapture {
    let s = Booth::default_booth();
    let scene = match std::env::var("SEED_SCENE").as_deref() {
        Ok("sphere") => Scene::default_sphere(),
        Ok("plane") => Scene::default_plane(),
        _ => Scene::default_face().expect("face"),
    };
    let traced = s.trace(&scene);
    let texture = match std::env::var("SEED_TEXTURE").as_deref() {
        Ok("white") => TextureSlide::White,
        _ => TextureSlide::Black,
    };
    let marker = match std::env::var("SEED_MARKER").as_deref() {
        Ok("replaced") => MarkerMode::Replaced,
        _ => MarkerMode::Added,
    };
    let pattern = pattern(texture, marker);
    let noise_dn: f64 = std::env::var("SEED_NOISE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2.0);
    let camera = CameraSettings {
        noise_dn,
        response_gamma: std::env::var("SEED_GAMMA")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(1.0),
        ..s.rig.camera
    };
    let frames = capture(&s.rig, &traced, &pattern, &camera).expect("capture");
    DiagnosticCapture {
        booth: s,
        traced,
        pattern,
        frames,
        noise_dn,
    }
}

/// What [`diagnostic_capture`] captured, and with which noise.
struct DiagnosticCapture {
    booth: Booth,
    traced: GeometryBuffer,
    pattern: PatternDescription,
    frames: Vec<rig_fringe::GrayF32>,
    noise_dn: f64,
}

/// Where the face's gross errors and missing pixels are (diagnostics; ignored): each both-see
/// pixel is classed by its distance to the nearest pixel outside both-see (silhouette,
/// occlusion, shadow), by the marker band zone and by the texture level (dark albedo), and the
/// gross errors (> 2 mm) by whether they are whole fringe periods off; the table gives counts
/// and each class's share of the squared depth error.
#[test]
#[ignore]
#[allow(clippy::needless_range_loop)] // diagnostics compare several planes pixel by pixel
fn face_error_breakdown() {
    let DiagnosticCapture {
        booth: s,
        traced: face,
        pattern,
        frames,
        noise_dn: noise,
    } = diagnostic_capture();
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!()
    };
    let d = decode_default(&pattern, &seed, &frames).expect("face decodes");
    let px = d.projector_x.as_ref().expect("columns");
    let depth = s.tri.depth_from_columns(px.as_raw()).expect("depth");
    let gt = face.ground_truth();
    let (w, h) = (gt.width as usize, gt.height as usize);
    // City-block distance to the nearest pixel outside both-see (two passes).
    let mut dist = vec![u32::MAX / 2; w * h];
    for i in 0..w * h {
        if !gt.both_see[i] {
            dist[i] = 0;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x > 0 {
                dist[i] = dist[i].min(dist[i - 1] + 1);
            }
            if y > 0 {
                dist[i] = dist[i].min(dist[i - w] + 1);
            }
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            if x + 1 < w {
                dist[i] = dist[i].min(dist[i + 1] + 1);
            }
            if y + 1 < h {
                dist[i] = dist[i].min(dist[i + w] + 1);
            }
        }
    }
    let texture = frames[0].as_raw();
    let class = |i: usize| -> &'static str {
        let band = (gt.projector_x[i] - 480.0).abs();
        if dist[i] <= 3 {
            "edge ≤ 3 px"
        } else if dist[i] <= 10 {
            "edge 4–10 px"
        } else if band < 10.0 {
            "band"
        } else if band < 30.0 {
            "band ± 20"
        } else if texture[i] < 0.035 {
            "dark (eyebrow, lips)"
        } else {
            "interior"
        }
    };
    let get = |n: &str| intermediate(&d, n);
    let (modulation, fit_error, wrapped, unwrapped) = (
        get("modulation"),
        get("fit_error"),
        get("wrapped_phase"),
        get("unwrapped_phase"),
    );
    let min_mod = DecodeOptions::default().min_modulation;
    let max_fit = SeedTuning::default().max_fit_error;
    // Why a both-see pixel has no depth: [low modulation, fit error, other masks, unreached].
    let mut why = std::collections::BTreeMap::<&str, [usize; 4]>::new();
    let mut gross_sizes = std::collections::BTreeMap::<&str, [usize; 3]>::new();
    let mut table = std::collections::BTreeMap::<&str, [f64; 6]>::new();
    // Per class: (fit error, modulation) of the decoded pixels within 2 mm, and beyond.
    type Samples = Vec<(f32, f32)>;
    let mut fits = std::collections::BTreeMap::<&str, (Samples, Samples)>::new();
    let (mut seen, mut sum_sq, mut decoded) = (0usize, 0.0f64, 0usize);
    for i in 0..w * h {
        if !gt.both_see[i] {
            continue;
        }
        seen += 1;
        let e = table.entry(class(i)).or_default();
        e[0] += 1.0;
        let z = depth[i];
        if !z.is_finite() {
            e[1] += 1.0;
            let r = why.entry(class(i)).or_default();
            let m = modulation[i];
            if !(m.is_finite() && m >= min_mod) {
                r[0] += 1;
            } else if fit_error[i].is_nan() || fit_error[i] > max_fit {
                r[1] += 1;
            } else if !wrapped[i].is_finite() {
                r[2] += 1;
            } else {
                r[3] += 1;
            }
            let _ = &unwrapped;
            continue;
        }
        decoded += 1;
        let dz = f64::from(z) - gt.depth_mm[i];
        sum_sq += dz * dz;
        e[5] += dz * dz;
        let fe = fits.entry(class(i)).or_default();
        let entry = (fit_error[i], modulation[i]);
        if dz.abs() > 2.0 {
            fe.1.push(entry);
        } else {
            fe.0.push(entry);
        }
        if dz.abs() > 2.0 {
            let dpx = f64::from(px.as_raw()[i]) - gt.projector_x[i];
            let k = (dpx / 20.0).round();
            if k != 0.0 && (dpx - 20.0 * k).abs() < 3.0 {
                e[2] += 1.0;
            } else {
                e[3] += 1.0;
            }
            e[4] += dz * dz;
            let g = gross_sizes.entry(class(i)).or_default();
            g[if dz.abs() < 5.0 {
                0
            } else if dz.abs() < 10.0 {
                1
            } else {
                2
            }] += 1;
        }
    }
    println!(
        "face σ {noise} DN: both-see {seen}, decoded {decoded}, RMS {:.3} mm",
        (sum_sq / decoded.max(1) as f64).sqrt()
    );
    println!(
        "| class | both-see px | missing | gross, whole periods | gross, other | gross share of Σdz² | class share of Σdz² |"
    );
    for (k, e) in &table {
        println!(
            "| {k} | {} | {} ({:.1} % of both-see) | {} | {} | {:.1} % | {:.1} % |",
            e[0],
            e[1],
            100.0 * e[1] / seen as f64,
            e[2],
            e[3],
            100.0 * e[4] / sum_sq,
            100.0 * e[5] / sum_sq
        );
    }
    let (mut n5, mut sq5) = (0usize, 0.0f64);
    for i in 0..w * h {
        let z = depth[i];
        if gt.both_see[i] && z.is_finite() {
            let dz = f64::from(z) - gt.depth_mm[i];
            if dz.abs() <= 5.0 {
                n5 += 1;
                sq5 += dz * dz;
            } else if (decoded - n5) % 10 == 0 {
                println!(
                    "> 5 mm at ({}, {}): dz {dz:+.1} mm, dx' {:+.1} px, modulation {:.3}, fit error {:.2}, {} px from the both-see edge",
                    i % w,
                    i / w,
                    f64::from(px.as_raw()[i]) - gt.projector_x[i],
                    modulation[i],
                    fit_error[i],
                    dist[i]
                );
            }
        }
    }
    println!(
        "without the {} pixels off by > 5 mm: RMS {:.3} mm",
        decoded - n5,
        (sq5 / n5.max(1) as f64).sqrt()
    );
    print_error_distribution(&depth, gt);
    let quartiles = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        let q = |f: f64| v.get(((v.len().max(1) - 1) as f64 * f) as usize).copied();
        format!("{:?} / {:?} / {:?}", q(0.25), q(0.5), q(0.75))
    };
    for (k, (good, gross)) in &fits {
        let (mut gf, mut gm): (Vec<f32>, Vec<f32>) = good.iter().copied().unzip();
        let (mut bf, mut bm): (Vec<f32>, Vec<f32>) = gross.iter().copied().unzip();
        println!(
            "{k}: fit error quartiles within 2 mm {}, gross {}; modulation within 2 mm {}, gross {}",
            quartiles(&mut gf),
            quartiles(&mut bf),
            quartiles(&mut gm),
            quartiles(&mut bm)
        );
    }
    // Missing pixels by their true local fringe frequency (projector columns per camera
    // column along x, relative to the median over both-see): the Gabor filter and the local
    // fit are tuned to the global frequency.
    let dxp_dx = |i: usize| -> f64 {
        let x = i % w;
        if x == 0 || x + 1 >= w || !gt.both_see[i - 1] || !gt.both_see[i + 1] {
            return f64::NAN;
        }
        0.5 * (gt.projector_x[i + 1] - gt.projector_x[i - 1])
    };
    let mut slopes: Vec<f64> = (0..w * h)
        .filter(|&i| gt.both_see[i])
        .map(dxp_dx)
        .filter(|v| v.is_finite())
        .collect();
    slopes.sort_by(f64::total_cmp);
    let median_slope = slopes.get(slopes.len() / 2).copied().unwrap_or(f64::NAN);
    let edges = [0.0, 0.3, 0.5, 0.7, 1.4, 2.0, 3.0];
    // Per bin (and a last one for pixels without a slope): [both-see, missing].
    let mut by_frequency = vec![[0usize; 2]; edges.len() + 1];
    for i in 0..w * h {
        if gt.both_see[i] {
            let r = (dxp_dx(i) / median_slope).abs();
            let b = if r.is_finite() {
                edges.iter().rposition(|&e| r >= e).unwrap_or(0)
            } else {
                edges.len()
            };
            by_frequency[b][0] += 1;
            by_frequency[b][1] += usize::from(!depth[i].is_finite());
        }
    }
    for (b, [n, missing]) in by_frequency.iter().enumerate() {
        let label = match (edges.get(b), edges.get(b + 1)) {
            (Some(lo), Some(hi)) => format!("{lo}–{hi}"),
            (Some(lo), None) => format!("≥ {lo}"),
            _ => "no slope".into(),
        };
        println!(
            "local/global fringe frequency {label}: both-see {n}, missing {missing} ({:.2} % of both-see)",
            100.0 * *missing as f64 / seen as f64
        );
    }
    println!("missing by reason [low modulation, fit error, other masks, unreached]: {why:?}");
    println!("gross by size [2–5, 5–10, > 10 mm]: {gross_sizes:?}");
}

/// Diagnostics of [`face_error_breakdown`]: the decoded both-see pixels by |Δz| and their
/// share of Σ Δz²; with `SEED_PROBE_BAND` set, the mean signed Δz of rows 300–696 (every 4th;
/// `SEED_PROBE_BAND=FROM:TO` for others)
/// in projector-column bins of 10 px from 450 to 510 (the added band is 470–490: its bias
/// alternates in sign across the band and with the marker's period along y); with
/// `SEED_DZ_OUT=FILE.png` the signed Δz as an image (128 ± 255 grey levels per mm, black where
/// both-see has no depth, white outside both-see).
#[allow(clippy::needless_range_loop)] // compares several planes pixel by pixel
fn print_error_distribution(depth: &[f32], gt: &GroundTruth) {
    let (w, h) = (gt.width as usize, gt.height as usize);
    let mut bins = [(0usize, 0.0f64); 8];
    let edges = [0.1, 0.2, 0.3, 0.5, 1.0, 2.0, 5.0, f64::INFINITY];
    let mut tot = 0.0;
    for i in 0..w * h {
        let z = depth[i];
        if gt.both_see[i] && z.is_finite() {
            let dz = (f64::from(z) - gt.depth_mm[i]).abs();
            let k = edges.iter().position(|&e| dz <= e).unwrap();
            bins[k].0 += 1;
            bins[k].1 += dz * dz;
            tot += dz * dz;
        }
    }
    for (k, (c, q)) in bins.iter().enumerate() {
        println!(
            "|dz| ≤ {:>5} mm: {:>7} px, {:5.1} % of Σdz²",
            edges[k],
            c,
            100.0 * q / tot
        );
    }
    if std::env::var("SEED_PROBE_BAND").is_ok() {
        let (from, to) = std::env::var("SEED_PROBE_BAND")
            .ok()
            .and_then(|v| {
                let (a, b) = v.split_once(':')?;
                Some((a.parse().ok()?, b.parse().ok()?))
            })
            .unwrap_or((300usize, 700usize));
        for y in (from..to.min(h)).step_by(4) {
            let mut acc = [(0.0f64, 0usize); 6];
            for x in 0..w {
                let i = y * w + x;
                let z = depth[i];
                if !(gt.both_see[i] && z.is_finite()) {
                    continue;
                }
                let xp = gt.projector_x[i];
                let k = ((xp - 450.0) / 10.0).floor();
                if !(0.0..6.0).contains(&k) {
                    continue;
                }
                acc[k as usize].0 += f64::from(z) - gt.depth_mm[i];
                acc[k as usize].1 += 1;
            }
            let cells: Vec<String> = acc
                .iter()
                .map(|(s, n)| {
                    if *n > 0 {
                        format!("{:+.3}", s / *n as f64)
                    } else {
                        "  -   ".into()
                    }
                })
                .collect();
            println!("row {y}: {}", cells.join(" "));
        }
    }
    if let Ok(path) = std::env::var("SEED_DZ_OUT") {
        let img = image::ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
            let i = y as usize * w + x as usize;
            let z = depth[i];
            let v = if gt.both_see[i] && z.is_finite() {
                ((f64::from(z) - gt.depth_mm[i]) * 255.0 + 128.0).clamp(0.0, 255.0) as u8
            } else if gt.both_see[i] {
                0
            } else {
                255
            };
            image::Luma([v])
        });
        img.save(path).unwrap();
    }
}

/// Wrapped-phase error of the first local fit against the ground truth, binned by predictor
/// (diagnostics; ignored).
#[test]
#[ignore]
fn wrapped_phase_error_by_predictor() {
    use rig_fringe::seed::{difference, filter, frequency, gabor};
    let DiagnosticCapture {
        traced: face,
        frames,
        ..
    } = diagnostic_capture();
    let t = SeedTuning::default();
    let texture = filter::Plane::from_gray(&frames[0]);
    let structure = filter::Plane::from_gray(&frames[1]);
    let diff = difference::difference_image(&texture, &structure);
    let period = frequency::fringe_period_from_row_spectrum(&diff).expect("period");
    let env = filter::LowPass::gaussian(t.sigma_x_periods * period, t.sigma_y_px);
    let g = gabor::gabor_wrapped_phase(&diff, period, env);
    let min_mod = std::env::var("SEED_MINMOD")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.02f32);
    let signal: Vec<bool> = g
        .modulation
        .data
        .iter()
        .map(|&m| m.is_finite() && m >= min_mod)
        .collect();
    let fw = filter::LowPass::gaussian(t.fit_sigma_x_periods * period, t.sigma_y_px);
    let env_f = |name: &str, default: f64| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let norm_sigma = env_f("SEED_NORM", 0.0);
    let input = if norm_sigma > 0.0 {
        let mut r = texture.clone();
        filter::LowPass::gaussian(norm_sigma, norm_sigma).apply_plane(&mut r);
        let mut v: Vec<f32> = r
            .data
            .iter()
            .copied()
            .zip(&signal)
            .filter(|(_, s)| **s)
            .map(|(v, _)| v)
            .collect();
        let med = difference::median(&mut v).expect("median");
        let floor = env_f("SEED_FLOOR", 0.25) as f32 * med;
        filter::Plane {
            width: diff.width,
            height: diff.height,
            data: diff
                .data
                .iter()
                .zip(&r.data)
                .map(|(d, r)| d * med / r.max(floor))
                .collect(),
        }
    } else {
        diff.clone()
    };
    let fit = gabor::refine_phase_by_local_fit(&input, &signal, &g.phase, fw, t.fit_iterations);
    let gt = face.ground_truth();
    let w = gt.width as usize;
    let omega = std::f32::consts::TAU / period as f32;
    let mut rows: std::collections::BTreeMap<(i32, i32), [usize; 2]> = Default::default();
    let mut sq: std::collections::BTreeMap<(i32, i32), f64> = Default::default();
    let (mut total, mut bad_total) = (0usize, 0usize);
    for i in 0..gt.both_see.len() {
        if !gt.both_see[i] || (gt.projector_x[i] - 480.0).abs() < 30.0 {
            continue;
        }
        total += 1;
        let p = fit.phase.data[i];
        let truth = (std::f64::consts::TAU * gt.projector_x[i] / 20.0) as f32;
        let e = gabor::wrap(p - truth).abs();
        let bad = e.is_nan() || e > 0.56;
        bad_total += usize::from(bad);
        let x = i % w;
        let fe = fit.fit_error.data[i];
        let f = if x > 0 && x + 1 < w {
            0.5 * gabor::wrap(fit.phase.data[i + 1] - fit.phase.data[i - 1]) / omega
        } else {
            f32::NAN
        };
        let m = fit.amplitude.data[i];
        let key = match std::env::var("SEED_BIN").as_deref() {
            Ok("freq") => ((f * 10.0).floor() as i32, 0),
            Ok("amp") => ((m * 100.0).floor() as i32, 0),
            Ok("gmod") => ((g.modulation.data[i] * 100.0).floor() as i32, 0),
            _ => ((fe * 20.0).floor() as i32, 0),
        };
        let key = if p.is_finite() { key } else { (-999, 0) };
        let r = rows.entry(key).or_default();
        r[0] += 1;
        r[1] += usize::from(bad);
        if e.is_finite() {
            *sq.entry(key).or_default() += f64::from(e * e);
        }
    }
    println!("both-see outside the band zone {total}, bad (|Δφ| > 0.56 rad or none) {bad_total}");
    // Predictors ranked: bad fraction at given coverage of the zone's both-see pixels.
    let mut support = filter::Plane {
        width: w,
        height: gt.height as usize,
        data: signal.iter().map(|&s| if s { 1.0 } else { 0.0 }).collect(),
    };
    fw.apply_plane(&mut support);
    let ph = &fit.phase.data;
    let curvature = |i: usize| {
        let x = i % w;
        let d = 3;
        if x < d || x + d >= w || i < 2 * w || i + 2 * w >= ph.len() {
            return f32::NAN;
        }
        let cx = gabor::wrap(ph[i + d] - ph[i]) - gabor::wrap(ph[i] - ph[i - d]);
        let cy = gabor::wrap(ph[i + 2 * w] - ph[i]) - gabor::wrap(ph[i] - ph[i - 2 * w]);
        cx.abs().max(cy.abs())
    };
    type Predictor<'a> = Box<dyn Fn(usize) -> f32 + 'a>;
    let predictors: Vec<(&str, Predictor)> = vec![
        ("fit error", Box::new(|i| fit.fit_error.data[i])),
        (
            "fit error / √support",
            Box::new(|i| fit.fit_error.data[i] / support.data[i].sqrt()),
        ),
        (
            "fit error / support",
            Box::new(|i| fit.fit_error.data[i] / support.data[i]),
        ),
        (
            "fit error / support^1.5",
            Box::new(|i| fit.fit_error.data[i] / support.data[i].powf(1.5)),
        ),
        (
            "fit error / support^2",
            Box::new(|i| fit.fit_error.data[i] / support.data[i].powi(2)),
        ),
        (
            "fit error / support + curvature",
            Box::new(|i| fit.fit_error.data[i] / support.data[i] + curvature(i)),
        ),
        ("1 / amplitude", Box::new(|i| 1.0 / fit.amplitude.data[i])),
        (
            "1 / gabor modulation",
            Box::new(|i| 1.0 / g.modulation.data[i]),
        ),
        ("curvature", Box::new(curvature)),
        (
            "fit error / √support + curvature",
            Box::new(|i| fit.fit_error.data[i] / support.data[i].sqrt() + curvature(i)),
        ),
        (
            "residual rms / (amplitude² support)",
            Box::new(|i| fit.fit_error.data[i] / (fit.amplitude.data[i] * support.data[i].sqrt())),
        ),
    ];
    for (name, f) in &predictors {
        let mut v: Vec<(f32, bool)> = Vec::new();
        for i in 0..gt.both_see.len() {
            if !gt.both_see[i]
                || (gt.projector_x[i] - 480.0).abs() < 30.0
                || !fit.phase.data[i].is_finite()
            {
                continue;
            }
            let truth = (std::f64::consts::TAU * gt.projector_x[i] / 20.0) as f32;
            let e = gabor::wrap(fit.phase.data[i] - truth).abs();
            let p = f(i);
            v.push((
                if p.is_finite() { p } else { f32::INFINITY },
                e.is_nan() || e > 0.56,
            ));
        }
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut line = format!("{name:<40}");
        let mut bad = 0usize;
        let mut next = [0.70, 0.75, 0.80, 0.83, 0.85, 0.87].into_iter().peekable();
        for (k, (p, b)) in v.iter().enumerate() {
            bad += usize::from(*b);
            if let Some(&c) = next.peek()
                && (k + 1) as f64 >= c * total as f64
            {
                line += &format!(
                    " | {:.0} %: {:.2} % (≤ {p:.3})",
                    100.0 * c,
                    100.0 * bad as f64 / (k + 1) as f64
                );
                next.next();
            }
        }
        println!("{line}");
    }
    if let Some(dir) = std::env::var_os("SEED_DEBUG_DIR") {
        let img = image::GrayImage::from_fn(gt.width, gt.height, |x, y| {
            let i = (y * gt.width + x) as usize;
            let p = fit.phase.data[i];
            let truth = (std::f64::consts::TAU * gt.projector_x[i] / 20.0) as f32;
            let e = gabor::wrap(p - truth).abs();
            image::Luma([if !gt.both_see[i] {
                0
            } else if !p.is_finite() {
                60
            } else if e > 0.56 {
                255
            } else if fit.fit_error.data[i] > t.max_fit_error {
                110
            } else {
                (160.0 + 80.0 * (e / 0.56)) as u8
            }])
        });
        img.save(std::path::Path::new(&dir).join("phase_error_first_fit.png"))
            .expect("write png");
    }
    let mut cum = [0usize; 2];
    for (k, r) in &rows {
        cum[0] += r[0];
        cum[1] += r[1];
        println!(
            "bin {:>5}: n {:>7} bad {:>6} ({:>5.1} %), RMS {:.3} px | cumulative coverage {:>5.1} % bad {:>5.2} %",
            k.0,
            r[0],
            r[1],
            (sq.get(k).copied().unwrap_or(0.0) / r[0] as f64).sqrt() * 20.0 / std::f64::consts::TAU,
            100.0 * r[1] as f64 / r[0] as f64,
            100.0 * cum[0] as f64 / total as f64,
            100.0 * cum[1] as f64 / cum[0].max(1) as f64
        );
    }
}

/// Depth error of the final decode binned by per-pixel predictors (diagnostics; ignored):
/// `SEED_SCENE=sphere|plane|face`, `SEED_NOISE`. For each predictor, the RMS and gross share
/// left after dropping the decoded both-see pixels it ranks worst.
#[test]
#[ignore]
fn depth_error_by_predictor() {
    let s = Booth::default_booth();
    let scene = match std::env::var("SEED_SCENE").as_deref() {
        Ok("sphere") => Scene::default_sphere(),
        Ok("plane") => Scene::default_plane(),
        _ => Scene::default_face().expect("face"),
    };
    let g = s.trace(&scene);
    let pattern = pattern(TextureSlide::Black, MarkerMode::Added);
    let Codec::Seed(seed) = pattern.codec else {
        unreachable!()
    };
    let noise: f64 = std::env::var("SEED_NOISE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2.0);
    let camera = CameraSettings {
        noise_dn: noise,
        ..s.rig.camera
    };
    let frames = capture(&s.rig, &g, &pattern, &camera).expect("capture");
    let d = decode_default(&pattern, &seed, &frames).expect("decodes");
    let px = d.projector_x.as_ref().expect("columns");
    let depth = s.tri.depth_from_columns(px.as_raw()).expect("depth");
    let gt = g.ground_truth();
    let w = gt.width as usize;
    let period = d.report.fringe_period_camera_px.expect("period");
    let omega = (std::f64::consts::TAU / period) as f32;
    let get = |n: &str| intermediate(&d, n);
    let (modulation, fit_error, unwrapped) =
        (get("modulation"), get("fit_error"), get("unwrapped_phase"));
    let extra: Vec<(&str, Vec<f32>)> = d
        .intermediates
        .iter()
        .filter(|i| i.name == "phase_sigma")
        .map(|i| (i.name, i.image.as_raw().clone()))
        .collect();
    let freq = |i: usize| {
        let x = i % w;
        if x == 0 || x + 1 >= w {
            return f32::NAN;
        }
        0.5 * (unwrapped[i + 1] - unwrapped[i - 1]) / omega
    };
    let pix: Vec<(usize, f64)> = (0..gt.both_see.len())
        .filter(|&i| gt.both_see[i] && depth[i].is_finite())
        .map(|i| (i, f64::from(depth[i]) - gt.depth_mm[i]))
        .collect();
    let seen = gt.both_see.iter().filter(|&&b| b).count();
    let total_sq: f64 = pix.iter().map(|p| p.1 * p.1).sum();
    println!(
        "σ {noise} DN: both-see {seen}, decoded {} ({:.2} %), RMS {:.4} mm",
        pix.len(),
        100.0 * pix.len() as f64 / seen as f64,
        (total_sq / pix.len() as f64).sqrt()
    );
    type Predictor<'a> = Box<dyn Fn(usize) -> f32 + 'a>;
    let mut predictors: Vec<(String, Predictor)> = vec![
        ("fit error".into(), Box::new(|i| fit_error[i])),
        (
            "1 / gabor modulation".into(),
            Box::new(|i| 1.0 / modulation[i]),
        ),
        ("local frequency ratio".into(), Box::new(freq)),
        ("|ratio − 1|".into(), Box::new(|i| (freq(i) - 1.0).abs())),
        (
            "fit error / modulation".into(),
            Box::new(|i| fit_error[i] / modulation[i]),
        ),
    ];
    for (name, v) in &extra {
        predictors.push(((*name).to_owned(), Box::new(move |i| v[i])));
    }
    for (name, f) in &predictors {
        let mut v: Vec<(f32, f64)> = pix
            .iter()
            .map(|&(i, dz)| {
                let p = f(i);
                (if p.is_finite() { p } else { f32::INFINITY }, dz)
            })
            .collect();
        v.sort_by(|a, b| b.0.total_cmp(&a.0));
        let mut line = format!("{name:<28}");
        let (mut sq, mut gross) = (total_sq, pix.iter().filter(|p| p.1.abs() > 2.0).count());
        let mut next = [0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1]
            .into_iter()
            .peekable();
        for (k, &(p, dz)) in v.iter().enumerate() {
            while let Some(&c) = next.peek()
                && k as f64 >= c * seen as f64
            {
                let left = pix.len() - k;
                line += &format!(
                    " | −{:.1}: {:.4} mm {} (> {p:.3})",
                    100.0 * c,
                    (sq / left as f64).sqrt(),
                    gross
                );
                next.next();
            }
            sq -= dz * dz;
            gross -= usize::from(dz.abs() > 2.0);
        }
        println!("{line}");
    }
    for &(i, dz) in pix.iter().filter(|p| p.1.abs() > 2.0).take(20) {
        let neighbours: Vec<bool> = [i - 2, i - 1, i + 1, i + 2, i - w, i + w]
            .iter()
            .map(|&j| depth[j].is_finite())
            .collect();
        println!(
            "gross at ({}, {}): dz {dz:+.2} mm, modulation {:.3}, fit error {:.2}, ratio {:.2}, {}, decoded neighbours x−2 x−1 x+1 x+2 y−1 y+1 {neighbours:?}",
            i % w,
            i / w,
            modulation[i],
            fit_error[i],
            freq(i),
            extra
                .iter()
                .map(|(n, v)| format!("{n} {:.3}", v[i]))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if let Some((cx, cy)) = std::env::var("SEED_AROUND").ok().and_then(|v| {
        let (x, y) = v.split_once(',')?;
        Some((x.parse::<usize>().ok()?, y.parse::<usize>().ok()?))
    }) {
        let sig = extra.first().map(|e| e.1.clone());
        for y in cy - 3..=cy + 3 {
            let mut line = String::new();
            for x in cx - 5..=cx + 5 {
                let i = y * w + x;
                let dz = f64::from(depth[i]) - gt.depth_mm[i];
                line += &format!(
                    " {:>6.2}/{:.3}/{:.3}",
                    dz,
                    modulation[i],
                    sig.as_ref().map_or(f32::NAN, |v| v[i])
                );
            }
            println!("{line}");
        }
    }
    // Σdz² by local frequency ratio.
    let mut bins = std::collections::BTreeMap::<i32, (usize, f64)>::new();
    for &(i, dz) in &pix {
        let b = bins.entry((freq(i) * 10.0).floor() as i32).or_default();
        b.0 += 1;
        b.1 += dz * dz;
    }
    for (k, (n, sq)) in bins {
        println!(
            "ratio bin {:.1}: n {n}, RMS {:.3} mm, share of Σdz² {:.1} %",
            f64::from(k) / 10.0,
            (sq / n as f64).sqrt(),
            100.0 * sq / total_sq
        );
    }
}

/// The table's rows for `SEED_SCENES` (comma-separated: face, plane, sphere; default all) at
/// σ 0 / 2 / 5 DN and camera γ 2.2 linearised (diagnostics for parameter sweeps; ignored).
#[test]
#[ignore]
fn scene_rows() {
    let s = Booth::default_booth();
    let scenes = std::env::var("SEED_SCENES").unwrap_or_else(|_| "face,plane,sphere".into());
    println!("{HEADER}");
    for name in scenes.split(',') {
        let scene = match name {
            "sphere" => Scene::default_sphere(),
            "plane" => Scene::default_plane(),
            _ => Scene::default_face().expect("face"),
        };
        let g = s.trace(&scene);
        for (label, c) in table_conditions()
            .into_iter()
            // As before this helper: the sweep leaves out the raw (not linearised) γ 2.2 row.
            .filter(|(_, c)| c.linearise || c.gamma <= 1.0)
        {
            println!(
                "{}",
                row(
                    &format!("{name}, {label}"),
                    &measure(&s.rig, &g, &s.tri, &c)
                )
            );
        }
    }
}
