//! The messages of protocol version 1 in both directions and their body layouts.
//!
//! All multi-byte integers are little-endian. Host → device types are `0x01..=0x3F`, device →
//! host types are `0x41..=0x7F`. Every host command except [`HostMessage::Hello`] starts its body
//! with a `u16` command sequence number that the device echoes in [`DeviceMessage::Ack`] or
//! [`DeviceMessage::Nack`]. Decoders ignore body bytes beyond the fields they know (a later minor
//! version may append fields) and reject bodies shorter than that.

use crate::frame::{EncodedFrame, Frame, encode_raw_frame};
use crate::{MAX_BODY_LEN, PROTOCOL_VERSION};

/// Message type bytes.
pub mod msg_type {
    /// Host → device: start of a session.
    pub const HOST_HELLO: u8 = 0x01;
    /// Host → device: set the status LED.
    pub const SET_LED: u8 = 0x02;
    /// Host → device: sound the buzzer.
    pub const BUZZ: u8 = 0x03;
    /// Device → host: identity, versions and capabilities.
    pub const DEVICE_HELLO: u8 = 0x41;
    /// Device → host: periodic liveness with device time.
    pub const HEARTBEAT: u8 = 0x42;
    /// Device → host: a pedal was pressed or released.
    pub const PEDAL_EDGE: u8 = 0x43;
    /// Device → host: a command was carried out.
    pub const ACK: u8 = 0x44;
    /// Device → host: a command was refused.
    pub const NACK: u8 = 0x45;
    /// Device → host: something went wrong on the device.
    pub const FAULT: u8 = 0x46;
}

/// Why a checked frame is not a message this crate understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageError {
    /// The type byte is not defined for this direction (maybe from a newer minor version).
    UnknownType {
        /// The type byte.
        msg_type: u8,
    },
    /// The body is shorter than the message's fields.
    BodyTooShort {
        /// The type byte.
        msg_type: u8,
        /// Body length received.
        len: usize,
        /// Body length required.
        required: usize,
    },
}

impl core::fmt::Display for MessageError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::UnknownType { msg_type } => write!(f, "unknown message type {msg_type:#04x}"),
            Self::BodyTooShort {
                msg_type,
                len,
                required,
            } => write!(
                f,
                "message type {msg_type:#04x}: body of {len} bytes, at least {required} required"
            ),
        }
    }
}

impl core::error::Error for MessageError {}

/// Device capability bits announced in [`DeviceHello::capabilities`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Capabilities(pub u16);

impl Capabilities {
    /// The device has a status LED (on/off/blink).
    pub const LED: Self = Self(1 << 0);
    /// The status LED takes an RGB colour (otherwise any non-black colour means "on").
    pub const LED_RGB: Self = Self(1 << 1);
    /// The device has a buzzer.
    pub const BUZZER: Self = Self(1 << 2);

    /// Whether every bit of `other` is set in `self`.
    pub fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
}

impl core::ops::BitOr for Capabilities {
    type Output = Self;
    fn bitor(self, rhs: Self) -> Self {
        Self(self.0 | rhs.0)
    }
}

/// Firmware version `major.minor.patch`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash, PartialOrd, Ord)]
pub struct FirmwareVersion {
    /// Major version.
    pub major: u8,
    /// Minor version.
    pub minor: u8,
    /// Patch version.
    pub patch: u8,
}

impl core::fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

/// What the device says about itself, sent in reply to a host hello and unsolicited after boot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct DeviceHello {
    /// Protocol minor version the firmware implements (the major is the frame's version byte).
    pub protocol_minor: u8,
    /// Firmware version.
    pub firmware: FirmwareVersion,
    /// Capability bits.
    pub capabilities: Capabilities,
    /// Period of [`DeviceMessage::Heartbeat`], milliseconds (1..=60000).
    pub heartbeat_period_ms: u16,
    /// Random number drawn at every boot; a new value means the device restarted.
    pub boot_id: u32,
    /// Number of pedal inputs (pedal indices are `0..pedal_count`).
    pub pedal_count: u8,
}

