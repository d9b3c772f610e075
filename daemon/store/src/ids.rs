//! Identifiers users browse by: subjects (people enrolled), sessions (one visit of a subject, a
//! group of captures) and captures. Capture ids sort by creation time and double as folder names:
//! `20261213T120102Z-k3m9qz` — the UTC second of creation, then 30 random bits in lower-case
//! Crockford base32.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::StoreError;
use crate::time::Timestamp;

/// Lower-case Crockford base32 alphabet (no i, l, o, u).
const CROCKFORD: &[u8; 32] = b"0123456789abcdefghjkmnpqrstvwxyz";
/// Characters of the random suffix of generated ids.
const SUFFIX_LEN: usize = 6;
/// Length of `YYYYMMDDTHHMMSSZ`.
const COMPACT_TIME_LEN: usize = 16;
/// Longest subject or session id accepted.
const MAX_LABEL_LEN: usize = 64;

/// Checks a subject or session label: 1–64 characters of `[A-Za-z0-9._-]`, starting with a letter
/// or digit (so it is never a dot-file, option-like or empty).
fn check_label(value: &str) -> Result<(), &'static str> {
    if value.is_empty() {
        return Err("empty");
    }
    if value.len() > MAX_LABEL_LEN {
        return Err("longer than 64 characters");
    }
    if !value.as_bytes()[0].is_ascii_alphanumeric() {
        return Err("must start with a letter or digit");
    }
    if !value
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
    {
        return Err("only A-Z, a-z, 0-9, '.', '_' and '-' are allowed");
    }
    Ok(())
}

/// Draws the random suffix of an id from the operating system's random source.
fn random_suffix() -> Result<u32, StoreError> {
    let mut bytes = [0u8; 4];
    getrandom::fill(&mut bytes).map_err(|e| StoreError::Random(e.to_string()))?;
    Ok(u32::from_le_bytes(bytes))
}

/// `<compact time>-<6 base32 chars of the low 30 bits of random>`.
fn time_sortable_id(at: Timestamp, random: u32) -> String {
    let mut s = at.to_compact();
    s.push('-');
    for i in (0..SUFFIX_LEN).rev() {
        let digit = (random >> (5 * i)) & 31;
        s.push(char::from(CROCKFORD[digit as usize]));
    }
    s
}

/// Checks the `YYYYMMDDTHHMMSSZ-xxxxxx` shape (digits, separators, base32 suffix).
fn check_time_sortable(value: &str) -> Result<(), &'static str> {
    let b = value.as_bytes();
    if b.len() != COMPACT_TIME_LEN + 1 + SUFFIX_LEN {
        return Err("expected YYYYMMDDTHHMMSSZ-xxxxxx");
    }
    let digits_ok = b[..8].iter().chain(&b[9..15]).all(u8::is_ascii_digit);
    if !digits_ok || b[8] != b'T' || b[15] != b'Z' || b[16] != b'-' {
        return Err("expected YYYYMMDDTHHMMSSZ-xxxxxx");
    }
    if !b[17..].iter().all(|c| CROCKFORD.contains(c)) {
        return Err("suffix must be lower-case Crockford base32");
    }
    Ok(())
}

macro_rules! string_id {
    ($(#[$doc:meta])* $name:ident, $check:path, $err:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            /// Validates `value` and wraps it.
            pub fn new(value: impl Into<String>) -> Result<Self, StoreError> {
                let value = value.into();
                match $check(&value) {
                    Ok(()) => Ok(Self(value)),
                    Err(reason) => Err(StoreError::$err { value, reason }),
                }
            }

            /// The id as a string.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl FromStr for $name {
            type Err = StoreError;
            fn from_str(s: &str) -> Result<Self, StoreError> {
                Self::new(s)
            }
        }

        impl TryFrom<String> for $name {
            type Error = StoreError;
            fn try_from(s: String) -> Result<Self, StoreError> {
                Self::new(s)
            }
        }

        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }
    };
}

string_id!(
    /// A person enrolled at the booth: 1–64 characters of `[A-Za-z0-9._-]`, starting with a letter
    /// or digit. Chosen by the operator or an upstream system; the store only validates it.
    SubjectId,
    check_label,
    InvalidSubjectId
);

