//! What listing asks and answers: filters (subject, session, date range), keyset pages (newest
//! first, with an opaque cursor that survives inserts and deletes between requests), and the
//! summaries of captures, subjects and sessions served from the index.

use std::fmt;
use std::str::FromStr;

use crate::error::StoreError;
use crate::ids::{CaptureId, SessionId, SubjectId};
use crate::time::Timestamp;

/// Largest page a caller may ask for.
pub const MAX_PAGE_LIMIT: u32 = 1000;

/// Which captures to list. All conditions must hold; `None` means any.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CaptureFilter {
    /// Only this subject.
    pub subject: Option<SubjectId>,
    /// Only this session.
    pub session: Option<SessionId>,
    /// Created at or after.
    pub created_from: Option<Timestamp>,
    /// Created strictly before.
    pub created_before: Option<Timestamp>,
}

/// Where a page ends: the last capture of the previous page in (created, id) order. Its string
/// form `<created unix ms>.<capture id>` is what an HTTP API hands to clients.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PageCursor {
    /// Creation time of the last capture of the previous page.
    pub created: Timestamp,
    /// Its id.
    pub id: CaptureId,
}

impl fmt::Display for PageCursor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}", self.created.unix_ms(), self.id)
    }
}

impl FromStr for PageCursor {
    type Err = StoreError;
    fn from_str(s: &str) -> Result<Self, StoreError> {
        let bad = || StoreError::InvalidCursor(s.to_owned());
        let (ms, id) = s.split_once('.').ok_or_else(bad)?;
        let ms: i64 = ms.parse().map_err(|_| bad())?;
        Ok(Self {
            created: Timestamp::from_unix_ms(ms).map_err(|_| bad())?,
            id: CaptureId::new(id).map_err(|_| bad())?,
        })
    }
}

/// One page request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PageRequest {
    /// Captures per page, `1..=1000`.
    pub limit: u32,
    /// Continue after this cursor (`None`: the newest).
    pub after: Option<PageCursor>,
}

impl PageRequest {
    /// The first page of `limit` captures.
    pub fn first(limit: u32) -> Self {
        Self { limit, after: None }
    }
}

/// One page of captures, newest first.
#[derive(Debug, Clone, PartialEq)]
pub struct Page {
    /// The captures.
    pub items: Vec<CaptureSummary>,
    /// Cursor for the next page; `None` when this was the last.
    pub next: Option<PageCursor>,
}

/// A capture as listed from the index.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSummary {
    /// The capture.
    pub id: CaptureId,
    /// Who.
    pub subject: SubjectId,
    /// Which visit.
    pub session: SessionId,
    /// When.
    pub created: Timestamp,
    /// Files besides `capture.json`.
    pub file_count: u64,
    /// Their total size.
    pub total_bytes: u64,
    /// The caller's metadata from `capture.json`.
    pub metadata: serde_json::Map<String, serde_json::Value>,
}

/// A subject and how much the store holds of it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SubjectSummary {
    /// The subject.
    pub subject: SubjectId,
    /// Its captures.
    pub capture_count: u64,
    /// Its sessions.
    pub session_count: u64,
    /// Oldest capture.
    pub first_capture: Timestamp,
    /// Newest capture.
    pub last_capture: Timestamp,
}

/// A session of a subject.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionSummary {
    /// The subject.
    pub subject: SubjectId,
    /// The session.
    pub session: SessionId,
    /// Its captures.
    pub capture_count: u64,
    /// First capture.
    pub first_capture: Timestamp,
    /// Last capture.
    pub last_capture: Timestamp,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cursor_round_trips_and_rejects_garbage() {
        let t = Timestamp::from_unix_ms(1_797_163_262_345).unwrap();
        let c = PageCursor {
            created: t,
            id: CaptureId::from_parts(t, 42),
        };
        assert_eq!(c.to_string().parse::<PageCursor>().unwrap(), c);
        for bad in ["", "x.y", "12", "-5.20261213T120102Z-000000", "1.../etc"] {
            assert!(matches!(
                bad.parse::<PageCursor>(),
                Err(StoreError::InvalidCursor(_))
            ));
        }
    }
}
