//! Dropping stale frames: after a slide change, the buffers the driver already filled show the
//! previous slide. [`drain_ready`] dequeues (and gives back) every buffer that is ready *now*,
//! without waiting, so the next grab waits for a frame exposed after the change.
//!
//! The logic is written against [`ReadyQueue`], which the V4L2 stream implements and the tests
//! fake.

use std::io;
use std::time::Duration;

/// The metadata of one dequeued buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BufferMeta {
    /// The driver's sequence number.
    pub sequence: u32,
    /// The buffer timestamp (`CLOCK_MONOTONIC`).
    pub timestamp: Duration,
}

/// A capture queue seen from userspace: wait for a filled buffer, take it.
pub trait ReadyQueue {
    /// Whether a filled buffer is ready, waiting at most `timeout` (zero: do not wait).
    fn wait_ready(&mut self, timeout: Duration) -> io::Result<bool>;
    /// Gives back the buffer taken last (if any) and takes the next filled one. Called only
    /// after [`ReadyQueue::wait_ready`] returned `true`.
    fn take_next(&mut self) -> io::Result<BufferMeta>;
}

/// What a drain did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DrainReport {
    /// Buffers dropped.
    pub dropped: usize,
    /// The last dropped buffer, if any.
    pub last: Option<BufferMeta>,
    /// Whether the drain stopped at `max` with buffers still arriving (a driver producing
    /// frames faster than they can be dropped).
    pub hit_limit: bool,
}

/// Takes and drops every buffer that is ready without waiting, at most `max` of them (a bound,
/// so a fast stream cannot keep the drain going forever).
pub fn drain_ready<Q: ReadyQueue + ?Sized>(queue: &mut Q, max: usize) -> io::Result<DrainReport> {
    let mut report = DrainReport::default();
    while report.dropped < max {
        if !queue.wait_ready(Duration::ZERO)? {
            return Ok(report);
        }
        report.last = Some(queue.take_next()?);
        report.dropped += 1;
    }
    report.hit_limit = queue.wait_ready(Duration::ZERO)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A fake driver queue: `filled` buffers are ready; `arrive_on_take` new ones become ready
    /// each time one is taken (a camera streaming while we drain).
    struct FakeQueue {
        filled: VecDeque<BufferMeta>,
        next_sequence: u32,
        arrive_on_take: usize,
        taken: Vec<u32>,
        fail_take_at: Option<usize>,
    }

    impl FakeQueue {
        fn with_stale(n: u32) -> Self {
            let mut q = Self {
                filled: VecDeque::new(),
                next_sequence: 0,
                arrive_on_take: 0,
                taken: Vec::new(),
                fail_take_at: None,
            };
            for _ in 0..n {
                q.fill();
            }
            q
        }

        fn fill(&mut self) {
            self.filled.push_back(BufferMeta {
                sequence: self.next_sequence,
                timestamp: Duration::from_millis(u64::from(self.next_sequence) * 16),
            });
            self.next_sequence += 1;
        }
    }

    impl ReadyQueue for FakeQueue {
        fn wait_ready(&mut self, timeout: Duration) -> io::Result<bool> {
            assert_eq!(timeout, Duration::ZERO, "a drain must never wait");
            Ok(!self.filled.is_empty())
        }

        fn take_next(&mut self) -> io::Result<BufferMeta> {
            if self.fail_take_at == Some(self.taken.len()) {
                return Err(io::Error::from_raw_os_error(19)); // ENODEV
            }
            let b = self
                .filled
                .pop_front()
                .ok_or_else(|| io::Error::other("take_next with nothing ready"))?;
            self.taken.push(b.sequence);
            for _ in 0..self.arrive_on_take {
                self.fill();
            }
            Ok(b)
        }
    }

    #[test]
    fn drops_exactly_the_queued_frames() {
        let mut q = FakeQueue::with_stale(3);
        let r = drain_ready(&mut q, 16).unwrap();
        assert_eq!(r.dropped, 3);
        assert_eq!(r.last.map(|b| b.sequence), Some(2));
        assert!(!r.hit_limit);
        assert_eq!(q.taken, vec![0, 1, 2]);
        // A frame arriving after the drain is the next one a grab sees.
        q.fill();
        assert_eq!(q.take_next().unwrap().sequence, 3);
    }

    #[test]
    fn empty_queue_drops_nothing() {
        let mut q = FakeQueue::with_stale(0);
        assert_eq!(drain_ready(&mut q, 16).unwrap(), DrainReport::default());
        assert!(q.taken.is_empty());
    }

    #[test]
    fn endless_stream_stops_at_the_limit() {
        let mut q = FakeQueue::with_stale(1);
        q.arrive_on_take = 1;
        let r = drain_ready(&mut q, 5).unwrap();
        assert_eq!(r.dropped, 5);
        assert!(r.hit_limit);
        assert_eq!(q.taken, vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn errors_propagate() {
        let mut q = FakeQueue::with_stale(4);
        q.fail_take_at = Some(2);
        let e = drain_ready(&mut q, 16).unwrap_err();
        assert_eq!(e.raw_os_error(), Some(19));
        assert_eq!(q.taken, vec![0, 1]);
    }
}
