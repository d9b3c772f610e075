//! `rigd calibrate`: camera + projector calibration from checkerboard views lit by a
//! phase-shift pattern (`rig_calibrate::calibrate_rig`), camera-only calibration from plain
//! photos (`rigd calibrate camera`), the grey-ramp radiometric response
//! (`rigd calibrate response`), and a check of an existing calibration against new board views
//! (`rigd calibrate check`, `rig_calibrate::check_rig_calibration`).
//!
//! Everything is computed in memory first; the outputs are then written as temporary files
//! next to their targets and renamed into place, so a failed run leaves nothing behind (and
//! never a half-written file).

use anyhow::{Context, Result, bail};
use image::{GrayImage, RgbImage};
use rig_calibrate::{
    BoardSpec, CalibrateError, CalibrationCheck, CameraOptions, JointRefinement, LensConstraints,
    PrincipalPoint, RejectReason, RejectedView, RigOptions, calibrate_camera, calibrate_rig,
    check_rig_calibration, measure_response, measure_rig_corners,
};
use rig_calibration::{CalibrationFile, ImportHint, Intrinsics, Naming, ReprojectionErrors};
use rig_fringe::GrayF32;
use std::path::{Path, PathBuf};

/// The `format` tag of the camera-only calibration file written by `rigd calibrate camera`.
pub const CAMERA_FORMAT: &str = "rigd-camera-calibration";

/// Arguments of `rigd calibrate`.
///
/// Without a subcommand: calibrates camera and projector together. Each `--views` folder holds
/// one board pose: the frames of the pattern in capture order, named `NN.png` (as
/// `rigd patterns` names the slides) or `frameSeq_NN.png` (SLStudio), sorted by the number.
///
/// Writes, for `--out calib.json`: `calib.json` (rigd calibration file), `calib.report.json`
/// (RMS and per-view errors, parameter std devs, rejected views with reasons),
/// `calib.coverage.png` and `calib.projector-coverage.png` (where board corners were seen), and
/// the OpenCV FileStorage exports only when `--export-opencv-yaml` / `--export-opencv-xml` are
/// given (SLStudio key names). Existing files are replaced. On any error nothing is written
/// and the exit code is 1.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    /// Camera-only calibration, or the radiometric response.
    #[command(subcommand)]
    pub mode: Option<Mode>,
    /// Pattern description (JSON) the views were captured with; must be phase-shift coding
    /// both columns and rows.
    #[arg(long, required = true)]
    pub pattern: Option<PathBuf>,
    /// Checkerboard: inner corners and square size, e.g. `13x9@10mm`.
    #[arg(long, required = true)]
    pub board: Option<String>,
    /// View folders, one per board pose.
    #[arg(long, required = true, num_args = 1..)]
    pub views: Vec<PathBuf>,
    /// Output calibration file (JSON); the report and coverage images go next to it.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// Lens model constraints: `default` (fx, fy, cx, cy, k1 k2 p1 p2 free for both devices,
    /// full joint refinement) or `slstudio` (SLStudio's: fx = fy, camera principal point at
    /// the centre, k1 only, then only the camera–projector transform refined).
    #[arg(long, value_enum, default_value_t = Model::Default)]
    pub model: Model,
    /// Fix the camera's principal point at the image centre.
    #[arg(long)]
    pub fix_principal_point: bool,
    /// Impose square pixels (fx = fy) on camera and projector.
    #[arg(long)]
    pub fix_aspect: bool,
    /// Also write the calibration as OpenCV FileStorage YAML (SLStudio key names).
    #[arg(long, value_name = "PATH")]
    pub export_opencv_yaml: Option<PathBuf>,
    /// Also write the calibration as OpenCV FileStorage XML (SLStudio key names, what
    /// SLStudio's calibration.xml holds).
    #[arg(long, value_name = "PATH")]
    pub export_opencv_xml: Option<PathBuf>,
}

/// Lens model presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Model {
    /// The calibrate crate's defaults (`RigOptions::default()`).
    Default,
    /// SLStudio's constraints (`RigOptions::slstudio()`).
    Slstudio,
}

