//! Foot-switch host driver over serial, modem-line mode, and the simulated pedal firmware on a pty.
//!
//! - [`driver`]: [`spawn`] opens the pedal box by path (for example a stable
//!   `/dev/serial/by-id/...` link), runs the [`rig_protocol`] link on a blocking reader thread,
//!   reconnects with back-off, and hands [`PedalEvent`]s and the [`LinkStatus`] to async code
//!   through tokio channels; [`PedalHandle`] sends LED and buzzer commands. In
//!   [`PedalMode::ModemLine`] it instead polls and debounces a control line of a bare
//!   foot-switch.
//! - [`debounce`]: the debouncer used by modem-line mode.
//! - [`sim`]: the pedal box's firmware simulated on a pseudo-terminal, with fault injection, for
//!   tests and `rigd pedal-sim`.
//!
//! ```no_run
//! # async fn demo() -> Result<(), Box<dyn std::error::Error>> {
//! use rig_pedal::{LedCommand, LedPattern, LinkStatus, PedalConfig, PedalEvent};
//!
//! let path = rig_pedal::find_by_id("/dev/serial/by-id".as_ref(), "rigd-pedal")?
//!     .unwrap_or_else(|| "/run/rigd/pedal".into());
//! let (pedal, mut events) = rig_pedal::spawn(PedalConfig::protocol(path))?;
//! while let Some(event) = events.recv().await {
//!     match event {
//!         PedalEvent::Edge(edge) if edge.pressed => {
//!             let busy = LedCommand { pattern: LedPattern::Blink, rgb: [255, 0, 0], period_ms: 250 };
//!             pedal.set_led(busy).await?;
//!         }
//!         PedalEvent::Link(LinkStatus::Down(cause)) => eprintln!("pedal down: {cause:?}"),
//!         _ => {}
//!     }
//! }
//! # Ok(())
//! # }
//! ```

pub mod debounce;
pub mod driver;
pub mod sim;

pub use driver::{
    Backoff, CommandError, ControlLine, DeviceIdentity, DownCause, LinkStatus, ModemLineConfig,
    PedalConfig, PedalEdge, PedalError, PedalEvent, PedalHandle, PedalMode, find_by_id, spawn,
};
pub use rig_protocol::{BuzzCommand, LedCommand, LedPattern};
