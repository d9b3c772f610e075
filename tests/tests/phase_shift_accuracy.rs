//! Ground-truth accuracy of the phase-shift codec on the simulated rig: every slide of
//! `examples/phase-shift-1280x1024.pattern.json` captured → `rig_fringe::decode` → triangulate
//! → compare depth (mm) and projector column (px) with the simulator's exact answer.
//!
//! The issue's targets (face at ~600 mm, 1280×1024, baseline 200 mm, 8-bit, σ = 2 DN), over
//! the pixels both camera and projector see (`GroundTruth::both_see`): RMS |Δz| ≤ 0.15 mm,
//! ≥ 97 % of those pixels reconstructed, none off by more than 2 mm; plane and sphere RMS
//! ≤ 0.05 mm; no gross errors at a sphere's limb (what cannot be decoded is masked).
//!
//! Every figure is computed over two masks and labelled with it:
//! - `both_see`: all pixels both camera and projector see (the issue's mask). Silhouette
//!   pixels there mix surfaces through the camera PSF, a physical bias no decoder removes.
//! - `interior(2)`: `both_see_interior(2)`, `both_see` eroded by 2 px past that mixing.
//!
//! `phase_shift_accuracy_table` prints scene × noise × gamma and the pattern candidates that
//! were measured to choose the example (run with `--nocapture`).

use rig_calibration::triangulate::Triangulator;
use rig_fringe::{
    Axis, Codec, DecodeOptions, PatternDescription, PhaseShiftAxis, PhaseShiftPattern,
    ProjectorSize, SlideQuantization, decode, phase_shift::unwrap_failure_count, slides,
};
use rig_sim::{CameraSettings, GeometryBuffer, Scene, SimRig};
use rig_tests::accuracy::{Booth, DepthFigures, GROSS_MM, capture, decoded_outside, depth_figures};
use rig_tests::measure::{load_average, own_cpu_seconds};

/// The booth's phase-shift pattern as shipped in `examples/`.
const EXAMPLE_JSON: &str = include_str!("../../examples/phase-shift-1280x1024.pattern.json");

/// A columns-only phase-shift pattern for the 1280×1024 booth projector, slides rounded to
/// 8 bits as the projector shows them.
fn columns(steps: u32, periods_across: &[f64]) -> PatternDescription {
    PatternDescription::new(
        ProjectorSize {
            width: 1280,
            height: 1024,
        },
        Codec::PhaseShift(PhaseShiftPattern {
            quantization: SlideQuantization::EightBit,
            ..PhaseShiftPattern::new(vec![PhaseShiftAxis {
                axis: Axis::Columns,
                steps,
                periods_across: periods_across.to_vec(),
            }])
        }),
    )
}

/// The example file, parsed and validated.
fn example() -> PatternDescription {
    PatternDescription::from_json(EXAMPLE_JSON).expect("the example pattern parses and validates")
}

/// Figures of one decode over `both_see` and over `both_see_interior(2)`, plus pixels decoded
/// outside `both_see` and unwrap failures (inside the image).
#[derive(Debug, Clone, Copy)]
struct Measured {
    both: DepthFigures,
    interior: DepthFigures,
    decoded_outside: usize,
    unwrap_failures: usize,
}

/// One capture condition.
#[derive(Debug, Clone, Copy)]
struct Condition {
    noise_dn: f64,
    gamma: f64,
    /// Linearise the frames through the response path (`rig_recon::FrameLineariser` with the
    /// camera's response sampled at 17 levels, as `rigd calibrate response` records it).
    linearise: bool,
}

impl Default for Condition {
    /// The issue's conditions: σ = 2 DN, linear response.
    fn default() -> Self {
        Self {
            noise_dn: 2.0,
            gamma: 1.0,
            linearise: false,
        }
    }
}

/// The lineariser of a camera with response `normalised = irradiance^(1/γ)`, from the
/// response sampled at 17 levels.
fn lineariser(gamma: f64) -> rig_recon::FrameLineariser {
    let levels: Vec<f64> = (0..=16).map(|i| f64::from(i) / 16.0).collect();
    let camera: Vec<f64> = levels.iter().map(|l| l.powf(1.0 / gamma)).collect();
    let curve = rig_calibration::ResponseCurve::new(levels, camera).expect("a monotonic curve");
    rig_recon::FrameLineariser::new(&curve)
}

