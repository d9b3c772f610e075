//! Authentication: operator accounts (argon2id password hashes in the data folder's
//! `users.json`), login sessions held in memory behind an HttpOnly, SameSite=Strict cookie, and
//! the two roles (`operator` captures and reviews; `admin` also deletes and calibrates).
//!
//! Authentication is *enforced* while the data folder has at least one account, and always on
//! a non-loopback listener (fail closed: removing the last account never opens it); then every
//! request but `/healthz`, the login and the static UI shell needs a live session (401 without
//! one, 403 when its role may not). Without accounts the API is open, and the server refuses to
//! listen anywhere but loopback. `users.json` is re-read whenever it changes (its size,
//! modification time or inode, checked on every request: one `stat`), so `rigd user add` takes
//! effect at once, the first account included; no restart or signal is needed.
//!
//! Password guessing is throttled ([`LoginThrottle`]): after [`FREE_LOGIN_FAILURES`] failed
//! logins for one account name or from one client address, further attempts for it are
//! refused with 429 `too_many_attempts` and `Retry-After` for a back-off that doubles with each
//! further failure (1 s, 2 s, 4 s, … up to [`MAX_LOGIN_BACKOFF`]), without checking the
//! password; a successful login clears its account and address.
//!
//! `/metrics` is also answered without a session to a client on loopback (a local Prometheus
//! or node agent) and to a request carrying the scrape token (`Authorization: Bearer TOKEN`,
//! the token read from `[http] metrics_token_file`, what Prometheus' `credentials_file`
//! sends).

use std::collections::HashMap;
use std::net::{IpAddr, SocketAddr};
use std::os::unix::fs::MetadataExt;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant, SystemTime};

use axum::extract::ConnectInfo;

use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use rig_store::{UserAccount, UserName, UserRole, UsersError, UsersFile};

use crate::error::ApiError;
use crate::routes::AppState;

/// Name of the session cookie.
pub const SESSION_COOKIE: &str = "rigd_session";
/// Shortest password `add_user` accepts.
pub const MIN_PASSWORD_LEN: usize = 8;
/// Paths answered without a session even when authentication is enforced.
/// `/` is the static UI shell, which holds no data (see `crate::ui`).
const PUBLIC_PATHS: [&str; 3] = ["/healthz", "/api/v1/login", "/"];

/// Why an account could not be created or checked.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// The accounts file.
    #[error(transparent)]
    Users(#[from] UsersError),
    /// The password is too short.
    #[error("password must have at least {MIN_PASSWORD_LEN} characters")]
    WeakPassword,
    /// Hashing failed.
    #[error("cannot hash the password: {0}")]
    Hash(String),
    /// The operating system's random source failed.
    #[error("random source failed: {0}")]
    Random(String),
}

/// Hashes `password` with argon2id (default parameters: 19 MiB, 2 passes) and a random salt; the
/// PHC string form stored in `users.json`.
pub fn hash_password(password: &str) -> Result<String, AuthError> {
    let mut salt = [0u8; 16];
    getrandom::fill(&mut salt).map_err(|e| AuthError::Random(e.to_string()))?;
    let salt = SaltString::encode_b64(&salt).map_err(|e| AuthError::Hash(e.to_string()))?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| AuthError::Hash(e.to_string()))
}

/// Whether `password` matches the PHC string `hash` (a malformed hash matches nothing).
pub fn verify_password(hash: &str, password: &str) -> bool {
    PasswordHash::new(hash).is_ok_and(|h| {
        Argon2::default()
            .verify_password(password.as_bytes(), &h)
            .is_ok()
    })
}

/// Creates the account `name` with `role`, or gives an existing one a new password and role:
/// what `rigd user add` runs. `data_dir` is the daemon's data folder (the store root).
pub fn add_user(
    data_dir: &Path,
    name: &UserName,
    role: UserRole,
    password: &str,
) -> Result<(), AuthError> {
    if password.chars().count() < MIN_PASSWORD_LEN {
        return Err(AuthError::WeakPassword);
    }
    let password_hash = hash_password(password)?;
    UsersFile::new(data_dir).upsert(UserAccount {
        name: name.clone(),
        role,
        password_hash,
    })?;
    Ok(())
}

