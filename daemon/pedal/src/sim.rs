//! The pedal box's firmware, simulated on a pseudo-terminal, for demos and tests.
//!
//! [`SimPedal::start`] creates a pty pair and behaves like the real box on the master side:
//! a `DeviceHello` after "boot" and in reply to every `HostHello`, heartbeats, pedal edges with
//! sequence numbers and device time, acks for LED and buzzer commands. The host opens the
//! **slave** path (or a symlink to it at a stable name) exactly like a real device. Faults can be
//! injected: garbage bytes, dropped bytes, stalls (a hung MCU), a foreign protocol version, a
//! reboot mid-session, and unplug/replug (the pty is closed, and a new one created).
//!
//! [`run_pedal_sim`] is the interactive front end behind `rigd pedal-sim`: it prints the device
//! path and presses the pedal on keyboard input or from a script (see [`SimAction::parse`]).

use std::io::{self, BufRead, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rig_protocol::{
    Capabilities, DeviceHello, DeviceMessage, FaultCode, FirmwareVersion, FrameDecoder, FrameError,
    HostMessage, MessageError, NackReason, PROTOCOL_MINOR, PROTOCOL_VERSION, encode_raw_frame,
};
use serialport::{SerialPort, TTYPort};

/// How long the device thread blocks in one read of the pty master.
const READ_WAIT: Duration = Duration::from_millis(2);

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Creating or configuring the pseudo-terminal failed.
    #[error("cannot create the pseudo-terminal")]
    Pty(#[source] serialport::Error),
    /// The pty has no slave path.
    #[error("the pseudo-terminal has no slave device path")]
    NoSlavePath,
    /// Creating or replacing the stable symlink failed.
    #[error("cannot create the device link {path}")]
    Link {
        /// The link path.
        path: PathBuf,
        /// The cause.
        #[source]
        source: io::Error,
    },
    /// Writing to the pty, reading the input or printing failed.
    #[error("simulator I/O failed")]
    Io(#[from] io::Error),
    /// A script line could not be parsed.
    #[error("script line {line}: {message}")]
    Script {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The device thread has stopped.
    #[error("the simulated device has stopped")]
    Stopped,
}

/// What the simulated device announces and how it behaves.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimConfig {
    /// Create (or replace) a symlink here pointing at the current pty slave, so the host can use
    /// a stable path across replugs.
    pub link_path: Option<PathBuf>,
    /// Firmware version announced in the hello.
    pub firmware: FirmwareVersion,
    /// Capabilities announced in the hello.
    pub capabilities: Capabilities,
    /// Heartbeat period.
    pub heartbeat_period: Duration,
    /// Number of pedals.
    pub pedal_count: u8,
    /// The version byte put on every frame (a foreign value simulates incompatible firmware).
    pub wire_version: u8,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            link_path: None,
            firmware: FirmwareVersion {
                major: 0,
                minor: 1,
                patch: 0,
            },
            capabilities: Capabilities::LED | Capabilities::LED_RGB | Capabilities::BUZZER,
            heartbeat_period: Duration::from_millis(500),
            pedal_count: 1,
            wire_version: PROTOCOL_VERSION,
        }
    }
}

/// Counters of what the simulated device received and sent.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SimStats {
    /// Host messages received, in order.
    pub received: Vec<HostMessage>,
    /// Host frames that failed to decode.
    pub frame_errors: u64,
    /// Heartbeats sent.
    pub heartbeats: u64,
    /// Device hellos sent.
    pub hellos: u64,
    /// Times the device was (re)plugged.
    pub plugs: u64,
}

/// Mutable device state shared between the caller's thread and the device thread.
struct Device {
    config: SimConfig,
    /// Writer side of the pty master; `None` while unplugged.
    writer: Option<TTYPort>,
    /// Current pty slave path.
    slave_path: Option<PathBuf>,
    boot: Instant,
    boot_id: u32,
    next_event_seq: u16,
    stalled_until: Option<Instant>,
    drop_next_bytes: usize,
    stats: SimStats,
}