/// Captures every slide of `pattern` on `geometry` under `c`, decodes, triangulates and
/// measures; `Err` carries the error's text.
fn measure(
    rig: &SimRig,
    geometry: &GeometryBuffer,
    tri: &Triangulator,
    pattern: &PatternDescription,
    c: Condition,
) -> Result<Measured, String> {
    let camera = CameraSettings {
        noise_dn: c.noise_dn,
        response_gamma: c.gamma,
        ..rig.camera
    };
    let mut frames = capture(rig, geometry, pattern, &camera)?;
    if c.linearise {
        let l = lineariser(c.gamma);
        frames = frames.iter().map(|f| l.frame(f)).collect();
    }
    let options = DecodeOptions::default();
    let decoded = decode(pattern, &frames, &options, &mut ()).map_err(|e| e.to_string())?;
    let px = decoded.projector_x.as_ref().ok_or("no projector_x")?;
    let depth = tri
        .depth_from_columns(px.as_raw())
        .map_err(|e| e.to_string())?;
    let gt = geometry.ground_truth();
    let interior = gt.both_see_interior(2);
    Ok(Measured {
        both: depth_figures(&depth, px.as_raw(), gt, &gt.both_see, f64::INFINITY),
        interior: depth_figures(&depth, px.as_raw(), gt, &interior, f64::INFINITY),
        decoded_outside: decoded_outside(&depth, gt),
        unwrap_failures: unwrap_failure_count(&decoded, options.min_modulation),
    })
}

const HEADER: &str = "| scene / condition                       | mask        | med mm | RMS mm | max mm  | coverage | gross>2mm     | med px | RMS px | outside | unwrap fail |\n\
                      |-----------------------------------------|-------------|--------|--------|---------|----------|---------------|--------|--------|---------|-------------|";

fn rows(label: &str, m: &Result<Measured, String>) -> String {
    match m {
        Ok(m) => [("both_see", &m.both), ("interior(2)", &m.interior)]
            .iter()
            .map(|(mask, f)| {
                format!(
                    "| {label:<39} | {mask:<11} | {:>6.3} | {:>6.3} | {:>7.3} | {:>6.2} % | {:>5} ({:.3} %) | {:>6.3} | {:>6.3} | {:>7} | {:>11} |",
                    f.median_mm,
                    f.rms_mm,
                    f.max_mm,
                    100.0 * f.coverage,
                    f.gross,
                    100.0 * f.gross_fraction(),
                    f.median_px,
                    f.rms_px,
                    m.decoded_outside,
                    m.unwrap_failures
                )
            })
            .collect::<Vec<_>>()
            .join("\n"),
        Err(e) => format!("| {label:<39} | decode failed: {e} |"),
    }
}

#[test]
fn example_pattern_parses_validates_and_decodes() {
    let p = example();
    assert_eq!(
        p.projector,
        ProjectorSize {
            width: 1280,
            height: 1024
        }
    );
    assert_eq!(p, chosen(), "the example file is the chosen pattern");
    assert_eq!(slides(&p).len(), p.frame_count());
    // Projector seen by an identity camera (camera pixel = projector pixel), grey 0.1 + 0.7 ×
    // slide: every pixel decodes to its own column within 0.02 projector px (8-bit slides:
    // ≤ 1/510 intensity error per slide, ≤ ~0.004 rad ≈ 0.008 px at the 12.8 px pitch).
    let frames: Vec<_> = slides(&p)
        .into_iter()
        .map(|s| {
            let mut img = s.image;
            img.pixels_mut().for_each(|v| v[0] = 0.1 + 0.7 * v[0]);
            img
        })
        .collect();
    let d = decode(&p, &frames, &DecodeOptions::default(), &mut ()).expect("decodes");
    let px = d.projector_x.expect("columns are coded");
    let mut worst = 0.0f64;
    for (x, _, v) in px.enumerate_pixels() {
        worst = worst.max((f64::from(v[0]) - f64::from(x)).abs());
    }
    assert!(
        worst < 0.02,
        "identity decode: worst error {worst} projector px (NaN = masked)"
    );
    assert_eq!(d.report.valid_fraction, 1.0);
}