/// Who is calling, as established by the auth middleware (a request extension).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Caller {
    /// Authentication is not enforced (loopback, no accounts): every role's routes are open.
    Open,
    /// A logged-in account.
    User {
        /// Its name.
        name: UserName,
        /// Its role.
        role: UserRole,
    },
}

impl Caller {
    /// Ok when the caller may do what `role` may; a 403 otherwise.
    pub fn require(&self, role: UserRole) -> Result<(), ApiError> {
        match self {
            Caller::Open => Ok(()),
            Caller::User { role: has, .. } if has.allows(role) => Ok(()),
            Caller::User { role: has, .. } => Err(ApiError::forbidden(format!(
                "this needs the {role} role; you are {has}"
            ))),
        }
    }
}

struct Session {
    name: UserName,
    role: UserRole,
    expires: Instant,
}

/// Failed logins tolerated per account name and per client address before back-off starts.
pub const FREE_LOGIN_FAILURES: u32 = 5;
/// The longest back-off after repeated failed logins.
pub const MAX_LOGIN_BACKOFF: Duration = Duration::from_secs(15 * 60);
/// Failures of a key are forgotten after this long without another one (and once unlocked).
const FAILURE_MEMORY: Duration = Duration::from_secs(15 * 60);
/// Keys tracked at most (beyond it, the stalest unlocked ones are dropped).
const MAX_TRACKED_KEYS: usize = 10_000;
/// Account names longer than this are tracked by their first this many characters.
const MAX_TRACKED_NAME: usize = 64;

/// What failed logins are counted against.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum ThrottleKey {
    /// An account name as typed.
    Account(String),
    /// A client address.
    Address(IpAddr),
}

#[derive(Debug, Clone, Copy)]
struct Failures {
    count: u32,
    last: Instant,
    locked_until: Instant,
}

/// Failed-login counting with exponential back-off, per [`ThrottleKey`]. Pure: time is passed
/// in.
#[derive(Debug, Default)]
pub struct LoginThrottle {
    failures: HashMap<ThrottleKey, Failures>,
}

impl LoginThrottle {
    /// How long until an attempt for all of `keys` is allowed at `now` (`None`: now).
    pub fn wait(&self, keys: &[ThrottleKey], now: Instant) -> Option<Duration> {
        keys.iter()
            .filter_map(|k| self.failures.get(k))
            .map(|f| f.locked_until.saturating_duration_since(now))
            .filter(|d| !d.is_zero())
            .max()
    }

    /// Counts a failed attempt for each of `keys` at `now`.
    pub fn failed(&mut self, keys: &[ThrottleKey], now: Instant) {
        self.prune(now);
        for key in keys {
            let f = self.failures.entry(key.clone()).or_insert(Failures {
                count: 0,
                last: now,
                locked_until: now,
            });
            f.count = f.count.saturating_add(1);
            f.last = now;
            if f.count >= FREE_LOGIN_FAILURES {
                let doublings = (f.count - FREE_LOGIN_FAILURES).min(20);
                let backoff = Duration::from_secs(1u64 << doublings).min(MAX_LOGIN_BACKOFF);
                f.locked_until = now + backoff;
            }
        }
    }

    /// A successful login: forgets `keys`' failures.
    pub fn succeeded(&mut self, keys: &[ThrottleKey]) {
        for key in keys {
            self.failures.remove(key);
        }
    }

    fn prune(&mut self, now: Instant) {
        let stale = |f: &Failures| {
            f.locked_until <= now && now.saturating_duration_since(f.last) > FAILURE_MEMORY
        };
        self.failures.retain(|_, f| !stale(f));
        if self.failures.len() >= MAX_TRACKED_KEYS {
            let mut unlocked: Vec<(ThrottleKey, Instant)> = self
                .failures
                .iter()
                .filter(|(_, f)| f.locked_until <= now)
                .map(|(k, f)| (k.clone(), f.last))
                .collect();
            unlocked.sort_by_key(|&(_, last)| last);
            let excess = self.failures.len() + 1 - MAX_TRACKED_KEYS;
            for (key, _) in unlocked.into_iter().take(excess) {
                self.failures.remove(&key);
            }
        }
    }
}

/// The keys a login attempt for `name` from `peer` counts against.
pub(crate) fn throttle_keys(name: &str, peer: Option<SocketAddr>) -> Vec<ThrottleKey> {
    let mut keys = vec![ThrottleKey::Account(
        name.chars().take(MAX_TRACKED_NAME).collect(),
    )];
    if let Some(peer) = peer {
        keys.push(ThrottleKey::Address(peer.ip()));
    }
    keys
}

