//! Robustness at volume: 10⁶ random or mutated inputs through the decoder and the link
//! supervisor. Checks: no panic; the decoder's buffered bytes stay bounded; every valid frame
//! embedded between runs of garbage is recovered. Prints throughput figures (informational).

// Test code: panicking on unexpected values is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use rig_protocol::link::Command;
use rig_protocol::{
    DeviceMessage, FrameDecoder, LedCommand, LedPattern, Link, LinkConfig, MAX_FRAME_LEN,
};

/// xorshift64*: deterministic, dependency-free input generator.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

fn random_message(rng: &mut Rng) -> DeviceMessage {
    match rng.below(4) {
        0 => DeviceMessage::Heartbeat {
            device_time_us: rng.next(),
            next_event_seq: rng.next() as u16,
        },
        1 => DeviceMessage::PedalEdge {
            event_seq: rng.next() as u16,
            device_time_us: rng.next(),
            pedal: rng.byte(),
            pressed: rng.below(2) == 1,
        },
        2 => DeviceMessage::Ack {
            command_seq: rng.next() as u16,
        },
        _ => DeviceMessage::Fault {
            code: rig_protocol::FaultCode(rng.next() as u16),
            detail: rng.next() as u32,
            device_time_us: rng.next(),
        },
    }
}

/// Appends garbage: random bytes, sometimes with zeros, sometimes a long zero-free run, sometimes
/// a corrupted frame.
fn push_garbage(rng: &mut Rng, out: &mut Vec<u8>) {
    match rng.below(4) {
        0 => (0..rng.below(64)).for_each(|_| out.push(rng.byte())),
        1 => (0..rng.below(200)).for_each(|_| out.push(rng.byte() | 1)),
        2 => {
            let frame = random_message(rng).encode();
            let mut bytes = frame.as_bytes().to_vec();
            // Mutate: flip a bit, drop a byte, or insert one.
            let at = rng.below(bytes.len() as u64) as usize;
            match rng.below(3) {
                0 => bytes[at] ^= 1 << rng.below(8),
                1 => {
                    bytes.remove(at);
                }
                _ => bytes.insert(at, rng.byte()),
            }
            out.extend_from_slice(&bytes);
        }
        _ => {}
    }
}

#[test]
fn one_million_inputs() {
    const INPUTS: usize = 1_000_000;
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut decoder = FrameDecoder::new();
    let mut recovered = 0usize;
    let mut embedded = 0usize;
    let mut bytes_total = 0usize;
    let mut stream = Vec::with_capacity(1024);
    let mut decode_time = Duration::ZERO;
    for input in 0..INPUTS {
        stream.clear();
        let mut wanted = Vec::new();
        if input % 2 == 0 {
            // Pure random input of random length.
            (0..rng.below(256)).for_each(|_| stream.push(rng.byte()));
        } else {
            // Mutated stream: garbage, a valid frame, garbage, a valid frame, garbage.
            for _ in 0..2 {
                push_garbage(&mut rng, &mut stream);
                let message = random_message(&mut rng);
                stream.extend_from_slice(message.encode().as_bytes());
                wanted.push(message);
            }
            push_garbage(&mut rng, &mut stream);
        }
        bytes_total += stream.len();
        embedded += wanted.len();

        let started = Instant::now();
        let mut rest = &stream[..];
        let mut next_wanted = 0;
        while !rest.is_empty() {
            let (consumed, outcome) = decoder.feed(rest);
            assert!(consumed > 0);
            if let Some(Ok(frame)) = outcome
                && let Ok(message) = DeviceMessage::decode(&frame)
                && wanted.get(next_wanted) == Some(&message)
            {
                next_wanted += 1;
            }
            rest = &rest[consumed..];
            assert!(decoder.buffered_len() <= MAX_FRAME_LEN);
        }
        decode_time += started.elapsed();
        assert_eq!(
            next_wanted,
            wanted.len(),
            "input {input}: frames lost in {stream:02x?}"
        );
        recovered += next_wanted;
    }
    assert_eq!(recovered, embedded);
    // The decoder's whole state is a fixed-size value: no heap, nothing grows with input.
    assert!(std::mem::size_of::<FrameDecoder>() <= 2 * MAX_FRAME_LEN);
    println!(
        "{INPUTS} inputs, {bytes_total} bytes, {embedded} embedded frames all recovered; \
         decode {:.1} MB/s; FrameDecoder {} bytes, Link {} bytes (fixed size, no heap)",
        bytes_total as f64 / decode_time.as_secs_f64() / 1e6,
        std::mem::size_of::<FrameDecoder>(),
        std::mem::size_of::<Link>()
    );
}

#[test]
fn link_supervisor_survives_random_input() {
    let mut rng = Rng(42);
    let mut link = Link::new(LinkConfig::default());
    let mut now = Duration::ZERO;
    link.connect(now);
    let mut buf = Vec::new();
    for round in 0..100_000u32 {
        buf.clear();
        if round % 3 == 0 {
            buf.extend_from_slice(
                DeviceMessage::Hello(rig_protocol::DeviceHello {
                    capabilities: rig_protocol::Capabilities(rng.next() as u16),
                    heartbeat_period_ms: rng.below(1000) as u16,
                    boot_id: rng.below(3) as u32,
                    ..Default::default()
                })
                .encode()
                .as_bytes(),
            );
        }
        push_garbage(&mut rng, &mut buf);
        buf.extend_from_slice(random_message(&mut rng).encode().as_bytes());
        now += Duration::from_micros(rng.below(50_000));
        let mut rest = &buf[..];
        while !rest.is_empty() {
            let used = link.receive(now, rest);
            rest = &rest[used..];
            while link.poll_event().is_some() {}
        }
        let led = LedCommand {
            pattern: LedPattern::Solid,
            rgb: [1, 2, 3],
            period_ms: 0,
        };
        let _ = link.send_command(now, Command::SetLed(led));
        while link.poll_transmit().is_some() {}
        link.tick(now);
        if matches!(link.state(), rig_protocol::LinkState::Down(_)) {
            link.disconnect(now);
            link.connect(now);
        }
    }
    assert!(link.stats().messages > 0 && link.stats().frame_errors > 0);
}
