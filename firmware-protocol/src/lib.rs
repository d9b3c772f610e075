//! Foot-switch wire protocol shared by the pedal firmware and the rigd host: COBS + CRC-16 frames,
//! the messages in both directions, an incremental frame decoder, and a sans-IO link supervisor.
//!
//! The crate is `no_std`, allocates nothing, performs no I/O and reads no clock: the caller hands
//! in bytes and the current time and takes frames and events out. The byte-for-byte wire format
//! is specified in `PROTOCOL.md` next to this crate; `golden/` holds reference frames that any
//! implementation (for example C firmware) can be checked against.
//!
//! Layers, bottom up:
//! - [`frame`]: a frame is `0x00 · COBS(version · type · body · CRC-16) · 0x00`;
//!   [`frame::FrameDecoder`] accepts arbitrary byte chunks and resynchronises on the next `0x00`.
//! - [`message`]: [`message::HostMessage`] (host → device) and [`message::DeviceMessage`]
//!   (device → host) with their fixed little-endian layouts.
//! - [`link`]: [`link::Link`], the host-side supervisor: handshake, version check, heartbeat
//!   loss, duplicate and missed pedal events, command acknowledgements.
#![no_std]

pub mod frame;
pub mod link;
pub mod message;

pub use frame::{EncodedFrame, Frame, FrameDecoder, FrameError, encode_raw_frame};
pub use link::{DownReason, Link, LinkConfig, LinkEvent, LinkState, LinkStats, PedalEdgeEvent};
pub use message::{
    BuzzCommand, Capabilities, DeviceHello, DeviceMessage, FaultCode, FirmwareVersion, HostMessage,
    LedCommand, LedPattern, MessageError, NackReason,
};

/// The protocol major version, carried as the first byte of every frame payload.
///
/// Frames of another major version are never interpreted (see `PROTOCOL.md`, "Versioning").
pub const PROTOCOL_VERSION: u8 = 1;

/// The protocol minor version this crate implements, exchanged in the hellos.
///
/// A minor bump only adds message types, appends fields, or defines new capability bits.
pub const PROTOCOL_MINOR: u8 = 0;

/// Largest unencoded payload: version byte + type byte + body + 2 CRC bytes.
pub const MAX_PAYLOAD_LEN: usize = 64;

/// Largest message body (the payload less version, type and CRC).
pub const MAX_BODY_LEN: usize = MAX_PAYLOAD_LEN - 4;

/// Largest COBS-encoded payload, without delimiters.
pub const MAX_ENCODED_LEN: usize = cobs::max_encoding_length(MAX_PAYLOAD_LEN);

/// Largest frame on the wire: leading `0x00`, encoded payload, trailing `0x00`.
pub const MAX_FRAME_LEN: usize = MAX_ENCODED_LEN + 2;
