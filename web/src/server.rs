//! Binding and serving: loopback only, graceful shutdown.

use axum::Router;
use std::future::Future;
use std::net::SocketAddr;
use tokio::net::TcpListener;

/// Why the server cannot listen.
#[derive(Debug, thiserror::Error)]
pub enum ListenError {
    /// A non-loopback address was asked for.
    #[error(
        "refusing to listen on {0}: the API has no authentication yet, so rigd listens on \
         loopback only (127.0.0.1 or ::1); put an authenticating reverse proxy in front for \
         LAN access"
    )]
    NotLoopback(SocketAddr),
    /// Binding or serving failed.
    #[error("cannot serve on {addr}: {source}")]
    Io {
        /// The address.
        addr: SocketAddr,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// Refuses any address that is not loopback.
pub fn check_listen_address(addr: SocketAddr) -> Result<(), ListenError> {
    if addr.ip().is_loopback() {
        Ok(())
    } else {
        Err(ListenError::NotLoopback(addr))
    }
}

/// Serves `router` on `listener` until `shutdown` completes (in-flight requests finish; open
/// event streams are closed).
pub async fn serve(
    listener: TcpListener,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ListenError> {
    let addr = listener.local_addr().map_err(|source| ListenError::Io {
        addr: SocketAddr::from(([127, 0, 0, 1], 0)),
        source,
    })?;
    check_listen_address(addr)?;
    axum::serve(listener, router)
        .with_graceful_shutdown(shutdown)
        .await
        .map_err(|source| ListenError::Io { addr, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_addresses_are_accepted() {
        assert!(check_listen_address("127.0.0.1:8080".parse().unwrap()).is_ok());
        assert!(check_listen_address("[::1]:8080".parse().unwrap()).is_ok());
        let err = check_listen_address("0.0.0.0:8080".parse().unwrap()).unwrap_err();
        assert!(err.to_string().contains("authentication"), "{err}");
        assert!(check_listen_address("192.168.1.5:80".parse().unwrap()).is_err());
    }
}
