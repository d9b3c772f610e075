//! `rigd pedal-sim`: the simulated pedal box on a pseudo-terminal
//! ([`rig_pedal::sim::run_pedal_sim`]). Prints the device path (and the stable `--link` to
//! it); Enter presses the pedal, or a `--script` runs first.

use anyhow::{Context, Result, bail};
use rig_pedal::sim::{SimAction, SimConfig, SimInput, SimOptions, run_pedal_sim};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `rigd pedal-sim`.
///
/// Script commands (separated by `;` or newlines): `click [PEDAL] [HOLD]`, `press [PEDAL]`,
/// `release [PEDAL]`, `wait 250ms`, `garbage N`, `drop N`, `stall 2s`, `version V`, `reboot`,
/// `fault CODE`, `unplug`, `replug`, `quit`. With a script alone the simulator stops at its
/// end; with `--then-stdin` (or without a script) it reads the same commands from standard
/// input (Enter alone = click) until end of input or `quit`. The link is removed on exit.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Create (or replace) a symlink here pointing at the pty device, e.g. /tmp/rig-pedal.
    #[arg(long)]
    pub link: Option<PathBuf>,
    /// Actions to run, e.g. "click; wait 250ms; click".
    #[arg(long)]
    pub script: Option<String>,
    /// After the script, keep reading commands from standard input.
    #[arg(long, requires = "script")]
    pub then_stdin: bool,
    /// Heartbeat period in milliseconds.
    #[arg(long, value_name = "N")]
    pub heartbeat_ms: Option<u64>,
    /// Do not print the LED and buzzer commands the host sends.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `rigd pedal-sim`.
pub fn run(args: &Args) -> Result<()> {
    let mut device = SimConfig {
        link_path: args.link.clone(),
        ..SimConfig::default()
    };
    if let Some(ms) = args.heartbeat_ms {
        if ms == 0 {
            bail!("--heartbeat-ms must be positive");
        }
        device.heartbeat_period = Duration::from_millis(ms);
    }
    let input = match &args.script {
        None => SimInput::Stdin,
        Some(script) => {
            let actions = SimAction::parse_script(&script.replace(';', "\n"))
                .with_context(|| format!("bad --script {script:?} (`;` separates lines)"))?;
            if args.then_stdin {
                SimInput::ScriptThenStdin(actions)
            } else {
                SimInput::Script(actions)
            }
        }
    };
    run_pedal_sim(SimOptions {
        device,
        input,
        verbose: !args.quiet,
    })
    .context("pedal simulator failed")
}
