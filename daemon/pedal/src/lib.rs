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

pub mod debounce;
pub mod driver;
pub mod sim;

pub use driver::{
    Backoff, CommandError, ControlLine, DeviceIdentity, DownCause, LinkStatus, ModemLineConfig,
    PedalConfig, PedalEdge, PedalError, PedalEvent, PedalHandle, PedalMode, find_by_id, spawn,
};
pub use rig_protocol::{BuzzCommand, LedCommand, LedPattern};