impl Device {
    fn device_time_us(&self) -> u64 {
        u64::try_from(self.boot.elapsed().as_micros()).unwrap_or(u64::MAX)
    }

    fn stalled(&self) -> bool {
        self.stalled_until
            .is_some_and(|until| Instant::now() < until)
    }

    fn hello(&self) -> DeviceMessage {
        DeviceMessage::Hello(DeviceHello {
            protocol_minor: PROTOCOL_MINOR,
            firmware: self.config.firmware,
            capabilities: self.config.capabilities,
            heartbeat_period_ms: u16::try_from(self.config.heartbeat_period.as_millis())
                .unwrap_or(u16::MAX),
            boot_id: self.boot_id,
            pedal_count: self.config.pedal_count,
        })
    }

    /// Sends a message (unless stalled or unplugged), honouring the wire version and byte drops.
    fn send(&mut self, message: DeviceMessage) -> io::Result<()> {
        if self.stalled() {
            return Ok(());
        }
        let frame = message.encode();
        let mut bytes = frame.as_bytes().to_vec();
        if self.config.wire_version != PROTOCOL_VERSION {
            bytes = reencode_with_version(&bytes, self.config.wire_version)?;
        }
        self.write_raw(&bytes)
    }

    fn write_raw(&mut self, bytes: &[u8]) -> io::Result<()> {
        let skip = self.drop_next_bytes.min(bytes.len());
        self.drop_next_bytes -= skip;
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        if skip < bytes.len() {
            writer.write_all(&bytes[skip..])?;
        }
        Ok(())
    }

    fn reboot(&mut self) -> io::Result<()> {
        self.boot = Instant::now();
        self.boot_id = fresh_boot_id();
        self.next_event_seq = 0;
        self.stalled_until = None;
        self.stats.hellos += 1;
        let hello = self.hello();
        self.send(hello)
    }

    fn edge(&mut self, pedal: u8, pressed: bool) -> io::Result<()> {
        if self.stalled() || self.writer.is_none() {
            // A hung or unplugged box loses the press.
            return Ok(());
        }
        let event_seq = self.next_event_seq;
        self.next_event_seq = self.next_event_seq.wrapping_add(1);
        let device_time_us = self.device_time_us();
        self.send(DeviceMessage::PedalEdge {
            event_seq,
            device_time_us,
            pedal,
            pressed,
        })
    }

    fn handle_host_frame(
        &mut self,
        outcome: Result<rig_protocol::Frame<'_>, FrameError>,
    ) -> io::Result<()> {
        if self.stalled() {
            return Ok(());
        }
        let frame = match outcome {
            Ok(frame) => frame,
            Err(FrameError::UnsupportedVersion { .. }) => {
                // PROTOCOL.md §6: answer a foreign-version hello with our own hello.
                self.stats.hellos += 1;
                let hello = self.hello();
                return self.send(hello);
            }
            Err(_) => {
                self.stats.frame_errors += 1;
                return Ok(());
            }
        };
        match HostMessage::decode(&frame) {
            Ok(message) => {
                self.stats.received.push(message);
                let reply = match message {
                    HostMessage::Hello { .. } => {
                        self.stats.hellos += 1;
                        self.hello()
                    }
                    HostMessage::SetLed { command_seq, .. } => {
                        self.ack_if(command_seq, Capabilities::LED)
                    }
                    HostMessage::Buzz { command_seq, .. } => {
                        self.ack_if(command_seq, Capabilities::BUZZER)
                    }
                };
                self.send(reply)
            }
            Err(MessageError::UnknownType { .. }) if frame.body.len() >= 2 => {
                let command_seq = u16::from_le_bytes([frame.body[0], frame.body[1]]);
                self.send(DeviceMessage::Nack {
                    command_seq,
                    reason: NackReason::UnknownMessage,
                })
            }
            Err(MessageError::BodyTooShort { .. }) if frame.body.len() >= 2 => {
                let command_seq = u16::from_le_bytes([frame.body[0], frame.body[1]]);
                self.send(DeviceMessage::Nack {
                    command_seq,
                    reason: NackReason::BadLength,
                })
            }
            Err(_) => {
                self.stats.frame_errors += 1;
                Ok(())
            }
        }
    }

