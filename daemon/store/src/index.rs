//! The SQLite index that makes listing fast. It holds one row per capture folder, derived from
//! `capture.json`; it is disposable: missing, corrupt, foreign or of another schema version, it is
//! deleted and rebuilt from the folders, which stay the truth.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use rusqlite::types::Value;
use rusqlite::{Connection, OpenFlags, params};

use crate::error::StoreError;
use crate::ids::{CaptureId, SessionId, SubjectId};
use crate::manifest::CaptureRecord;
use crate::query::{CaptureFilter, CaptureSummary, PageCursor, SessionSummary, SubjectSummary};
use crate::time::Timestamp;

/// `PRAGMA user_version` of the index this code writes.
pub const INDEX_SCHEMA_VERSION: i64 = 1;
/// `PRAGMA application_id` marking the file as a rigd capture index ("rigd").
const APPLICATION_ID: i64 = 0x7269_6764;

const SCHEMA: &str = "
CREATE TABLE captures (
    id TEXT PRIMARY KEY NOT NULL,
    subject TEXT NOT NULL,
    session TEXT NOT NULL,
    created_ms INTEGER NOT NULL,
    file_count INTEGER NOT NULL,
    total_bytes INTEGER NOT NULL,
    metadata TEXT NOT NULL
) WITHOUT ROWID;
CREATE INDEX captures_by_time ON captures (created_ms, id);
CREATE INDEX captures_by_subject ON captures (subject, created_ms, id);
CREATE INDEX captures_by_session ON captures (session, created_ms, id);
";

/// What `open` found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IndexState {
    /// The existing index was usable.
    Reused,
    /// There was no index; a new one was created.
    Created,
    /// The index was unusable and was deleted and recreated.
    Rebuilt {
        /// Why it was unusable.
        reason: String,
    },
}

/// The index's connection.
pub(crate) struct Index {
    conn: Connection,
    /// Counts the changes made through this index (see [`Index::changes`]).
    changes: Arc<AtomicU64>,
}

fn index_files(path: &Path) -> [PathBuf; 3] {
    let with = |suffix: &str| {
        let mut s = path.as_os_str().to_owned();
        s.push(suffix);
        PathBuf::from(s)
    };
    [path.to_owned(), with("-wal"), with("-shm")]
}

impl Index {
    /// Opens the index at `path`, recreating it when it is missing or unusable.
    pub(crate) fn open(path: &Path) -> Result<(Self, IndexState), StoreError> {
        if !path.exists() {
            // A stray WAL without its database must not be replayed into a fresh one.
            remove_index_files(path)?;
            return Ok((Self::create(path)?, IndexState::Created));
        }
        match Self::open_existing(path) {
            Ok(index) => Ok((index, IndexState::Reused)),
            Err(reason) => {
                remove_index_files(path)?;
                Ok((Self::create(path)?, IndexState::Rebuilt { reason }))
            }
        }
    }

    fn configure(conn: &Connection) -> rusqlite::Result<()> {
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        // The folders are the truth: a lost index transaction is repaired by reconciliation, so
        // NORMAL (durable against process crashes, not power loss) is enough.
        conn.pragma_update(None, "synchronous", "NORMAL")?;
        Ok(())
    }

    fn open_existing(path: &Path) -> Result<Self, String> {
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = Connection::open_with_flags(path, flags).map_err(|e| e.to_string())?;
        let check = || -> rusqlite::Result<Result<(), String>> {
            let ok: String = conn.query_row("PRAGMA quick_check", [], |r| r.get(0))?;
            if ok != "ok" {
                return Ok(Err(format!("quick_check: {ok}")));
            }
            let app: i64 = conn.query_row("PRAGMA application_id", [], |r| r.get(0))?;
            if app != APPLICATION_ID {
                return Ok(Err(format!(
                    "application_id {app:#x} is not a capture index"
                )));
            }
            let version: i64 = conn.query_row("PRAGMA user_version", [], |r| r.get(0))?;
            if version != INDEX_SCHEMA_VERSION {
                return Ok(Err(format!(
                    "schema version {version}, expected {INDEX_SCHEMA_VERSION}"
                )));
            }
            Self::configure(&conn)?;
            Ok(Ok(()))
        };
        match check() {
            Ok(Ok(())) => Ok(Self::with(conn)),
            Ok(Err(reason)) => Err(reason),
            Err(e) => Err(e.to_string()),
        }
    }

    fn create(path: &Path) -> Result<Self, StoreError> {
        let conn = Connection::open(path)?;
        Self::configure(&conn)?;
        conn.execute_batch(&format!(
            "BEGIN; {SCHEMA} PRAGMA application_id = {APPLICATION_ID}; \
             PRAGMA user_version = {INDEX_SCHEMA_VERSION}; COMMIT;"
        ))?;
        Ok(Self::with(conn))
    }

