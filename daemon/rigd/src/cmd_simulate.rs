//! `rigd simulate`: renders a capture of a simulated scene with the simulated booth
//! (`rig-sim`) and writes it as a capture folder: `calib.json`, `pattern.json`, the frames
//! named by role (`texture.png` + `structure.png` for the seed codec, `NN.png` otherwise),
//! and the ground truth under `truth/` (`depth.tiff`, `projector_x.tiff`, `mask.png`).

use crate::common;
use anyhow::{Context, Result};
use rig_fringe::{GrayF32, PatternDescription, ProjectorSize, SlideRole};
use rig_recon::output::{self, AtomicDir};
use rig_sim::{BitDepth, GeometryBuffer, Scene, SimRig};
use std::path::PathBuf;

/// The scenes `rigd simulate` can render.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneArg {
    /// The ICT neutral face, nose tip 560 mm in front of the camera.
    Face,
    /// A sphere of radius 80 mm at 600 mm.
    Sphere,
    /// A fronto-parallel plane at 600 mm.
    Plane,
    /// A 9×6 checkerboard (25 mm squares) at 600 mm, slightly tilted.
    Board,
}

/// Arguments of `rigd simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene to render.
    #[arg(long, value_enum)]
    pub scene: SceneArg,
    /// Output capture folder (must not exist unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Pattern description (JSON); default: the seed pattern for the simulated projector.
    #[arg(long)]
    pub pattern: Option<PathBuf>,
    /// Camera read noise σ in digital numbers of the output bit depth.
    #[arg(long)]
    pub noise: Option<f64>,
    /// Projector gamma (1 = linear).
    #[arg(long)]
    pub gamma: Option<f64>,
    /// Noise seed (the same seed gives the same frames).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write 16-bit frames instead of 8-bit.
    #[arg(long)]
    pub sixteen_bit: bool,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
}

/// Runs `rigd simulate`.
pub fn run(args: &Args) -> Result<()> {
    output::check_target(&args.out, args.force)?;
    let mut rig = SimRig::default_booth();
    if let Some(noise) = args.noise {
        rig.camera.noise_dn = noise;
    }
    if let Some(gamma) = args.gamma {
        rig.projector.gamma = gamma;
    }
    if args.sixteen_bit {
        rig.camera.bit_depth = BitDepth::Sixteen;
    }
    let pattern = match &args.pattern {
        Some(path) => common::load_pattern(path)?,
        None => PatternDescription::default_seed(ProjectorSize {
            width: rig.calibration.projector.width,
            height: rig.calibration.projector.height,
        }),
    };
    let scene = match args.scene {
        SceneArg::Face => Scene::default_face().context("loading the face scene")?,
        SceneArg::Sphere => Scene::default_sphere(),
        SceneArg::Plane => Scene::default_plane(),
        SceneArg::Board => {
            let tilt = nalgebra::Rotation3::from_euler_angles(0.15, -0.2, 0.05);
            Scene::board(9, 6, 25.0, Scene::board_pose(9, 6, 25.0, 600.0, tilt))
        }
    };
    tracing::info!(scene = ?args.scene, "tracing the scene");
    let geometry = rig.trace(&scene).context("simulating the scene")?;

    let dir = AtomicDir::create(&args.out, args.force)?;
    let calib_path = dir.path().join("calib.json");
    std::fs::write(
        &calib_path,
        rig.calibration
            .to_json()
            .context("serialising the calibration")?
            + "\n",
    )
    .with_context(|| format!("cannot write {}", calib_path.display()))?;
    let pattern_path = dir.path().join("pattern.json");
    std::fs::write(&pattern_path, pattern.to_json() + "\n")
        .with_context(|| format!("cannot write {}", pattern_path.display()))?;

    let mut names = Vec::new();
    for (index, slide) in rig_fringe::slides(&pattern).iter().enumerate() {
        let name = match slide.role {
            SlideRole::Texture => "texture.png".to_owned(),
            SlideRole::Structure => "structure.png".to_owned(),
            _ => format!("{index:02}.png"),
        };
        let frame = geometry.capture(&slide.image, args.seed.wrapping_add(index as u64));
        let path = dir.path().join(&name);
        match &frame.raw {
            rig_sim::capture::RawFrame::Gray8(img) => img.save(&path),
            rig_sim::capture::RawFrame::Gray16(img) => img.save(&path),
        }
        .with_context(|| format!("cannot write {}", path.display()))?;
        names.push(name);
    }
    write_truth(dir.path(), &geometry)?;
    let out = dir.commit()?;
    let frames: Vec<String> = names
        .iter()
        .map(|n| out.join(n).display().to_string())
        .collect();
    println!(
        "wrote {}; reconstruct with:\n  rigd reconstruct --calib {} --pattern {} --frames {} --out REC",
        out.display(),
        out.join("calib.json").display(),
        out.join("pattern.json").display(),
        frames.join(" ")
    );
    Ok(())
}

/// Writes `truth/depth.tiff` (mm, NaN = none), `truth/projector_x.tiff` (projector px) and
/// `truth/mask.png` (255 where camera and projector both see the surface).
fn write_truth(dir: &std::path::Path, geometry: &GeometryBuffer) -> Result<()> {
    let truth = geometry.ground_truth();
    let truth_dir = dir.join("truth");
    std::fs::create_dir(&truth_dir)
        .with_context(|| format!("cannot create {}", truth_dir.display()))?;
    let (w, h) = (truth.width, truth.height);
    let as_image = |values: Vec<f32>| {
        GrayF32::from_raw(w, h, values).context("ground truth has the wrong number of pixels")
    };
    output::write_f32_tiff(&truth_dir.join("depth.tiff"), &as_image(truth.depth_f32())?)?;
    let projector_x: Vec<f32> = truth.projector_x.iter().map(|&v| v as f32).collect();
    output::write_f32_tiff(&truth_dir.join("projector_x.tiff"), &as_image(projector_x)?)?;
    output::write_mask_png(&truth_dir.join("mask.png"), w, h, |i| {
        truth.both_see.get(i).copied().unwrap_or(false)
    })?;
    Ok(())
}