/// The pattern chosen for the booth (see the table test for the candidates measured).
fn chosen() -> PatternDescription {
    columns(4, &[100.0, 10.0, 1.0])
}

#[test]
fn face_meets_the_issue_targets() {
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let m = measure(&s.rig, &face, &s.tri, &example(), Condition::default()).expect("decodes");
    println!("{HEADER}\n{}", rows("face, σ 2 DN", &Ok(m)));
    // All three targets over the issue's mask, `both_see`.
    let f = m.both;
    assert!(
        f.rms_mm <= 0.15,
        "face RMS |Δz| over both_see {:.3} mm > 0.15 mm",
        f.rms_mm
    );
    assert!(
        f.coverage >= 0.97,
        "face coverage over both_see {:.2} % < 97 %",
        100.0 * f.coverage
    );
    assert_eq!(
        f.gross, 0,
        "face: {} pixels of both_see off by > {GROSS_MM} mm (max {:.2} mm), want none",
        f.gross, f.max_mm
    );
}

#[test]
fn plane_rms_within_0_05_mm_and_no_gross_errors() {
    plane_or_sphere_meets_the_targets("plane", &Scene::default_plane());
}

#[test]
fn sphere_rms_within_0_05_mm_and_no_gross_limb_errors() {
    plane_or_sphere_meets_the_targets("sphere", &Scene::default_sphere());
}

fn plane_or_sphere_meets_the_targets(name: &str, scene: &Scene) {
    let s = Booth::default_booth();
    {
        let g = s.trace(scene);
        let m = measure(&s.rig, &g, &s.tri, &example(), Condition::default()).expect("decodes");
        println!("{HEADER}\n{}", rows(name, &Ok(m)));
        // RMS, coverage and gross errors over the issue's mask, `both_see` (the sphere's
        // limb is in it).
        let f = m.both;
        assert!(
            f.rms_mm <= 0.05,
            "{name} RMS |Δz| over both_see {:.4} mm > 0.05 mm",
            f.rms_mm
        );
        assert_eq!(
            f.gross, 0,
            "{name}: {} pixels of both_see off by > {GROSS_MM} mm (max {:.2} mm), want none",
            f.gross, f.max_mm
        );
        assert!(
            f.coverage >= 0.97,
            "{name} coverage over both_see {:.2} % < 97 %",
            100.0 * f.coverage
        );
    }
}

#[test]
fn phase_shift_accuracy_table() {
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let plane = s.trace(&Scene::default_plane());
    let sphere = s.trace(&Scene::default_sphere());
    let p = example();
    let mut lines = vec![HEADER.to_owned()];
    let conditions = [
        (
            "σ 0 DN",
            Condition {
                noise_dn: 0.0,
                ..Condition::default()
            },
        ),
        ("σ 2 DN", Condition::default()),
        (
            "σ 5 DN",
            Condition {
                noise_dn: 5.0,
                ..Condition::default()
            },
        ),
        (
            "σ 2 DN, camera γ 2.2",
            Condition {
                gamma: 2.2,
                ..Condition::default()
            },
        ),
        (
            "σ 2 DN, γ 2.2 linearised",
            Condition {
                gamma: 2.2,
                linearise: true,
                ..Condition::default()
            },
        ),
    ];
    let mut decoded = 0;
    for (name, g) in [("face", &face), ("plane", &plane), ("sphere", &sphere)] {
        for (label, c) in conditions {
            let m = measure(&s.rig, g, &s.tri, &p, c);
            decoded += usize::from(m.is_ok());
            lines.push(rows(&format!("{name}, {label}"), &m));
        }
    }
    println!("{}", lines.join("\n"));
    // The table is informative; every condition of the chosen pattern must at least decode.
    assert_eq!(decoded, 15, "some conditions failed to decode");
}