    fn with(conn: Connection) -> Self {
        Self {
            conn,
            changes: Arc::new(AtomicU64::new(0)),
        }
    }

    /// A counter bumped after every change to the rows (upsert, apply, remove), readable
    /// without the index's lock: a reader that loads it before a query and finds it unchanged
    /// afterwards knows its result is still current.
    pub(crate) fn changes(&self) -> Arc<AtomicU64> {
        self.changes.clone()
    }

    fn changed(&self) {
        self.changes.fetch_add(1, Ordering::Release);
    }

    /// Inserts or replaces the row for `record`.
    pub(crate) fn upsert(&self, record: &CaptureRecord) -> rusqlite::Result<()> {
        let done = upsert_on(&self.conn, record);
        self.changed();
        done
    }

    /// Applies many changes in one transaction.
    pub(crate) fn apply(
        &mut self,
        upserts: &[CaptureRecord],
        removals: &[String],
    ) -> rusqlite::Result<()> {
        let tx = self.conn.transaction()?;
        for id in removals {
            tx.execute("DELETE FROM captures WHERE id = ?1", [id])?;
        }
        for record in upserts {
            upsert_on(&tx, record)?;
        }
        let done = tx.commit();
        self.changed();
        done
    }

    /// Removes the row of `id`.
    pub(crate) fn remove(&self, id: &CaptureId) -> rusqlite::Result<()> {
        let done = self
            .conn
            .execute("DELETE FROM captures WHERE id = ?1", [id.as_str()])
            .map(|_| ());
        self.changed();
        done
    }

    /// Every row.
    pub(crate) fn all_rows(&self) -> rusqlite::Result<Vec<IndexRow>> {
        let mut stmt = self
            .conn
            .prepare(&format!("SELECT {ROW_COLUMNS} FROM captures"))?;
        let rows = stmt.query_map([], IndexRow::from_row)?;
        rows.collect()
    }

    /// One page, newest first, strictly after `after` in that order.
    pub(crate) fn list(
        &self,
        filter: &CaptureFilter,
        after: Option<&PageCursor>,
        limit: u32,
    ) -> Result<Vec<CaptureSummary>, StoreError> {
        let (mut sql, mut args) = where_clause(filter);
        if let Some(c) = after {
            sql.push_str(" AND (created_ms, id) < (?, ?)");
            args.push(Value::Integer(c.created.unix_ms()));
            args.push(Value::Text(c.id.as_str().to_owned()));
        }
        let sql = format!(
            "SELECT {ROW_COLUMNS} FROM captures WHERE {sql} \
             ORDER BY created_ms DESC, id DESC LIMIT {limit}"
        );
        let mut stmt = self.conn.prepare_cached(&sql)?;
        let rows = stmt.query_map(rusqlite::params_from_iter(args), IndexRow::from_row)?;
        let mut out = Vec::new();
        for row in rows {
            out.push(row?.into_summary()?);
        }
        Ok(out)
    }

    /// Number of captures matching `filter`.
    pub(crate) fn count(&self, filter: &CaptureFilter) -> rusqlite::Result<u64> {
        let (sql, args) = where_clause(filter);
        let sql = format!("SELECT COUNT(*) FROM captures WHERE {sql}");
        self.conn
            .query_row(&sql, rusqlite::params_from_iter(args), |r| {
                r.get::<_, i64>(0)
            })
            .map(|n| n.unsigned_abs())
    }

    /// Subjects with their capture and session counts, by subject id.
    pub(crate) fn subjects(&self) -> Result<Vec<SubjectSummary>, StoreError> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT subject, COUNT(*), COUNT(DISTINCT session), MIN(created_ms), MAX(created_ms) \
             FROM captures GROUP BY subject ORDER BY subject",
        )?;
        let rows = stmt.query_map([], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
                r.get::<_, i64>(4)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (subject, captures, sessions, first, last) = row?;
            out.push(SubjectSummary {
                subject: SubjectId::new(subject)?,
                capture_count: captures.unsigned_abs(),
                session_count: sessions.unsigned_abs(),
                first_capture: Timestamp::from_unix_ms(first)?,
                last_capture: Timestamp::from_unix_ms(last)?,
            });
        }
        Ok(out)
    }

    /// Sessions of `subject`, newest first.
    pub(crate) fn sessions(&self, subject: &SubjectId) -> Result<Vec<SessionSummary>, StoreError> {
        let mut stmt = self.conn.prepare_cached(
            "SELECT session, COUNT(*), MIN(created_ms), MAX(created_ms) FROM captures \
             WHERE subject = ?1 GROUP BY session ORDER BY MIN(created_ms) DESC, session DESC",
        )?;
        let rows = stmt.query_map(params![subject.as_str()], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, i64>(2)?,
                r.get::<_, i64>(3)?,
            ))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (session, captures, first, last) = row?;
            out.push(SessionSummary {
                subject: subject.clone(),
                session: SessionId::new(session)?,
                capture_count: captures.unsigned_abs(),
                first_capture: Timestamp::from_unix_ms(first)?,
                last_capture: Timestamp::from_unix_ms(last)?,
            });
        }
        Ok(out)
    }
}

