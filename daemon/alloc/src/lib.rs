//! The process allocator of `rigd` and of the benches and tests that measure it: mimalloc, and
//! how long it keeps freed memory before giving it back to the kernel.
//!
//! Linking this crate installs the allocator (`use rig_alloc as _;` where nothing else of it
//! is called). Why mimalloc: a capture's decode allocates and frees ~150 MB of image planes on
//! a worker thread; glibc's per-thread arenas give a heap back to the kernel as soon as it is
//! empty, so every capture faulted its planes in again (≈ 1 µs per 4 KiB page, and on two
//! cores the faults contend for the process's memory map). Measured (docs/NOTES.md, session
//! 12; output bit-identical): seed bench two cores 113.4 → 89.4 ms wall, one thread 153.8 →
//! 140.4 ms; the booth's seed capture, trigger → stored without the exposure, 176 → 150 ms.
//! Built without transparent huge pages (`no_thp`): with them `rigd reconstruct` of the skull
//! scan peaked at 328 MB instead of ~280 MB.
//!
//! mimalloc still purges (decommits) memory that stayed free for its purge delay, 1 s by
//! default, and a decode faults the purged pages in again. [`keep_freed_memory_for`] lengthens
//! the delay; `rigd serve` keeps freed memory for [`CAPTURE_PURGE_DELAY`], so captures less
//! than that apart reuse the previous capture's pages (docs/NOTES.md, session 15).

use std::time::Duration;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The environment variable mimalloc reads its purge delay (ms) from. A value set there wins
/// over [`keep_freed_memory_for`].
pub const PURGE_DELAY_ENV: &str = "MIMALLOC_PURGE_DELAY";

/// How long `rigd serve` keeps freed memory for reuse: longer than the time between two
/// subjects' captures in an enrolment session, so the decode's planes stay mapped from one
/// capture to the next. mimalloc purges only when a thread that freed memory allocates again,
/// so a booth left idle may keep them until its next capture (not measured); what a finite
/// delay was measured to change against never purging is the peak (docs/NOTES.md, session 15).
pub const CAPTURE_PURGE_DELAY: Duration = Duration::from_secs(60);

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (`mimalloc.h`; the `libmimalloc-sys`
/// crate names the options around it but not this one). The enum's values are mimalloc's ABI:
/// retired options keep their numbers (`mi_option_reset_delay` is this one's old name), and
/// the unit test `the_purge_delay_option_is_the_one_mimalloc_documents` checks the number
/// against the documented default.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// What [`keep_freed_memory_for`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PurgeDelay {
    /// The delay was set (ms).
    Set(i64),
    /// [`PURGE_DELAY_ENV`] is set: mimalloc keeps the value given there (as written).
    FromEnvironment(String),
}

/// Makes mimalloc keep memory that became free for `delay` before it purges it (whole
/// milliseconds, at most `i32::MAX`: mimalloc keeps the delay in a C `long`), unless
/// [`PURGE_DELAY_ENV`] is set, whose value is kept. Purging is checked when a thread next
/// allocates, so an idle process may keep its freed memory longer.
pub fn keep_freed_memory_for(delay: Duration) -> PurgeDelay {
    if let Some(value) = std::env::var_os(PURGE_DELAY_ENV) {
        return PurgeDelay::FromEnvironment(value.to_string_lossy().into_owned());
    }
    let ms = delay.as_millis().min(i32::MAX as u128) as i64;
    // SAFETY: `mi_option_set` stores an integer in mimalloc's option table, which mimalloc
    // reads atomically; it takes no pointers and may be called at any time from any thread.
    // The clamp above keeps the value in a 32-bit `long` as well.
    #[allow(unsafe_code)]
    unsafe {
        libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, ms as _);
    }
    PurgeDelay::Set(ms)
}

/// mimalloc's current purge delay (ms; negative: never purge).
pub fn purge_delay_ms() -> i64 {
    // SAFETY: `mi_option_get` reads an integer from mimalloc's option table (initialising it
    // from the environment on first use); it takes no pointers.
    #[allow(unsafe_code)]
    let value = unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) };
    // A C `long`: `i64` here, 32 bits on other targets.
    #[allow(clippy::useless_conversion)]
    i64::from(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    // One test: the option is process-wide, so the steps must not interleave with another
    // test's.
    #[test]
    fn the_purge_delay_option_is_the_one_mimalloc_documents() {
        if std::env::var_os(PURGE_DELAY_ENV).is_some() {
            println!("skipped: {PURGE_DELAY_ENV} is set");
            return;
        }
        // mimalloc v3's documented default purge delay (`src/options.c`): 1000 ms. No other
        // option near it defaults to 1000, so this pins the option's number.
        assert_eq!(purge_delay_ms(), 1000);
        assert_eq!(
            keep_freed_memory_for(Duration::from_millis(2500)),
            PurgeDelay::Set(2500)
        );
        assert_eq!(purge_delay_ms(), 2500);
        // Beyond a 32-bit `long`: clamped, not wrapped to a negative "never purge".
        assert_eq!(
            keep_freed_memory_for(Duration::from_secs(u64::MAX)),
            PurgeDelay::Set(i64::from(i32::MAX))
        );
        assert_eq!(purge_delay_ms(), i64::from(i32::MAX));
        // Allocation still works after the change.
        let plane = vec![1.0f32; 1 << 20];
        assert_eq!(plane.iter().sum::<f32>(), (1 << 20) as f32);
    }
}
