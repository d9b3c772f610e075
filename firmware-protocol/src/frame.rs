//! Framing: `0x00 · COBS(version · type · body · CRC-16/IBM-3740 LE) · 0x00`, and the incremental
//! decoder that turns an arbitrary byte stream back into checked frames.
//!
//! The leading delimiter means a frame is recovered even when garbage without a `0x00` precedes
//! it; empty frames (two delimiters in a row) are ignored. The decoder keeps at most
//! [`MAX_ENCODED_LEN`] bytes: a longer run without a delimiter is reported once as
//! [`FrameError::Overflow`] and discarded up to the next `0x00`.

use crate::{MAX_BODY_LEN, MAX_ENCODED_LEN, MAX_FRAME_LEN, MAX_PAYLOAD_LEN, PROTOCOL_VERSION};
use crc::{CRC_16_IBM_3740, Crc, Table};

/// CRC-16/IBM-3740 (poly 0x1021, init 0xFFFF, no reflection, xorout 0; check value 0x29B1 for
/// "123456789"), slice-by-16 tables for throughput.
const CRC16: Crc<u16, Table<16>> = Crc::<u16, Table<16>>::new(&CRC_16_IBM_3740);

/// CRC-16/IBM-3740 of `bytes`, as used for the frame check sequence.
pub fn crc16(bytes: &[u8]) -> u16 {
    CRC16.checksum(bytes)
}

/// A checked frame, borrowed from the decoder's buffer until the next call into it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    /// The protocol major version (always [`PROTOCOL_VERSION`] for frames the decoder returns).
    pub version: u8,
    /// The message type byte.
    pub msg_type: u8,
    /// The message body (between the type byte and the CRC).
    pub body: &'a [u8],
}

/// Why bytes between two delimiters did not make a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More than [`MAX_ENCODED_LEN`] bytes without a delimiter; discarded up to the next `0x00`.
    Overflow,
    /// The bytes were not valid COBS.
    Cobs,
    /// The decoded payload is shorter than version + type + CRC (4 bytes).
    TooShort {
        /// Decoded payload length in bytes.
        len: usize,
    },
    /// The CRC did not match.
    Crc {
        /// CRC carried in the frame.
        received: u16,
        /// CRC computed over the payload.
        computed: u16,
    },
    /// The CRC matched but the frame is of a protocol major version this decoder does not speak.
    UnsupportedVersion {
        /// The version byte of the frame.
        version: u8,
        /// Its message type byte (meaningful only within that version).
        msg_type: u8,
    },
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Overflow => write!(f, "more than {MAX_ENCODED_LEN} bytes without a delimiter"),
            Self::Cobs => write!(f, "invalid COBS encoding"),
            Self::TooShort { len } => write!(f, "payload of {len} bytes is too short"),
            Self::Crc { received, computed } => {
                write!(
                    f,
                    "CRC mismatch: frame {received:#06x}, computed {computed:#06x}"
                )
            }
            Self::UnsupportedVersion { version, .. } => {
                write!(f, "protocol version {version}, expected {PROTOCOL_VERSION}")
            }
        }
    }
}

impl core::error::Error for FrameError {}

/// Why a frame could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// The body is longer than [`MAX_BODY_LEN`].
    BodyTooLong {
        /// Body length in bytes.
        len: usize,
    },
}

impl core::fmt::Display for EncodeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::BodyTooLong { len } => {
                write!(
                    f,
                    "body of {len} bytes exceeds the maximum of {MAX_BODY_LEN}"
                )
            }
        }
    }
}

impl core::error::Error for EncodeError {}

/// One frame ready for the wire, delimiters included.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct EncodedFrame {
    bytes: [u8; MAX_FRAME_LEN],
    len: usize,
}

impl EncodedFrame {
    /// The bytes to write.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

impl core::fmt::Debug for EncodedFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "EncodedFrame(")?;
        for byte in self.as_bytes() {
            write!(f, "{byte:02x}")?;
        }
        write!(f, ")")
    }
}

