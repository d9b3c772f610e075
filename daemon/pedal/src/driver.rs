//! The pedal host driver: a blocking reader thread per pedal box, feeding async code through
//! tokio channels.
//!
//! [`spawn`] starts the thread and returns a [`PedalHandle`] (commands, current
//! [`LinkStatus`]) and a receiver of [`PedalEvent`]s. The thread opens the configured path
//! (re-resolving it on every attempt, so a udev `/dev/serial/by-id/...` link that reappears on
//! replug is followed), configures the port, runs one session, and on any failure reports the
//! cause, waits with exponential back-off and tries again, until the handle is stopped.
//!
//! - [`PedalMode::Protocol`]: the session is the [`rig_protocol`] link (handshake, heartbeat
//!   supervision, sequence checks, acknowledged LED and buzzer commands).
//! - [`PedalMode::ModemLine`]: a bare foot-switch that connects a modem control line (CTS, DSR,
//!   DCD or RI) to DTR/RTS: the thread asserts DTR and RTS, samples the line and debounces it.

use std::collections::HashMap;
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rig_protocol::link::{Command, CommandId};
use rig_protocol::{
    BuzzCommand, DeviceHello, DownReason, FaultCode, LedCommand, Link, LinkConfig, LinkEvent,
    LinkState, NackReason,
};
use serialport::{ClearBuffer, SerialPort, TTYPort};
use tokio::sync::{mpsc, oneshot, watch};

use crate::debounce::Debouncer;

/// Longest the reader thread blocks in one read, which bounds command latency and the reaction to
/// [`PedalHandle::stop`].
const MAX_READ_WAIT: Duration = Duration::from_millis(10);
/// Capacity of the event channel. The consumer must keep reading it: when it is full the reader
/// thread waits.
const EVENT_CHANNEL_CAPACITY: usize = 256;

/// Why the driver could not start.
#[derive(Debug, thiserror::Error)]
pub enum PedalError {
    /// The configuration cannot work.
    #[error("invalid pedal configuration: {0}")]
    InvalidConfig(&'static str),
    /// The reader thread could not be started.
    #[error("cannot start the pedal reader thread")]
    Thread(#[source] io::Error),
}

/// Why a command did not complete.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandError {
    /// The link is not up.
    #[error("the pedal link is not up")]
    NotConnected,
    /// The device (or the modem-line mode) cannot do this.
    #[error("the pedal device does not support this command")]
    Unsupported,
    /// Too many commands await acknowledgement.
    #[error("too many pedal commands await acknowledgement")]
    TooManyPending,
    /// The device refused the command.
    #[error("the pedal device refused the command: {0:?}")]
    Rejected(NackReason),
    /// The device did not answer in time (or the link went down meanwhile).
    #[error("the pedal device did not answer the command")]
    TimedOut,
    /// The driver has stopped.
    #[error("the pedal driver has stopped")]
    DriverStopped,
}

impl From<rig_protocol::link::CommandError> for CommandError {
    fn from(error: rig_protocol::link::CommandError) -> Self {
        use rig_protocol::link::CommandError as E;
        match error {
            E::NotConnected => Self::NotConnected,
            E::Unsupported => Self::Unsupported,
            E::TooManyPending => Self::TooManyPending,
        }
    }
}

/// A modem control line a bare foot-switch can close.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControlLine {
    /// Clear To Send.
    Cts,
    /// Data Set Ready.
    Dsr,
    /// Data Carrier Detect.
    Dcd,
    /// Ring Indicator.
    Ri,
}

/// Modem-line mode settings.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModemLineConfig {
    /// The line the switch closes.
    pub line: ControlLine,
    /// `true`: pressed when the line is asserted (a normally-open switch wired from DTR/RTS).
    pub pressed_when_asserted: bool,
    /// A new state is accepted after being stable this long.
    pub debounce: Duration,
    /// Sampling interval.
    pub poll_interval: Duration,
    /// Assert DTR and RTS, which power a switch wired from them to the sensed line.
    pub assert_dtr_rts: bool,
}

impl Default for ModemLineConfig {
    fn default() -> Self {
        Self {
            line: ControlLine::Cts,
            pressed_when_asserted: true,
            debounce: Duration::from_millis(20),
            poll_interval: Duration::from_millis(2),
            assert_dtr_rts: true,
        }
    }
}

