//! Authentication: operator accounts (argon2id password hashes in the data folder's
//! `users.json`), login sessions held in memory behind an HttpOnly, SameSite=Strict cookie, and
//! the two roles (`operator` captures and reviews; `admin` also deletes and calibrates).
//!
//! Authentication is *enforced* when the data folder had at least one account when the API
//! started; then every request but `/healthz` and the login itself needs a live session (401
//! without one, 403 when its role may not). Without accounts the API is open, and the server
//! refuses to listen anywhere but loopback. Logins re-read the accounts file, so accounts added
//! with `rigd user add` while the daemon runs can log in at once (the first account needs a
//! restart to switch enforcement on).

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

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

/// Accounts, sessions and cookie policy.
pub(crate) struct Authenticator {
    users: UsersFile,
    enforced: bool,
    ttl: Duration,
    secure_cookies: bool,
    sessions: Mutex<HashMap<String, Session>>,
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
        let enforced = !users.load()?.is_empty();
        Ok(Self {
            users,
            enforced,
            ttl,
            secure_cookies,
            sessions: Mutex::new(HashMap::new()),
        })
    }

    /// An authenticator that enforces authentication with whatever accounts `data_dir` has
    /// (used when the accounts file could not be read: fail closed).
    pub(crate) fn closed(data_dir: &Path, ttl: Duration, secure_cookies: bool) -> Self {
        Self {
            users: UsersFile::new(data_dir),
            enforced: true,
            ttl,
            secure_cookies,
            sessions: Mutex::new(HashMap::new()),
        }
    }

    /// Whether requests need a session.
    pub(crate) fn enforced(&self) -> bool {
        self.enforced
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

/// Middleware: establishes the [`Caller`] of every request, refusing (401) requests without a live
/// session when authentication is enforced, except for [`PUBLIC_PATHS`].
pub(crate) async fn authenticate(
    State(state): State<AppState>,
    mut request: Request,
    next: Next,
) -> Result<Response, ApiError> {
    let auth = state.auth();
    let caller = if !auth.enforced() {
        Caller::Open
    } else if let Some(caller) = session_token(request.headers()).and_then(|t| auth.caller(&t)) {
        caller
    } else if PUBLIC_PATHS.contains(&request.uri().path()) {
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
