//! The host-side link supervisor, sans-IO: the caller owns the port and the clock.
//!
//! Drive it with [`Link::connect`] when the port is open, [`Link::receive`] with every chunk of
//! bytes read, [`Link::tick`] when [`Link::next_deadline`] has passed, and [`Link::disconnect`]
//! when the port closes. Write out everything [`Link::poll_transmit`] returns and handle
//! everything [`Link::poll_event`] returns. Time is a [`Duration`] since any fixed origin the
//! caller chooses (monotonic).
//!
//! What it supervises: the handshake (host hello, retried, with a timeout), the protocol version
//! (a frame of a foreign major version ends the link), heartbeat loss (no valid frame for
//! [`LinkConfig::heartbeat_loss_percent`] of the announced heartbeat period), device reboots (a
//! new boot id), duplicate and missed pedal events (by sequence number), and command
//! acknowledgements with timeouts.

use core::time::Duration;

use heapless::{Deque, Vec};

use crate::frame::{EncodedFrame, FrameDecoder, FrameError};
use crate::message::{
    BuzzCommand, Capabilities, DeviceHello, DeviceMessage, FaultCode, LedCommand, MessageError,
    NackReason,
};
use crate::{HostMessage, PROTOCOL_MINOR};

/// Capacity of the event queue; [`Link::receive`] stops consuming input before it can overflow.
const EVENT_CAPACITY: usize = 16;
/// The most events a single frame can produce (missed events + edge, or rebooted + up).
const EVENTS_PER_FRAME: usize = 2;
/// Capacity of the outgoing frame queue.
const TRANSMIT_CAPACITY: usize = 8;
/// Commands awaiting acknowledgement at once.
const PENDING_CAPACITY: usize = 8;

/// Timing of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkConfig {
    /// Interval between host hellos while waiting for the device's hello.
    pub handshake_retry: Duration,
    /// Give up the handshake after this long ([`DownReason::HandshakeTimeout`]).
    pub handshake_timeout: Duration,
    /// The link is lost when no valid frame arrived for this percentage of the device's announced
    /// heartbeat period (150 = one and a half periods, so loss is reported within two periods of
    /// the last heartbeat).
    pub heartbeat_loss_percent: u32,
    /// A command without ack or nack after this long is reported as timed out.
    pub command_timeout: Duration,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            handshake_retry: Duration::from_millis(200),
            handshake_timeout: Duration::from_millis(1000),
            heartbeat_loss_percent: 150,
            command_timeout: Duration::from_millis(500),
        }
    }
}

/// Why the link went down.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DownReason {
    /// The caller closed the port (or it failed).
    PortClosed,
    /// No device hello within [`LinkConfig::handshake_timeout`].
    HandshakeTimeout,
    /// No valid frame for too long after the handshake.
    HeartbeatLost,
    /// The device speaks another protocol major version.
    VersionMismatch {
        /// The device's version byte.
        device_version: u8,
    },
}

/// Where the link stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// No port (before the first [`Link::connect`]).
    Disconnected,
    /// Port open, waiting for the device hello.
    Handshaking,
    /// Handshake done; events flow.
    Up,
    /// The link failed; the caller should close the port and reconnect.
    Down(DownReason),
}

/// A pedal edge as the host sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PedalEdgeEvent {
    /// Pedal index.
    pub pedal: u8,
    /// `true` = pressed.
    pub pressed: bool,
    /// The device's sequence number.
    pub event_seq: u16,
    /// Device time of the edge, microseconds since the device booted.
    pub device_time_us: u64,
    /// Host time when the frame was received.
    pub received_at: Duration,
    /// The edge's device time mapped to host time, using the smallest observed
    /// `host receive time − device time` since the handshake (an upper bound of the true offset;
    /// it tightens as frames arrive). Never later than `received_at`.
    pub host_time_estimate: Duration,
}

/// A command identifier, unique among pending commands (the wire command sequence number).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CommandId(pub u16);