/// Status LED pattern.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LedPattern {
    /// LED off.
    Off,
    /// LED on.
    Solid,
    /// LED blinking with the command's period (half on, half off).
    Blink,
    /// A value from a later minor version.
    Other(u8),
}

impl LedPattern {
    fn from_byte(byte: u8) -> Self {
        match byte {
            0 => Self::Off,
            1 => Self::Solid,
            2 => Self::Blink,
            other => Self::Other(other),
        }
    }

    fn to_byte(self) -> u8 {
        match self {
            Self::Off => 0,
            Self::Solid => 1,
            Self::Blink => 2,
            Self::Other(other) => other,
        }
    }
}

/// Set the status LED.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LedCommand {
    /// Pattern.
    pub pattern: LedPattern,
    /// Colour, red/green/blue 0..=255 (devices without [`Capabilities::LED_RGB`] treat any
    /// non-black colour as "on").
    pub rgb: [u8; 3],
    /// Blink period, milliseconds (ignored unless the pattern blinks).
    pub period_ms: u16,
}

/// Sound the buzzer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BuzzCommand {
    /// Tone frequency, Hz; 0 = the device's default tone.
    pub frequency_hz: u16,
    /// Duration, milliseconds.
    pub duration_ms: u16,
}

/// Why the device refused a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NackReason {
    /// The message type is not known to the firmware.
    UnknownMessage,
    /// The body was too short.
    BadLength,
    /// A field had a value the firmware does not accept.
    BadValue,
    /// The device lacks the hardware for it.
    Unsupported,
    /// The device is busy (for example the buzzer is already sounding).
    Busy,
    /// A value from a later minor version.
    Other(u8),
}

impl NackReason {
    fn from_byte(byte: u8) -> Self {
        match byte {
            1 => Self::UnknownMessage,
            2 => Self::BadLength,
            3 => Self::BadValue,
            4 => Self::Unsupported,
            5 => Self::Busy,
            other => Self::Other(other),
        }
    }

    fn to_byte(self) -> u8 {
        match self {
            Self::UnknownMessage => 1,
            Self::BadLength => 2,
            Self::BadValue => 3,
            Self::Unsupported => 4,
            Self::Busy => 5,
            Self::Other(other) => other,
        }
    }
}

/// A device fault code; values not listed are reserved or device-specific.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FaultCode(pub u16);

impl FaultCode {
    /// The device restarted from its watchdog.
    pub const WATCHDOG_RESET: Self = Self(1);
    /// The device restarted from a brown-out.
    pub const BROWN_OUT: Self = Self(2);
    /// A pedal input has been in one state far longer than plausible (detail: pedal index).
    pub const SWITCH_STUCK: Self = Self(3);
    /// The device's event queue overflowed (detail: events lost).
    pub const EVENT_OVERFLOW: Self = Self(4);
    /// The device received frames it could not decode (detail: count since the last report).
    pub const RX_FRAME_ERRORS: Self = Self(5);
}

/// Host → device messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum HostMessage {
    /// Start of a session; the device answers with [`DeviceMessage::Hello`].
    Hello {
        /// Protocol minor version the host implements.
        protocol_minor: u8,
    },
    /// Set the status LED.
    SetLed {
        /// Command sequence number, echoed in the ack.
        command_seq: u16,
        /// What to show.
        led: LedCommand,
    },
    /// Sound the buzzer.
    Buzz {
        /// Command sequence number, echoed in the ack.
        command_seq: u16,
        /// What to sound.
        buzz: BuzzCommand,
    },
}

