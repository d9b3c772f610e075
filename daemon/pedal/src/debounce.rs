//! Debouncing of a sampled two-state input (a bare foot-switch on a modem control line).
//!
//! Pure logic: the caller samples the line and passes the sample time. A new state is accepted
//! once the raw input has stayed in it for the debounce interval; the edge is dated at the first
//! sample that showed the new state, so the debounce delay does not shift event times.

use std::time::Duration;

/// A debounced edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DebouncedEdge {
    /// The new state (`true` = pressed).
    pub pressed: bool,
    /// Time of the first sample in the new state.
    pub since: Duration,
}

/// Stable-interval debouncer.
#[derive(Debug, Clone)]
pub struct Debouncer {
    interval: Duration,
    stable: bool,
    /// A differing state seen since the given time and not yet accepted.
    candidate: Option<(bool, Duration)>,
}

impl Debouncer {
    /// A debouncer that starts in `initial` and accepts a change after `interval` of stability.
    pub fn new(interval: Duration, initial: bool) -> Self {
        Self {
            interval,
            stable: initial,
            candidate: None,
        }
    }

    /// The accepted state.
    pub fn state(&self) -> bool {
        self.stable
    }

    /// Feeds a raw sample taken at `now`; returns an edge when the accepted state changes.
    pub fn update(&mut self, now: Duration, raw: bool) -> Option<DebouncedEdge> {
        if raw == self.stable {
            self.candidate = None;
            return None;
        }
        let since = match self.candidate {
            Some((state, since)) if state == raw => since,
            _ => {
                self.candidate = Some((raw, now));
                now
            }
        };
        if now.saturating_sub(since) >= self.interval {
            self.stable = raw;
            self.candidate = None;
            return Some(DebouncedEdge {
                pressed: raw,
                since,
            });
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn bounces_shorter_than_the_interval_are_ignored() {
        let mut d = Debouncer::new(ms(20), false);
        // Contact bounce: on/off every 2 ms for 10 ms, then stays on.
        let mut edges = Vec::new();
        for t in (0..10).step_by(2) {
            edges.extend(d.update(ms(t), t % 4 == 0));
        }
        for t in (10..60).step_by(2) {
            edges.extend(d.update(ms(t), true));
        }
        // The last bounce sample (8 ms) already shows the final state.
        assert_eq!(
            edges,
            [DebouncedEdge {
                pressed: true,
                since: ms(8)
            }]
        );
        assert!(d.state());
    }

    #[test]
    fn edge_is_dated_at_first_sample_of_the_new_state() {
        let mut d = Debouncer::new(ms(20), false);
        assert_eq!(d.update(ms(100), true), None);
        assert_eq!(d.update(ms(119), true), None);
        assert_eq!(
            d.update(ms(120), true),
            Some(DebouncedEdge {
                pressed: true,
                since: ms(100)
            })
        );
        assert_eq!(d.update(ms(130), false), None);
        assert_eq!(
            d.update(ms(150), false),
            Some(DebouncedEdge {
                pressed: false,
                since: ms(130)
            })
        );
    }
}
