//! Time as the capture loop sees it: a monotonic [`MonoTime`] (passed into the pure state
//! machine, never read by it) and wall time for capture records.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// A point on a monotonic clock: the time since that clock's origin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct MonoTime(pub Duration);

impl MonoTime {
    /// `ms` milliseconds after the origin (tests and simulated time).
    pub fn from_millis(ms: u64) -> Self {
        Self(Duration::from_millis(ms))
    }

    /// The time elapsed from `earlier` to `self` (zero when `earlier` is later).
    pub fn since(self, earlier: MonoTime) -> Duration {
        self.0.saturating_sub(earlier.0)
    }

    /// `self + d`.
    pub fn plus(self, d: Duration) -> Self {
        Self(self.0.saturating_add(d))
    }
}

/// A source of time.
pub trait Clock: Send + Sync {
    /// Monotonic now.
    fn now(&self) -> MonoTime;
    /// Wall-clock now, milliseconds since the Unix epoch.
    fn wall_unix_ms(&self) -> i64;
}

/// The system's clocks: [`Instant`] (origin at construction) and [`SystemTime`].
#[derive(Debug, Clone, Copy)]
pub struct SystemClock {
    origin: Instant,
}

impl SystemClock {
    /// A clock whose monotonic origin is now.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl Default for SystemClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for SystemClock {
    fn now(&self) -> MonoTime {
        MonoTime(self.origin.elapsed())
    }

    fn wall_unix_ms(&self) -> i64 {
        match SystemTime::now().duration_since(UNIX_EPOCH) {
            Ok(d) => i64::try_from(d.as_millis()).unwrap_or(i64::MAX),
            // A clock set before 1970: report the epoch rather than fail a capture.
            Err(_) => 0,
        }
    }
}
