//! Golden byte vectors: every file in `golden/` is one frame as it appears on the wire, with the
//! message it must decode to. The files are the reference for other implementations (for example
//! C firmware); this test holds the Rust encoder and decoder to them, in both directions.
//!
//! Set `RIG_PROTOCOL_BLESS=1` to rewrite the files from the encoder after an intentional change
//! of the wire format (which requires a protocol version bump, see PROTOCOL.md).

// Test code: panicking on unexpected values is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use rig_protocol::message::{BuzzCommand, LedCommand, LedPattern};
use rig_protocol::{
    Capabilities, DeviceHello, DeviceMessage, FaultCode, FirmwareVersion, FrameDecoder,
    HostMessage, NackReason,
};

enum Golden {
    Host(HostMessage),
    Device(DeviceMessage),
}

fn vectors() -> Vec<(&'static str, &'static str, Golden)> {
    use Golden::{Device, Host};
    vec![
        (
            "host_hello",
            "HostHello { protocol_minor: 0 }",
            Host(HostMessage::Hello { protocol_minor: 0 }),
        ),
        (
            "set_led_blink_green",
            "SetLed { command_seq: 0x0102, pattern: Blink (2), rgb: (0, 255, 0), period_ms: 500 }",
            Host(HostMessage::SetLed {
                command_seq: 0x0102,
                led: LedCommand {
                    pattern: LedPattern::Blink,
                    rgb: [0, 255, 0],
                    period_ms: 500,
                },
            }),
        ),
        (
            "set_led_off",
            "SetLed { command_seq: 0, pattern: Off (0), rgb: (0, 0, 0), period_ms: 0 }",
            Host(HostMessage::SetLed {
                command_seq: 0,
                led: LedCommand {
                    pattern: LedPattern::Off,
                    rgb: [0, 0, 0],
                    period_ms: 0,
                },
            }),
        ),
        (
            "buzz",
            "Buzz { command_seq: 7, frequency_hz: 2000, duration_ms: 150 }",
            Host(HostMessage::Buzz {
                command_seq: 7,
                buzz: BuzzCommand {
                    frequency_hz: 2000,
                    duration_ms: 150,
                },
            }),
        ),
        (
            "device_hello",
            "DeviceHello { protocol_minor: 0, firmware: 1.4.2, capabilities: LED|LED_RGB|BUZZER (0x0007), \
             heartbeat_period_ms: 500, boot_id: 0x12345678, pedal_count: 1 }",
            Device(DeviceMessage::Hello(DeviceHello {
                protocol_minor: 0,
                firmware: FirmwareVersion {
                    major: 1,
                    minor: 4,
                    patch: 2,
                },
                capabilities: Capabilities::LED | Capabilities::LED_RGB | Capabilities::BUZZER,
                heartbeat_period_ms: 500,
                boot_id: 0x1234_5678,
                pedal_count: 1,
            })),
        ),
        (
            "heartbeat",
            "Heartbeat { device_time_us: 1_000_000, next_event_seq: 3 }",
            Device(DeviceMessage::Heartbeat {
                device_time_us: 1_000_000,
                next_event_seq: 3,
            }),
        ),
        (
            "pedal_pressed",
            "PedalEdge { event_seq: 3, device_time_us: 1_234_567, pedal: 0, pressed: true }",
            Device(DeviceMessage::PedalEdge {
                event_seq: 3,
                device_time_us: 1_234_567,
                pedal: 0,
                pressed: true,
            }),
        ),
        (
            "pedal_released",
            "PedalEdge { event_seq: 4, device_time_us: 1_334_567, pedal: 0, pressed: false }",
            Device(DeviceMessage::PedalEdge {
                event_seq: 4,
                device_time_us: 1_334_567,
                pedal: 0,
                pressed: false,
            }),
        ),
        (
            "ack",
            "Ack { command_seq: 0x0102 }",
            Device(DeviceMessage::Ack {
                command_seq: 0x0102,
            }),
        ),
        (
            "nack_busy",
            "Nack { command_seq: 7, reason: Busy (5) }",
            Device(DeviceMessage::Nack {
                command_seq: 7,
                reason: NackReason::Busy,
            }),
        ),
        (
            "fault_switch_stuck",
            "Fault { code: SWITCH_STUCK (3), detail: 0, device_time_us: 60_000_000 }",
            Device(DeviceMessage::Fault {
                code: FaultCode::SWITCH_STUCK,
                detail: 0,
                device_time_us: 60_000_000,
            }),
        ),
    ]
}

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

fn parse_hex(text: &str) -> Vec<u8> {
    text.lines()
        .filter(|line| !line.trim_start().starts_with('#'))
        .flat_map(|line| line.split_whitespace())
        .map(|pair| {
            u8::from_str_radix(pair, 16).unwrap_or_else(|_| panic!("bad hex byte {pair:?}"))
        })
        .collect()
}

fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The unencoded payload (version, type, body, CRC) of a wire frame, for the file's comment.
fn payload_of(wire: &[u8]) -> Vec<u8> {
    let inner = &wire[1..wire.len() - 1];
    let mut out = inner.to_vec();
    let len = cobs::decode_in_place(&mut out).unwrap();
    out.truncate(len);
    out
}

#[test]
fn golden_vectors_match_encoder_and_decoder() {
    let bless = std::env::var_os("RIG_PROTOCOL_BLESS").is_some();
    let mut checked = 0;
    for (name, description, message) in vectors() {
        let encoded = match &message {
            Golden::Host(m) => m.encode(),
            Golden::Device(m) => m.encode(),
        };
        let path = golden_dir().join(format!("{name}.hex"));
        if bless {
            let payload = payload_of(encoded.as_bytes());
            let text = format!(
                "# {description}\n# payload before COBS (version, type, body, CRC-16 LE): {}\n# on the wire:\n{}\n",
                hex(&payload),
                hex(encoded.as_bytes())
            );
            std::fs::write(&path, text).unwrap();
        }
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let wire = parse_hex(&text);
        assert_eq!(
            hex(encoded.as_bytes()),
            hex(&wire),
            "{name}: encoder differs from golden file"
        );

        let mut decoder = FrameDecoder::new();
        let (consumed, outcome) = decoder.feed(&wire);
        assert_eq!(consumed, wire.len(), "{name}: one frame per file");
        let frame = outcome.unwrap().unwrap();
        match &message {
            Golden::Host(m) => assert_eq!(&HostMessage::decode(&frame).unwrap(), m, "{name}"),
            Golden::Device(m) => assert_eq!(&DeviceMessage::decode(&frame).unwrap(), m, "{name}"),
        }
        checked += 1;
    }
    let files = std::fs::read_dir(golden_dir())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "hex")
        })
        .count();
    assert_eq!(
        files, checked,
        "every golden file has a vector in this test"
    );
}
