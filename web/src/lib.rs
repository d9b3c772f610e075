//! `rig-web`: rigd's HTTP API. The only crate that knows URLs and JSON shapes.
//!
//! Routes (all JSON unless noted; errors are `{"error": {"code": "...", "message": "..."}}`):
//!
//! | method | path | |
//! |---|---|---|
//! | GET | `/healthz` | liveness, `{"status": "ok"}` |
//! | GET | `/api/v1/status` | devices, capture state, last error |
//! | POST | `/api/v1/captures` | trigger (optional body `{"subject": "..."}`): 202 + id, 409 busy, 503 device down |
//! | GET | `/api/v1/captures?subject=&limit=&after=` | newest first, paged by cursor |
//! | GET | `/api/v1/captures/{id}` | one capture with its files |
//! | GET | `/api/v1/captures/{id}/files/{name}` | file download with its content type |
//! | DELETE | `/api/v1/captures/{id}` | 204 |
//! | GET | `/api/v1/events` | server-sent events; slow clients get a `lagged` event and lose events |
//!
//! Ids, file names, subjects and cursors are parsed into `rig-store`'s validated types before
//! anything touches the disk, so a path can never escape the store.
//!
//! The server listens on loopback only: there is no authentication yet.

mod dto;
mod error;
mod routes;
mod server;

pub use error::ApiError;
pub use routes::{AppState, router};
pub use server::{ListenError, check_listen_address, serve};