/// A command to the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Set the status LED (requires [`Capabilities::LED`]).
    SetLed(LedCommand),
    /// Sound the buzzer (requires [`Capabilities::BUZZER`]).
    Buzz(BuzzCommand),
}

/// Why a command was not sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandError {
    /// The link is not up.
    NotConnected,
    /// The device does not announce the capability the command needs.
    Unsupported,
    /// Too many commands await acknowledgement.
    TooManyPending,
}

impl core::fmt::Display for CommandError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotConnected => write!(f, "the pedal link is not up"),
            Self::Unsupported => write!(f, "the device lacks the capability for this command"),
            Self::TooManyPending => write!(f, "too many commands await acknowledgement"),
        }
    }
}

impl core::error::Error for CommandError {}

/// What the supervisor reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkEvent {
    /// The handshake completed (or the device re-introduced itself after a reboot).
    Up(DeviceHello),
    /// The link failed; close the port and reconnect.
    Down(DownReason),
    /// A pedal edge, delivered once even if the device repeats it.
    Pedal(PedalEdgeEvent),
    /// Sequence numbers were skipped: this many edges were lost before the next one.
    MissedEvents {
        /// Number of edges lost.
        count: u16,
    },
    /// The device restarted (new boot id) during the session.
    DeviceRebooted {
        /// The new boot id.
        boot_id: u32,
    },
    /// The device reported a fault.
    Fault {
        /// What went wrong.
        code: FaultCode,
        /// Code-specific detail.
        detail: u32,
        /// Device time of the fault, microseconds since boot.
        device_time_us: u64,
    },
    /// The device carried out a command.
    CommandAcked(CommandId),
    /// The device refused a command.
    CommandRejected(CommandId, NackReason),
    /// No answer to a command within [`LinkConfig::command_timeout`] (or the link went down).
    CommandTimedOut(CommandId),
}

/// Counters since the supervisor was created.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    /// Frames that decoded into known messages.
    pub messages: u64,
    /// Runs of bytes that did not make a frame (COBS, CRC, length or overflow errors).
    pub frame_errors: u64,
    /// Frames of a foreign protocol version.
    pub version_errors: u64,
    /// Checked frames of unknown type or short body (ignored).
    pub message_errors: u64,
    /// Pedal edges dropped as duplicates.
    pub duplicate_events: u64,
    /// Pedal edges lost according to the sequence numbers.
    pub missed_events: u64,
    /// Acks or nacks for no pending command.
    pub unexpected_acks: u64,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    id: CommandId,
    deadline: Duration,
}

/// The sans-IO host-side link supervisor.
#[derive(Debug)]
pub struct Link {
    config: LinkConfig,
    state: LinkState,
    decoder: FrameDecoder,
    device: Option<DeviceHello>,
    connected_at: Duration,
    next_hello_at: Duration,
    last_rx: Duration,
    /// Sequence number expected for the next pedal edge, once known.
    expected_seq: Option<u16>,
    /// Smallest `received_at − device_time` seen since the handshake, microseconds.
    min_offset_us: Option<i128>,
    next_command_seq: u16,
    pending: Vec<Pending, PENDING_CAPACITY>,
    transmit: Deque<EncodedFrame, TRANSMIT_CAPACITY>,
    events: Deque<LinkEvent, EVENT_CAPACITY>,
    stats: LinkStats,
}

impl Link {
    /// A supervisor in [`LinkState::Disconnected`].
    pub fn new(config: LinkConfig) -> Self {
        Self {
            config,
            state: LinkState::Disconnected,
            decoder: FrameDecoder::new(),
            device: None,
            connected_at: Duration::ZERO,
            next_hello_at: Duration::ZERO,
            last_rx: Duration::ZERO,
            expected_seq: None,
            min_offset_us: None,
            next_command_seq: 0,
            pending: Vec::new(),
            transmit: Deque::new(),
            events: Deque::new(),
            stats: LinkStats::default(),
        }
    }

