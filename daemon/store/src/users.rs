//! Operator accounts: the `users.json` file in the data folder, beside (not inside) the capture
//! index, so rebuilding the index never loses them. Each account has a name, a role and a password
//! hash in PHC string form (`$argon2id$...`); the store never sees a password, hashing is the
//! caller's. The file is replaced atomically (written to `users.json.tmp`, fsynced, renamed over,
//! folder fsynced) under an exclusive lock on `users.lock`, so `rigd user add` can run while the
//! daemon serves: readers see the old or the new file, never a mix.

use std::fmt;
use std::fs::{self, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::fsutil::{fsync_dir, lock_exclusive};

/// The accounts file under the data folder.
pub const USERS_FILE: &str = "users.json";
/// The lock taken while the accounts file is rewritten.
pub const USERS_LOCK_FILE: &str = "users.lock";
/// Version of the accounts file format.
const USERS_FORMAT_VERSION: u32 = 1;
/// Longest user name accepted.
const MAX_USER_NAME_LEN: usize = 32;

/// Why an accounts operation failed.
#[derive(Debug, thiserror::Error)]
pub enum UsersError {
    /// A user name that breaks the rules of [`UserName`].
    #[error("invalid user name {value:?}: {reason}")]
    InvalidName {
        /// The name as given.
        value: String,
        /// Which rule it broke.
        reason: &'static str,
    },
    /// A role other than `operator` or `admin`.
    #[error("unknown role {0:?} (expected operator or admin)")]
    InvalidRole(String),
    /// A password hash that is not a PHC string.
    #[error("password hash is not a PHC string (`$algorithm$...`)")]
    InvalidHash,
    /// The accounts file does not parse.
    #[error("accounts file {path} is invalid: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// Another process is rewriting the accounts file.
    #[error("accounts file in {0} is being changed by another process")]
    Locked(PathBuf),
    /// Reading or writing failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or folder involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
}

fn io_error(path: &Path) -> impl FnOnce(io::Error) -> UsersError + '_ {
    move |source| UsersError::Io {
        path: path.to_owned(),
        source,
    }
}

/// A user name: 1–32 characters of `[a-z0-9._-]`, starting with a letter or digit.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct UserName(String);

impl UserName {
    /// Validates `value` and wraps it.
    pub fn new(value: impl Into<String>) -> Result<Self, UsersError> {
        let value = value.into();
        let reason = if value.is_empty() {
            Some("empty")
        } else if value.len() > MAX_USER_NAME_LEN {
            Some("longer than 32 characters")
        } else if !value.as_bytes()[0].is_ascii_alphanumeric() {
            Some("must start with a letter or digit")
        } else if !value.bytes().all(|b| {
            b.is_ascii_lowercase() || b.is_ascii_digit() || matches!(b, b'.' | b'_' | b'-')
        }) {
            Some("only a-z, 0-9, '.', '_' and '-' are allowed")
        } else {
            None
        };
        match reason {
            Some(reason) => Err(UsersError::InvalidName { value, reason }),
            None => Ok(Self(value)),
        }
    }

    /// The name as a string.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for UserName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl TryFrom<String> for UserName {
    type Error = UsersError;
    fn try_from(s: String) -> Result<Self, UsersError> {
        Self::new(s)
    }
}

impl From<UserName> for String {
    fn from(n: UserName) -> String {
        n.0
    }
}

/// What an account may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UserRole {
    /// Capture and review.
    Operator,
    /// Also delete captures and calibrate.
    Admin,
}

impl UserRole {
    /// `operator` or `admin`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Operator => "operator",
            Self::Admin => "admin",
        }
    }

    /// Whether this role includes everything `required` may do.
    pub fn allows(self, required: UserRole) -> bool {
        self >= required
    }
}

impl fmt::Display for UserRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for UserRole {
    type Err = UsersError;
    fn from_str(s: &str) -> Result<Self, UsersError> {
        match s {
            "operator" => Ok(Self::Operator),
            "admin" => Ok(Self::Admin),
            other => Err(UsersError::InvalidRole(other.to_owned())),
        }
    }
}

/// One account.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserAccount {
    /// Login name.
    pub name: UserName,
    /// What it may do.
    pub role: UserRole,
    /// Password hash, PHC string form.
    pub password_hash: String,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct UsersDocument {
    format_version: u32,
    users: Vec<UserAccount>,
}

/// The accounts file of a data folder. Cheap to create; every call reads or rewrites the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UsersFile {
    dir: PathBuf,
}

impl UsersFile {
    /// The accounts of the data folder `dir` (the store root); nothing is read yet.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// Path of `users.json`.
    pub fn path(&self) -> PathBuf {
        self.dir.join(USERS_FILE)
    }