/// The pattern candidates measured to choose the example, on all three scenes at σ 2 DN and
/// with camera γ 2.2 (diagnostics, slow: `--ignored --nocapture`).
#[test]
#[ignore]
fn pattern_candidates() {
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let plane = s.trace(&Scene::default_plane());
    let sphere = s.trace(&Scene::default_sphere());
    let conditions = [
        ("σ 2 DN", Condition::default()),
        (
            "σ 2 DN, γ 2.2",
            Condition {
                gamma: 2.2,
                ..Condition::default()
            },
        ),
    ];
    let mut lines = vec![HEADER.to_owned()];
    // Candidates measured to choose the example (σ 2 DN and γ 2.2).
    for (label, cand) in [
        ("4 × [64, 8, 1], 20 px", columns(4, &[64.0, 8.0, 1.0])),
        ("3 × [100, 10, 1], 12.8 px", columns(3, &[100.0, 10.0, 1.0])),
        ("4 × [100, 10, 1], 12.8 px", columns(4, &[100.0, 10.0, 1.0])),
        ("4 × [128, 12, 1], 10 px", columns(4, &[128.0, 12.0, 1.0])),
        ("6 × [64, 8, 1], 20 px", columns(6, &[64.0, 8.0, 1.0])),
    ] {
        for (name, g) in [("face", &face), ("plane", &plane), ("sphere", &sphere)] {
            for (cl, c) in conditions {
                lines.push(rows(
                    &format!("{label}, {name}, {cl}"),
                    &measure(&s.rig, g, &s.tri, &cand, c),
                ));
            }
        }
    }
    println!("{}", lines.join("\n"));
}

/// The booth, the traced face, the booth's phase-shift pattern and one capture of it at the
/// booth camera's settings (σ 2 DN): the input of the diagnostics below.
fn booth_face_capture() -> (
    Booth,
    GeometryBuffer,
    PatternDescription,
    Vec<rig_fringe::GrayF32>,
) {
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let p = example();
    let frames = capture(&s.rig, &face, &p, &s.rig.camera).expect("capture");
    (s, face, p, frames)
}

/// Where the face's unwrap errors are: modulation and disagreement of gross pixels, and what
/// floors would keep (diagnostics: `--ignored --nocapture`).
#[test]
#[ignore]
fn diagnose_face_unwrap_errors() {
    let (s, face, p, frames) = booth_face_capture();
    let d = decode(&p, &frames, &DecodeOptions::default(), &mut ()).expect("decodes");
    let px = d.projector_x.as_ref().expect("columns");
    let depth = s.tri.depth_from_columns(px.as_raw()).expect("depth");
    let gt = face.ground_truth();
    let dis = &d
        .intermediates
        .iter()
        .find(|i| i.name == "unwrap_disagreement_columns")
        .expect("disagreement")
        .image;
    let m = d.modulation.as_raw();
    let mut mods: Vec<f32> = (0..m.len())
        .filter(|&i| gt.both_see[i])
        .map(|i| m[i])
        .collect();
    mods.sort_by(f32::total_cmp);
    for q in [0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.5] {
        println!(
            "modulation p{q}: {:.4}",
            mods[(q * mods.len() as f64) as usize]
        );
    }
    for floor in [0.02f32, 0.03, 0.04, 0.05, 0.06, 0.08] {
        for maxd in [0.25f32, 0.2, 0.15, 0.1] {
            let (mut kept, mut gross) = (0usize, 0usize);
            for i in 0..m.len() {
                if gt.both_see[i]
                    && depth[i].is_finite()
                    && m[i] >= floor
                    && dis.as_raw()[i] <= maxd
                {
                    kept += 1;
                    if (f64::from(depth[i]) - gt.depth_mm[i]).abs() > GROSS_MM {
                        gross += 1;
                    }
                }
            }
            println!(
                "floor {floor} maxd {maxd}: coverage {:.2} %, gross {gross}",
                100.0 * kept as f64 / mods.len() as f64
            );
        }
    }
    let interior = gt.both_see_interior(2);
    let gross_interior = (0..m.len())
        .filter(|&i| {
            interior[i]
                && depth[i].is_finite()
                && (f64::from(depth[i]) - gt.depth_mm[i]).abs() > GROSS_MM
        })
        .count();
    println!("gross in interior(2): {gross_interior}");
    let mut shown = 0;
    for i in 0..m.len() {
        if gt.both_see[i]
            && depth[i].is_finite()
            && (f64::from(depth[i]) - gt.depth_mm[i]).abs() > GROSS_MM
            && shown < 40
            && i % 3 == 0
        {
            shown += 1;
            println!(
                "gross at ({}, {}): mod {:.4}, dis {:.3}, err {:.1} px, interior {}, gt x' {:.1?}, both {:?}",
                i % 1280,
                i / 1280,
                m[i],
                dis.as_raw()[i],
                f64::from(px.as_raw()[i]) - gt.projector_x[i],
                interior[i],
                &gt.projector_x[i - 2..i + 3],
                &gt.both_see[i - 2..i + 3]
            );
        }
    }
}