/// Device → host messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DeviceMessage {
    /// Identity, versions and capabilities.
    Hello(DeviceHello),
    /// Periodic liveness.
    Heartbeat {
        /// Device time, microseconds since boot.
        device_time_us: u64,
        /// The sequence number the next pedal edge will carry.
        next_event_seq: u16,
    },
    /// A pedal edge.
    PedalEdge {
        /// Event sequence number, +1 (wrapping) per edge since boot, starting at 0.
        event_seq: u16,
        /// Device time of the (debounced) edge, microseconds since boot.
        device_time_us: u64,
        /// Pedal index.
        pedal: u8,
        /// `true` = pressed, `false` = released.
        pressed: bool,
    },
    /// A command was carried out.
    Ack {
        /// The command's sequence number.
        command_seq: u16,
    },
    /// A command was refused.
    Nack {
        /// The command's sequence number.
        command_seq: u16,
        /// Why.
        reason: NackReason,
    },
    /// A device fault.
    Fault {
        /// What went wrong.
        code: FaultCode,
        /// Code-specific detail.
        detail: u32,
        /// Device time of the fault, microseconds since boot.
        device_time_us: u64,
    },
}

/// A little writer over a fixed body buffer; all writes fit by construction of the layouts.
struct BodyWriter {
    bytes: [u8; MAX_BODY_LEN],
    len: usize,
}

impl BodyWriter {
    fn new() -> Self {
        Self {
            bytes: [0; MAX_BODY_LEN],
            len: 0,
        }
    }

    fn put(&mut self, bytes: &[u8]) -> &mut Self {
        // Every layout in this module is at most 16 bytes, far below MAX_BODY_LEN, so this
        // slice is always in range.
        self.bytes[self.len..self.len + bytes.len()].copy_from_slice(bytes);
        self.len += bytes.len();
        self
    }

    fn u8(&mut self, value: u8) -> &mut Self {
        self.put(&[value])
    }

    fn u16(&mut self, value: u16) -> &mut Self {
        self.put(&value.to_le_bytes())
    }

    fn u32(&mut self, value: u32) -> &mut Self {
        self.put(&value.to_le_bytes())
    }

    fn u64(&mut self, value: u64) -> &mut Self {
        self.put(&value.to_le_bytes())
    }

    fn frame(&self, msg_type: u8) -> EncodedFrame {
        match encode_raw_frame(PROTOCOL_VERSION, msg_type, &self.bytes[..self.len]) {
            Ok(frame) => frame,
            // The body buffer is MAX_BODY_LEN long, so encode_raw_frame cannot refuse it.
            Err(_) => unreachable!("body buffer is bounded by MAX_BODY_LEN"),
        }
    }
}

/// A reader over a body whose length was checked against the layout first.
struct BodyReader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> BodyReader<'a> {
    /// Checks that `frame.body` holds at least `required` bytes.
    fn new(frame: &Frame<'a>, required: usize) -> Result<Self, MessageError> {
        if frame.body.len() < required {
            return Err(MessageError::BodyTooShort {
                msg_type: frame.msg_type,
                len: frame.body.len(),
                required,
            });
        }
        Ok(Self {
            bytes: frame.body,
            at: 0,
        })
    }

    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        // Callers read no more than the `required` length checked in `new`; a short read would
        // be a layout bug, which yields zeros rather than a panic.
        if let Some(src) = self.bytes.get(self.at..self.at + N) {
            out.copy_from_slice(src);
        }
        self.at += N;
        out
    }

    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }

    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }

    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }

    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
}

/// Body lengths of the version 1.0 layouts, bytes.
pub mod body_len {
    /// [`super::HostMessage::Hello`].
    pub const HOST_HELLO: usize = 1;
    /// [`super::HostMessage::SetLed`].
    pub const SET_LED: usize = 8;
    /// [`super::HostMessage::Buzz`].
    pub const BUZZ: usize = 6;
    /// [`super::DeviceMessage::Hello`].
    pub const DEVICE_HELLO: usize = 13;
    /// [`super::DeviceMessage::Heartbeat`].
    pub const HEARTBEAT: usize = 10;
    /// [`super::DeviceMessage::PedalEdge`].
    pub const PEDAL_EDGE: usize = 12;
    /// [`super::DeviceMessage::Ack`].
    pub const ACK: usize = 2;
    /// [`super::DeviceMessage::Nack`].
    pub const NACK: usize = 3;
    /// [`super::DeviceMessage::Fault`].
    pub const FAULT: usize = 14;
}