    fn ack_if(&self, command_seq: u16, needed: Capabilities) -> DeviceMessage {
        if self.config.capabilities.contains(needed) {
            DeviceMessage::Ack { command_seq }
        } else {
            DeviceMessage::Nack {
                command_seq,
                reason: NackReason::Unsupported,
            }
        }
    }
}

/// Re-encodes one encoded frame with another version byte (fault injection).
fn reencode_with_version(encoded: &[u8], version: u8) -> io::Result<Vec<u8>> {
    let mut decoder = FrameDecoder::new();
    let (_, outcome) = decoder.feed(encoded);
    let Some(Ok(frame)) = outcome else {
        return Err(io::Error::other("re-encoding a frame that does not decode"));
    };
    encode_raw_frame(version, frame.msg_type, frame.body)
        .map(|f| f.as_bytes().to_vec())
        .map_err(io::Error::other)
}

fn fresh_boot_id() -> u32 {
    use std::hash::{BuildHasher, Hasher};
    // RandomState is seeded from the OS per process; mixing in the time varies it per boot.
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    hasher.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    hasher.finish() as u32
}

enum Control {
    Unplug(std_mpsc::Sender<()>),
    Replug(std_mpsc::Sender<Result<(), SimError>>),
}

/// A simulated pedal box on a pseudo-terminal. Dropping it unplugs the device and stops it.
pub struct SimPedal {
    device: Arc<Mutex<Device>>,
    control: std_mpsc::Sender<Control>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for SimPedal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimPedal")
            .field("slave_path", &self.slave_path())
            .finish()
    }
}

/// One pty: the device thread's reader end of the master, and the slave kept open so the pty
/// survives the host closing and reopening it.
struct Pty {
    master: TTYPort,
    _slave: TTYPort,
}

fn create_pty(link_path: Option<&Path>) -> Result<(Pty, TTYPort, PathBuf), SimError> {
    let (mut master, slave) = TTYPort::pair().map_err(SimError::Pty)?;
    master.set_timeout(READ_WAIT).map_err(SimError::Pty)?;
    let writer = master.try_clone_native().map_err(SimError::Pty)?;
    let slave_path = PathBuf::from(slave.name().ok_or(SimError::NoSlavePath)?);
    if let Some(link) = link_path {
        replace_symlink(&slave_path, link)?;
    }
    Ok((
        Pty {
            master,
            _slave: slave,
        },
        writer,
        slave_path,
    ))
}

/// Points `link` at `target`, atomically replacing an existing link.
fn replace_symlink(target: &Path, link: &Path) -> Result<(), SimError> {
    let link_error = |source| SimError::Link {
        path: link.to_path_buf(),
        source,
    };
    let mut temporary = link.as_os_str().to_owned();
    temporary.push(format!(".tmp{}", std::process::id()));
    let temporary = PathBuf::from(temporary);
    let _ = std::fs::remove_file(&temporary);
    std::os::unix::fs::symlink(target, &temporary).map_err(link_error)?;
    std::fs::rename(&temporary, link).map_err(|e| SimError::Link {
        path: link.to_path_buf(),
        source: e,
    })
}

