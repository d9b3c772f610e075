//! `rig-web`: rigd's HTTP API. The only crate that knows URLs and JSON shapes.
//!
//! Routes (all JSON unless noted; errors are `{"error": {"code": "...", "message": "..."}}`; the
//! full description is the OpenAPI document at `/api/v1/openapi.json`, see [`openapi`]):
//!
//! | method | path | |
//! |---|---|---|
//! | GET | `/` | the review UI (static HTML; public, like the login: it holds no data) |
//! | GET | `/healthz` | liveness, `{"status": "ok"}` (never needs a login) |
//! | GET | `/metrics` | Prometheus text exposition |
//! | GET | `/api/v1/openapi.json` | the OpenAPI document |
//! | GET | `/api/v1/status` | devices, capture state, last error |
//! | POST | `/api/v1/login` | `{"name", "password"}` → `rigd_session` cookie |
//! | POST | `/api/v1/logout` | ends the session |
//! | GET | `/api/v1/session` | who the caller is |
//! | POST | `/api/v1/captures` | trigger (optional body `{"subject": "..."}`): 202 + id, 409 busy, 503 device down |
//! | GET | `/api/v1/captures?subject=&session=&from=&before=&limit=&after=` | newest first, paged by cursor |
//! | GET | `/api/v1/captures/{id}` | one capture with its files |
//! | DELETE | `/api/v1/captures/{id}` | 204 (role `admin`) |
//! | GET | `/api/v1/captures/{id}/files/{name}` | file download with its content type, `Range` support |
//! | GET | `/api/v1/captures/{id}/archive` | the capture as one streamed tar |
//! | GET | `/api/v1/subjects` | subjects with counts |
//! | GET | `/api/v1/subjects/{subject}/sessions` | sessions of a subject |
//! | GET | `/api/v1/events` | server-sent events; slow clients get a `lagged` event and lose events |
//! | GET | `/api/v1/sim/faults` | the simulated booth's fault switches (404 `not_simulated` on a real booth) |
//! | POST | `/api/v1/sim/faults` | `{"fault": "camera_gone", "after_grabs": 3}`: inject a fault (role `admin`) |
//!
//! Ids, file names, subjects, sessions, dates and cursors are parsed into `rig-store`'s validated
//! types before anything touches the disk; files are looked up in the capture's manifest, so a
//! path can never escape the store.
//!
//! Authentication ([`auth`]): with no accounts in the data folder the API is open and listens on
//! loopback only; once `rigd user add` created one (taking effect at once, no restart), every
//! route but `/healthz`, the login and the static UI shell needs a login (401), deleting and
//! fault injection need the `admin` role (403), non-loopback listeners are allowed and keep
//! authentication enforced for good. Failed logins back off (429 + `Retry-After`); `/metrics`
//! also answers loopback clients and the scrape token.
//!
//! Wiring: build an [`AppState`] (with [`HttpSettings`], which the daemon's TOML `[http]` table
//! maps onto) and run [`serve_api`].

pub mod auth;
mod dto;
mod error;
mod events;
mod files;
mod listing_cache;
mod metrics;
mod routes;
mod server;
mod settings;
mod ui;

pub use auth::{AuthError, add_user};
pub use error::ApiError;
pub use routes::{AppState, StateError, openapi, router};
pub use server::{ListenError, check_listen_address, serve, serve_api};
pub use settings::{DEFAULT_LISTEN, DEFAULT_SESSION_TTL_S, HttpSettings};