/// Where the depth error's sum of squares comes from, per scene at σ 2 DN: by distance to the
/// edge of `both_see` and by modulation, plus every gross pixel (diagnostics:
/// `--ignored --nocapture`).
#[test]
#[ignore]
#[allow(clippy::needless_range_loop)] // indexes a dozen per-pixel planes at once
fn diagnose_error_sources() {
    let s = Booth::default_booth();
    let p = example();
    for (name, scene) in [
        ("face", Scene::default_face().expect("embedded face mesh")),
        ("sphere", Scene::default_sphere()),
    ] {
        let g = s.trace(&scene);
        let frames = capture(&s.rig, &g, &p, &s.rig.camera).expect("capture");
        let d = decode(&p, &frames, &DecodeOptions::default(), &mut ()).expect("decodes");
        let px = d.projector_x.as_ref().expect("columns");
        let depth = s.tri.depth_from_columns(px.as_raw()).expect("depth");
        let gt = g.ground_truth();
        let interiors: Vec<Vec<bool>> = (1..=6).map(|r| gt.both_see_interior(r)).collect();
        let m = d.modulation.as_raw();
        let dis = &d
            .intermediates
            .iter()
            .find(|i| i.name == "unwrap_disagreement_columns")
            .expect("disagreement")
            .image;
        let mod_edges = [0.0f32, 0.03, 0.05, 0.08, 0.12, 0.2, f32::INFINITY];
        // [edge distance 0..=6][modulation bin] → (count, Σe², gross)
        let mut table = vec![vec![(0usize, 0.0f64, 0usize); mod_edges.len() - 1]; 7];
        let mut total = 0.0;
        let mut n = 0usize;
        let mut gross = Vec::new();
        for i in 0..m.len() {
            if !gt.both_see[i] || !depth[i].is_finite() {
                continue;
            }
            let e = f64::from(depth[i]) - gt.depth_mm[i];
            let dist = interiors.iter().take_while(|v| v[i]).count();
            let b = mod_edges
                .windows(2)
                .position(|w| m[i] >= w[0] && m[i] < w[1])
                .unwrap_or(0);
            let cell = &mut table[dist][b];
            cell.0 += 1;
            cell.1 += e * e;
            total += e * e;
            n += 1;
            if e.abs() > GROSS_MM {
                cell.2 += 1;
                gross.push((i, e, dist));
            }
        }
        println!("{name}: {n} px, RMS {:.3} mm", (total / n as f64).sqrt());
        // Undecoded both_see pixels by reason (as far as the outputs tell) and edge distance.
        let mut lost = [[0usize; 7]; 3];
        for i in 0..m.len() {
            if gt.both_see[i] && !depth[i].is_finite() {
                let dist = interiors.iter().take_while(|v| v[i]).count();
                let reason = if m[i] < DecodeOptions::default().min_modulation {
                    0
                } else if dis.as_raw()[i] > 0.25 {
                    1
                } else {
                    2
                };
                lost[reason][dist] += 1;
            }
        }
        for (label, row) in ["modulation", "disagreement", "ratio/spatial/edge"]
            .iter()
            .zip(lost)
        {
            println!("lost to {label} by edge distance 0..=6: {row:?}");
        }
        println!("dist | mod bin | count | share of Σe² | RMS mm | gross");
        for (dist, row) in table.iter().enumerate() {
            for (b, &(c, s2, gr)) in row.iter().enumerate() {
                if c > 0 {
                    println!(
                        "{dist} | {:.2}–{:.2} | {c} | {:.1} % | {:.3} | {gr}",
                        mod_edges[b],
                        mod_edges[b + 1],
                        100.0 * s2 / total,
                        (s2 / c as f64).sqrt()
                    );
                }
            }
        }
        let w = gt.width as usize;
        // True |∇x'| (projector px per camera px) by central differences, NaN at edges.
        let grad = |i: usize| -> f64 {
            let (x, y) = (i % w, i / w);
            if x == 0 || y == 0 || x + 1 >= w || y + 1 >= gt.height as usize {
                return f64::NAN;
            }
            let gx = (gt.projector_x[i + 1] - gt.projector_x[i - 1]) / 2.0;
            let gy = (gt.projector_x[i + w] - gt.projector_x[i - w]) / 2.0;
            gx.hypot(gy)
        };
        let mut hist = [0usize; 8];
        let mut hist_gross = [0usize; 8];
        let grad_edges = [0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 10.0];
        for i in 0..m.len() {
            if gt.both_see[i] {
                let g = grad(i);
                let b = grad_edges.iter().rposition(|&e| g >= e).unwrap_or(7);
                hist[b] += 1;
                if depth[i].is_finite() && (f64::from(depth[i]) - gt.depth_mm[i]).abs() > 1.0 {
                    hist_gross[b] += 1;
                }
            }
        }
        println!("true |∇x'| ≥ bin edge: both_see count / decoded with error > 1 mm");
        for b in 0..8 {
            println!(
                "  ≥ {:>4}: {:>7} / {}",
                grad_edges[b], hist[b], hist_gross[b]
            );
        }
        for &(i, e, dist) in gross.iter().take(60) {
            println!("  true |∇x'| {:.2}", grad(i));
            println!(
                "gross ({}, {}): err {e:.1} mm, {:.2} px, dist {dist}, mod {:.4}, dis {:.3}, edge-neighbour {}",
                i % w,
                i / w,
                f64::from(px.as_raw()[i]) - gt.projector_x[i],
                m[i],
                dis.as_raw()[i],
                gt.edge[i]
            );
            // 5×5 neighbourhood: error (projector px) or `.` not decoded / `-` not both_see,
            // then modulation.
            let (x, y) = (i % w, i / w);
            for yy in y.saturating_sub(2)..(y + 3).min(gt.height as usize) {
                let mut line = String::new();
                for xx in x.saturating_sub(2)..(x + 3).min(w) {
                    let q = yy * w + xx;
                    let e = f64::from(px.as_raw()[q]) - gt.projector_x[q];
                    if !gt.both_see[q] {
                        line += &format!(" {:>6}", "-");
                    } else if e.is_finite() {
                        line += &format!(" {e:>6.2}");
                    } else {
                        line += &format!(" {:>6}", ".");
                    }
                }
                line += "  |";
                for xx in x.saturating_sub(2)..(x + 3).min(w) {
                    line += &format!(" {:.3}", m[yy * w + xx]);
                }
                println!("    {line}");
            }
        }
    }
}

