//! rigd: the structured-light face-capture daemon and its command-line tools.
//!
//! `main` is a thin dispatcher: one module per subcommand (`cmd_*.rs`), shared helpers in
//! [`common`]. Exit codes: 0 success, 1 runtime error (printed with its context chain),
//! 2 usage error (clap).

mod booth;
mod calibration_state;
mod cmd_calibrate;
mod cmd_check_config;
mod cmd_patterns;
mod cmd_pedal_sim;
mod cmd_reconstruct;
mod cmd_serve;
mod cmd_sim_fault;
mod cmd_simulate;
mod cmd_user;
mod common;
mod config;
mod notify;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

// mimalloc as the global allocator (`rig-alloc`'s docs say why); `rigd serve` also sets its
// purge delay.
use rig_alloc as _;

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
    /// Run the daemon: capture service and HTTP API.
    Serve(cmd_serve::Args),
    /// Check a configuration file: print the settings it gives, or the first error with its
    /// key path (exit status 1).
    CheckConfig(cmd_check_config::Args),
    /// Render a capture of a simulated scene (frames, calibration, pattern, ground truth).
    Simulate(cmd_simulate::Args),
    /// Calibrate camera and projector (or camera only, or the radiometric response).
    Calibrate(cmd_calibrate::Args),
    /// Run the simulated pedal box on a pseudo-terminal.
    PedalSim(cmd_pedal_sim::Args),
    /// Manage the operator accounts of the HTTP API.
    User(cmd_user::Args),
    /// Rehearse a fault on a running simulated booth (`rigd serve --simulate`).
    SimFault(cmd_sim_fault::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    common::init_logging(&cli.log);
    let result = match cli.command {
        Command::Patterns(args) => cmd_patterns::run(&args),
        Command::Reconstruct(args) => cmd_reconstruct::run(&args),
        Command::Serve(args) => cmd_serve::run(&args),
        Command::CheckConfig(args) => cmd_check_config::run(&args),
        Command::Simulate(args) => cmd_simulate::run(&args),
        Command::Calibrate(args) => cmd_calibrate::run(&args),
        Command::PedalSim(args) => cmd_pedal_sim::run(&args),
        Command::User(args) => cmd_user::run(&args),
        Command::SimFault(args) => cmd_sim_fault::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::from(1)
        }
    }
}