/// How the pedal is attached.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PedalMode {
    /// A pedal box speaking the `rig-protocol` wire protocol.
    Protocol(LinkConfig),
    /// A bare foot-switch on a modem control line.
    ModemLine(ModemLineConfig),
}

/// Reconnection back-off: the wait doubles from `initial` up to `max` after each failed attempt
/// and returns to `initial` once a session came up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    /// First wait.
    pub initial: Duration,
    /// Longest wait.
    pub max: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(50),
            max: Duration::from_millis(500),
        }
    }
}

/// Driver configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PedalConfig {
    /// Device path, ideally a stable one such as `/dev/serial/by-id/usb-…-if00`.
    pub path: PathBuf,
    /// Baud rate (ignored by USB CDC-ACM devices and pseudo-terminals).
    pub baud_rate: u32,
    /// Protocol or modem-line mode.
    pub mode: PedalMode,
    /// Reconnection back-off.
    pub backoff: Backoff,
    /// Open the port exclusively (TIOCEXCL + flock), released again on close.
    pub exclusive: bool,
}

impl PedalConfig {
    /// Protocol mode at 115200 baud with default timings.
    pub fn protocol(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            baud_rate: 115_200,
            mode: PedalMode::Protocol(LinkConfig::default()),
            backoff: Backoff::default(),
            exclusive: true,
        }
    }

    /// Modem-line mode with the given settings.
    pub fn modem_line(path: impl Into<PathBuf>, modem: ModemLineConfig) -> Self {
        Self {
            mode: PedalMode::ModemLine(modem),
            ..Self::protocol(path)
        }
    }
}

/// What is known of the connected device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceIdentity {
    /// A protocol device and its hello (firmware version, capabilities, ...).
    Protocol(DeviceHello),
    /// A bare switch on this line.
    ModemLine(ControlLine),
}

/// Why the link is down.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DownCause {
    /// The device path could not be opened (absent, or not a serial port).
    Absent(String),
    /// Reading, writing or line control failed (typically: unplugged).
    Io(String),
    /// The protocol link failed (handshake timeout, heartbeat loss, version mismatch).
    Link(DownReason),
}

/// The driver's view of the link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkStatus {
    /// Port open, handshake in progress (also the state before the first attempt).
    Connecting,
    /// Events flow.
    Up(DeviceIdentity),
    /// No usable device; the driver keeps retrying.
    Down(DownCause),
    /// The driver has stopped.
    Stopped,
}

/// A pedal press or release.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PedalEdge {
    /// Pedal index (always 0 in modem-line mode).
    pub pedal: u8,
    /// `true` = pressed.
    pub pressed: bool,
    /// Best estimate of when the edge happened, on the host clock: the device timestamp mapped to
    /// host time (protocol mode) or the first sample in the new state (modem-line mode).
    pub at: Instant,
    /// When the driver received it.
    pub received_at: Instant,
    /// The device's own timestamp (time since its boot), in protocol mode.
    pub device_time: Option<Duration>,
    /// The device's event sequence number, in protocol mode.
    pub seq: Option<u16>,
}

/// What the driver reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PedalEvent {
    /// A press or release.
    Edge(PedalEdge),
    /// The link status changed (also available from [`PedalHandle::status`]).
    Link(LinkStatus),
    /// The device's sequence numbers show this many edges were lost.
    MissedEvents {
        /// Edges lost.
        count: u16,
    },
    /// The device restarted during a session.
    DeviceRebooted {
        /// Its new boot id.
        boot_id: u32,
    },
    /// The device reported a fault.
    Fault {
        /// What went wrong.
        code: FaultCode,
        /// Code-specific detail.
        detail: u32,
    },
}

struct Request {
    command: Command,
    reply: oneshot::Sender<Result<(), CommandError>>,
}

/// Commands and status of a running driver. Dropping it stops the reader thread.
#[derive(Debug)]
pub struct PedalHandle {
    requests: mpsc::UnboundedSender<Request>,
    status: watch::Receiver<LinkStatus>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Request {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Request")
            .field("command", &self.command)
            .finish()
    }
}

impl PedalHandle {
    /// Sets the status LED; resolves when the device acknowledged it.
    pub async fn set_led(&self, led: LedCommand) -> Result<(), CommandError> {
        self.command(Command::SetLed(led)).await
    }

