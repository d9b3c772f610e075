//! `rigd reconstruct`: frames + calibration + pattern in, a reconstruction folder out (depth
//! TIFF, masks, intermediates, PLY/OBJ/VRML/GLB meshes, report.json), written atomically.

use crate::common::{self, StageClock};
use anyhow::{Context, Result, bail};
use rig_calibration::ImportHint;
use rig_fringe::{GrayF32, UnwrapOrder};
use rig_recon::output::{self, AtomicDir, CaptureContext};
use rig_recon::{ReconOptions, Reconstructor};
use std::path::PathBuf;

/// Spatial unwrapping order on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Unwrap {
    /// Highest modulation first.
    Quality,
    /// Breadth-first flood from the image centre (the report's method).
    Centre,
}

/// What `rigd reconstruct` does with the calibration's radiometric response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ResponseUse {
    /// Linearise the captured frames with it before decoding (exact for a camera-side
    /// response such as sensor gamma, whatever the albedo). Nothing happens when the
    /// calibration has no response.
    Frames,
    /// Decode the frames as they are: a linear rig, or slides already pre-distorted for the
    /// response (`rigd patterns --calib`, exact for a projector-side response).
    None,
}

/// Arguments of `rigd reconstruct`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Calibration: rigd JSON file or OpenCV FileStorage XML/YAML (format detected from the text).
    #[arg(long)]
    pub calib: PathBuf,
    /// Pattern description (JSON) the frames were captured with.
    #[arg(long)]
    pub pattern: PathBuf,
    /// Camera frames (PNG, 8/16-bit grey or RGB) in the order `rigd patterns` gives.
    #[arg(long, num_args = 1.., required = true)]
    pub frames: Vec<PathBuf>,
    /// Output folder (must not exist unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Spatial unwrapping order (seed codec).
    #[arg(long, value_enum, default_value_t = Unwrap::Quality)]
    pub unwrap: Unwrap,
    /// Largest hole filled, in camera pixels (0 disables filling).
    #[arg(long, default_value_t = 200)]
    pub max_hole_px: usize,
    /// Triangles whose depth range exceeds this fraction of their depth are dropped.
    #[arg(long, default_value_t = 0.02)]
    pub max_depth_jump: f32,
    /// Pixels whose fringe modulation (normalised grey levels) is below this are masked.
    #[arg(long)]
    pub min_modulation: Option<f32>,
    /// How the calibration's radiometric response (`rigd calibrate response`) is undone.
    #[arg(long, value_enum, default_value_t = ResponseUse::Frames)]
    pub response: ResponseUse,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
}

/// Runs `rigd reconstruct`.
pub fn run(args: &Args) -> Result<()> {
    // Fail before any work if the output may not be written.
    output::check_target(&args.out, args.force)?;
    let mut clock = StageClock::start();
    let pattern = common::load_pattern(&args.pattern)?;
    let expected = pattern.frame_count();
    if args.frames.len() != expected {
        bail!(
            "pattern {} ({}) needs {expected} frames, {} given",
            args.pattern.display(),
            pattern.codec.name(),
            args.frames.len()
        );
    }
    let frames = read_frames(&args.frames)?;
    clock.mark("read_frames");
    let hint = ImportHint {
        camera_size: frames.first().map(|f| f.dimensions()),
        projector_size: Some((pattern.projector.width, pattern.projector.height)),
    };
    let calibration_file = common::load_calibration(&args.calib, hint)?;
    let calibration = &calibration_file.calibration;

    let mut options = ReconOptions::default();
    options.decode.unwrap_order = match args.unwrap {
        Unwrap::Quality => UnwrapOrder::QualityGuided,
        Unwrap::Centre => UnwrapOrder::CentreFlood,
    };
    if let Some(m) = args.min_modulation {
        options.decode.min_modulation = m;
    }
    options.fill.max_hole_area_px = args.max_hole_px;
    options.mesh.max_relative_depth_jump = args.max_depth_jump;
    options.linearise_with = match args.response {
        ResponseUse::Frames => calibration_file.response.clone(),
        ResponseUse::None => None,
    };
    if options.linearise_with.is_some() {
        tracing::info!("linearising the frames with the calibration's response curve");
    }
    let reconstructor = Reconstructor::new(calibration, options)
        .with_context(|| format!("calibration {} cannot be used", args.calib.display()))?;
    clock.mark("prepare_rays");

    // The frames are not needed past the decode: they are dropped before the points, normals
    // and mesh are made, where the pipeline's memory peaks (the skull's six 1688×1352 frames
    // are 55 MB of it).
    let depth_map = reconstructor
        .depth_map(&pattern, &frames, &mut clock)
        .context("reconstruction failed")?;
    drop(frames);
    let reconstruction = reconstructor
        .finish(depth_map, &mut clock)
        .context("reconstruction failed")?;
    let report = &reconstruction.report;
    if let Some(confidence) = report.decode.marker_confidence
        && confidence < 0.5
    {
        tracing::warn!(
            confidence,
            "marker cycle found with low confidence: the whole surface may be shifted by one \
             fringe period"
        );
    }

    let calibration_json = calibration_file
        .to_json()
        .context("serialising the calibration snapshot")?;
    let dir = AtomicDir::create(&args.out, args.force)?;
    let timings = clock.timings().to_vec();
    output::write_reconstruction(
        dir.path(),
        &reconstruction,
        &CaptureContext {
            pattern: &pattern,
            calibration_json: &calibration_json,
            timings: &timings,
        },
    )?;
    clock.mark("write_outputs");
    let out = dir.commit()?;
    let reconstruct_ms: f64 = timings
        .iter()
        .filter(|t| t.stage != "read_frames" && t.stage != "prepare_rays")
        .map(|t| t.ms)
        .sum();
    let write_ms = clock.timings().last().map_or(0.0, |t| t.ms);
    println!(
        "wrote {}: depth for {:.1} % of pixels ({} filled), {} vertices, {} triangles; \
         pipeline {reconstruct_ms:.0} ms, writing {write_ms:.0} ms",
        out.display(),
        100.0 * report.depth_fraction,
        report.fill.filled_px,
        report.mesh.vertices,
        report.mesh.triangles,
    );
    Ok(())
}

/// Reads every frame, checking that they share one size (the error names both files).
fn read_frames(paths: &[PathBuf]) -> Result<Vec<GrayF32>> {
    let mut frames: Vec<GrayF32> = Vec::with_capacity(paths.len());
    for path in paths {
        let frame = output::read_frame(path)?;
        if let Some(first) = frames.first()
            && first.dimensions() != frame.dimensions()
        {
            bail!(
                "frame {} is {}x{} but frame {} is {}x{}: all frames must have the same size",
                path.display(),
                frame.width(),
                frame.height(),
                paths[0].display(),
                first.width(),
                first.height()
            );
        }
        frames.push(frame);
    }
    Ok(frames)
}
