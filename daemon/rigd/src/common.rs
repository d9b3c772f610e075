//! Helpers shared by the subcommands: logging, loading calibration and pattern files, and the
//! stage clock that times the pure pipeline from outside.

use anyhow::{Context, Result};
use rig_calibration::{CalibrationFile, ImportHint};
use rig_fringe::{PatternDescription, StageObserver};
use rig_recon::output::StageTiming;
use std::path::Path;
use std::time::Instant;

/// Logs to stderr with the given filter (`RUST_LOG` wins when set). Colours only on a
/// terminal; under systemd (stderr is the journal, `JOURNAL_STREAM` set) without our own
/// timestamps, since the journal stamps every line.
pub fn init_logging(filter: &str) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(filter))
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false);
    // A second initialisation (tests) keeps the first subscriber: nothing to report.
    let _ = if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.without_time().try_init()
    } else {
        builder.try_init()
    };
}

/// Loads a calibration in any supported format, detected from the text: the rigd JSON file
/// (DESIGN.md §7) or OpenCV FileStorage XML/YAML. `hint` supplies image sizes an OpenCV file
/// may lack.
pub fn load_calibration(path: &Path, hint: ImportHint) -> Result<CalibrationFile> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read calibration {}", path.display()))?;
    rig_calibration::load_calibration_text(&text, hint)
        .with_context(|| format!("calibration {} is not usable", path.display()))
}

/// Loads and validates a pattern description.
pub fn load_pattern(path: &Path) -> Result<PatternDescription> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read pattern {}", path.display()))?;
    PatternDescription::from_json(&text)
        .with_context(|| format!("pattern {} is not usable", path.display()))
}

/// Times stages from outside the pure core: each `stage_done` records the time since the
/// previous mark.
#[derive(Debug)]
pub struct StageClock {
    last: Instant,
    timings: Vec<StageTiming>,
}

impl StageClock {
    /// Starts the clock now.
    pub fn start() -> Self {
        Self {
            last: Instant::now(),
            timings: Vec::new(),
        }
    }

    /// Records the end of a stage named by the caller.
    pub fn mark(&mut self, stage: &str) {
        let now = Instant::now();
        let ms = now.duration_since(self.last).as_secs_f64() * 1e3;
        tracing::debug!(stage, ms, "stage done");
        self.timings.push(StageTiming {
            stage: stage.to_owned(),
            ms,
        });
        self.last = now;
    }

    /// The timings so far, in order.
    pub fn timings(&self) -> &[StageTiming] {
        &self.timings
    }
}

impl StageObserver for StageClock {
    fn stage_done(&mut self, stage: &'static str) {
        self.mark(stage);
    }
}