    /// Sounds the buzzer; resolves when the device acknowledged it.
    pub async fn buzz(&self, buzz: BuzzCommand) -> Result<(), CommandError> {
        self.command(Command::Buzz(buzz)).await
    }

    async fn command(&self, command: Command) -> Result<(), CommandError> {
        let (reply, answer) = oneshot::channel();
        self.requests
            .send(Request { command, reply })
            .map_err(|_| CommandError::DriverStopped)?;
        answer.await.map_err(|_| CommandError::DriverStopped)?
    }

    /// The current link status.
    pub fn status(&self) -> LinkStatus {
        self.status.borrow().clone()
    }

    /// A receiver that observes every link status change.
    pub fn watch_status(&self) -> watch::Receiver<LinkStatus> {
        self.status.clone()
    }

    /// Stops the reader thread and waits for it (at most about [`MAX_READ_WAIT`] plus one
    /// write timeout); the port is closed when this returns.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            // A panic in the reader thread has already been reported by the panic hook.
            let _ = thread.join();
        }
    }
}

impl Drop for PedalHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Starts the driver; returns its handle and the event stream.
pub fn spawn(config: PedalConfig) -> Result<(PedalHandle, mpsc::Receiver<PedalEvent>), PedalError> {
    if config.path.as_os_str().is_empty() {
        return Err(PedalError::InvalidConfig("empty device path"));
    }
    if config.backoff.initial.is_zero() || config.backoff.max < config.backoff.initial {
        return Err(PedalError::InvalidConfig(
            "back-off must satisfy 0 < initial <= max",
        ));
    }
    if let PedalMode::ModemLine(modem) = &config.mode
        && modem.poll_interval.is_zero()
    {
        return Err(PedalError::InvalidConfig(
            "modem-line poll interval must be positive",
        ));
    }
    let (events_tx, events_rx) = mpsc::channel(EVENT_CHANNEL_CAPACITY);
    let (requests_tx, requests_rx) = mpsc::unbounded_channel();
    let (status_tx, status_rx) = watch::channel(LinkStatus::Connecting);
    let stop = Arc::new(AtomicBool::new(false));
    let worker = Worker {
        config,
        events: events_tx,
        status: status_tx,
        requests: requests_rx,
        stop: stop.clone(),
        origin: Instant::now(),
    };
    let thread = std::thread::Builder::new()
        .name("rig-pedal".into())
        .spawn(move || worker.run())
        .map_err(PedalError::Thread)?;
    let handle = PedalHandle {
        requests: requests_tx,
        status: status_rx,
        stop,
        thread: Some(thread),
    };
    Ok((handle, events_rx))
}

/// Finds a serial device link in `dir` (normally `/dev/serial/by-id`) whose file name contains
/// `needle` (for example the USB serial number or `"rigd-pedal"`). Returns the link itself, not
/// its target, so the driver follows the link again on every reconnect. `Ok(None)` when no entry
/// matches or the directory does not exist (no USB serial device plugged in); when several match,
/// the alphabetically first.
pub fn find_by_id(dir: &std::path::Path, needle: &str) -> io::Result<Option<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(error) if error.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(error) => return Err(error),
    };
    let mut matches = Vec::new();
    for entry in entries {
        let entry = entry?;
        if entry.file_name().to_string_lossy().contains(needle) {
            matches.push(entry.path());
        }
    }
    matches.sort();
    Ok(matches.into_iter().next())
}

/// A source of raw control-line samples (the serial port, or a fake in tests).
pub(crate) trait LineSampler {
    /// Reads the line: `true` = asserted.
    fn sample(&mut self) -> io::Result<bool>;
}

struct PortLine<'a> {
    port: &'a mut TTYPort,
    line: ControlLine,
}

impl LineSampler for PortLine<'_> {
    fn sample(&mut self) -> io::Result<bool> {
        let level = match self.line {
            ControlLine::Cts => self.port.read_clear_to_send(),
            ControlLine::Dsr => self.port.read_data_set_ready(),
            ControlLine::Dcd => self.port.read_carrier_detect(),
            ControlLine::Ri => self.port.read_ring_indicator(),
        };
        level.map_err(io::Error::from)
    }
}

