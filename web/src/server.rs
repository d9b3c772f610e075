//! Binding and serving: loopback unless authentication is configured, graceful shutdown.

use axum::Router;
use std::future::Future;
use std::net::SocketAddr;
use tokio::net::TcpListener;

/// Why the server cannot listen.
#[derive(Debug, thiserror::Error)]
pub enum ListenError {
    /// A non-loopback address was asked for without authentication configured.
    #[error(
        "refusing to listen on {0}: without operator accounts the API is open, so rigd listens \
         on loopback only (127.0.0.1 or ::1); create an account with `rigd user add NAME --role \
         admin` to require logins and allow other addresses"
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

/// Refuses any address that is not loopback (the rule without authentication; with it, see
/// [`crate::AppState::check_listen`]).
pub fn check_listen_address(addr: SocketAddr) -> Result<(), ListenError> {
    if addr.ip().is_loopback() {
        Ok(())
    } else {
        Err(ListenError::NotLoopback(addr))
    }
}

/// Serves the API of `state` on `listener` until `shutdown` completes, refusing a non-loopback
/// listener unless authentication is configured ([`crate::AppState::check_listen`]).
pub async fn serve_api(
    listener: TcpListener,
    state: crate::AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ListenError> {
    let addr = local_addr(&listener)?;
    state.check_listen(addr)?;
    run(listener, addr, crate::router(state), shutdown).await
}

fn local_addr(listener: &TcpListener) -> Result<SocketAddr, ListenError> {
    listener.local_addr().map_err(|source| ListenError::Io {
        addr: SocketAddr::from(([127, 0, 0, 1], 0)),
        source,
    })
}

async fn run(
    listener: TcpListener,
    addr: SocketAddr,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ListenError> {
    // The client's address reaches the handlers (login throttle, loopback `/metrics`).
    axum::serve(
        listener,
        router.into_make_service_with_connect_info::<SocketAddr>(),
    )
    .with_graceful_shutdown(shutdown)
    .await
    .map_err(|source| ListenError::Io { addr, source })
}

/// Serves `router` on a loopback `listener` until `shutdown` completes (in-flight requests finish; open
/// event streams are closed).
pub async fn serve(
    listener: TcpListener,
    router: Router,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ListenError> {
    let addr = local_addr(&listener)?;
    check_listen_address(addr)?;
    run(listener, addr, router, shutdown).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_addresses_are_accepted() {
        assert!(check_listen_address("127.0.0.1:8080".parse().unwrap()).is_ok());
        assert!(check_listen_address("[::1]:8080".parse().unwrap()).is_ok());
        let err = check_listen_address("0.0.0.0:8080".parse().unwrap()).unwrap_err();
        assert!(err.to_string().contains("rigd user add"), "{err}");
        assert!(check_listen_address("192.168.1.5:80".parse().unwrap()).is_err());
    }
}
