//! `rigd patterns`: writes every slide of a pattern, in capture order, as the 8-bit PNG the
//! projector will show (`00.png`, `01.png`, …) plus `slides.json` naming each slide's role.
//! With `--calib`, the slides are pre-distorted for the calibration's radiometric response so
//! the camera sees linear sinusoids.

use crate::common;
use anyhow::{Context, Result, bail};
use rig_calibration::ImportHint;
use rig_recon::output::{AtomicDir, BitDepth, write_gray_png};
use std::path::PathBuf;

/// Arguments of `rigd patterns`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Pattern description (JSON).
    #[arg(long)]
    pub pattern: PathBuf,
    /// Output folder (must not exist unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Pre-distort the slides for this calibration's radiometric response (it must have
    /// one: `rigd calibrate response`); reconstruct their captures with `--response none`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
}

/// Runs `rigd patterns`.
pub fn run(args: &Args) -> Result<()> {
    let pattern = common::load_pattern(&args.pattern)?;
    let response = match &args.calib {
        Some(path) => {
            let hint = ImportHint {
                camera_size: None,
                projector_size: Some((pattern.projector.width, pattern.projector.height)),
            };
            let file = common::load_calibration(path, hint)?;
            let Some(response) = file.response else {
                bail!(
                    "calibration {} has no radiometric response to pre-distort for \
                     (measure one with `rigd calibrate response`)",
                    path.display()
                );
            };
            Some(response)
        }
        None => None,
    };
    let dir = AtomicDir::create(&args.out, args.force)?;
    let mut slides = rig_fringe::slides(&pattern);
    if let Some(response) = &response {
        rig_fringe::slides::predistort_slides(&mut slides, |v| response.predistort(v));
    }
    let infos = rig_fringe::slide_infos(&pattern);
    let mut listing = Vec::with_capacity(slides.len());
    for (index, (slide, info)) in slides.iter().zip(&infos).enumerate() {
        let file = format!("{index:02}.png");
        write_gray_png(&dir.path().join(&file), &slide.image, BitDepth::Eight)?;
        let mut entry = serde_json::to_value(info).context("serialising slide info")?;
        entry["file"] = file.into();
        listing.push(entry);
    }
    let doc = serde_json::json!({
        "pattern": serde_json::to_value(&pattern).context("serialising pattern")?,
        "predistorted_for_response": response.is_some(),
        "slides": listing,
    });
    let text = serde_json::to_string_pretty(&doc).context("serialising slides.json")?;
    let slides_json = dir.path().join("slides.json");
    std::fs::write(&slides_json, text + "\n")
        .with_context(|| format!("cannot write {}", slides_json.display()))?;
    let out = dir.commit()?;
    println!("wrote {} slides to {}", slides.len(), out.display());
    Ok(())
}