/// Wall-clock and process CPU time per decoder stage.
struct StageClock {
    last: (std::time::Instant, f64),
    stages: Vec<(&'static str, f64, f64)>,
}

impl StageClock {
    fn start() -> Self {
        Self {
            last: (std::time::Instant::now(), own_cpu_seconds()),
            stages: Vec::new(),
        }
    }
}

impl rig_fringe::StageObserver for StageClock {
    fn stage_done(&mut self, stage: &'static str) {
        let now = (std::time::Instant::now(), own_cpu_seconds());
        self.stages.push((
            stage,
            (now.0 - self.last.0).as_secs_f64(),
            now.1 - self.last.1,
        ));
        self.last = now;
    }
}

/// Decode time of the booth pattern on the simulated face, per stage (wall) and in total
/// (wall and process CPU), over 20 decodes (`--ignored --nocapture`; build with
/// `--release` for representative figures, and read the load average printed with them).
#[test]
#[ignore]
fn decode_timing() {
    let (_, _, p, frames) = booth_face_capture();
    let options = DecodeOptions::default();
    decode(&p, &frames, &options, &mut ()).expect("warm-up decode");
    let runs = 20;
    let mut per_stage: Vec<(&'static str, f64, f64)> = Vec::new();
    let (cpu0, wall0) = (own_cpu_seconds(), std::time::Instant::now());
    for _ in 0..runs {
        let mut clock = StageClock::start();
        decode(&p, &frames, &options, &mut clock).expect("decode");
        if per_stage.is_empty() {
            per_stage = clock
                .stages
                .iter()
                .map(|&(n, _, _)| (n, 0.0, 0.0))
                .collect();
        }
        for (acc, (_, wall, cpu)) in per_stage.iter_mut().zip(&clock.stages) {
            acc.1 += wall;
            acc.2 += cpu;
        }
    }
    let wall = wall0.elapsed().as_secs_f64() / f64::from(runs);
    let cpu = (own_cpu_seconds() - cpu0) / f64::from(runs);
    let load = load_average();
    println!(
        "decode 1280×1024 × 12 frames, {} cores: wall {:.1} ms, CPU {:.1} ms (load average {})",
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        1e3 * wall,
        1e3 * cpu,
        load
    );
    for (name, wall, cpu) in per_stage {
        println!(
            "  {name}: {:.1} ms wall, {:.1} ms CPU",
            1e3 * wall / f64::from(runs),
            1e3 * cpu / f64::from(runs)
        );
    }
}

/// The face's gross pixels under σ 2 / 5 DN and raw γ 2.2: error, modulation, its 3×3 RMS,
/// decoded neighbours and the 4-step model residual (diagnostics: `--ignored --nocapture`).
#[test]
#[ignore]
#[allow(clippy::needless_range_loop)] // indexes several per-pixel planes at once
fn diagnose_gross_pixels() {
    let s = Booth::default_booth();
    let face = s.trace(&Scene::default_face().expect("embedded face mesh"));
    let p = example();
    let gt = face.ground_truth();
    let w = 1280usize;
    for (label, noise_dn, gamma) in [("σ 2", 2.0, 1.0), ("σ 5", 5.0, 1.0), ("γ 2.2", 2.0, 2.2)] {
        let camera = CameraSettings {
            noise_dn,
            response_gamma: gamma,
            ..s.rig.camera
        };
        let frames = capture(&s.rig, &face, &p, &camera).expect("capture");
        let d = decode(&p, &frames, &DecodeOptions::default(), &mut ()).expect("decodes");
        let px = d.projector_x.as_ref().expect("columns");
        let depth = s.tri.depth_from_columns(px.as_raw()).expect("depth");
        let m = d.modulation.as_raw();
        let mask = d.mask.as_raw();
        let n = m.len();
        // 4-step residual (I0 − I1 + I2 − I3) RMS over the 3 levels, /2 = noise σ estimate.
        let raw: Vec<&[f32]> = frames.iter().map(|f| f.as_raw().as_slice()).collect();
        let residual: Vec<f32> = (0..n)
            .map(|i| {
                let mut sum = 0.0f32;
                for level in 0..3 {
                    let r = raw[4 * level][i] - raw[4 * level + 1][i] + raw[4 * level + 2][i]
                        - raw[4 * level + 3][i];
                    sum += r * r;
                }
                (sum / 12.0).sqrt()
            })
            .collect();
        let mut decoded_res: Vec<f32> = (0..n)
            .filter(|&i| mask[i] > 0.0)
            .map(|i| residual[i])
            .collect();
        decoded_res.sort_by(f32::total_cmp);
        println!(
            "{label}: residual σ over decoded: p50 {:.5} p90 {:.5} p99 {:.5} (DN/255 = {:.5})",
            decoded_res[decoded_res.len() / 2],
            decoded_res[decoded_res.len() * 9 / 10],
            decoded_res[decoded_res.len() * 99 / 100],
            noise_dn / 255.0
        );
        let interior = gt.both_see_interior(2);
        for i in 0..n {
            if !(gt.both_see[i] && depth[i].is_finite()) {
                continue;
            }
            let err = f64::from(depth[i]) - gt.depth_mm[i];
            if err.abs() <= GROSS_MM {
                continue;
            }
            let (x, y) = (i % w, i / w);
            let (mut sq, mut cnt, mut dec) = (0.0f32, 0, 0);
            for yy in y - 1..=y + 1 {
                for xx in x - 1..=x + 1 {
                    let q = yy * w + xx;
                    sq += m[q] * m[q];
                    cnt += 1;
                    dec += usize::from(mask[q] > 0.0 && q != i);
                }
            }
            println!(
                "  ({x}, {y}): {err:+.2} mm {:+.2} px, mod {:.4}, rms3 {:.4}, decoded nbrs {dec}, residual {:.4}, interior {}",
                f64::from(px.as_raw()[i]) - gt.projector_x[i],
                m[i],
                (sq / cnt as f32).sqrt(),
                residual[i],
                interior[i]
            );
        }
    }
}