/// Encodes a frame with an explicit version byte, message type and body.
///
/// Messages are normally encoded with [`crate::HostMessage::encode`] and
/// [`crate::DeviceMessage::encode`]; this entry point exists for tests and fault injection
/// (for example a frame of a foreign protocol version).
pub fn encode_raw_frame(
    version: u8,
    msg_type: u8,
    body: &[u8],
) -> Result<EncodedFrame, EncodeError> {
    if body.len() > MAX_BODY_LEN {
        return Err(EncodeError::BodyTooLong { len: body.len() });
    }
    let mut payload = [0u8; MAX_PAYLOAD_LEN];
    payload[0] = version;
    payload[1] = msg_type;
    payload[2..2 + body.len()].copy_from_slice(body);
    let crc_at = 2 + body.len();
    let crc = crc16(&payload[..crc_at]);
    payload[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
    let payload_len = crc_at + 2;

    let mut bytes = [0u8; MAX_FRAME_LEN];
    // bytes[0] stays 0x00: the leading delimiter.
    let encoded_len = cobs::encode(&payload[..payload_len], &mut bytes[1..1 + MAX_ENCODED_LEN]);
    // bytes[1 + encoded_len] is already 0x00: the trailing delimiter.
    Ok(EncodedFrame {
        bytes,
        len: encoded_len + 2,
    })
}

/// Incremental frame decoder: feed it byte chunks of any size, take checked frames out.
///
/// Holds at most [`MAX_ENCODED_LEN`] bytes; never allocates; never panics on any input.
#[derive(Clone)]
pub struct FrameDecoder {
    buf: [u8; MAX_ENCODED_LEN],
    len: usize,
    /// The bytes since the last delimiter did not fit: drop everything up to the next `0x00`.
    overflowed: bool,
    /// `buf` holds the frame returned by the previous call; clear it before accepting bytes.
    returned_frame: bool,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for FrameDecoder {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FrameDecoder")
            .field("buffered", &self.buffered_len())
            .field("overflowed", &self.overflowed)
            .finish()
    }
}

impl FrameDecoder {
    /// A decoder with an empty buffer.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_ENCODED_LEN],
            len: 0,
            overflowed: false,
            returned_frame: false,
        }
    }

    /// Bytes held since the last delimiter (a partial frame).
    pub fn buffered_len(&self) -> usize {
        if self.returned_frame { 0 } else { self.len }
    }

    /// Forgets any partial frame (for example after the port was reopened).
    pub fn reset(&mut self) {
        self.len = 0;
        self.overflowed = false;
        self.returned_frame = false;
    }

    /// Consumes bytes from `input` up to and including the first delimiter that ends a non-empty
    /// frame, and returns how many bytes were consumed and that frame's outcome.
    ///
    /// Returns `(input.len(), None)` when `input` ended inside a frame (or held only
    /// delimiters). Call it again with the rest of the input until it is empty.
    pub fn feed<'d>(&'d mut self, input: &[u8]) -> (usize, Option<Result<Frame<'d>, FrameError>>) {
        if self.returned_frame {
            self.len = 0;
            self.returned_frame = false;
        }
        let mut consumed = 0;
        loop {
            let rest = &input[consumed..];
            let Some(zero_at) = rest.iter().position(|&b| b == 0) else {
                self.append(rest);
                return (input.len(), None);
            };
            self.append(&rest[..zero_at]);
            consumed += zero_at + 1;
            if self.overflowed {
                self.overflowed = false;
                self.len = 0;
                return (consumed, Some(Err(FrameError::Overflow)));
            }
            if self.len == 0 {
                // Empty frame: a leading delimiter or repeated delimiters.
                continue;
            }
            self.returned_frame = true;
            return (consumed, Some(self.decode_buffered()));
        }
    }

    /// Feeds all of `input`, calling `on_frame` for every frame outcome in order.
    pub fn feed_all(
        &mut self,
        input: &[u8],
        mut on_frame: impl FnMut(Result<Frame<'_>, FrameError>),
    ) {
        let mut rest = input;
        while !rest.is_empty() {
            let (consumed, outcome) = self.feed(rest);
            if let Some(outcome) = outcome {
                on_frame(outcome);
            }
            rest = &rest[consumed..];
        }
    }

    fn append(&mut self, bytes: &[u8]) {
        if self.overflowed {
            return;
        }
        let end = self.len + bytes.len();
        if end > self.buf.len() {
            self.overflowed = true;
            self.len = 0;
            return;
        }
        self.buf[self.len..end].copy_from_slice(bytes);
        self.len = end;
    }

    fn decode_buffered(&mut self) -> Result<Frame<'_>, FrameError> {
        let encoded = &mut self.buf[..self.len];
        let payload_len = cobs::decode_in_place(encoded).map_err(|_| FrameError::Cobs)?;
        // decode_in_place never writes past the encoded bytes; guard anyway without panicking.
        let payload = encoded.get(..payload_len).ok_or(FrameError::Cobs)?;
        if payload.len() < 4 {
            return Err(FrameError::TooShort { len: payload.len() });
        }
        let (checked, crc_bytes) = payload.split_at(payload.len() - 2);
        let received = u16::from_le_bytes([crc_bytes[0], crc_bytes[1]]);
        let computed = crc16(checked);
        if received != computed {
            return Err(FrameError::Crc { received, computed });
        }
        let (version, msg_type) = (checked[0], checked[1]);
        if version != PROTOCOL_VERSION {
            return Err(FrameError::UnsupportedVersion { version, msg_type });
        }
        Ok(Frame {
            version,
            msg_type,
            body: &checked[2..],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_catalogue_check_value() {
        assert_eq!(crc16(b"123456789"), 0x29B1);
    }

    #[test]
    fn round_trip_in_one_chunk_and_byte_by_byte() {
        let frame = encode_raw_frame(PROTOCOL_VERSION, 0x42, &[0, 1, 2, 0, 0, 255]).unwrap();
        let mut decoder = FrameDecoder::new();
        let (consumed, outcome) = decoder.feed(frame.as_bytes());
        assert_eq!(consumed, frame.as_bytes().len());
        let decoded = outcome.unwrap().unwrap();
        assert_eq!(decoded.msg_type, 0x42);
        assert_eq!(decoded.body, &[0, 1, 2, 0, 0, 255]);

        let mut seen = 0;
        for byte in frame.as_bytes() {
            decoder.feed_all(core::slice::from_ref(byte), |outcome| {
                assert_eq!(outcome.unwrap().body, &[0, 1, 2, 0, 0, 255]);
                seen += 1;
            });
        }
        assert_eq!(seen, 1);
    }

    #[test]
    fn overflow_is_reported_once_and_next_frame_recovers() {
        let mut decoder = FrameDecoder::new();
        let mut errors = 0;
        let mut frames = 0;
        let garbage = [0x55u8; 3 * MAX_ENCODED_LEN];
        let frame = encode_raw_frame(PROTOCOL_VERSION, 0x44, &[7, 0]).unwrap();
        for chunk in [&garbage[..], frame.as_bytes()] {
            decoder.feed_all(chunk, |outcome| match outcome {
                Ok(frame) => {
                    assert_eq!(frame.body, &[7, 0]);
                    frames += 1;
                }
                Err(error) => {
                    assert_eq!(error, FrameError::Overflow);
                    errors += 1;
                }
            });
        }
        assert_eq!((errors, frames), (1, 1));
    }

    #[test]
    fn corrupted_crc_and_foreign_version_are_rejected() {
        let frame = encode_raw_frame(PROTOCOL_VERSION, 0x42, &[1, 2, 3]).unwrap();
        let mut bytes = [0u8; MAX_FRAME_LEN];
        let len = frame.as_bytes().len();
        bytes[..len].copy_from_slice(frame.as_bytes());
        bytes[3] ^= 0x10;
        let mut decoder = FrameDecoder::new();
        let mut outcomes = 0;
        decoder.feed_all(&bytes[..len], |outcome| {
            assert!(matches!(
                outcome,
                Err(FrameError::Crc { .. }) | Err(FrameError::Cobs)
            ));
            outcomes += 1;
        });
        assert_eq!(outcomes, 1);

        let foreign = encode_raw_frame(2, 0x41, &[]).unwrap();
        let (_, outcome) = decoder.feed(foreign.as_bytes());
        assert_eq!(
            outcome,
            Some(Err(FrameError::UnsupportedVersion {
                version: 2,
                msg_type: 0x41
            }))
        );
    }

    #[test]
    fn body_too_long_is_an_error() {
        assert_eq!(
            encode_raw_frame(PROTOCOL_VERSION, 1, &[0; MAX_BODY_LEN + 1]),
            Err(EncodeError::BodyTooLong {
                len: MAX_BODY_LEN + 1
            })
        );
        assert!(encode_raw_frame(PROTOCOL_VERSION, 1, &[0xff; MAX_BODY_LEN]).is_ok());
    }
}
