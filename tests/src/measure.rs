//! Measuring helpers for tests and figure-printing runs: nearest-rank percentiles, process CPU
//! time and a child's peak resident memory from `/proc`, and the load average to print next to
//! wall-clock figures.

/// The `q` quantile (0..=1, nearest rank) of ascending `sorted`; NaN when empty.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The median (nearest rank, the upper middle for an even count) of `values` in any order;
/// NaN when empty.
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    percentile(&sorted, 0.5)
}

/// User + system CPU seconds of process `pid` so far (`/proc/PID/stat`, 100 ticks a second).
/// Panics when the process is gone or the file is not in the kernel's format: a measuring run
/// must not print a made-up figure.
pub fn process_cpu_seconds(pid: u32) -> f64 {
    cpu_seconds_from(&format!("/proc/{pid}/stat"))
}

/// User + system CPU seconds of this process so far (`/proc/self/stat`).
pub fn own_cpu_seconds() -> f64 {
    cpu_seconds_from("/proc/self/stat")
}

fn cpu_seconds_from(path: &str) -> f64 {
    let stat = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    // The command name is in parentheses and may hold spaces: count fields after the last ')'.
    let (_, after_name) = stat
        .rsplit_once(')')
        .unwrap_or_else(|| panic!("{path}: no ')' in {stat:?}"));
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the file, i.e. 11 and 12 after the name.
    let ticks = |i: usize| -> f64 {
        fields
            .get(i)
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{path}: field {} is not a tick count", i + 3))
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// Waits for `child` and returns its exit status with its peak resident set (`VmHWM`, bytes),
/// read from `/proc/PID/status` every 2 ms while it runs. `VmHWM` is the kernel's own
/// high-water mark, so a peak between two reads is not missed; only growth in the child's last
/// 2 ms (after the last read, before it exits) would be. Panics when the child never showed
/// a `VmHWM` (no /proc, or it exited before the first read): a memory test must not pass on
/// a figure it did not measure.
pub fn wait_with_peak_rss(mut child: std::process::Child) -> (std::process::ExitStatus, u64) {
    let mut peak: Option<u64> = None;
    loop {
        // A zombie's status has no VmHWM (its memory is gone): the last read stands.
        if let Some(kb) = status_kib(child.id(), "VmHWM") {
            peak = Some(peak.map_or(kb, |p| p.max(kb)));
        }
        match child.try_wait() {
            Ok(Some(status)) => {
                let kb = peak
                    .unwrap_or_else(|| panic!("/proc/{}/status: never showed a VmHWM", child.id()));
                return (status, kb * 1024);
            }
            Ok(None) => std::thread::sleep(std::time::Duration::from_millis(2)),
            Err(e) => panic!("waiting for the child: {e}"),
        }
    }
}

/// A memory field (`"VmRSS"`, `"VmHWM"`, …) of process `pid` from `/proc/PID/status`, KiB;
/// `None` when the process is gone or has no such field (a zombie has none).
pub fn status_kib(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    field_kib(&status, field)
}

/// The `FIELD:  N kB` line of a `/proc/PID/status` text, in KiB.
fn field_kib(status: &str, field: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().strip_suffix("kB"))
        .and_then(|v| v.trim().parse().ok())
}

/// The 1-, 5- and 15-minute load averages as `/proc/loadavg` has them (e.g. `0.52 1.10 0.98`).
pub fn load_average() -> String {
    let text =
        std::fs::read_to_string("/proc/loadavg").unwrap_or_else(|e| panic!("/proc/loadavg: {e}"));
    text.split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vm_hwm_is_read_from_a_status_text_and_missing_in_a_zombies() {
        let status = "Name:\trigd\nVmPeak:\t  400000 kB\nVmHWM:\t  283648 kB\nVmRSS:\t 1 kB\n";
        assert_eq!(field_kib(status, "VmHWM"), Some(283_648));
        assert_eq!(field_kib(status, "VmRSS"), Some(1));
        assert_eq!(field_kib(status, "VmHW"), None);
        assert_eq!(
            field_kib("Name:\trigd\nState:\tZ (zombie)\n", "VmHWM"),
            None
        );
    }

    #[test]
    fn a_childs_peak_rss_is_at_least_what_it_held() {
        // The shell holds the 32 MiB output of the command substitution in its variable.
        let child = std::process::Command::new("sh")
            .args([
                "-c",
                "x=$(head -c 33554432 /dev/zero | tr '\\0' a); sleep 0.05",
            ])
            .spawn()
            .expect("sh runs");
        let (status, peak) = wait_with_peak_rss(child);
        assert!(status.success());
        assert!(
            (32 << 20..1 << 30).contains(&peak),
            "peak {} MiB for a 32 MiB variable",
            peak >> 20
        );
    }

    #[test]
    fn percentile_is_nearest_rank() {
        assert!(percentile(&[], 0.5).is_nan());
        assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0, 5.0], 0.5), 3.0);
        assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0, 5.0], 1.0), 5.0);
        assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0], 0.0), 1.0);
    }

    #[test]
    fn median_sorts_and_takes_the_upper_middle() {
        assert_eq!(median(&[5.0, 1.0, 3.0]), 3.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 3.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn cpu_time_grows_with_work_and_load_average_has_three_numbers() {
        let before = own_cpu_seconds();
        let start = std::time::Instant::now();
        let mut x = 0u64;
        while start.elapsed() < std::time::Duration::from_millis(300) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let spent = own_cpu_seconds() - before;
        // 300 ms of busy wall time on this thread: at least a tick of CPU, at most the wall time
        // of all threads that could have run meanwhile.
        assert!((0.01..30.0).contains(&spent), "{spent} s");
        assert!(process_cpu_seconds(std::process::id()) >= before + 0.01);
        let load = load_average();
        assert_eq!(
            load.split(' ').filter(|v| v.parse::<f64>().is_ok()).count(),
            3,
            "{load}"
        );
    }
}