/// How a session ended.
struct SessionEnd {
    /// The session got as far as [`LinkStatus::Up`].
    reached_up: bool,
    /// Why it ended; `None` when the driver was stopped.
    cause: Option<DownCause>,
}

struct Worker {
    config: PedalConfig,
    events: mpsc::Sender<PedalEvent>,
    status: watch::Sender<LinkStatus>,
    requests: mpsc::UnboundedReceiver<Request>,
    stop: Arc<AtomicBool>,
    origin: Instant,
}

impl Worker {
    fn run(mut self) {
        let mut backoff = self.config.backoff.initial;
        while !self.stopped() {
            let end = match self.open() {
                Ok(mut port) => {
                    let end = match self.config.mode.clone() {
                        PedalMode::Protocol(link) => self.protocol_session(&mut port, link),
                        PedalMode::ModemLine(modem) => {
                            let line = PortLine {
                                port: &mut port,
                                line: modem.line,
                            };
                            self.modem_session(line, &modem)
                        }
                    };
                    if self.config.exclusive {
                        // Clear TIOCEXCL so the next open (ours or another tool's) is not refused
                        // while another descriptor keeps the tty alive; failure is harmless.
                        let _ = port.set_exclusive(false);
                    }
                    end
                }
                Err(error) => SessionEnd {
                    reached_up: false,
                    cause: Some(DownCause::Absent(error)),
                },
            };
            let Some(cause) = end.cause else { break };
            if end.reached_up {
                backoff = self.config.backoff.initial;
            }
            self.set_status(LinkStatus::Down(cause));
            self.idle(backoff);
            backoff = (backoff * 2).min(self.config.backoff.max);
        }
        self.set_status(LinkStatus::Stopped);
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    fn now(&self) -> Duration {
        self.origin.elapsed()
    }

    fn open(&self) -> Result<TTYPort, String> {
        let path = self.config.path.to_string_lossy();
        let mut port = serialport::new(path, self.config.baud_rate)
            .timeout(MAX_READ_WAIT)
            .open_native()
            .map_err(|e| format!("{}: {e}", self.config.path.display()))?;
        if !self.config.exclusive {
            port.set_exclusive(false).map_err(|e| e.to_string())?;
        }
        // Drop whatever the device sent while nobody listened (stale events).
        port.clear(ClearBuffer::Input).map_err(|e| e.to_string())?;
        Ok(port)
    }

    fn set_status(&self, status: LinkStatus) {
        if *self.status.borrow() == status {
            return;
        }
        self.status.send_replace(status.clone());
        self.emit(PedalEvent::Link(status));
    }

    fn emit(&self, event: PedalEvent) {
        // A dropped receiver means nobody listens any more; the status watch still works.
        let _ = self.events.blocking_send(event);
    }

    /// Waits `duration` (in short slices, to notice a stop), refusing commands meanwhile.
    fn idle(&mut self, duration: Duration) {
        let until = Instant::now() + duration;
        while !self.stopped() {
            self.refuse_requests(CommandError::NotConnected);
            let now = Instant::now();
            if now >= until {
                break;
            }
            std::thread::sleep((until - now).min(MAX_READ_WAIT));
        }
    }

    fn refuse_requests(&mut self, error: CommandError) {
        while let Ok(request) = self.requests.try_recv() {
            let _ = request.reply.send(Err(error.clone()));
        }
    }

    fn protocol_session(&mut self, port: &mut TTYPort, config: LinkConfig) -> SessionEnd {
        let mut link = Link::new(config);
        let mut pending: HashMap<CommandId, oneshot::Sender<Result<(), CommandError>>> =
            HashMap::new();
        let mut reached_up = false;
        let mut buf = [0u8; 1024];
        link.connect(self.now());
        self.set_status(LinkStatus::Connecting);
        let cause = loop {
            if self.stopped() {
                break None;
            }
            while let Ok(request) = self.requests.try_recv() {
                match link.send_command(self.now(), request.command) {
                    Ok(id) => {
                        pending.insert(id, request.reply);
                    }
                    Err(error) => {
                        let _ = request.reply.send(Err(error.into()));
                    }
                }
            }
            if let Err(error) = transmit(&mut link, port) {
                break Some(DownCause::Io(error.to_string()));
            }
            let now = self.now();
            let wait = link
                .next_deadline()
                .map_or(MAX_READ_WAIT, |deadline| deadline.saturating_sub(now))
                .clamp(Duration::from_millis(1), MAX_READ_WAIT);
            if let Err(error) = port.set_timeout(wait) {
                break Some(DownCause::Io(error.to_string()));
            }
            match port.read(&mut buf) {
                Ok(0) => break Some(DownCause::Io("end of file".into())),
                Ok(n) => {
                    let now = self.now();
                    let mut rest = &buf[..n];
                    while !rest.is_empty() {
                        let used = link.receive(now, rest);
                        rest = &rest[used..];
                        self.dispatch(&mut link, &mut pending, &mut reached_up);
                    }
                }
                Err(error) if error.kind() == io::ErrorKind::TimedOut => {}
                Err(error) if error.kind() == io::ErrorKind::Interrupted => {}
                Err(error) => break Some(DownCause::Io(error.to_string())),
            }
            link.tick(self.now());
            self.dispatch(&mut link, &mut pending, &mut reached_up);
            if let LinkState::Down(reason) = link.state() {
                break Some(DownCause::Link(reason));
            }
        };
        link.disconnect(self.now());
        self.dispatch(&mut link, &mut pending, &mut reached_up);
        for (_, reply) in pending.drain() {
            let _ = reply.send(Err(CommandError::NotConnected));
        }
        SessionEnd { reached_up, cause }
    }

    fn dispatch(
        &mut self,
        link: &mut Link,
        pending: &mut HashMap<CommandId, oneshot::Sender<Result<(), CommandError>>>,
        reached_up: &mut bool,
    ) {
        let mut reply = |id: CommandId, result: Result<(), CommandError>| {
            if let Some(sender) = pending.remove(&id) {
                let _ = sender.send(result);
            }
        };
        while let Some(event) = link.poll_event() {
            match event {
                LinkEvent::Up(hello) => {
                    *reached_up = true;
                    self.set_status(LinkStatus::Up(DeviceIdentity::Protocol(hello)));
                }
                // The session loop sees the state and ends the session with this reason.
                LinkEvent::Down(_) => {}
                LinkEvent::Pedal(edge) => self.emit(PedalEvent::Edge(PedalEdge {
                    pedal: edge.pedal,
                    pressed: edge.pressed,
                    at: self.origin + edge.host_time_estimate,
                    received_at: self.origin + edge.received_at,
                    device_time: Some(Duration::from_micros(edge.device_time_us)),
                    seq: Some(edge.event_seq),
                })),
                LinkEvent::MissedEvents { count } => self.emit(PedalEvent::MissedEvents { count }),
                LinkEvent::DeviceRebooted { boot_id } => {
                    self.emit(PedalEvent::DeviceRebooted { boot_id })
                }
                LinkEvent::Fault { code, detail, .. } => {
                    self.emit(PedalEvent::Fault { code, detail })
                }
                LinkEvent::CommandAcked(id) => reply(id, Ok(())),
                LinkEvent::CommandRejected(id, reason) => {
                    reply(id, Err(CommandError::Rejected(reason)))
                }
                LinkEvent::CommandTimedOut(id) => reply(id, Err(CommandError::TimedOut)),
            }
        }
    }

    fn modem_session(
        &mut self,
        mut line: impl LineSampler,
        config: &ModemLineConfig,
    ) -> SessionEnd {
        let pressed = |asserted: bool| asserted == config.pressed_when_asserted;
        let initial = match line.sample() {
            Ok(level) => pressed(level),
            Err(error) => {
                let cause = DownCause::Io(format!("cannot read {:?}: {error}", config.line));
                return SessionEnd {
                    reached_up: false,
                    cause: Some(cause),
                };
            }
        };
        let mut debouncer = Debouncer::new(config.debounce, initial);
        self.set_status(LinkStatus::Up(DeviceIdentity::ModemLine(config.line)));
        let cause = loop {
            if self.stopped() {
                break None;
            }
            self.refuse_requests(CommandError::Unsupported);
            std::thread::sleep(config.poll_interval);
            let level = match line.sample() {
                Ok(level) => level,
                Err(error) => break Some(DownCause::Io(error.to_string())),
            };
            let now = self.now();
            if let Some(edge) = debouncer.update(now, pressed(level)) {
                self.emit(PedalEvent::Edge(PedalEdge {
                    pedal: 0,
                    pressed: edge.pressed,
                    at: self.origin + edge.since,
                    received_at: self.origin + now,
                    device_time: None,
                    seq: None,
                }));
            }
        };
        SessionEnd {
            reached_up: true,
            cause,
        }
    }
}

fn transmit(link: &mut Link, port: &mut TTYPort) -> io::Result<()> {
    let mut wrote = false;
    while let Some(frame) = link.poll_transmit() {
        port.write_all(frame.as_bytes())?;
        wrote = true;
    }
    if wrote {
        port.flush()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line that follows a timeline of (time since start, asserted) steps and fails after it.
    struct ScriptedLine {
        start: Instant,
        steps: Vec<(Duration, bool)>,
        fail_after: Duration,
    }

    impl LineSampler for ScriptedLine {
        fn sample(&mut self) -> io::Result<bool> {
            let t = self.start.elapsed();
            if t >= self.fail_after {
                return Err(io::Error::other("unplugged"));
            }
            Ok(self
                .steps
                .iter()
                .rev()
                .find(|(at, _)| *at <= t)
                .is_some_and(|(_, level)| *level))
        }
    }

    #[test]
    fn find_by_id_matches_link_names() {
        let dir = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink("/dev/null", dir.path().join("usb-Acme_Pedal_B-if00")).unwrap();
        std::os::unix::fs::symlink("/dev/null", dir.path().join("usb-Acme_Pedal_A-if00")).unwrap();
        std::os::unix::fs::symlink("/dev/null", dir.path().join("usb-Other-if00")).unwrap();
        let found = find_by_id(dir.path(), "Pedal").unwrap().unwrap();
        assert_eq!(found, dir.path().join("usb-Acme_Pedal_A-if00"));
        assert_eq!(find_by_id(dir.path(), "Camera").unwrap(), None);
        assert_eq!(
            find_by_id(&dir.path().join("absent"), "Pedal").unwrap(),
            None
        );
    }

    #[test]
    fn modem_session_debounces_and_reports_unplug() {
        let (events_tx, mut events_rx) = mpsc::channel(64);
        let (_requests_tx, requests_rx) = mpsc::unbounded_channel();
        let (status_tx, _status_rx) = watch::channel(LinkStatus::Connecting);
        let mut worker = Worker {
            config: PedalConfig::modem_line("/dev/null", ModemLineConfig::default()),
            events: events_tx,
            status: status_tx,
            requests: requests_rx,
            stop: Arc::new(AtomicBool::new(false)),
            origin: Instant::now(),
        };
        let ms = Duration::from_millis;
        let line = ScriptedLine {
            start: Instant::now(),
            // A bouncy press at 50 ms (bounces every 3 ms until 59 ms), release at 200 ms.
            steps: vec![
                (ms(50), true),
                (ms(53), false),
                (ms(56), true),
                (ms(59), false),
                (ms(60), true),
                (ms(200), false),
            ],
            fail_after: ms(400),
        };
        let end = worker.modem_session(line, &ModemLineConfig::default());
        assert!(end.reached_up);
        assert!(matches!(end.cause, Some(DownCause::Io(_))));
        let mut edges = Vec::new();
        while let Ok(event) = events_rx.try_recv() {
            if let PedalEvent::Edge(edge) = event {
                edges.push(edge);
            }
        }
        assert_eq!(
            edges.iter().map(|e| e.pressed).collect::<Vec<_>>(),
            [true, false],
            "{edges:?}"
        );
        // The press is dated at the first sample of the final stable run: 60 ms, or as early as
        // 56 ms when sampling missed the 1 ms bounce at 59 ms; the release at 200 ms. Tolerance
        // for late samples on a loaded machine: 25 ms.
        let since_origin = |e: &PedalEdge| e.at.duration_since(worker.origin);
        let (press, release) = (since_origin(&edges[0]), since_origin(&edges[1]));
        assert!(press >= ms(56) && press <= ms(85), "press at {press:?}");
        assert!(
            release >= ms(200) && release <= ms(225),
            "release at {release:?}"
        );
        assert!(edges[0].seq.is_none() && edges[0].device_time.is_none());
    }
}
