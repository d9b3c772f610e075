//! The HTTP API's settings: what the daemon's `[http]` TOML table maps onto.
//!
//! ```toml
//! [http]
//! listen = "127.0.0.1:8750"     # non-loopback needs at least one account (`rigd user add`)
//! session_ttl_s = 43200         # login lifetime (absolute, from login)
//! secure_cookies = false        # set when a TLS-terminating proxy serves the API over https
//! metrics_token_file = "/etc/rigd/metrics.token"  # optional: Bearer token for /metrics scrapes
//! ```
//!
//! Every field has a default ([`HttpSettings::default`]), unknown fields are refused, so
//! `HttpSettings` can be deserialized directly from the table. Accounts live in the data folder
//! (`users.json`, see `rig_store::UsersFile`), not in the settings.

use std::net::SocketAddr;
use std::time::Duration;

/// Default listen address: loopback only.
pub const DEFAULT_LISTEN: SocketAddr =
    SocketAddr::new(std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST), 8750);
/// Default login lifetime: 12 hours (a booth shift).
pub const DEFAULT_SESSION_TTL_S: u64 = 12 * 3600;

/// Settings of the HTTP API.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct HttpSettings {
    /// Address to listen on. Anything but loopback (`127.0.0.1`, `::1`) is refused unless
    /// authentication is configured (the data folder has at least one account).
    pub listen: SocketAddr,
    /// Lifetime of a login session in seconds, counted from login (`1..`).
    pub session_ttl_s: u64,
    /// Mark the session cookie `Secure` (only sent over https). Set it when the API is served
    /// through a TLS-terminating reverse proxy; leave it off for plain http, where browsers would
    /// otherwise drop the cookie.
    pub secure_cookies: bool,
    /// A file holding the `/metrics` scrape token: with authentication enforced, a request
    /// with `Authorization: Bearer TOKEN` reads `/metrics` without a session (loopback clients
    /// always may). Absent: scrapes need a session or loopback.
    pub metrics_token_file: Option<std::path::PathBuf>,
}

impl Default for HttpSettings {
    fn default() -> Self {
        Self {
            listen: DEFAULT_LISTEN,
            session_ttl_s: DEFAULT_SESSION_TTL_S,
            secure_cookies: false,
            metrics_token_file: None,
        }
    }
}

impl HttpSettings {
    /// The session lifetime (at least one second).
    pub fn session_ttl(&self) -> Duration {
        Duration::from_secs(self.session_ttl_s.max(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_loopback_and_unknown_fields_are_refused() {
        let s: HttpSettings = serde_json::from_str("{}").unwrap();
        assert_eq!(s, HttpSettings::default());
        assert!(s.listen.ip().is_loopback());
        let s: HttpSettings =
            serde_json::from_str(r#"{"listen": "0.0.0.0:80", "secure_cookies": true}"#).unwrap();
        assert_eq!(s.listen.port(), 80);
        assert!(s.secure_cookies);
        assert!(serde_json::from_str::<HttpSettings>(r#"{"port": 1}"#).is_err());
    }
}