fn where_clause(filter: &CaptureFilter) -> (String, Vec<Value>) {
    let mut sql = String::from("1");
    let mut args = Vec::new();
    if let Some(s) = &filter.subject {
        sql.push_str(" AND subject = ?");
        args.push(Value::Text(s.as_str().to_owned()));
    }
    if let Some(s) = &filter.session {
        sql.push_str(" AND session = ?");
        args.push(Value::Text(s.as_str().to_owned()));
    }
    if let Some(t) = filter.created_from {
        sql.push_str(" AND created_ms >= ?");
        args.push(Value::Integer(t.unix_ms()));
    }
    if let Some(t) = filter.created_before {
        sql.push_str(" AND created_ms < ?");
        args.push(Value::Integer(t.unix_ms()));
    }
    (sql, args)
}

fn upsert_on(conn: &Connection, record: &CaptureRecord) -> rusqlite::Result<()> {
    let metadata = serde_json::Value::Object(record.metadata.clone()).to_string();
    conn.prepare_cached(
        "INSERT OR REPLACE INTO captures \
         (id, subject, session, created_ms, file_count, total_bytes, metadata) \
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
    )?
    .execute(params![
        record.id.as_str(),
        record.subject.as_str(),
        record.session.as_str(),
        record.created.unix_ms(),
        i64::try_from(record.files.len()).unwrap_or(i64::MAX),
        i64::try_from(record.total_bytes()).unwrap_or(i64::MAX),
        metadata,
    ])
    .map(|_| ())
}

/// A row as stored.
pub(crate) struct IndexRow {
    pub id: String,
    pub subject: String,
    pub session: String,
    pub created_ms: i64,
    pub file_count: i64,
    pub total_bytes: i64,
    pub metadata: String,
}

/// The columns of an [`IndexRow`], in the order [`IndexRow::from_row`] reads them.
const ROW_COLUMNS: &str = "id, subject, session, created_ms, file_count, total_bytes, metadata";

impl IndexRow {
    /// Reads a row selected with [`ROW_COLUMNS`].
    fn from_row(r: &rusqlite::Row<'_>) -> rusqlite::Result<Self> {
        Ok(Self {
            id: r.get(0)?,
            subject: r.get(1)?,
            session: r.get(2)?,
            created_ms: r.get(3)?,
            file_count: r.get(4)?,
            total_bytes: r.get(5)?,
            metadata: r.get(6)?,
        })
    }

    /// Whether the row says what `record` says.
    pub(crate) fn matches(&self, record: &CaptureRecord) -> bool {
        self.subject == record.subject.as_str()
            && self.session == record.session.as_str()
            && self.created_ms == record.created.unix_ms()
            && u64::try_from(self.file_count).ok() == Some(record.files.len() as u64)
            && u64::try_from(self.total_bytes).ok() == Some(record.total_bytes())
            && serde_json::from_str::<serde_json::Value>(&self.metadata).ok()
                == Some(serde_json::Value::Object(record.metadata.clone()))
    }

    fn into_summary(self) -> Result<CaptureSummary, StoreError> {
        let metadata = match serde_json::from_str(&self.metadata) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => serde_json::Map::new(),
        };
        Ok(CaptureSummary {
            id: CaptureId::new(self.id)?,
            subject: SubjectId::new(self.subject)?,
            session: SessionId::new(self.session)?,
            created: Timestamp::from_unix_ms(self.created_ms)?,
            file_count: self.file_count.unsigned_abs(),
            total_bytes: self.total_bytes.unsigned_abs(),
            metadata,
        })
    }
}

/// Deletes the index database and its WAL and shared-memory files.
pub(crate) fn remove_index_files(path: &Path) -> Result<(), StoreError> {
    for p in index_files(path) {
        match fs::remove_file(&p) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {}
            Err(e) => return Err(StoreError::io(&p, e)),
        }
    }
    Ok(())
}