/// What identifies a version of `users.json` without reading it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct FileStamp {
    modified: Option<SystemTime>,
    len: u64,
    inode: u64,
}

/// The accounts file as last read.
#[derive(Debug, Default)]
struct AccountsSeen {
    /// `None` inside: the file did not exist; outer `None`: never looked.
    stamp: Option<Option<FileStamp>>,
    any: bool,
}

/// Accounts, sessions, failed-login throttle and cookie policy.
pub(crate) struct Authenticator {
    users: UsersFile,
    /// Enforce whatever the accounts: the accounts file could not be read at start, or the
    /// API listens beyond loopback.
    always: AtomicBool,
    accounts: Mutex<AccountsSeen>,
    ttl: Duration,
    secure_cookies: bool,
    sessions: Mutex<HashMap<String, Session>>,
    throttle: Mutex<LoginThrottle>,
    /// The `/metrics` scrape token, if configured.
    metrics_token: Option<String>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // The session map is valid after any panic (inserts and removes are single operations).
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A hash to verify against when the user does not exist, so that a wrong name costs as long as
/// a wrong password (no user enumeration by timing).
fn dummy_hash() -> &'static str {
    static HASH: OnceLock<String> = OnceLock::new();
    HASH.get_or_init(|| hash_password("rigd-no-such-user").unwrap_or_default())
}

impl Authenticator {
    /// Loads the accounts of `data_dir`: enforcement is on when there is at least one.
    pub(crate) fn load(
        data_dir: &Path,
        ttl: Duration,
        secure_cookies: bool,
    ) -> Result<Self, UsersError> {
        let users = UsersFile::new(data_dir);
        // Unreadable accounts at start are an error the daemon reports (later: fail closed).
        users.load()?;
        let auth = Self::with_users(users, false, ttl, secure_cookies);
        auth.has_accounts();
        Ok(auth)
    }

    fn with_users(users: UsersFile, always: bool, ttl: Duration, secure_cookies: bool) -> Self {
        Self {
            users,
            always: AtomicBool::new(always),
            accounts: Mutex::new(AccountsSeen::default()),
            ttl,
            secure_cookies,
            sessions: Mutex::new(HashMap::new()),
            throttle: Mutex::new(LoginThrottle::default()),
            metrics_token: None,
        }
    }

    /// Accepts `token` as the `/metrics` scrape token.
    pub(crate) fn set_metrics_token(&mut self, token: String) {
        self.metrics_token = Some(token);
    }

    /// From now on enforce authentication whatever the accounts (a non-loopback listener).
    pub(crate) fn enforce_always(&self) {
        self.always.store(true, Ordering::SeqCst);
    }

    /// Whether the accounts file has an account now (re-read when it changed; unreadable:
    /// `true`, fail closed).
    fn has_accounts(&self) -> bool {
        let path = self.users.path();
        let stamp = std::fs::metadata(&path).ok().map(|m| FileStamp {
            modified: m.modified().ok(),
            len: m.len(),
            inode: m.ino(),
        });
        let mut seen = lock(&self.accounts);
        if seen.stamp != Some(stamp) {
            seen.any = match self.users.load() {
                Ok(accounts) => !accounts.is_empty(),
                Err(e) => {
                    tracing::error!(
                        "cannot read {}: {e}; refusing unauthenticated requests",
                        path.display()
                    );
                    true
                }
            };
            seen.stamp = Some(stamp);
        }
        seen.any
    }

    /// How long logins for `keys` are refused from now (`None`: allowed).
    pub(crate) fn login_wait(&self, keys: &[ThrottleKey]) -> Option<Duration> {
        lock(&self.throttle).wait(keys, Instant::now())
    }

    /// Records the outcome of a login attempt for `keys`.
    pub(crate) fn login_outcome(&self, keys: &[ThrottleKey], succeeded: bool) {
        let mut throttle = lock(&self.throttle);
        if succeeded {
            throttle.succeeded(keys);
        } else {
            throttle.failed(keys, Instant::now());
        }
    }

