//! `rigd patterns`: writes every slide of a pattern, in capture order, as the 8-bit PNG the
//! projector will show (`00.png`, `01.png`, …) plus `slides.json` naming each slide's role.

use crate::common;
use anyhow::{Context, Result};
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
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
}

/// Runs `rigd patterns`.
pub fn run(args: &Args) -> Result<()> {
    let pattern = common::load_pattern(&args.pattern)?;
    let dir = AtomicDir::create(&args.out, args.force)?;
    let slides = rig_fringe::slides(&pattern);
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