impl HostMessage {
    /// The message type byte.
    pub fn msg_type(&self) -> u8 {
        match self {
            Self::Hello { .. } => msg_type::HOST_HELLO,
            Self::SetLed { .. } => msg_type::SET_LED,
            Self::Buzz { .. } => msg_type::BUZZ,
        }
    }

    /// Encodes the message as one frame, delimiters included.
    pub fn encode(&self) -> EncodedFrame {
        let mut body = BodyWriter::new();
        match *self {
            Self::Hello { protocol_minor } => {
                body.u8(protocol_minor);
            }
            Self::SetLed { command_seq, led } => {
                body.u16(command_seq)
                    .u8(led.pattern.to_byte())
                    .put(&led.rgb)
                    .u16(led.period_ms);
            }
            Self::Buzz { command_seq, buzz } => {
                body.u16(command_seq)
                    .u16(buzz.frequency_hz)
                    .u16(buzz.duration_ms);
            }
        }
        body.frame(self.msg_type())
    }

    /// Decodes a checked frame sent by the host.
    pub fn decode(frame: &Frame<'_>) -> Result<Self, MessageError> {
        match frame.msg_type {
            msg_type::HOST_HELLO => {
                let mut r = BodyReader::new(frame, body_len::HOST_HELLO)?;
                Ok(Self::Hello {
                    protocol_minor: r.u8(),
                })
            }
            msg_type::SET_LED => {
                let mut r = BodyReader::new(frame, body_len::SET_LED)?;
                let command_seq = r.u16();
                let pattern = LedPattern::from_byte(r.u8());
                let rgb = r.take::<3>();
                let period_ms = r.u16();
                Ok(Self::SetLed {
                    command_seq,
                    led: LedCommand {
                        pattern,
                        rgb,
                        period_ms,
                    },
                })
            }
            msg_type::BUZZ => {
                let mut r = BodyReader::new(frame, body_len::BUZZ)?;
                let command_seq = r.u16();
                let frequency_hz = r.u16();
                let duration_ms = r.u16();
                Ok(Self::Buzz {
                    command_seq,
                    buzz: BuzzCommand {
                        frequency_hz,
                        duration_ms,
                    },
                })
            }
            other => Err(MessageError::UnknownType { msg_type: other }),
        }
    }
}

impl DeviceMessage {
    /// The message type byte.
    pub fn msg_type(&self) -> u8 {
        match self {
            Self::Hello(_) => msg_type::DEVICE_HELLO,
            Self::Heartbeat { .. } => msg_type::HEARTBEAT,
            Self::PedalEdge { .. } => msg_type::PEDAL_EDGE,
            Self::Ack { .. } => msg_type::ACK,
            Self::Nack { .. } => msg_type::NACK,
            Self::Fault { .. } => msg_type::FAULT,
        }
    }

    /// Encodes the message as one frame, delimiters included.
    pub fn encode(&self) -> EncodedFrame {
        let mut body = BodyWriter::new();
        match *self {
            Self::Hello(hello) => {
                body.u8(hello.protocol_minor)
                    .u8(hello.firmware.major)
                    .u8(hello.firmware.minor)
                    .u8(hello.firmware.patch)
                    .u16(hello.capabilities.0)
                    .u16(hello.heartbeat_period_ms)
                    .u32(hello.boot_id)
                    .u8(hello.pedal_count);
            }
            Self::Heartbeat {
                device_time_us,
                next_event_seq,
            } => {
                body.u64(device_time_us).u16(next_event_seq);
            }
            Self::PedalEdge {
                event_seq,
                device_time_us,
                pedal,
                pressed,
            } => {
                body.u16(event_seq)
                    .u64(device_time_us)
                    .u8(pedal)
                    .u8(u8::from(pressed));
            }
            Self::Ack { command_seq } => {
                body.u16(command_seq);
            }
            Self::Nack {
                command_seq,
                reason,
            } => {
                body.u16(command_seq).u8(reason.to_byte());
            }
            Self::Fault {
                code,
                detail,
                device_time_us,
            } => {
                body.u16(code.0).u32(detail).u64(device_time_us);
            }
        }
        body.frame(self.msg_type())
    }