    /// The current state.
    pub fn state(&self) -> LinkState {
        self.state
    }

    /// The device's hello, while the link is up.
    pub fn device(&self) -> Option<&DeviceHello> {
        match self.state {
            LinkState::Up => self.device.as_ref(),
            _ => None,
        }
    }

    /// Counters.
    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// The port was opened: start the handshake (queues a host hello).
    pub fn connect(&mut self, now: Duration) {
        self.decoder.reset();
        self.transmit.clear();
        self.device = None;
        self.expected_seq = None;
        self.min_offset_us = None;
        self.state = LinkState::Handshaking;
        self.connected_at = now;
        self.last_rx = now;
        self.send_hello(now);
    }

    /// The port was closed (or failed). Reports [`DownReason::PortClosed`] unless already down.
    pub fn disconnect(&mut self, _now: Duration) {
        self.transmit.clear();
        self.decoder.reset();
        if matches!(self.state, LinkState::Handshaking | LinkState::Up) {
            self.go_down(DownReason::PortClosed);
        }
        if !matches!(self.state, LinkState::Down(_)) {
            self.state = LinkState::Disconnected;
        }
    }

    /// When [`Link::tick`] must next be called, if anything is timed.
    pub fn next_deadline(&self) -> Option<Duration> {
        let link_deadline = match self.state {
            LinkState::Handshaking => Some(
                self.next_hello_at
                    .min(self.connected_at + self.config.handshake_timeout),
            ),
            LinkState::Up => Some(self.last_rx + self.loss_timeout()),
            LinkState::Disconnected | LinkState::Down(_) => None,
        };
        let command_deadline = self.pending.iter().map(|p| p.deadline).min();
        match (link_deadline, command_deadline) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Handles timeouts due at `now`.
    pub fn tick(&mut self, now: Duration) {
        match self.state {
            LinkState::Handshaking => {
                if now >= self.connected_at + self.config.handshake_timeout {
                    self.go_down(DownReason::HandshakeTimeout);
                } else if now >= self.next_hello_at {
                    self.send_hello(now);
                }
            }
            LinkState::Up => {
                if now >= self.last_rx + self.loss_timeout() {
                    self.go_down(DownReason::HeartbeatLost);
                }
            }
            LinkState::Disconnected | LinkState::Down(_) => {}
        }
        let mut index = 0;
        while index < self.pending.len() {
            if now >= self.pending[index].deadline {
                let expired = self.pending.swap_remove(index);
                self.push_event(LinkEvent::CommandTimedOut(expired.id));
            } else {
                index += 1;
            }
        }
    }

    /// Feeds bytes read from the port; returns how many were consumed.
    ///
    /// Consumption stops early when the event queue is nearly full: drain
    /// [`Link::poll_event`] and call again with the rest. Bytes received while not handshaking or
    /// up are consumed and ignored.
    pub fn receive(&mut self, now: Duration, bytes: &[u8]) -> usize {
        let mut consumed = 0;
        while consumed < bytes.len() {
            if !matches!(self.state, LinkState::Handshaking | LinkState::Up) {
                return bytes.len();
            }
            if EVENT_CAPACITY - self.events.len() < EVENTS_PER_FRAME {
                break;
            }
            let (used, outcome) = self.decoder.feed(&bytes[consumed..]);
            consumed += used;
            let message = match outcome {
                None => continue,
                Some(Ok(frame)) => DeviceMessage::decode(&frame),
                Some(Err(FrameError::UnsupportedVersion { version, .. })) => {
                    self.stats.version_errors += 1;
                    self.go_down(DownReason::VersionMismatch {
                        device_version: version,
                    });
                    continue;
                }
                Some(Err(_)) => {
                    self.stats.frame_errors += 1;
                    continue;
                }
            };
            match message {
                Ok(message) => {
                    self.stats.messages += 1;
                    self.last_rx = now;
                    self.handle_message(now, message);
                }
                Err(MessageError::UnknownType { .. } | MessageError::BodyTooShort { .. }) => {
                    // A checked frame from the device still proves it is alive.
                    self.stats.message_errors += 1;
                    self.last_rx = now;
                }
            }
        }
        consumed
    }

    /// Sends a command; its outcome arrives as [`LinkEvent::CommandAcked`],
    /// [`LinkEvent::CommandRejected`] or [`LinkEvent::CommandTimedOut`].
    pub fn send_command(
        &mut self,
        now: Duration,
        command: Command,
    ) -> Result<CommandId, CommandError> {
        let device = match (self.state, self.device) {
            (LinkState::Up, Some(device)) => device,
            _ => return Err(CommandError::NotConnected),
        };
        let needed = match command {
            Command::SetLed(_) => Capabilities::LED,
            Command::Buzz(_) => Capabilities::BUZZER,
        };
        if !device.capabilities.contains(needed) {
            return Err(CommandError::Unsupported);
        }
        if self.pending.is_full() || self.transmit.is_full() {
            return Err(CommandError::TooManyPending);
        }
        let command_seq = self.next_command_seq;
        self.next_command_seq = self.next_command_seq.wrapping_add(1);
        let message = match command {
            Command::SetLed(led) => HostMessage::SetLed { command_seq, led },
            Command::Buzz(buzz) => HostMessage::Buzz { command_seq, buzz },
        };
        let id = CommandId(command_seq);
        // Both queues were checked for room above.
        let _ = self.transmit.push_back(message.encode());
        let _ = self.pending.push(Pending {
            id,
            deadline: now + self.config.command_timeout,
        });
        Ok(id)
    }

    /// The next frame to write to the port.
    pub fn poll_transmit(&mut self) -> Option<EncodedFrame> {
        self.transmit.pop_front()
    }

    /// The next event.
    pub fn poll_event(&mut self) -> Option<LinkEvent> {
        self.events.pop_front()
    }

    fn loss_timeout(&self) -> Duration {
        let period_ms = self
            .device
            .map_or(1000, |d| u64::from(d.heartbeat_period_ms.max(1)));
        Duration::from_millis(period_ms * u64::from(self.config.heartbeat_loss_percent) / 100)
    }

    fn send_hello(&mut self, now: Duration) {
        if self.transmit.is_full() {
            self.transmit.pop_front();
        }
        let _ = self.transmit.push_back(
            HostMessage::Hello {
                protocol_minor: PROTOCOL_MINOR,
            }
            .encode(),
        );
        self.next_hello_at = now + self.config.handshake_retry;
    }

    fn go_down(&mut self, reason: DownReason) {
        if matches!(self.state, LinkState::Down(_)) {
            return;
        }
        self.state = LinkState::Down(reason);
        self.transmit.clear();
        while let Some(pending) = self.pending.pop() {
            self.push_event(LinkEvent::CommandTimedOut(pending.id));
        }
        self.push_event(LinkEvent::Down(reason));
    }

    fn push_event(&mut self, event: LinkEvent) {
        // `receive` keeps EVENTS_PER_FRAME slots free; timeouts and downs are bounded by the
        // pending capacity, which is below the event capacity. Should the caller never drain
        // events, the oldest is dropped rather than the newest.
        if self.events.is_full() {
            self.events.pop_front();
        }
        let _ = self.events.push_back(event);
    }

    fn observe_device_time(&mut self, now: Duration, device_time_us: u64) {
        let offset = now.as_micros() as i128 - i128::from(device_time_us);
        self.min_offset_us = Some(self.min_offset_us.map_or(offset, |m| m.min(offset)));
    }

    fn handle_message(&mut self, now: Duration, message: DeviceMessage) {
        match message {
            DeviceMessage::Hello(hello) => self.handle_hello(hello),
            _ if self.state != LinkState::Up => {
                // Before the hello nothing else is interpreted (it may be a previous session's).
            }
            DeviceMessage::Heartbeat {
                device_time_us,
                next_event_seq,
            } => {
                self.observe_device_time(now, device_time_us);
                match self.expected_seq {
                    None => self.expected_seq = Some(next_event_seq),
                    Some(expected) => {
                        let ahead = next_event_seq.wrapping_sub(expected) as i16;
                        if ahead > 0 {
                            self.report_missed(ahead as u16);
                            self.expected_seq = Some(next_event_seq);
                        }
                    }
                }
            }
            DeviceMessage::PedalEdge {
                event_seq,
                device_time_us,
                pedal,
                pressed,
            } => {
                self.observe_device_time(now, device_time_us);
                if let Some(expected) = self.expected_seq {
                    let ahead = event_seq.wrapping_sub(expected) as i16;
                    if ahead < 0 {
                        self.stats.duplicate_events += 1;
                        return;
                    }
                    if ahead > 0 {
                        self.report_missed(ahead as u16);
                    }
                }
                self.expected_seq = Some(event_seq.wrapping_add(1));
                let offset = self.min_offset_us.unwrap_or(0);
                let estimate_us =
                    (i128::from(device_time_us) + offset).clamp(0, now.as_micros() as i128);
                self.push_event(LinkEvent::Pedal(PedalEdgeEvent {
                    pedal,
                    pressed,
                    event_seq,
                    device_time_us,
                    received_at: now,
                    host_time_estimate: Duration::from_micros(estimate_us as u64),
                }));
            }
            DeviceMessage::Ack { command_seq } => {
                if self.take_pending(command_seq) {
                    self.push_event(LinkEvent::CommandAcked(CommandId(command_seq)));
                }
            }
            DeviceMessage::Nack {
                command_seq,
                reason,
            } => {
                if self.take_pending(command_seq) {
                    self.push_event(LinkEvent::CommandRejected(CommandId(command_seq), reason));
                }
            }
            DeviceMessage::Fault {
                code,
                detail,
                device_time_us,
            } => {
                self.push_event(LinkEvent::Fault {
                    code,
                    detail,
                    device_time_us,
                });
            }
        }
    }

    fn handle_hello(&mut self, hello: DeviceHello) {
        match (self.state, self.device) {
            (LinkState::Up, Some(known)) if known.boot_id == hello.boot_id => {
                // A repeated answer to a retried host hello.
            }
            (LinkState::Up, Some(_)) => {
                self.push_event(LinkEvent::DeviceRebooted {
                    boot_id: hello.boot_id,
                });
                self.start_session(hello);
            }
            _ => self.start_session(hello),
        }
    }

    fn start_session(&mut self, hello: DeviceHello) {
        self.device = Some(hello);
        self.state = LinkState::Up;
        self.expected_seq = None;
        self.min_offset_us = None;
        self.push_event(LinkEvent::Up(hello));
    }

    fn report_missed(&mut self, count: u16) {
        self.stats.missed_events += u64::from(count);
        self.push_event(LinkEvent::MissedEvents { count });
    }

    fn take_pending(&mut self, command_seq: u16) -> bool {
        match self.pending.iter().position(|p| p.id.0 == command_seq) {
            Some(index) => {
                self.pending.swap_remove(index);
                true
            }
            None => {
                self.stats.unexpected_acks += 1;
                false
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::FirmwareVersion;
    use crate::{PROTOCOL_VERSION, encode_raw_frame};

    const HELLO: DeviceHello = DeviceHello {
        protocol_minor: 0,
        firmware: FirmwareVersion {
            major: 1,
            minor: 2,
            patch: 3,
        },
        capabilities: Capabilities(Capabilities::LED.0 | Capabilities::BUZZER.0),
        heartbeat_period_ms: 100,
        boot_id: 0xDEAD_BEEF,
        pedal_count: 1,
    };

    fn ms(value: u64) -> Duration {
        Duration::from_millis(value)
    }

    fn events(link: &mut Link) -> std::vec::Vec<LinkEvent> {
        core::iter::from_fn(|| link.poll_event()).collect()
    }

    fn feed(link: &mut Link, now: Duration, message: DeviceMessage) {
        let frame = message.encode();
        let mut rest = frame.as_bytes();
        while !rest.is_empty() {
            let used = link.receive(now, rest);
            rest = &rest[used..];
        }
    }

    extern crate std;

    fn edge(event_seq: u16, device_time_us: u64) -> DeviceMessage {
        DeviceMessage::PedalEdge {
            event_seq,
            device_time_us,
            pedal: 0,
            pressed: true,
        }
    }

    fn up_link() -> Link {
        let mut link = Link::new(LinkConfig::default());
        link.connect(ms(0));
        assert!(link.poll_transmit().is_some());
        feed(&mut link, ms(5), DeviceMessage::Hello(HELLO));
        assert_eq!(events(&mut link), [LinkEvent::Up(HELLO)]);
        link
    }

    #[test]
    fn handshake_retries_then_times_out() {
        let mut link = Link::new(LinkConfig::default());
        link.connect(ms(0));
        let mut hellos = 0;
        let mut now = ms(0);
        while link.state() == LinkState::Handshaking {
            while link.poll_transmit().is_some() {
                hellos += 1;
            }
            now = link.next_deadline().unwrap();
            link.tick(now);
        }
        assert_eq!(link.state(), LinkState::Down(DownReason::HandshakeTimeout));
        assert_eq!(now, ms(1000));
        assert_eq!(hellos, 5, "hellos at 0, 200, 400, 600, 800 ms");
    }

    #[test]
    fn heartbeat_loss_is_reported_at_one_and_a_half_periods() {
        let mut link = up_link();
        feed(
            &mut link,
            ms(100),
            DeviceMessage::Heartbeat {
                device_time_us: 0,
                next_event_seq: 0,
            },
        );
        assert_eq!(link.next_deadline(), Some(ms(250)));
        link.tick(ms(249));
        assert_eq!(link.state(), LinkState::Up);
        link.tick(ms(250));
        assert_eq!(
            events(&mut link),
            [LinkEvent::Down(DownReason::HeartbeatLost)]
        );
    }

    #[test]
    fn duplicates_dropped_and_gaps_reported() {
        let mut link = up_link();
        feed(
            &mut link,
            ms(10),
            DeviceMessage::Heartbeat {
                device_time_us: 1000,
                next_event_seq: 7,
            },
        );
        feed(&mut link, ms(20), edge(7, 11_000));
        feed(&mut link, ms(21), edge(7, 11_000));
        feed(&mut link, ms(30), edge(10, 20_000));
        let got = events(&mut link);
        assert_eq!(got.len(), 3, "{got:?}");
        assert!(matches!(
            got[0],
            LinkEvent::Pedal(PedalEdgeEvent { event_seq: 7, .. })
        ));
        assert_eq!(got[1], LinkEvent::MissedEvents { count: 2 });
        let LinkEvent::Pedal(last) = got[2] else {
            panic!("{got:?}")
        };
        assert_eq!(last.event_seq, 10);
        // offset = min(10ms - 1ms, 20ms - 11ms, 30ms - 20ms) = 9 ms; 20 ms device → 29 ms host.
        assert_eq!(last.host_time_estimate, ms(29));
        assert_eq!(link.stats().duplicate_events, 1);
        // Missed edges are also seen from a heartbeat when no edge follows.
        feed(
            &mut link,
            ms(40),
            DeviceMessage::Heartbeat {
                device_time_us: 30_000,
                next_event_seq: 13,
            },
        );
        assert_eq!(events(&mut link), [LinkEvent::MissedEvents { count: 2 }]);
    }

    #[test]
    fn sequence_numbers_wrap() {
        let mut link = up_link();
        feed(&mut link, ms(10), edge(u16::MAX, 1));
        feed(&mut link, ms(11), edge(0, 2));
        let got = events(&mut link);
        assert_eq!(got.len(), 2);
        assert!(got.iter().all(|e| matches!(e, LinkEvent::Pedal(_))));
    }

    #[test]
    fn foreign_version_goes_down() {
        let mut link = Link::new(LinkConfig::default());
        link.connect(ms(0));
        let frame = encode_raw_frame(PROTOCOL_VERSION + 1, 0x41, &[0; 13]).unwrap();
        link.receive(ms(1), frame.as_bytes());
        assert_eq!(
            events(&mut link),
            [LinkEvent::Down(DownReason::VersionMismatch {
                device_version: 2
            })]
        );
    }

    #[test]
    fn reboot_is_reported_and_repeated_hello_is_not() {
        let mut link = up_link();
        feed(&mut link, ms(10), DeviceMessage::Hello(HELLO));
        assert!(events(&mut link).is_empty());
        let rebooted = DeviceHello {
            boot_id: 42,
            ..HELLO
        };
        feed(&mut link, ms(20), DeviceMessage::Hello(rebooted));
        assert_eq!(
            events(&mut link),
            [
                LinkEvent::DeviceRebooted { boot_id: 42 },
                LinkEvent::Up(rebooted)
            ]
        );
    }

    #[test]
    fn commands_are_acked_rejected_or_time_out() {
        let mut link = up_link();
        let led = LedCommand {
            pattern: crate::LedPattern::Solid,
            rgb: [0, 255, 0],
            period_ms: 0,
        };
        let a = link.send_command(ms(10), Command::SetLed(led)).unwrap();
        let b = link
            .send_command(
                ms(10),
                Command::Buzz(BuzzCommand {
                    frequency_hz: 0,
                    duration_ms: 50,
                }),
            )
            .unwrap();
        let c = link.send_command(ms(10), Command::SetLed(led)).unwrap();
        assert_eq!(core::iter::from_fn(|| link.poll_transmit()).count(), 3);
        feed(&mut link, ms(12), DeviceMessage::Ack { command_seq: a.0 });
        feed(
            &mut link,
            ms(12),
            DeviceMessage::Nack {
                command_seq: b.0,
                reason: NackReason::Busy,
            },
        );
        feed(
            &mut link,
            ms(400),
            DeviceMessage::Heartbeat {
                device_time_us: 0,
                next_event_seq: 0,
            },
        );
        link.tick(ms(510));
        assert_eq!(
            events(&mut link),
            [
                LinkEvent::CommandAcked(a),
                LinkEvent::CommandRejected(b, NackReason::Busy),
                LinkEvent::CommandTimedOut(c)
            ]
        );
    }

    #[test]
    fn commands_need_the_link_and_the_capability() {
        let mut link = Link::new(LinkConfig::default());
        let buzz = Command::Buzz(BuzzCommand {
            frequency_hz: 440,
            duration_ms: 100,
        });
        assert_eq!(
            link.send_command(ms(0), buzz),
            Err(CommandError::NotConnected)
        );
        let mut link = up_link();
        feed(
            &mut link,
            ms(10),
            DeviceMessage::Hello(DeviceHello {
                capabilities: Capabilities::LED,
                boot_id: 1,
                ..HELLO
            }),
        );
        events(&mut link);
        assert_eq!(
            link.send_command(ms(10), buzz),
            Err(CommandError::Unsupported)
        );
    }

    #[test]
    fn receive_never_overflows_the_event_queue() {
        let mut link = up_link();
        let mut stream = std::vec::Vec::new();
        for seq in 0..100u16 {
            stream.extend_from_slice(edge(seq, u64::from(seq)).encode().as_bytes());
        }
        let mut rest = &stream[..];
        let mut pedal_events = 0;
        while !rest.is_empty() {
            let used = link.receive(ms(50), rest);
            rest = &rest[used..];
            pedal_events += events(&mut link).len();
        }
        assert_eq!(pedal_events, 100);
    }
}
