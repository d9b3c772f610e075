//! Decoder throughput: a stream of pedal-edge and heartbeat frames (the device → host traffic
//! mix) with some line noise, fed in 4 KiB chunks as a serial reader would deliver it.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rig_protocol::{DeviceMessage, FrameDecoder};

fn stream() -> Vec<u8> {
    let mut out = Vec::new();
    let mut seq = 0u16;
    while out.len() < 1 << 20 {
        let message = if seq.is_multiple_of(4) {
            DeviceMessage::Heartbeat {
                device_time_us: u64::from(seq) * 1000,
                next_event_seq: seq,
            }
        } else {
            DeviceMessage::PedalEdge {
                event_seq: seq,
                device_time_us: u64::from(seq) * 977,
                pedal: 0,
                pressed: seq.is_multiple_of(2),
            }
        };
        out.extend_from_slice(message.encode().as_bytes());
        if seq.is_multiple_of(64) {
            out.extend_from_slice(&[0x13, 0x37, 0xfe, 0x00, 0x42]);
        }
        seq = seq.wrapping_add(1);
    }
    out
}

fn decode_throughput(c: &mut Criterion) {
    let bytes = stream();
    let mut group = c.benchmark_group("decoder");
    group.throughput(Throughput::Bytes(bytes.len() as u64));
    group.bench_function("frames_only", |b| {
        b.iter(|| {
            let mut decoder = FrameDecoder::new();
            let mut frames = 0usize;
            for chunk in bytes.chunks(4096) {
                decoder.feed_all(black_box(chunk), |outcome| {
                    frames += usize::from(outcome.is_ok())
                });
            }
            frames
        })
    });
    group.bench_function("frames_and_messages", |b| {
        b.iter(|| {
            let mut decoder = FrameDecoder::new();
            let mut edges = 0usize;
            for chunk in bytes.chunks(4096) {
                decoder.feed_all(black_box(chunk), |outcome| {
                    if let Ok(frame) = outcome
                        && let Ok(DeviceMessage::PedalEdge { .. }) = DeviceMessage::decode(&frame)
                    {
                        edges += 1;
                    }
                });
            }
            edges
        })
    });
    group.finish();
}

criterion_group!(benches, decode_throughput);
criterion_main!(benches);