impl SimPedal {
    /// Creates the pty, "boots" the device (sends its hello) and starts the device thread.
    pub fn start(config: SimConfig) -> Result<Self, SimError> {
        let (pty, writer, slave_path) = create_pty(config.link_path.as_deref())?;
        let mut device = Device {
            config,
            writer: Some(writer),
            slave_path: Some(slave_path),
            boot: Instant::now(),
            boot_id: fresh_boot_id(),
            next_event_seq: 0,
            stalled_until: None,
            drop_next_bytes: 0,
            stats: SimStats {
                plugs: 1,
                ..SimStats::default()
            },
        };
        device.reboot()?;
        let device = Arc::new(Mutex::new(device));
        let (control, control_rx) = std_mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let device = device.clone();
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("rig-pedal-sim".into())
                .spawn(move || device_thread(device, Some(pty), control_rx, stop))?
        };
        Ok(Self {
            device,
            control,
            stop,
            thread: Some(thread),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Device> {
        // A poisoned lock only means a panic elsewhere mid-update; the state is still usable.
        self.device
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// The current pty slave path (changes on replug), `None` while unplugged.
    pub fn slave_path(&self) -> Option<PathBuf> {
        self.lock().slave_path.clone()
    }

    /// The path the host should open: the stable link if configured, else the slave path.
    pub fn device_path(&self) -> Option<PathBuf> {
        let device = self.lock();
        device
            .config
            .link_path
            .clone()
            .or_else(|| device.slave_path.clone())
    }

    /// Presses pedal `pedal` (sends a pressed edge now).
    pub fn press(&self, pedal: u8) -> Result<(), SimError> {
        Ok(self.lock().edge(pedal, true)?)
    }

    /// Releases pedal `pedal`.
    pub fn release(&self, pedal: u8) -> Result<(), SimError> {
        Ok(self.lock().edge(pedal, false)?)
    }

    /// Writes raw bytes to the line (garbage, partial frames, ...).
    pub fn inject_bytes(&self, bytes: &[u8]) -> Result<(), SimError> {
        Ok(self.lock().write_raw(bytes)?)
    }

    /// Drops the next `count` bytes the device sends.
    pub fn drop_next_bytes(&self, count: usize) {
        self.lock().drop_next_bytes = count;
    }

    /// Hangs the device for `duration`: no heartbeats, no replies, presses lost.
    pub fn stall(&self, duration: Duration) {
        self.lock().stalled_until = Some(Instant::now() + duration);
    }

    /// Sends every following frame with this version byte.
    pub fn set_wire_version(&self, version: u8) {
        self.lock().config.wire_version = version;
    }

    /// Restarts the firmware: new boot id, sequence numbers and device time from zero, hello.
    pub fn reboot(&self) -> Result<(), SimError> {
        Ok(self.lock().reboot()?)
    }

    /// Sends a fault report.
    pub fn fault(&self, code: FaultCode, detail: u32) -> Result<(), SimError> {
        let mut device = self.lock();
        let device_time_us = device.device_time_us();
        Ok(device.send(DeviceMessage::Fault {
            code,
            detail,
            device_time_us,
        })?)
    }

    /// Unplugs the device: closes the pty (the host sees a hang-up) and removes the link.
    pub fn unplug(&self) -> Result<(), SimError> {
        let (done, wait) = std_mpsc::channel();
        self.control
            .send(Control::Unplug(done))
            .map_err(|_| SimError::Stopped)?;
        wait.recv().map_err(|_| SimError::Stopped)
    }

    /// Plugs the device back in: a new pty (new slave path, link updated) and a fresh boot.
    pub fn replug(&self) -> Result<(), SimError> {
        let (done, wait) = std_mpsc::channel();
        self.control
            .send(Control::Replug(done))
            .map_err(|_| SimError::Stopped)?;
        wait.recv().map_err(|_| SimError::Stopped)?
    }

    /// What the device has received and sent so far.
    pub fn stats(&self) -> SimStats {
        self.lock().stats.clone()
    }
}

impl Drop for SimPedal {
    fn drop(&mut self) {
        let _ = self.unplug();
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        let link = self.lock().config.link_path.clone();
        if let Some(link) = link {
            let _ = std::fs::remove_file(link);
        }
    }
}

fn device_thread(
    device: Arc<Mutex<Device>>,
    mut pty: Option<Pty>,
    control: std_mpsc::Receiver<Control>,
    stop: Arc<AtomicBool>,
) {
    let lock = || {
        device
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    };
    let mut decoder = FrameDecoder::new();
    let mut buf = [0u8; 512];
    let mut next_heartbeat = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        while let Ok(request) = control.try_recv() {
            match request {
                Control::Unplug(done) => {
                    let mut d = lock();
                    d.writer = None;
                    d.slave_path = None;
                    if let Some(link) = &d.config.link_path {
                        let _ = std::fs::remove_file(link);
                    }
                    pty = None;
                    let _ = done.send(());
                }
                Control::Replug(done) => {
                    let mut d = lock();
                    let result = create_pty(d.config.link_path.as_deref()).and_then(
                        |(new_pty, writer, slave_path)| {
                            pty = Some(new_pty);
                            d.writer = Some(writer);
                            d.slave_path = Some(slave_path);
                            d.stats.plugs += 1;
                            decoder.reset();
                            Ok(d.reboot()?)
                        },
                    );
                    let _ = done.send(result);
                }
            }
        }
        let Some(current) = pty.as_mut() else {
            std::thread::sleep(READ_WAIT);
            continue;
        };
        let now = Instant::now();
        if now >= next_heartbeat {
            let mut d = lock();
            next_heartbeat = now + d.config.heartbeat_period;
            if !d.stalled() {
                let message = DeviceMessage::Heartbeat {
                    device_time_us: d.device_time_us(),
                    next_event_seq: d.next_event_seq,
                };
                d.stats.heartbeats += 1;
                // A failed write means the host side is gone; the next read tells.
                let _ = d.send(message);
            }
        }
        match current.master.read(&mut buf) {
            Ok(n) if n > 0 => {
                let mut d = lock();
                decoder.feed_all(&buf[..n], |outcome| {
                    let _ = d.handle_host_frame(outcome);
                });
            }
            // No slave open (EIO), or nothing to read: wait a little.
            Ok(_) | Err(_) => {}
        }
    }
}

/// One thing the simulator can be told to do (from the keyboard or a script).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SimAction {
    /// Wait.
    Wait(Duration),
    /// Press, hold, release.
    Click {
        /// Pedal index.
        pedal: u8,
        /// How long the pedal is held.
        hold: Duration,
    },
    /// Press (and keep pressed).
    Press(u8),
    /// Release.
    Release(u8),
    /// Send this many random bytes (no zero bytes, so they splice into the next frame).
    Garbage(usize),
    /// Drop the next this many bytes.
    Drop(usize),
    /// Hang for a while.
    Stall(Duration),
    /// Send frames with this version byte from now on.
    WireVersion(u8),
    /// Restart the firmware.
    Reboot,
    /// Report a fault.
    Fault(u16),
    /// Unplug.
    Unplug,
    /// Plug back in.
    Replug,
    /// Stop the simulator.
    Quit,
}

impl SimAction {
    /// Parses one command. Grammar (one per line; `#` starts a comment; an empty line is a click):
    ///
    /// `click [PEDAL] [HOLD]` · `press [PEDAL]` · `release [PEDAL]` · `wait DURATION` ·
    /// `garbage N` · `drop N` · `stall DURATION` · `version V` · `reboot` · `fault CODE` ·
    /// `unplug` · `replug` · `quit`. Durations are `250ms` or `1.5s`; HOLD defaults to 100ms.
    /// Returns `Ok(None)` for a comment line.
    pub fn parse(line: &str) -> Result<Option<Self>, String> {
        let content = line.split('#').next().unwrap_or("").trim();
        let words: Vec<&str> = content.split_whitespace().collect();
        let Some((&verb, args)) = words.split_first() else {
            if line.trim().is_empty() {
                return Ok(Some(Self::Click {
                    pedal: 0,
                    hold: Duration::from_millis(100),
                }));
            }
            return Ok(None);
        };
        let number = |i: usize| -> Result<u64, String> {
            let word = args
                .get(i)
                .ok_or_else(|| format!("{verb}: missing argument"))?;
            word.parse()
                .map_err(|_| format!("{verb}: {word:?} is not a number"))
        };
        let pedal = |i: usize| -> Result<u8, String> {
            match args.get(i) {
                None => Ok(0),
                Some(word) => word
                    .parse()
                    .map_err(|_| format!("{verb}: bad pedal {word:?}")),
            }
        };
        let duration = |i: usize| -> Result<Duration, String> {
            let word = args
                .get(i)
                .ok_or_else(|| format!("{verb}: missing duration"))?;
            parse_duration(word).ok_or_else(|| format!("{verb}: bad duration {word:?}"))
        };
        let action = match verb {
            "click" | "c" => Self::Click {
                pedal: pedal(0)?,
                hold: if args.len() > 1 {
                    duration(1)?
                } else {
                    Duration::from_millis(100)
                },
            },
            "press" | "p" | "down" => Self::Press(pedal(0)?),
            "release" | "r" | "up" => Self::Release(pedal(0)?),
            "wait" | "sleep" => Self::Wait(duration(0)?),
            "garbage" | "g" => Self::Garbage(number(0).unwrap_or(16) as usize),
            "drop" => Self::Drop(number(0)? as usize),
            "stall" => Self::Stall(duration(0)?),
            "version" => Self::WireVersion(
                u8::try_from(number(0)?).map_err(|_| "version: 0..=255".to_string())?,
            ),
            "reboot" => Self::Reboot,
            "fault" => {
                Self::Fault(u16::try_from(number(0)?).map_err(|_| "fault: 0..=65535".to_string())?)
            }
            "unplug" => Self::Unplug,
            "replug" | "plug" => Self::Replug,
            "quit" | "q" | "exit" => Self::Quit,
            other => return Err(format!("unknown command {other:?}")),
        };
        Ok(Some(action))
    }

