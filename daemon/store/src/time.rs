//! Timestamps as the store records them: milliseconds since the Unix epoch (UTC), always supplied
//! by the caller — the store never reads a clock. Formatting to RFC 3339 and to the compact form
//! used in capture ids is done here with the civil-calendar arithmetic, so no time crate is needed.

use std::fmt;
use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::StoreError;

/// Last millisecond of the year 9999, the largest instant with a four-digit year.
const MAX_UNIX_MS: i64 = 253_402_300_799_999;

/// An instant in UTC with millisecond resolution, between 1970-01-01 and 9999-12-31.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Timestamp {
    unix_ms: i64,
}

/// A broken-down UTC date and time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Civil {
    pub year: i64,
    pub month: u32,
    pub day: u32,
    pub hour: u32,
    pub minute: u32,
    pub second: u32,
    pub millis: u32,
}

impl Timestamp {
    /// A timestamp from milliseconds since 1970-01-01T00:00:00Z.
    pub fn from_unix_ms(unix_ms: i64) -> Result<Self, StoreError> {
        if (0..=MAX_UNIX_MS).contains(&unix_ms) {
            Ok(Self { unix_ms })
        } else {
            Err(StoreError::TimestampOutOfRange(unix_ms))
        }
    }

    /// A timestamp from a `SystemTime` the caller read from its clock (truncated to milliseconds).
    pub fn from_system_time(time: SystemTime) -> Result<Self, StoreError> {
        let since = time
            .duration_since(UNIX_EPOCH)
            .map_err(|_| StoreError::TimestampOutOfRange(-1))?;
        let ms = i64::try_from(since.as_millis()).unwrap_or(i64::MAX);
        Self::from_unix_ms(ms)
    }

    /// Milliseconds since the Unix epoch.
    pub fn unix_ms(self) -> i64 {
        self.unix_ms
    }

    /// The same instant as a `SystemTime`.
    pub fn to_system_time(self) -> SystemTime {
        // unix_ms is non-negative by construction.
        UNIX_EPOCH + std::time::Duration::from_millis(self.unix_ms.unsigned_abs())
    }

    pub(crate) fn civil(self) -> Civil {
        let days = self.unix_ms.div_euclid(86_400_000);
        let ms_of_day = self.unix_ms.rem_euclid(86_400_000);
        let (year, month, day) = civil_from_days(days);
        // ms_of_day < 86_400_000, so every component below fits in u32.
        let ms = ms_of_day as u32;
        Civil {
            year,
            month,
            day,
            hour: ms / 3_600_000,
            minute: ms / 60_000 % 60,
            second: ms / 1000 % 60,
            millis: ms % 1000,
        }
    }

    /// RFC 3339 in UTC with milliseconds, e.g. `2026-12-13T12:01:02.345Z`.
    pub fn to_rfc3339(self) -> String {
        let c = self.civil();
        format!(
            "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
            c.year, c.month, c.day, c.hour, c.minute, c.second, c.millis
        )
    }

    /// The compact basic-format form used as the prefix of ids, e.g. `20261213T120102Z` (seconds).
    pub fn to_compact(self) -> String {
        let c = self.civil();
        format!(
            "{:04}{:02}{:02}T{:02}{:02}{:02}Z",
            c.year, c.month, c.day, c.hour, c.minute, c.second
        )
    }
}

impl std::str::FromStr for Timestamp {
    type Err = StoreError;

    /// Parses a UTC date `YYYY-MM-DD` (its midnight) or an instant
    /// `YYYY-MM-DDTHH:MM:SS[.mmm]Z` (what [`Timestamp::to_rfc3339`] writes).
    fn from_str(s: &str) -> Result<Self, StoreError> {
        let bad = || StoreError::InvalidTimestamp(s.to_owned());
        let b = s.as_bytes();
        let number = |range: std::ops::Range<usize>| -> Result<i64, StoreError> {
            let part = b.get(range).ok_or_else(bad)?;
            if part.is_empty() || !part.iter().all(u8::is_ascii_digit) {
                return Err(bad());
            }
            Ok(part.iter().fold(0i64, |n, d| n * 10 + i64::from(d - b'0')))
        };
        if b.len() < 10 || b[4] != b'-' || b[7] != b'-' {
            return Err(bad());
        }
        let (year, month, day) = (number(0..4)?, number(5..7)?, number(8..10)?);
        if !(1..=12).contains(&month) || day < 1 || day > days_in_month(year, month) {
            return Err(bad());
        }
        let mut ms_of_day = 0;
        if b.len() > 10 {
            let time_ok = b.len() >= 20
                && b[10] == b'T'
                && b[13] == b':'
                && b[16] == b':'
                && b[b.len() - 1] == b'Z';
            if !time_ok {
                return Err(bad());
            }
            let (hour, minute, second) = (number(11..13)?, number(14..16)?, number(17..19)?);
            let millis = match b.len() {
                20 => 0,
                24 if b[19] == b'.' => number(20..23)?,
                _ => return Err(bad()),
            };
            if hour > 23 || minute > 59 || second > 59 {
                return Err(bad());
            }
            ms_of_day = ((hour * 60 + minute) * 60 + second) * 1000 + millis;
        }
        let days = days_from_civil(year, month, day);
        Self::from_unix_ms(days * 86_400_000 + ms_of_day).map_err(|_| bad())
    }
}