/// Subcommands of `rigd calibrate`.
#[derive(Debug, clap::Subcommand)]
pub enum Mode {
    /// Calibrate the camera alone from plain photos of the board.
    ///
    /// Writes `--out` as a camera-only JSON file:
    /// `{"format": "rigd-camera-calibration", "version": 1, "board": "9x6@25mm",
    /// "camera": {width, height, fx, fy, cx, cy, skew, distortion: [k1, k2, p1, p2, k3]},
    /// "errors": {"rms_camera_px": ..}}`, plus `<stem>.report.json` and `<stem>.coverage.png`
    /// next to it. Nothing is written on error.
    Camera(CameraArgs),
    /// Fit the grey-ramp radiometric response and store it into a calibration file.
    ///
    /// `--frames` are captured while the projector shows the uniform grey `--levels` (same
    /// order, levels in [0, 1]: divide 8-bit levels by 255). The curve is stored into the
    /// `--calib` file (replaced atomically; use `--out` to write elsewhere).
    Response(ResponseArgs),
    /// Check a calibration against board views: has the rig moved since it was calibrated?
    ///
    /// The board corners are measured in camera and projector as `rigd calibrate` measures
    /// them; with every lens parameter and the camera–projector transform held fixed only the
    /// board poses are fitted, and the camera, projector and stereo reprojection RMS are
    /// printed. Then the transform alone is refitted (lenses still fixed), and how far it moves
    /// is printed: a bumped projector shows here. Exits 1 when a limit is exceeded (the figures
    /// are printed first); writes nothing.
    Check(CheckArgs),
}

/// Arguments of `rigd calibrate check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Calibration to check (rigd JSON, or OpenCV/SLStudio XML or YAML).
    #[arg(long)]
    pub calibration: PathBuf,
    /// Pattern description (JSON) the views were captured with (phase-shift, both axes).
    #[arg(long)]
    pub pattern: PathBuf,
    /// Checkerboard: inner corners and square size, e.g. `13x9@10mm`.
    #[arg(long)]
    pub board: String,
    /// View folders, one per board pose (named as for `rigd calibrate`).
    #[arg(long, required = true, num_args = 1..)]
    pub views: Vec<PathBuf>,
    /// How corners are measured (as for `rigd calibrate --model`).
    #[arg(long, value_enum, default_value_t = Model::Default)]
    pub model: Model,
    /// Largest acceptable stereo reprojection RMS with the calibration as given, px.
    #[arg(long, default_value_t = 1.0)]
    pub max_stereo_rms_px: f64,
    /// Largest acceptable move of the refitted camera–projector translation, mm.
    #[arg(long, default_value_t = 1.0)]
    pub max_translation_change_mm: f64,
    /// Largest acceptable turn of the refitted camera–projector rotation, degrees.
    #[arg(long, default_value_t = 0.1)]
    pub max_rotation_change_deg: f64,
    /// Print the figures as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `rigd calibrate camera`.
#[derive(Debug, clap::Args)]
pub struct CameraArgs {
    /// Checkerboard: inner corners and square size, e.g. `9x6@25mm`.
    #[arg(long)]
    pub board: String,
    /// Photos of the board (any format `image` reads; colour is converted to grey).
    #[arg(long, required = true, num_args = 1..)]
    pub images: Vec<PathBuf>,
    /// Output camera calibration file (JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// Fix the principal point at the image centre.
    #[arg(long)]
    pub fix_principal_point: bool,
    /// Impose square pixels (fx = fy).
    #[arg(long)]
    pub fix_aspect: bool,
}