    /// Every account, by name; empty when the file does not exist.
    pub fn load(&self) -> Result<Vec<UserAccount>, UsersError> {
        let path = self.path();
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(io_error(&path)(e)),
        };
        let corrupt = |reason: String| UsersError::Corrupt {
            path: path.clone(),
            reason,
        };
        let doc: UsersDocument =
            serde_json::from_slice(&bytes).map_err(|e| corrupt(e.to_string()))?;
        if doc.format_version != USERS_FORMAT_VERSION {
            return Err(corrupt(format!(
                "format version {}, expected {USERS_FORMAT_VERSION}",
                doc.format_version
            )));
        }
        let mut users = doc.users;
        users.sort_by(|a, b| a.name.cmp(&b.name));
        if users.windows(2).any(|w| w[0].name == w[1].name) {
            return Err(corrupt("a user name appears twice".into()));
        }
        Ok(users)
    }

    /// The account called `name`, if any.
    pub fn find(&self, name: &UserName) -> Result<Option<UserAccount>, UsersError> {
        Ok(self.load()?.into_iter().find(|u| &u.name == name))
    }

    /// Adds `account`, or replaces the account of the same name (a new password or role).
    pub fn upsert(&self, account: UserAccount) -> Result<(), UsersError> {
        if !account.password_hash.starts_with('$') {
            return Err(UsersError::InvalidHash);
        }
        self.rewrite(|users| {
            users.retain(|u| u.name != account.name);
            users.push(account);
        })
    }

    /// Removes the account called `name`; returns whether it existed.
    pub fn remove(&self, name: &UserName) -> Result<bool, UsersError> {
        let mut existed = false;
        self.rewrite(|users| {
            let before = users.len();
            users.retain(|u| &u.name != name);
            existed = users.len() != before;
        })?;
        Ok(existed)
    }

    /// Loads, changes and atomically replaces the file under the lock.
    fn rewrite(&self, change: impl FnOnce(&mut Vec<UserAccount>)) -> Result<(), UsersError> {
        fs::create_dir_all(&self.dir).map_err(io_error(&self.dir))?;
        let _lock =
            lock_exclusive(&self.dir.join(USERS_LOCK_FILE), &self.dir).map_err(|e| match e {
                crate::StoreError::Locked(dir) => UsersError::Locked(dir),
                other => UsersError::Io {
                    path: self.dir.join(USERS_LOCK_FILE),
                    source: io::Error::other(other.to_string()),
                },
            })?;
        let mut users = self.load()?;
        change(&mut users);
        users.sort_by(|a, b| a.name.cmp(&b.name));
        let doc = UsersDocument {
            format_version: USERS_FORMAT_VERSION,
            users,
        };
        let mut bytes = serde_json::to_vec_pretty(&doc).map_err(|e| UsersError::Corrupt {
            path: self.path(),
            reason: e.to_string(),
        })?;
        bytes.push(b'\n');
        let tmp = self.dir.join(format!("{USERS_FILE}.tmp"));
        let mut options = OpenOptions::new();
        options.write(true).create(true).truncate(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            // Password hashes are not for other local users.
            options.mode(0o600);
        }
        let mut file = options.open(&tmp).map_err(io_error(&tmp))?;
        file.write_all(&bytes)
            .and_then(|()| file.sync_all())
            .map_err(io_error(&tmp))?;
        drop(file);
        let path = self.path();
        fs::rename(&tmp, &path).map_err(io_error(&path))?;
        fsync_dir(&self.dir).map_err(|e| UsersError::Io {
            path: self.dir.clone(),
            source: io::Error::other(e.to_string()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn account(name: &str, role: UserRole) -> UserAccount {
        UserAccount {
            name: UserName::new(name).unwrap(),
            role,
            password_hash: format!("$argon2id$v=19$m=8,t=1,p=1${name}"),
        }
    }

    #[test]
    fn names_are_validated() {
        for ok in ["ada", "op-1", "a.b_c", "0"] {
            UserName::new(ok).unwrap();
        }
        for bad in ["", "Ada", "-x", ".hidden", "a b", "a/b", &"x".repeat(33)] {
            assert!(UserName::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn roles_parse_and_order() {
        assert_eq!("admin".parse::<UserRole>().unwrap(), UserRole::Admin);
        assert!("root".parse::<UserRole>().is_err());
        assert!(UserRole::Admin.allows(UserRole::Operator));
        assert!(!UserRole::Operator.allows(UserRole::Admin));
    }

    #[test]
    fn accounts_are_added_replaced_removed_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let users = UsersFile::new(dir.path());
        assert!(users.load().unwrap().is_empty());
        users.upsert(account("zed", UserRole::Operator)).unwrap();
        users.upsert(account("ada", UserRole::Admin)).unwrap();
        users.upsert(account("zed", UserRole::Admin)).unwrap();
        let again = UsersFile::new(dir.path()).load().unwrap();
        let names: Vec<_> = again.iter().map(|u| (u.name.as_str(), u.role)).collect();
        assert_eq!(names, [("ada", UserRole::Admin), ("zed", UserRole::Admin)]);
        assert!(users.remove(&UserName::new("zed").unwrap()).unwrap());
        assert!(!users.remove(&UserName::new("zed").unwrap()).unwrap());
        assert_eq!(users.load().unwrap().len(), 1);
        assert!(!dir.path().join("users.json.tmp").exists());
    }

    #[test]
    fn a_garbled_file_is_an_error_not_an_empty_list() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(
            dir.path().join(USERS_FILE),
            b"{\"format_version\": 1, \"users\": [",
        )
        .unwrap();
        assert!(matches!(
            UsersFile::new(dir.path()).load(),
            Err(UsersError::Corrupt { .. })
        ));
    }

    #[test]
    fn a_hash_must_be_a_phc_string() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = account("ada", UserRole::Admin);
        a.password_hash = "hunter2".into();
        assert!(matches!(
            UsersFile::new(dir.path()).upsert(a),
            Err(UsersError::InvalidHash)
        ));
    }
}