fn is_leap(year: i64) -> bool {
    (year % 4 == 0 && year % 100 != 0) || year % 400 == 0
}

fn days_in_month(year: i64, month: i64) -> i64 {
    match month {
        2 if is_leap(year) => 29,
        2 => 28,
        4 | 6 | 9 | 11 => 30,
        _ => 31,
    }
}

/// (year, month, day) to days since 1970-01-01 (Howard Hinnant's `days_from_civil`).
fn days_from_civil(year: i64, month: i64, day: i64) -> i64 {
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let yoe = y.rem_euclid(400);
    let mp = (month + 9) % 12;
    let doy = (153 * mp + 2) / 5 + day - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

impl fmt::Display for Timestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_rfc3339())
    }
}

/// Days since 1970-01-01 to (year, month, day) in the proleptic Gregorian calendar
/// (Howard Hinnant's `civil_from_days`).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    // day is in 1..=31 and month in 1..=12, so the casts cannot truncate.
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_formats() {
        let t = Timestamp::from_unix_ms(0).unwrap();
        assert_eq!(t.to_rfc3339(), "1970-01-01T00:00:00.000Z");
        assert_eq!(t.to_compact(), "19700101T000000Z");
    }

    #[test]
    fn known_instants_format() {
        // 2026-12-13T12:01:02.345Z
        let t = Timestamp::from_unix_ms(1_797_163_262_345).unwrap();
        assert_eq!(t.to_rfc3339(), "2026-12-13T12:01:02.345Z");
        assert_eq!(t.to_compact(), "20261213T120102Z");
        // leap day 2024-02-29T23:59:59.999Z
        let t = Timestamp::from_unix_ms(1_709_251_199_999).unwrap();
        assert_eq!(t.to_rfc3339(), "2024-02-29T23:59:59.999Z");
        // 2000-03-01T00:00:00Z (century leap year boundary)
        let t = Timestamp::from_unix_ms(951_868_800_000).unwrap();
        assert_eq!(t.to_rfc3339(), "2000-03-01T00:00:00.000Z");
        let t = Timestamp::from_unix_ms(MAX_UNIX_MS).unwrap();
        assert_eq!(t.to_rfc3339(), "9999-12-31T23:59:59.999Z");
    }

    #[test]
    fn out_of_range_is_rejected() {
        assert!(Timestamp::from_unix_ms(-1).is_err());
        assert!(Timestamp::from_unix_ms(MAX_UNIX_MS + 1).is_err());
        assert!(
            Timestamp::from_system_time(UNIX_EPOCH - std::time::Duration::from_secs(1)).is_err()
        );
    }

    #[test]
    fn dates_and_instants_parse() {
        let t: Timestamp = "2026-12-13T12:01:02.345Z".parse().unwrap();
        assert_eq!(t.unix_ms(), 1_797_163_262_345);
        let t: Timestamp = "2024-02-29T23:59:59Z".parse().unwrap();
        assert_eq!(t.unix_ms(), 1_709_251_199_000);
        let t: Timestamp = "2000-03-01".parse().unwrap();
        assert_eq!(t.unix_ms(), 951_868_800_000);
        for bad in [
            "",
            "2026-13-01",
            "2023-02-29",
            "2026-12-13T24:00:00Z",
            "2026-12-13T12:00:00",
            "2026-12-13T12:00:00.1Z",
            "2026-12-13 12:00:00Z",
            "+026-12-13",
            "1969-12-31",
        ] {
            assert!(
                matches!(
                    bad.parse::<Timestamp>(),
                    Err(StoreError::InvalidTimestamp(_))
                ),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn system_time_round_trips() {
        let t = Timestamp::from_unix_ms(1_797_163_262_345).unwrap();
        assert_eq!(Timestamp::from_system_time(t.to_system_time()).unwrap(), t);
    }
}