    /// Parses a script, one command per line (empty lines are skipped in scripts).
    pub fn parse_script(text: &str) -> Result<Vec<Self>, SimError> {
        let mut actions = Vec::new();
        for (index, line) in text.lines().enumerate() {
            if line.split('#').next().unwrap_or("").trim().is_empty() {
                continue;
            }
            match Self::parse(line) {
                Ok(Some(action)) => actions.push(action),
                Ok(None) => {}
                Err(message) => {
                    return Err(SimError::Script {
                        line: index + 1,
                        message,
                    });
                }
            }
        }
        Ok(actions)
    }
}

fn parse_duration(word: &str) -> Option<Duration> {
    let (number, scale) = if let Some(ms) = word.strip_suffix("ms") {
        (ms, 1e-3)
    } else if let Some(s) = word.strip_suffix('s') {
        (s, 1.0)
    } else {
        (word, 1e-3)
    };
    let value: f64 = number.parse().ok()?;
    (value.is_finite() && value >= 0.0).then(|| Duration::from_secs_f64(value * scale))
}

/// Where [`run_pedal_sim`] takes its actions from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SimInput {
    /// Read commands line by line from standard input (Enter alone = click); ends at end of input
    /// or `quit`.
    Stdin,
    /// Run these actions, then stop.
    Script(Vec<SimAction>),
    /// Run these actions, then keep the device up until end of standard input.
    ScriptThenStdin(Vec<SimAction>),
}