/// Arguments of `rigd calibrate response`.
#[derive(Debug, clap::Args)]
pub struct ResponseArgs {
    /// Projector grey levels in [0, 1], comma-separated, one per frame.
    #[arg(long, required = true, value_delimiter = ',', num_args = 1..)]
    pub levels: Vec<f64>,
    /// Camera frames, one per level, in the same order.
    #[arg(long, required = true, num_args = 1..)]
    pub frames: Vec<PathBuf>,
    /// Existing rigd calibration file to store the curve into.
    #[arg(long)]
    pub calib: PathBuf,
    /// Write the updated calibration here instead of replacing `--calib`.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `rigd calibrate`.
pub fn run(args: &Args) -> Result<()> {
    match &args.mode {
        Some(Mode::Camera(camera)) => run_camera(camera),
        Some(Mode::Response(response)) => run_response(response),
        Some(Mode::Check(check)) => run_check(check),
        None => run_rig(args),
    }
}

fn parse_board(text: &str) -> Result<BoardSpec> {
    text.parse::<BoardSpec>()
        .with_context(|| format!("bad --board {text:?} (expected e.g. 13x9@10mm)"))
}

fn run_rig(args: &Args) -> Result<()> {
    // clap enforces these without a subcommand; the checks keep the code panic-free.
    let (Some(pattern_path), Some(board_text), Some(out)) = (&args.pattern, &args.board, &args.out)
    else {
        bail!("rigd calibrate needs --pattern, --board, --views and --out");
    };
    let board = parse_board(board_text)?;
    let pattern = crate::common::load_pattern(pattern_path)?;
    let views = load_views(&args.views, pattern.frame_count(), pattern_path)?;
    let options = rig_options(args);
    let names: Vec<String> = args.views.iter().map(|p| p.display().to_string()).collect();
    let cal = calibrate_rig(&pattern, &views, &board, &options)
        .map_err(|e| calibrate_error(e, &names))
        .context("calibration failed")?;
    let report = &cal.report;

    let mut file = CalibrationFile::from(cal.calibration.clone());
    file.comment = Some(format!(
        "rigd calibrate: board {board_text}, {} of {} views, model {:?}",
        report.views_used, report.views_given, args.model
    ));
    file.errors = Some(ReprojectionErrors {
        rms_camera_px: Some(report.camera.rms_px),
        rms_projector_px: Some(report.projector.rms_px),
        rms_stereo_px: Some(report.stereo_rms_px),
    });
    let json = file
        .to_json()
        .context("the calibration result does not validate")?;
    let report_json = pretty(&serde_json::json!({
        "format": "rigd-calibration-report",
        "version": 1,
        "views": names,
        "report": report,
    }))?;

    let mut outputs = Outputs::default();
    outputs.add(out.clone(), json.into_bytes());
    outputs.add(sibling(out, "report.json"), report_json.into_bytes());
    outputs.add(sibling(out, "coverage.png"), png(&cal.camera_coverage)?);
    outputs.add(
        sibling(out, "projector-coverage.png"),
        png(&cal.projector_coverage)?,
    );
    if let Some(path) = &args.export_opencv_yaml {
        let text = rig_calibration::export_yaml(&file, Naming::SlStudio)
            .context("exporting OpenCV YAML")?;
        outputs.add(path.clone(), text.into_bytes());
    }
    if let Some(path) = &args.export_opencv_xml {
        let text =
            rig_calibration::export_xml(&file, Naming::SlStudio).context("exporting OpenCV XML")?;
        outputs.add(path.clone(), text.into_bytes());
    }
    outputs.commit()?;

    let c = &cal.calibration;
    println!(
        "calibrated from {} of {} views (board {board_text}, model {:?})",
        report.views_used, report.views_given, args.model
    );
    println!(
        "camera     {}x{}  f {:.2} / {:.2} px  c ({:.1}, {:.1})  k1 {:.4}  RMS {:.3} px",
        c.camera.width,
        c.camera.height,
        c.camera.fx,
        c.camera.fy,
        c.camera.cx,
        c.camera.cy,
        c.camera.distortion.k1,
        report.camera.rms_px
    );
    println!(
        "projector  {}x{}  f {:.2} / {:.2} px  c ({:.1}, {:.1})  k1 {:.4}  RMS {:.3} px",
        c.projector.width,
        c.projector.height,
        c.projector.fx,
        c.projector.fy,
        c.projector.cx,
        c.projector.cy,
        c.projector.distortion.k1,
        report.projector.rms_px
    );
    println!(
        "stereo RMS {:.3} px, baseline {:.1} mm, rotation {:.2} deg",
        report.stereo_rms_px, report.baseline_mm, report.rotation_deg
    );
    print_rejected(&report.rejected, &names);
    println!("wrote {}", outputs.listing());
    Ok(())
}

/// Reads each view folder's frames, refusing a folder whose frame count is not the pattern's.
fn load_views(
    dirs: &[PathBuf],
    frame_count: usize,
    pattern_path: &Path,
) -> Result<Vec<Vec<GrayF32>>> {
    let mut views = Vec::with_capacity(dirs.len());
    for dir in dirs {
        let paths = view_frames(dir)?;
        if paths.len() != frame_count {
            bail!(
                "view {} holds {} frames, the pattern {} has {frame_count}",
                dir.display(),
                paths.len(),
                pattern_path.display()
            );
        }
        let frames = paths
            .iter()
            .map(|p| rig_recon::output::read_frame(p).context("reading a view frame"))
            .collect::<Result<Vec<GrayF32>>>()?;
        views.push(frames);
    }
    Ok(views)
}

fn model_options(model: Model) -> RigOptions {
    match model {
        Model::Default => RigOptions::default(),
        Model::Slstudio => RigOptions::slstudio(),
    }
}

fn run_check(args: &CheckArgs) -> Result<()> {
    let board = parse_board(&args.board)?;
    let file = crate::common::load_calibration(&args.calibration, ImportHint::default())?;
    let pattern = crate::common::load_pattern(&args.pattern)?;
    let views = load_views(&args.views, pattern.frame_count(), &args.pattern)?;
    let names: Vec<String> = args.views.iter().map(|p| p.display().to_string()).collect();
    let corners = measure_rig_corners(&pattern, &views, &board, &model_options(args.model))
        .map_err(|e| calibrate_error(e, &names))
        .context("measuring the board corners failed")?;
    let check = check_rig_calibration(
        &file.calibration,
        &board,
        &corners.corners_px,
        &corners.corners_in_projector,
        100,
    )
    .map_err(|e| calibrate_error(e, &names))
    .context("checking the calibration failed")?;
    let exceeded = check_limits(&check, args);
    if args.json {
        println!(
            "{}",
            pretty(&serde_json::json!({
                "format": "rigd-calibration-check",
                "version": 1,
                "calibration": args.calibration.display().to_string(),
                "views": names,
                "check": check,
                "rejected": corners.rejected,
                "exceeded": exceeded,
            }))?
        );
    } else {
        println!(
            "checked {} against {} views ({} with projector corners)",
            args.calibration.display(),
            check.camera_views,
            check.projector_views
        );
        println!(
            "RMS camera {:.3} px, projector {:.3} px, stereo {:.3} px",
            check.camera_rms_px, check.projector_rms_px, check.stereo_rms_px
        );
        println!(
            "refitted camera-projector transform: moved {:.3} mm, turned {:.3} deg, stereo RMS {:.3} px",
            check.refit_translation_change_mm,
            check.refit_rotation_change_deg,
            check.refitted_stereo_rms_px
        );
        print_rejected(&corners.rejected, &names);
    }
    if !exceeded.is_empty() {
        bail!(
            "the calibration does not hold for these views: {}",
            exceeded.join("; ")
        );
    }
    Ok(())
}

/// What in `check` exceeds the limits `args` set (empty when the calibration holds).
fn check_limits(check: &CalibrationCheck, args: &CheckArgs) -> Vec<String> {
    if check.projector_views == 0 {
        return vec!["no view has projector corners, so the stereo figures are unknown".into()];
    }
    let figures = [
        (
            "stereo RMS",
            check.stereo_rms_px,
            args.max_stereo_rms_px,
            "px",
        ),
        (
            "the refitted translation moved",
            check.refit_translation_change_mm,
            args.max_translation_change_mm,
            "mm",
        ),
        (
            "the refitted rotation turned",
            check.refit_rotation_change_deg,
            args.max_rotation_change_deg,
            "deg",
        ),
    ];
    figures
        .iter()
        // A NaN figure (a fit that failed) counts as exceeded.
        .filter(|(_, value, limit, _)| value.is_nan() || value > limit)
        .map(|(name, value, limit, unit)| format!("{name} {value:.3} {unit} > {limit} {unit}"))
        .collect()
}

fn rig_options(args: &Args) -> RigOptions {
    let mut options = model_options(args.model);
    if args.fix_principal_point {
        options.camera.principal_point = PrincipalPoint::FixedAtCentre;
    }
    if args.fix_aspect {
        options.camera.fixed_aspect_ratio = Some(1.0);
        options.projector.fixed_aspect_ratio = Some(1.0);
    }
    if args.model == Model::Default {
        // Spelled out so the default model is visibly the crate's.
        options.joint_refinement = JointRefinement::default();
    }
    options
}

fn lens_options(fix_principal_point: bool, fix_aspect: bool) -> LensConstraints {
    let mut lens = LensConstraints::default();
    if fix_principal_point {
        lens.principal_point = PrincipalPoint::FixedAtCentre;
    }
    if fix_aspect {
        lens.fixed_aspect_ratio = Some(1.0);
    }
    lens
}

fn run_camera(args: &CameraArgs) -> Result<()> {
    let board = parse_board(&args.board)?;
    let images = args
        .images
        .iter()
        .map(|path| {
            image::open(path)
                .map(|img| img.to_luma8())
                .with_context(|| format!("cannot read image {}", path.display()))
        })
        .collect::<Result<Vec<GrayImage>>>()?;
    let options = CameraOptions {
        lens: lens_options(args.fix_principal_point, args.fix_aspect),
        ..CameraOptions::default()
    };
    let names: Vec<String> = args
        .images
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let cal = calibrate_camera(&images, &board, &options)
        .map_err(|e| calibrate_error(e, &names))
        .context("camera calibration failed")?;
    let report = &cal.report;
    let json = camera_json(&cal.intrinsics, &args.board, report.camera.rms_px)?;
    let report_json = pretty(&serde_json::json!({
        "format": "rigd-camera-calibration-report",
        "version": 1,
        "images": names,
        "report": report,
    }))?;
    let mut outputs = Outputs::default();
    outputs.add(args.out.clone(), json.into_bytes());
    outputs.add(sibling(&args.out, "report.json"), report_json.into_bytes());
    outputs.add(sibling(&args.out, "coverage.png"), png(&cal.coverage)?);
    outputs.commit()?;

    let k = &cal.intrinsics;
    println!(
        "calibrated the camera from {} of {} images (board {})",
        report.views_used, report.views_given, args.board
    );
    println!(
        "camera  {}x{}  f {:.2} / {:.2} px  c ({:.1}, {:.1})  k1 {:.4} k2 {:.4}  RMS {:.3} px",
        k.width,
        k.height,
        k.fx,
        k.fy,
        k.cx,
        k.cy,
        k.distortion.k1,
        k.distortion.k2,
        report.camera.rms_px
    );
    print_rejected(&report.rejected, &names);
    println!("wrote {}", outputs.listing());
    Ok(())
}

/// The camera-only file: `{"format": "rigd-camera-calibration", "version": 1, ...}`.
fn camera_json(camera: &Intrinsics, board: &str, rms_px: f64) -> Result<String> {
    camera
        .validate("camera")
        .context("the camera calibration does not validate")?;
    pretty(&serde_json::json!({
        "format": CAMERA_FORMAT,
        "version": 1,
        "board": board,
        "camera": camera,
        "errors": ReprojectionErrors {
            rms_camera_px: Some(rms_px),
            ..ReprojectionErrors::default()
        },
    }))
}

fn run_response(args: &ResponseArgs) -> Result<()> {
    if let Some(bad) = args
        .levels
        .iter()
        .find(|l| !(l.is_finite() && (0.0..=1.0).contains(*l)))
    {
        bail!("--levels must lie in [0, 1] (divide 8-bit levels by 255); got {bad}");
    }
    if args.levels.len() != args.frames.len() {
        bail!(
            "{} --levels for {} --frames: give one level per frame",
            args.levels.len(),
            args.frames.len()
        );
    }
    let text = std::fs::read_to_string(&args.calib)
        .with_context(|| format!("cannot read calibration {}", args.calib.display()))?;
    let mut file = CalibrationFile::from_json(&text).with_context(|| {
        format!(
            "{} is not a valid rigd calibration file",
            args.calib.display()
        )
    })?;
    let frames = args
        .frames
        .iter()
        .map(|p| rig_recon::output::read_frame(p).context("reading a ramp frame"))
        .collect::<Result<Vec<GrayF32>>>()?;
    let fit = measure_response(&frames, &args.levels, &Default::default())
        .context("response measurement failed")?;
    file.response = Some(fit.curve.clone());
    let json = file
        .to_json()
        .context("the updated calibration does not validate")?;
    let target = args.out.clone().unwrap_or_else(|| args.calib.clone());
    let mut outputs = Outputs::default();
    outputs.add(target, json.into_bytes());
    outputs.commit()?;
    let r = &fit.report;
    println!(
        "response from {} levels over {} pixels ({} saturated): gamma {}, max monotone adjustment {:.4}",
        r.projector_levels.len(),
        r.pixels_used,
        r.pixels_saturated,
        r.gamma
            .map_or_else(|| "n/a".to_owned(), |g| format!("{g:.3}")),
        r.max_monotone_adjustment
    );
    println!("wrote {}", outputs.listing());
    Ok(())
}

/// The frames of one view folder: `NN.png` or `frameSeq_NN.png`, sorted by `NN`.
fn view_frames(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read view folder {}", dir.display()))?;
    let mut frames: Vec<(u64, PathBuf)> = Vec::new();
    for entry in entries {
        let path = entry
            .with_context(|| format!("cannot list view folder {}", dir.display()))?
            .path();
        let Some(number) = frame_number(&path) else {
            continue;
        };
        if let Some((_, other)) = frames.iter().find(|(n, _)| *n == number) {
            bail!(
                "view {}: frames {} and {} have the same number",
                dir.display(),
                other.display(),
                path.display()
            );
        }
        frames.push((number, path));
    }
    if frames.is_empty() {
        bail!(
            "view {} holds no frames (expected NN.png or frameSeq_NN.png)",
            dir.display()
        );
    }
    frames.sort_by_key(|(n, _)| *n);
    Ok(frames.into_iter().map(|(_, p)| p).collect())
}

/// `12` for `12.png` or `frameSeq_12.png` (case-insensitive extension), else `None`.
fn frame_number(path: &Path) -> Option<u64> {
    let extension = path.extension()?.to_str()?;
    if !extension.eq_ignore_ascii_case("png") {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    let digits = stem.strip_prefix("frameSeq_").unwrap_or(stem);
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Turns a calibration error into a message naming each rejected view and why.
fn calibrate_error(error: CalibrateError, names: &[String]) -> anyhow::Error {
    match &error {
        CalibrateError::TooFewViews { rejected, .. } if !rejected.is_empty() => {
            let reasons: Vec<String> = rejected
                .iter()
                .map(|r| format!("{}: {}", view_name(r.view, names), describe(&r.reason)))
                .collect();
            anyhow::anyhow!("{error}; rejected views: {}", reasons.join("; "))
        }
        _ => anyhow::Error::new(error),
    }
}

fn view_name(index: usize, names: &[String]) -> String {
    names.get(index).map_or_else(
        || format!("view {index}"),
        |n| format!("view {index} ({n})"),
    )
}

fn print_rejected(rejected: &[RejectedView], names: &[String]) {
    if rejected.is_empty() {
        println!("rejected views: none");
    }
    for r in rejected {
        println!(
            "rejected {}: {}",
            view_name(r.view, names),
            describe(&r.reason)
        );
    }
}

/// A one-line description of why a view was rejected.
fn describe(reason: &RejectReason) -> String {
    match reason {
        RejectReason::BoardNotFound { detail } => format!("board not found ({detail})"),
        RejectReason::TooBlurred {
            edge_width_px,
            limit_px,
        } => format!("too blurred (edge width {edge_width_px:.2} px > {limit_px:.2} px)"),
        RejectReason::TooOblique {
            angle_deg,
            limit_deg,
        } => format!("too oblique ({angle_deg:.1} deg > {limit_deg:.1} deg)"),
        RejectReason::Outlier {
            device,
            rms_px,
            limit_px,
        } => format!("{device} outlier (RMS {rms_px:.3} px > {limit_px:.3} px)"),
        RejectReason::InvalidInput { detail } => format!("invalid input ({detail})"),
        RejectReason::ProjectorNotDecoded { detail } => {
            format!("projector coordinates not decoded ({detail})")
        }
    }
}

/// `dir/calib.<suffix>` for `dir/calib.json` (the extension, if any, is replaced).
fn sibling(out: &Path, suffix: &str) -> PathBuf {
    let stem = out.file_stem().map_or_else(
        || "calibration".into(),
        |s| s.to_string_lossy().into_owned(),
    );
    out.with_file_name(format!("{stem}.{suffix}"))
}

fn pretty(value: &serde_json::Value) -> Result<String> {
    let mut text = serde_json::to_string_pretty(value).context("serialising JSON")?;
    text.push('\n');
    Ok(text)
}

fn png(image: &RgbImage) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    image
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .context("encoding a coverage PNG")?;
    Ok(bytes)
}

/// Files to write all-or-nothing: each is written to a temporary file next to its target,
/// then all are renamed into place; on failure the temporaries (and any already renamed
/// new files) are removed.
#[derive(Debug, Default)]
struct Outputs {
    files: Vec<(PathBuf, Vec<u8>)>,
}

impl Outputs {
    fn add(&mut self, path: PathBuf, bytes: Vec<u8>) {
        self.files.push((path, bytes));
    }

    fn listing(&self) -> String {
        let names: Vec<String> = self
            .files
            .iter()
            .map(|(p, _)| p.display().to_string())
            .collect();
        names.join(", ")
    }

    fn commit(&self) -> Result<()> {
        for (i, (path, _)) in self.files.iter().enumerate() {
            if self.files[..i].iter().any(|(p, _)| p == path) {
                bail!("output {} is named twice", path.display());
            }
        }
        let mut temporaries: Vec<PathBuf> = Vec::with_capacity(self.files.len());
        let written = self.write_temporaries(&mut temporaries);
        if let Err(error) = written {
            remove_all(&temporaries);
            return Err(error);
        }
        for (index, ((path, _), temporary)) in self.files.iter().zip(&temporaries).enumerate() {
            if let Err(error) = std::fs::rename(temporary, path) {
                remove_all(&temporaries[index..]);
                // Files already renamed are new results; remove them so no mixed set stays.
                let done: Vec<PathBuf> =
                    self.files[..index].iter().map(|(p, _)| p.clone()).collect();
                remove_all(&done);
                return Err(error).with_context(|| format!("cannot write {}", path.display()));
            }
        }
        Ok(())
    }

    fn write_temporaries(&self, temporaries: &mut Vec<PathBuf>) -> Result<()> {
        for (path, bytes) in &self.files {
            let name = path
                .file_name()
                .with_context(|| format!("output {} is not a file path", path.display()))?;
            let temporary = path.with_file_name(format!(
                ".{}.tmp-{}",
                name.to_string_lossy(),
                std::process::id()
            ));
            temporaries.push(temporary.clone());
            std::fs::write(&temporary, bytes)
                .with_context(|| format!("cannot write {}", temporary.display()))?;
        }
        Ok(())
    }
}

fn remove_all(paths: &[PathBuf]) {
    for path in paths {
        // Best-effort cleanup; the original error is what gets reported.
        let _ = std::fs::remove_file(path);
    }
}
