//! Stand-alone simulated pedal box until `rigd pedal-sim` is wired: creates the pty, optionally
//! a symlink at the path given as the first argument, and clicks on Enter.
//!
//! `cargo run -p rig-pedal --example pedal_sim -- /tmp/pedal`
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use rig_pedal::sim::{SimConfig, SimOptions, run_pedal_sim};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let link_path = std::env::args_os().nth(1).map(Into::into);
    let options = SimOptions {
        device: SimConfig {
            link_path,
            ..SimConfig::default()
        },
        ..SimOptions::default()
    };
    run_pedal_sim(options)?;
    Ok(())
}
