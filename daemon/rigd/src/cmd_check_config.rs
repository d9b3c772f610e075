//! `rigd check-config FILE`: parses and validates a configuration file the way `rigd serve
//! --config FILE` would (without opening devices or the store) and prints the settings it
//! gives; a bad file exits with status 1 and the first error, naming its key path.

use crate::config::{ConfigFile, Overrides};
use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;

/// Arguments of `rigd check-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file, e.g. /etc/rigd/rigd.toml.
    pub file: PathBuf,
}

/// Runs `rigd check-config`.
pub fn run(args: &Args) -> Result<()> {
    let settings = ConfigFile::load(&args.file)?
        .settings(&Overrides::default())
        .with_context(|| format!("config {}", args.file.display()))?;
    if let Some(pattern) = &settings.capture.pattern {
        crate::common::load_pattern(pattern).context("capture.pattern")?;
    }
    if let Some(calibration) = &settings.capture.calibration
        && calibration.exists()
    {
        crate::common::load_calibration(calibration, rig_calibration::ImportHint::default())
            .context("capture.calibration")?;
    }
    let mut out = std::io::stdout().lock();
    writeln!(out, "{}: ok\n{settings:#?}", args.file.display()).context("stdout")?;
    Ok(())
}