    /// Decodes a checked frame sent by the device.
    pub fn decode(frame: &Frame<'_>) -> Result<Self, MessageError> {
        match frame.msg_type {
            msg_type::DEVICE_HELLO => {
                let mut r = BodyReader::new(frame, body_len::DEVICE_HELLO)?;
                let protocol_minor = r.u8();
                let firmware = FirmwareVersion {
                    major: r.u8(),
                    minor: r.u8(),
                    patch: r.u8(),
                };
                Ok(Self::Hello(DeviceHello {
                    protocol_minor,
                    firmware,
                    capabilities: Capabilities(r.u16()),
                    heartbeat_period_ms: r.u16(),
                    boot_id: r.u32(),
                    pedal_count: r.u8(),
                }))
            }
            msg_type::HEARTBEAT => {
                let mut r = BodyReader::new(frame, body_len::HEARTBEAT)?;
                Ok(Self::Heartbeat {
                    device_time_us: r.u64(),
                    next_event_seq: r.u16(),
                })
            }
            msg_type::PEDAL_EDGE => {
                let mut r = BodyReader::new(frame, body_len::PEDAL_EDGE)?;
                Ok(Self::PedalEdge {
                    event_seq: r.u16(),
                    device_time_us: r.u64(),
                    pedal: r.u8(),
                    // Any non-zero state byte means pressed.
                    pressed: r.u8() != 0,
                })
            }
            msg_type::ACK => {
                let mut r = BodyReader::new(frame, body_len::ACK)?;
                Ok(Self::Ack {
                    command_seq: r.u16(),
                })
            }
            msg_type::NACK => {
                let mut r = BodyReader::new(frame, body_len::NACK)?;
                Ok(Self::Nack {
                    command_seq: r.u16(),
                    reason: NackReason::from_byte(r.u8()),
                })
            }
            msg_type::FAULT => {
                let mut r = BodyReader::new(frame, body_len::FAULT)?;
                Ok(Self::Fault {
                    code: FaultCode(r.u16()),
                    detail: r.u32(),
                    device_time_us: r.u64(),
                })
            }
            other => Err(MessageError::UnknownType { msg_type: other }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FrameDecoder;

    fn decode_device(frame: &EncodedFrame) -> DeviceMessage {
        let mut decoder = FrameDecoder::new();
        let (_, outcome) = decoder.feed(frame.as_bytes());
        DeviceMessage::decode(&outcome.unwrap().unwrap()).unwrap()
    }

    #[test]
    fn extra_trailing_body_bytes_are_ignored() {
        let frame = encode_raw_frame(PROTOCOL_VERSION, msg_type::ACK, &[0x34, 0x12, 9, 9]).unwrap();
        assert_eq!(
            decode_device(&frame),
            DeviceMessage::Ack {
                command_seq: 0x1234
            }
        );
    }

    #[test]
    fn short_body_is_rejected() {
        let frame = encode_raw_frame(PROTOCOL_VERSION, msg_type::HEARTBEAT, &[1, 2, 3]).unwrap();
        let mut decoder = FrameDecoder::new();
        let (_, outcome) = decoder.feed(frame.as_bytes());
        assert_eq!(
            DeviceMessage::decode(&outcome.unwrap().unwrap()),
            Err(MessageError::BodyTooShort {
                msg_type: msg_type::HEARTBEAT,
                len: 3,
                required: 10
            })
        );
    }

    #[test]
    fn host_types_are_not_device_types() {
        let frame = HostMessage::Hello { protocol_minor: 0 }.encode();
        let mut decoder = FrameDecoder::new();
        let (_, outcome) = decoder.feed(frame.as_bytes());
        assert_eq!(
            DeviceMessage::decode(&outcome.unwrap().unwrap()),
            Err(MessageError::UnknownType {
                msg_type: msg_type::HOST_HELLO
            })
        );
    }
}