    /// Whether `headers` carry the `/metrics` scrape token.
    fn has_metrics_token(&self, headers: &HeaderMap) -> bool {
        let Some(token) = &self.metrics_token else {
            return false;
        };
        headers
            .get_all(header::AUTHORIZATION)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .filter_map(|v| v.strip_prefix("Bearer "))
            .any(|given| constant_time_eq(given.trim().as_bytes(), token.as_bytes()))
    }

    /// An authenticator that enforces authentication with whatever accounts `data_dir` has
    /// (used when the accounts file could not be read: fail closed).
    pub(crate) fn closed(data_dir: &Path, ttl: Duration, secure_cookies: bool) -> Self {
        Self::with_users(UsersFile::new(data_dir), true, ttl, secure_cookies)
    }

    /// Whether requests need a session (now: accounts are re-read when they change).
    pub(crate) fn enforced(&self) -> bool {
        self.always.load(Ordering::SeqCst) || self.has_accounts()
    }

    /// Checks `name` and `password` (blocking: argon2 takes tens of milliseconds); on success
    /// opens a session and returns its token and the account's role.
    pub(crate) fn login(
        &self,
        name: &str,
        password: &str,
    ) -> Result<(String, UserName, UserRole), ApiError> {
        let refused =
            || ApiError::unauthorized("invalid_credentials", "wrong user name or password");
        let account = match UserName::new(name) {
            Ok(n) => self.users.find(&n).map_err(ApiError::internal)?,
            Err(_) => None,
        };
        let Some(account) = account else {
            let _ = verify_password(dummy_hash(), password);
            return Err(refused());
        };
        if !verify_password(&account.password_hash, password) {
            return Err(refused());
        }
        let mut bytes = [0u8; 32];
        getrandom::fill(&mut bytes).map_err(ApiError::internal)?;
        let token: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        let now = Instant::now();
        let mut sessions = lock(&self.sessions);
        sessions.retain(|_, s| s.expires > now);
        sessions.insert(
            token.clone(),
            Session {
                name: account.name.clone(),
                role: account.role,
                expires: now + self.ttl,
            },
        );
        Ok((token, account.name, account.role))
    }

    /// Ends the session of `token` (if any).
    pub(crate) fn logout(&self, token: &str) {
        lock(&self.sessions).remove(token);
    }

    /// The caller holding `token`, if its session is live.
    fn caller(&self, token: &str) -> Option<Caller> {
        let mut sessions = lock(&self.sessions);
        let session = sessions.get(token)?;
        if session.expires <= Instant::now() {
            sessions.remove(token);
            return None;
        }
        Some(Caller::User {
            name: session.name.clone(),
            role: session.role,
        })
    }

    /// The `Set-Cookie` value opening a session.
    pub(crate) fn session_cookie(&self, token: &str) -> String {
        self.cookie(token, self.ttl.as_secs())
    }

    /// The `Set-Cookie` value removing the session cookie.
    pub(crate) fn cleared_cookie(&self) -> String {
        self.cookie("", 0)
    }

    fn cookie(&self, value: &str, max_age_s: u64) -> String {
        let secure = if self.secure_cookies { "; Secure" } else { "" };
        format!(
            "{SESSION_COOKIE}={value}; Path=/; HttpOnly; SameSite=Strict; Max-Age={max_age_s}{secure}"
        )
    }
}

/// The session token in the request's cookies, if any.
pub(crate) fn session_token(headers: &HeaderMap) -> Option<String> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == SESSION_COOKIE)
        .map(|(_, value)| value.to_owned())
        .filter(|v| !v.is_empty())
}

/// Compares two byte strings in time independent of where they differ.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The client's address (present when served by [`crate::serve_api`]).
pub(crate) fn peer(request: &Request) -> Option<SocketAddr> {
    request
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|c| c.0)
}

