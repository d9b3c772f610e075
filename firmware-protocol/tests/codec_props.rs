//! Property tests of the codec: every message round-trips, arbitrary bytes never panic and always
//! make progress, and a valid frame embedded in arbitrary garbage is always recovered.

// Test code: panicking on unexpected values is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use proptest::prelude::*;
use rig_protocol::message::{BuzzCommand, LedCommand, LedPattern};
use rig_protocol::{
    Capabilities, DeviceHello, DeviceMessage, FaultCode, FirmwareVersion, Frame, FrameDecoder,
    FrameError, HostMessage, MAX_FRAME_LEN, NackReason,
};

fn led_pattern() -> impl Strategy<Value = LedPattern> {
    prop_oneof![
        Just(LedPattern::Off),
        Just(LedPattern::Solid),
        Just(LedPattern::Blink),
        (3u8..=255).prop_map(LedPattern::Other),
    ]
}

fn nack_reason() -> impl Strategy<Value = NackReason> {
    prop_oneof![
        Just(NackReason::UnknownMessage),
        Just(NackReason::BadLength),
        Just(NackReason::BadValue),
        Just(NackReason::Unsupported),
        Just(NackReason::Busy),
        prop_oneof![Just(0u8), 6u8..=255].prop_map(NackReason::Other),
    ]
}

fn host_message() -> impl Strategy<Value = HostMessage> {
    prop_oneof![
        any::<u8>().prop_map(|protocol_minor| HostMessage::Hello { protocol_minor }),
        (any::<u16>(), led_pattern(), any::<[u8; 3]>(), any::<u16>()).prop_map(
            |(command_seq, pattern, rgb, period_ms)| HostMessage::SetLed {
                command_seq,
                led: LedCommand {
                    pattern,
                    rgb,
                    period_ms
                }
            }
        ),
        (any::<u16>(), any::<u16>(), any::<u16>()).prop_map(
            |(command_seq, frequency_hz, duration_ms)| HostMessage::Buzz {
                command_seq,
                buzz: BuzzCommand {
                    frequency_hz,
                    duration_ms
                }
            }
        ),
    ]
}

fn device_message() -> impl Strategy<Value = DeviceMessage> {
    prop_oneof![
        (
            any::<[u8; 4]>(),
            any::<u16>(),
            any::<u16>(),
            any::<u32>(),
            any::<u8>()
        )
            .prop_map(
                |(v, capabilities, heartbeat_period_ms, boot_id, pedal_count)| {
                    DeviceMessage::Hello(DeviceHello {
                        protocol_minor: v[0],
                        firmware: FirmwareVersion {
                            major: v[1],
                            minor: v[2],
                            patch: v[3],
                        },
                        capabilities: Capabilities(capabilities),
                        heartbeat_period_ms,
                        boot_id,
                        pedal_count,
                    })
                }
            ),
        (any::<u64>(), any::<u16>()).prop_map(|(device_time_us, next_event_seq)| {
            DeviceMessage::Heartbeat {
                device_time_us,
                next_event_seq,
            }
        }),
        (any::<u16>(), any::<u64>(), any::<u8>(), any::<bool>()).prop_map(
            |(event_seq, device_time_us, pedal, pressed)| DeviceMessage::PedalEdge {
                event_seq,
                device_time_us,
                pedal,
                pressed
            }
        ),
        any::<u16>().prop_map(|command_seq| DeviceMessage::Ack { command_seq }),
        (any::<u16>(), nack_reason()).prop_map(|(command_seq, reason)| DeviceMessage::Nack {
            command_seq,
            reason
        }),
        (any::<u16>(), any::<u32>(), any::<u64>()).prop_map(|(code, detail, device_time_us)| {
            DeviceMessage::Fault {
                code: FaultCode(code),
                detail,
                device_time_us,
            }
        }),
    ]
}

/// Feeds `bytes` in chunks of the given sizes (cycled), checking progress, and collects outcomes
/// as owned values.
fn decode_chunked(bytes: &[u8], chunk_sizes: &[usize]) -> Vec<Result<(u8, Vec<u8>), FrameError>> {
    let mut decoder = FrameDecoder::new();
    let mut out = Vec::new();
    let mut at = 0;
    let mut sizes = chunk_sizes.iter().cycle();
    while at < bytes.len() {
        let size = sizes.next().copied().unwrap_or(bytes.len()).max(1);
        let mut chunk = &bytes[at..(at + size).min(bytes.len())];
        at += chunk.len();
        while !chunk.is_empty() {
            let (consumed, outcome) = decoder.feed(chunk);
            assert!(consumed > 0 && consumed <= chunk.len(), "no progress");
            if let Some(outcome) = outcome {
                out.push(outcome.map(|f: Frame<'_>| (f.msg_type, f.body.to_vec())));
            }
            chunk = &chunk[consumed..];
        }
        assert!(decoder.buffered_len() <= MAX_FRAME_LEN);
    }
    out
}

fn first_frame_message(bytes: &[u8]) -> DeviceMessage {
    let mut decoder = FrameDecoder::new();
    let (_, outcome) = decoder.feed(bytes);
    DeviceMessage::decode(&outcome.unwrap().unwrap()).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn host_messages_round_trip(message in host_message()) {
        let frame = message.encode();
        prop_assert!(frame.as_bytes().len() <= MAX_FRAME_LEN);
        prop_assert_eq!(frame.as_bytes().iter().filter(|&&b| b == 0).count(), 2);
        let mut decoder = FrameDecoder::new();
        let (consumed, outcome) = decoder.feed(frame.as_bytes());
        prop_assert_eq!(consumed, frame.as_bytes().len());
        prop_assert_eq!(HostMessage::decode(&outcome.unwrap().unwrap()).unwrap(), message);
    }

    #[test]
    fn device_messages_round_trip(message in device_message()) {
        let frame = message.encode();
        prop_assert!(frame.as_bytes().len() <= MAX_FRAME_LEN);
        prop_assert_eq!(first_frame_message(frame.as_bytes()), message);
    }

    #[test]
    fn arbitrary_bytes_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..600),
        chunks in proptest::collection::vec(1usize..80, 1..8),
    ) {
        let outcomes = decode_chunked(&bytes, &chunks);
        // Each outcome ends at a delimiter, so there are at most as many as zero bytes.
        prop_assert!(outcomes.len() <= bytes.iter().filter(|&&b| b == 0).count());
    }

    #[test]
    fn frame_in_garbage_is_recovered(
        before in proptest::collection::vec(any::<u8>(), 0..300),
        message in device_message(),
        after in proptest::collection::vec(any::<u8>(), 0..300),
        chunks in proptest::collection::vec(1usize..80, 1..8),
    ) {
        let frame = message.encode();
        let mut stream = before.clone();
        stream.extend_from_slice(frame.as_bytes());
        stream.extend_from_slice(&after);
        let outcomes = decode_chunked(&stream, &chunks);
        let wanted = (message.msg_type(), {
            let mut d = FrameDecoder::new();
            let (_, o) = d.feed(frame.as_bytes());
            o.unwrap().unwrap().body.to_vec()
        });
        // The frame is the first outcome whose delimiter lies after the garbage before it.
        let garbage_outcomes = decode_chunked(&before, &chunks).len()
            + usize::from(before.last().is_some_and(|&b| b != 0));
        let recovered = outcomes.iter().position(|o| o.as_ref().ok() == Some(&wanted));
        prop_assert!(recovered.is_some(), "frame not recovered from {stream:02x?}");
        prop_assert!(recovered.unwrap_or(usize::MAX) <= garbage_outcomes, "resync took more than one frame");
    }
}