/// Options of [`run_pedal_sim`] (clap-free, for the `rigd pedal-sim` subcommand).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimOptions {
    /// The simulated device.
    pub device: SimConfig,
    /// Where actions come from.
    pub input: SimInput,
    /// Print what the device receives (LED and buzzer commands) to standard output.
    pub verbose: bool,
}

impl Default for SimOptions {
    fn default() -> Self {
        Self {
            device: SimConfig::default(),
            input: SimInput::Stdin,
            verbose: true,
        }
    }
}

/// Runs the simulated pedal box until the input ends: creates the pty (and link), prints the
/// device path on standard output, then carries out actions from the keyboard or a script.
pub fn run_pedal_sim(options: SimOptions) -> Result<(), SimError> {
    let sim = SimPedal::start(options.device.clone())?;
    let mut out = io::stdout();
    let slave = sim.slave_path().unwrap_or_default();
    match &options.device.link_path {
        Some(link) => writeln!(
            out,
            "pedal-sim: device {} -> {}",
            link.display(),
            slave.display()
        )?,
        None => writeln!(out, "pedal-sim: device {}", slave.display())?,
    }
    let (script, then_stdin) = match &options.input {
        SimInput::Stdin => (Vec::new(), true),
        SimInput::Script(actions) => (actions.clone(), false),
        SimInput::ScriptThenStdin(actions) => (actions.clone(), true),
    };
    // In verbose mode a printer thread reports what the host sends as it arrives.
    let printer_stop = Arc::new(AtomicBool::new(false));
    let printer = options.verbose.then(|| {
        let device = sim.device.clone();
        let stop = printer_stop.clone();
        std::thread::spawn(move || print_host_messages(&device, &stop))
    });
    let result = run_actions(&sim, script, then_stdin, &mut out);
    printer_stop.store(true, Ordering::Relaxed);
    if let Some(printer) = printer {
        // The printer only writes to stdout; a panic there has been reported already.
        let _ = printer.join();
    }
    result
}

