//! Fuzz target: arbitrary bytes, split into chunks by the first input byte, through the frame
//! decoder, the message decoders and the link supervisor. Checks progress and bounded state;
//! any panic is a bug.
#![no_main]

use core::time::Duration;

use libfuzzer_sys::fuzz_target;
use rig_protocol::{DeviceMessage, FrameDecoder, HostMessage, Link, LinkConfig, MAX_FRAME_LEN};

fuzz_target!(|data: &[u8]| {
    let Some((&chunk_seed, stream)) = data.split_first() else {
        return;
    };
    let chunk_len = usize::from(chunk_seed % 64) + 1;

    let mut decoder = FrameDecoder::new();
    for chunk in stream.chunks(chunk_len) {
        let mut rest = chunk;
        while !rest.is_empty() {
            let (consumed, outcome) = decoder.feed(rest);
            assert!(consumed > 0 && consumed <= rest.len());
            if let Some(Ok(frame)) = outcome {
                // Whatever decodes must re-encode to a frame that decodes to the same message.
                if let Ok(message) = DeviceMessage::decode(&frame) {
                    let again = message.encode();
                    let mut check = FrameDecoder::new();
                    let (_, round) = check.feed(again.as_bytes());
                    let round = round
                        .and_then(Result::ok)
                        .map(|f| DeviceMessage::decode(&f));
                    assert_eq!(round, Some(Ok(message)));
                }
                let _ = HostMessage::decode(&frame);
            }
            rest = &rest[consumed..];
            assert!(decoder.buffered_len() <= MAX_FRAME_LEN);
        }
    }

    let mut link = Link::new(LinkConfig::default());
    link.connect(Duration::ZERO);
    let mut now = Duration::ZERO;
    for chunk in stream.chunks(chunk_len) {
        now += Duration::from_millis(u64::from(chunk[0]));
        let mut rest = chunk;
        while !rest.is_empty() {
            let used = link.receive(now, rest);
            rest = &rest[used..];
            while link.poll_event().is_some() {}
        }
        while link.poll_transmit().is_some() {}
        link.tick(now);
    }
});