/// Middleware: establishes the [`Caller`] of every request, refusing (401) requests without a live
/// session when authentication is enforced, except for [`PUBLIC_PATHS`] (and `/metrics` for a
/// loopback client or the scrape token).
pub(crate) async fn authenticate(
    State(state): State<AppState>,
    mut request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let auth = state.auth();
    let path = request.uri().path();
    let caller = if !auth.enforced() {
        Caller::Open
    } else if let Some(caller) = session_token(request.headers()).and_then(|t| auth.caller(&t)) {
        caller
    } else if PUBLIC_PATHS.contains(&path)
        || (path == "/metrics"
            && (peer(&request).is_some_and(|p| p.ip().is_loopback())
                || auth.has_metrics_token(request.headers())))
    {
        Caller::Open
    } else {
        let mut refusal = ApiError::unauthorized(
            "unauthenticated",
            "log in first (POST /api/v1/login); the session cookie is missing or expired",
        )
        .into_response();
        refusal.headers_mut().insert(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Cookie realm=\"rigd\""),
        );
        return Ok(refusal);
    };
    request.extensions_mut().insert(caller);
    Ok(next.run(request).await)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_hash_and_verify() {
        let hash = hash_password("correct horse").unwrap();
        assert!(hash.starts_with("$argon2id$"), "{hash}");
        assert!(verify_password(&hash, "correct horse"));
        assert!(!verify_password(&hash, "correct hors"));
        assert!(!verify_password("not a hash", "correct horse"));
        assert_ne!(hash, hash_password("correct horse").unwrap(), "salted");
    }

    #[test]
    fn weak_passwords_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let name = UserName::new("ada").unwrap();
        assert!(matches!(
            add_user(dir.path(), &name, UserRole::Admin, "short"),
            Err(AuthError::WeakPassword)
        ));
        add_user(dir.path(), &name, UserRole::Admin, "long enough").unwrap();
    }

    #[test]
    fn failed_logins_back_off_exponentially_per_key_and_success_clears() {
        let mut t = LoginThrottle::default();
        let t0 = Instant::now();
        let ada = throttle_keys("ada", Some("192.0.2.7:5000".parse().unwrap()));
        let eve_same_host = throttle_keys("eve", Some("192.0.2.7:6000".parse().unwrap()));
        let ada_elsewhere = throttle_keys("ada", Some("192.0.2.8:5000".parse().unwrap()));
        for i in 1..FREE_LOGIN_FAILURES {
            t.failed(&ada, t0);
            assert_eq!(t.wait(&ada, t0), None, "failure {i} is free");
        }
        t.failed(&ada, t0);
        assert_eq!(t.wait(&ada, t0), Some(Duration::from_secs(1)));
        // Both the account (from anywhere) and the address (for any account) are held.
        assert_eq!(t.wait(&ada_elsewhere, t0), Some(Duration::from_secs(1)));
        assert_eq!(t.wait(&eve_same_host, t0), Some(Duration::from_secs(1)));
        let t1 = t0 + Duration::from_secs(1);
        assert_eq!(t.wait(&ada, t1), None, "the back-off has passed");
        t.failed(&ada, t1);
        assert_eq!(t.wait(&ada, t1), Some(Duration::from_secs(2)), "doubles");
        t.failed(&ada, t1);
        assert_eq!(t.wait(&ada, t1), Some(Duration::from_secs(4)));
        for _ in 0..40 {
            t.failed(&ada, t1);
        }
        assert_eq!(t.wait(&ada, t1), Some(MAX_LOGIN_BACKOFF), "capped");
        t.succeeded(&ada);
        assert_eq!(t.wait(&ada, t1), None);
        assert_eq!(t.wait(&eve_same_host, t1), None);
    }

    #[test]
    fn the_throttle_forgets_old_failures_and_stays_bounded() {
        let mut t = LoginThrottle::default();
        let t0 = Instant::now();
        for i in 0..(MAX_TRACKED_KEYS + 50) {
            t.failed(&throttle_keys(&format!("user{i}"), None), t0);
        }
        assert!(t.failures.len() <= MAX_TRACKED_KEYS, "{}", t.failures.len());
        let later = t0 + FAILURE_MEMORY + Duration::from_secs(1);
        t.failed(&throttle_keys("fresh", None), later);
        assert_eq!(t.failures.len(), 1, "stale keys pruned");
    }

    #[test]
    fn tokens_compare_in_constant_time_and_exactly() {
        assert!(constant_time_eq(b"secret", b"secret"));
        assert!(!constant_time_eq(b"secret", b"secreT"));
        assert!(!constant_time_eq(b"secret", b"secret2"));
    }

    #[test]
    fn the_session_cookie_is_found_among_others() {
        let mut h = HeaderMap::new();
        h.insert(
            header::COOKIE,
            HeaderValue::from_static("a=1; rigd_session=abc; b=2"),
        );
        assert_eq!(session_token(&h).as_deref(), Some("abc"));
        h.insert(header::COOKIE, HeaderValue::from_static("rigd_session="));
        assert_eq!(session_token(&h), None);
    }
}
