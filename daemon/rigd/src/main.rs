//! rigd: the structured-light face-capture daemon and its command-line tools.
//!
//! `main` is a thin dispatcher: one module per subcommand (`cmd_*.rs`), shared helpers in
//! [`common`]. Exit codes: 0 success, 1 runtime error (printed with its context chain),
//! 2 usage error (clap).

mod cmd_patterns;
mod cmd_reconstruct;
mod common;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Structured-light 3D face capture: patterns, offline reconstruction, simulation.
#[derive(Debug, Parser)]
#[command(name = "rigd", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax, e.g. `info`, `rig_recon=debug`); `RUST_LOG`
    /// overrides it.
    #[arg(long, global = true, default_value = "info")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write the slides of a pattern as 8-bit PNGs in capture order, plus slides.json.
    Patterns(cmd_patterns::Args),
    /// Reconstruct depth and meshes from captured frames and a calibration.
    Reconstruct(cmd_reconstruct::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    common::init_logging(&cli.log);
    let result = match cli.command {
        Command::Patterns(args) => cmd_patterns::run(&args),
        Command::Reconstruct(args) => cmd_reconstruct::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::from(1)
        }
    }
}