/// Prints host messages received by the device until `stop` is set (then once more).
fn print_host_messages(device: &Mutex<Device>, stop: &AtomicBool) {
    let mut printed = 0;
    loop {
        let finished = stop.load(Ordering::Relaxed);
        let new: Vec<HostMessage> = {
            let d = device
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner());
            d.stats.received.iter().skip(printed).copied().collect()
        };
        printed += new.len();
        let mut out = io::stdout().lock();
        for message in new {
            // Printing is best effort: a closed stdout must not stop the simulator.
            let _ = writeln!(out, "pedal-sim: host sent {message:?}");
        }
        drop(out);
        if finished {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn run_actions(
    sim: &SimPedal,
    script: Vec<SimAction>,
    then_stdin: bool,
    out: &mut io::Stdout,
) -> Result<(), SimError> {
    for action in script {
        if !perform(sim, &action, out)? {
            return Ok(());
        }
    }
    if then_stdin {
        writeln!(
            out,
            "pedal-sim: Enter = click; commands: press, release, click [pedal] [hold], garbage N, drop N, stall 2s, version V, reboot, fault CODE, unplug, replug, quit"
        )?;
        let stdin = io::stdin();
        for line in stdin.lock().lines() {
            let line = line?;
            match SimAction::parse(&line) {
                Ok(Some(action)) => {
                    if !perform(sim, &action, out)? {
                        break;
                    }
                }
                Ok(None) => {}
                Err(message) => writeln!(out, "pedal-sim: {message}")?,
            }
        }
    }
    Ok(())
}

/// Carries out one action; returns `false` for [`SimAction::Quit`].
fn perform(sim: &SimPedal, action: &SimAction, out: &mut impl Write) -> Result<bool, SimError> {
    match action {
        SimAction::Wait(duration) => std::thread::sleep(*duration),
        SimAction::Click { pedal, hold } => {
            sim.press(*pedal)?;
            std::thread::sleep(*hold);
            sim.release(*pedal)?;
        }
        SimAction::Press(pedal) => sim.press(*pedal)?,
        SimAction::Release(pedal) => sim.release(*pedal)?,
        SimAction::Garbage(count) => {
            let mut bytes = vec![0u8; *count];
            let seed = fresh_boot_id();
            for (i, byte) in bytes.iter_mut().enumerate() {
                *byte = (seed.rotate_left(i as u32 % 32) as u8).wrapping_add(i as u8) | 1;
            }
            sim.inject_bytes(&bytes)?;
        }
        SimAction::Drop(count) => sim.drop_next_bytes(*count),
        SimAction::Stall(duration) => sim.stall(*duration),
        SimAction::WireVersion(version) => sim.set_wire_version(*version),
        SimAction::Reboot => sim.reboot()?,
        SimAction::Fault(code) => sim.fault(FaultCode(*code), 0)?,
        SimAction::Unplug => sim.unplug()?,
        SimAction::Replug => {
            sim.replug()?;
            let slave = sim.slave_path().unwrap_or_default();
            writeln!(out, "pedal-sim: replugged at {}", slave.display())?;
        }
        SimAction::Quit => return Ok(false),
    }
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads everything available from `port` until a read times out.
    fn read_available(port: &mut TTYPort) -> io::Result<Vec<u8>> {
        let mut out = Vec::new();
        let mut buf = [0u8; 256];
        loop {
            match port.read(&mut buf) {
                Ok(0) => return Ok(out),
                Ok(n) => out.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(out),
                Err(e) => return Err(e),
            }
        }
    }

    #[test]
    fn script_parses() {
        let script = "# demo\nclick\nwait 250ms\npress 1\nrelease 1\nclick 0 1.5s\ngarbage 8\nstall 2s\nversion 2\nreboot\nunplug\nreplug\nquit\n";
        let actions = SimAction::parse_script(script).unwrap();
        assert_eq!(actions.len(), 12);
        assert_eq!(actions[1], SimAction::Wait(Duration::from_millis(250)));
        assert_eq!(
            actions[4],
            SimAction::Click {
                pedal: 0,
                hold: Duration::from_millis(1500)
            }
        );
        assert!(matches!(
            SimAction::parse_script("wait soon"),
            Err(SimError::Script { line: 1, .. })
        ));
        assert_eq!(
            SimAction::parse("").unwrap(),
            Some(SimAction::Click {
                pedal: 0,
                hold: Duration::from_millis(100)
            })
        );
        assert_eq!(SimAction::parse("  # just a comment").unwrap(), None);
        assert_eq!(
            SimAction::parse("press 1 # left pedal").unwrap(),
            Some(SimAction::Press(1))
        );
    }

    #[test]
    fn sim_answers_hello_and_commands_on_the_pty() {
        let sim = SimPedal::start(SimConfig::default()).unwrap();
        let path = sim.slave_path().unwrap();
        let mut host = serialport::new(path.to_string_lossy(), 115_200)
            .timeout(Duration::from_millis(50))
            .open_native()
            .unwrap();
        host.clear(serialport::ClearBuffer::Input).unwrap();
        host.write_all(HostMessage::Hello { protocol_minor: 0 }.encode().as_bytes())
            .unwrap();
        let led = rig_protocol::LedCommand {
            pattern: rig_protocol::LedPattern::Solid,
            rgb: [255, 0, 0],
            period_ms: 0,
        };
        host.write_all(
            HostMessage::SetLed {
                command_seq: 9,
                led,
            }
            .encode()
            .as_bytes(),
        )
        .unwrap();
        let mut decoder = FrameDecoder::new();
        let mut got = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(2);
        while got.len() < 2 && Instant::now() < deadline {
            let bytes = read_available(&mut host).unwrap();
            decoder.feed_all(&bytes, |outcome| {
                if let Ok(frame) = outcome
                    && let Ok(message) = DeviceMessage::decode(&frame)
                    && !matches!(message, DeviceMessage::Heartbeat { .. })
                {
                    got.push(message);
                }
            });
        }
        assert!(matches!(got[0], DeviceMessage::Hello(_)), "{got:?}");
        assert_eq!(got[1], DeviceMessage::Ack { command_seq: 9 });
        assert_eq!(sim.stats().received.len(), 2);
    }
}