string_id!(
    /// One visit of a subject, grouping its captures: same rules as [`SubjectId`].
    /// [`SessionId::generate`] makes a time-sortable one.
    SessionId,
    check_label,
    InvalidSessionId
);

string_id!(
    /// A capture, sortable by creation time: `YYYYMMDDTHHMMSSZ-xxxxxx`; also its folder name.
    CaptureId,
    check_time_sortable,
    InvalidCaptureId
);

impl SessionId {
    /// A new session id `YYYYMMDDTHHMMSSZ-xxxxxx` for a visit starting at `started`.
    pub fn generate(started: Timestamp) -> Result<Self, StoreError> {
        Ok(Self(time_sortable_id(started, random_suffix()?)))
    }
}

impl CaptureId {
    /// A new id for a capture created at `created`, with a random suffix from the OS.
    pub fn generate(created: Timestamp) -> Result<Self, StoreError> {
        Ok(Self::from_parts(created, random_suffix()?))
    }

    /// The id for `created` with the suffix taken from the low 30 bits of `random`
    /// (deterministic; for callers that bring their own randomness).
    pub fn from_parts(created: Timestamp, random: u32) -> Self {
        Self(time_sortable_id(created, random))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capture_ids_format_parse_and_sort() {
        let t1 = Timestamp::from_unix_ms(1_797_163_262_345).unwrap();
        let t2 = Timestamp::from_unix_ms(1_797_163_263_000).unwrap();
        let a = CaptureId::from_parts(t1, u32::MAX);
        assert_eq!(a.as_str(), "20261213T120102Z-zzzzzz");
        let b = CaptureId::from_parts(t2, 0);
        assert_eq!(b.as_str(), "20261213T120103Z-000000");
        assert!(a < b);
        assert_eq!(CaptureId::new(a.as_str()).unwrap(), a);
        let g = CaptureId::generate(t1).unwrap();
        assert!(g.as_str().starts_with("20261213T120102Z-"));
        assert_eq!(g.as_str().parse::<CaptureId>().unwrap(), g);
    }

    #[test]
    fn bad_capture_ids_are_rejected() {
        for bad in [
            "",
            "20261213T120102Z",
            "20261213T120102Z-ABCDEF",
            "20261213T120102Z-abcdei",
            "2026121xT120102Z-abcdef",
            "20261213T120102Z-abcdef/",
            "../20261213T1201Z-abcdef",
            ".tmp-20261213T120102Z-abcdef",
        ] {
            assert!(
                matches!(
                    CaptureId::new(bad),
                    Err(StoreError::InvalidCaptureId { .. })
                ),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn subject_ids_are_validated() {
        for good in ["anna", "S-0001", "a.b_c-d", "0", &"x".repeat(64)] {
            assert!(SubjectId::new(good).is_ok(), "{good:?}");
        }
        for bad in [
            "",
            ".hidden",
            "-rf",
            "../etc",
            "a/b",
            "a b",
            "a\0b",
            "é",
            "/abs",
            &"x".repeat(65),
        ] {
            assert!(
                matches!(
                    SubjectId::new(bad),
                    Err(StoreError::InvalidSubjectId { .. })
                ),
                "{bad:?}"
            );
            assert!(matches!(
                SessionId::new(bad),
                Err(StoreError::InvalidSessionId { .. })
            ));
        }
    }

    #[test]
    fn generated_session_ids_are_valid_labels() {
        let t = Timestamp::from_unix_ms(1_797_163_262_345).unwrap();
        let s = SessionId::generate(t).unwrap();
        assert!(SessionId::new(s.as_str()).is_ok());
        assert!(s.as_str().starts_with("20261213T120102Z-"));
    }

    #[test]
    fn ids_deserialize_with_validation() {
        let ok: SubjectId = serde_json::from_str("\"anna\"").unwrap();
        assert_eq!(ok.as_str(), "anna");
        assert!(serde_json::from_str::<SubjectId>("\"../x\"").is_err());
    }
}
