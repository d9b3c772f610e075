//! The router and its handlers. Every handler carries a `#[utoipa::path]` and is registered
//! through `utoipa_axum::routes!`, so a route cannot exist without appearing in the OpenAPI
//! document. Store calls (SQLite, files) run on blocking threads.

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};

use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::sse::{KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json, Router};
use rig_capture::CaptureService;
use rig_hal::sim::{SimFault, SimFaults};
use rig_store::{
    CaptureFilter, CaptureId, MAX_PAGE_LIMIT, PageCursor, PageRequest, SessionId, Store, SubjectId,
    Timestamp, UserRole, UsersError,
};
use tokio::sync::watch;
use utoipa::{IntoParams, OpenApi};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::auth::{Authenticator, Caller};
use crate::dto;
use crate::error::{ApiError, ErrorBody};
use crate::listing_cache::ListingCache;
use crate::metrics::Metrics;
use crate::server::ListenError;
use crate::settings::HttpSettings;

/// Why the API state could not be built.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// The accounts file.
    #[error(transparent)]
    Users(#[from] UsersError),
    /// The `/metrics` scrape token file.
    #[error("cannot read the metrics token file {}: {source}", path.display())]
    MetricsToken {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

/// What the handlers share. Cheap to clone.
#[derive(Clone)]
pub struct AppState {
    service: CaptureService,
    store: Store,
    shutdown: Arc<watch::Sender<bool>>,
    auth: Arc<Authenticator>,
    metrics: Arc<Metrics>,
    openapi: Arc<OnceLock<String>>,
    /// Password checks allowed at once: a flood of logins queues instead of taking every core
    /// from capture (each argon2 check is tens of milliseconds of CPU).
    login_slots: Arc<tokio::sync::Semaphore>,
    /// Capture listings as sent, while the index is unchanged.
    listings: Arc<ListingCache>,
    /// The simulated booth's fault switches (`/api/v1/sim/faults`); `None` on a real booth.
    sim_faults: Option<SimFaults>,
}

impl std::fmt::Debug for AppState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AppState")
            .field("auth_required", &self.auth_required())
            .finish_non_exhaustive()
    }
}

impl AppState {
    /// State for `service` and `store` with [`HttpSettings::default`]. If the accounts file of
    /// the store cannot be read, authentication is enforced with no usable account (fail closed;
    /// the cause is logged) — use [`AppState::with_settings`] to see the error.
    pub fn new(service: CaptureService, store: Store) -> Self {
        let settings = HttpSettings::default();
        match Self::with_settings(service.clone(), store.clone(), &settings) {
            Ok(state) => state,
            Err(e) => {
                tracing::error!("{e}: every request but /healthz will be refused");
                let auth = Authenticator::closed(
                    store.root(),
                    settings.session_ttl(),
                    settings.secure_cookies,
                );
                Self::build(service, store, auth)
            }
        }
    }

    /// State for `service` and `store` with `settings`; reads the accounts of the store's data
    /// folder (authentication is enforced when there is at least one). Must be called inside a
    /// Tokio runtime: it starts the task feeding `/metrics` from the service's events.
    pub fn with_settings(
        service: CaptureService,
        store: Store,
        settings: &HttpSettings,
    ) -> Result<Self, StateError> {
        let mut auth = Authenticator::load(
            store.root(),
            settings.session_ttl(),
            settings.secure_cookies,
        )?;
        if let Some(path) = &settings.metrics_token_file {
            let token = std::fs::read_to_string(path)
                .map_err(|source| StateError::MetricsToken {
                    path: path.clone(),
                    source,
                })?
                .trim()
                .to_owned();
            if token.is_empty() {
                return Err(StateError::MetricsToken {
                    path: path.clone(),
                    source: std::io::Error::other("the file is empty"),
                });
            }
            auth.set_metrics_token(token);
        }
        Ok(Self::build(service, store, auth))
    }

    fn build(service: CaptureService, store: Store, auth: Authenticator) -> Self {
        let metrics = Arc::new(Metrics::default());
        match tokio::runtime::Handle::try_current() {
            Ok(runtime) => {
                runtime.spawn(crate::metrics::collect(
                    metrics.clone(),
                    service.subscribe(),
                    store.clone(),
                ));
            }
            Err(_) => tracing::warn!(
                "API state built outside a Tokio runtime: /metrics will not count capture events"
            ),
        }
        Self {
            service,
            store,
            shutdown: Arc::new(watch::Sender::new(false)),
            auth: Arc::new(auth),
            metrics,
            openapi: Arc::new(OnceLock::new()),
            login_slots: Arc::new(tokio::sync::Semaphore::new(LOGIN_CONCURRENCY)),
            listings: Arc::default(),
            sim_faults: None,
        }
    }

    /// Serves the simulated booth's fault switches on `/api/v1/sim/faults` (without this, the
    /// route answers 404 `not_simulated`).
    pub fn with_sim_faults(mut self, faults: SimFaults) -> Self {
        self.sim_faults = Some(faults);
        self
    }

    /// Ends every open event stream (call before a graceful shutdown, which waits for open
    /// connections).
    pub fn close_streams(&self) {
        self.shutdown.send_replace(true);
    }

    /// Whether requests need a login now (the data folder has accounts, or the API listens
    /// beyond loopback).
    pub fn auth_required(&self) -> bool {
        self.auth.enforced()
    }

    /// Refuses a non-loopback `addr` unless authentication is required; once a non-loopback
    /// address is accepted, authentication stays enforced even if every account is removed.
    pub fn check_listen(&self, addr: SocketAddr) -> Result<(), ListenError> {
        if addr.ip().is_loopback() {
            Ok(())
        } else if self.auth_required() {
            self.auth.enforce_always();
            Ok(())
        } else {
            Err(ListenError::NotLoopback(addr))
        }
    }

    pub(crate) fn auth(&self) -> &Authenticator {
        &self.auth
    }

    pub(crate) fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    pub(crate) fn store(&self) -> &Store {
        &self.store
    }
}

/// Password checks run at once (see `AppState::login_slots`).
const LOGIN_CONCURRENCY: usize = 1;

/// Default page size of `GET /api/v1/captures`.
const DEFAULT_LIMIT: u32 = 50;

/// The API's description (paths are added by the router).
#[derive(OpenApi)]
#[openapi(
    info(
        title = "rigd",
        description = "HTTP API of the structured-light face-capture daemon. Errors are \
                       `{\"error\": {\"code\", \"message\"}}`. When accounts exist, every route \
                       but `/healthz` and `/api/v1/login` needs the `rigd_session` cookie from \
                       `POST /api/v1/login`."
    ),
    tags(
        (name = "captures", description = "Trigger, browse, download and delete captures"),
        (name = "browse", description = "Subjects and sessions"),
        (name = "live", description = "Status and the live event stream"),
        (name = "auth", description = "Login sessions"),
        (name = "sim", description = "Fault rehearsal on the simulated booth (`rigd serve --simulate` only)"),
        (name = "ops", description = "Health, metrics, this document")
    )
)]
struct ApiDoc;

/// Every route, documented.
fn api_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(crate::ui::index))
        .routes(routes!(healthz))
        .routes(routes!(metrics))
        .routes(routes!(openapi_json))
        .routes(routes!(status))
        .routes(routes!(login))
        .routes(routes!(logout))
        .routes(routes!(session))
        .routes(routes!(list_captures, trigger))
        .routes(routes!(get_capture, delete_capture))
        .routes(routes!(crate::files::get_file))
        .routes(routes!(crate::files::get_archive))
        .routes(routes!(list_subjects))
        .routes(routes!(list_sessions))
        .routes(routes!(events))
        .routes(routes!(sim_faults, inject_sim_fault))
}

/// The OpenAPI document of the API (what `GET /api/v1/openapi.json` serves).
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (_, api) = api_router().split_for_parts();
    tidy_openapi(api)
}

/// Axum's catch-all `{*name}` is OpenAPI's `{name}`.
fn tidy_openapi(mut api: utoipa::openapi::OpenApi) -> utoipa::openapi::OpenApi {
    api.paths.paths = std::mem::take(&mut api.paths.paths)
        .into_iter()
        .map(|(path, item)| (path.replace("{*", "{"), item))
        .collect();
    api
}

/// The API router: every route, the auth and metrics middleware, typed 404/405 bodies.
pub fn router(state: AppState) -> Router {
    let (routes, api) = api_router().split_for_parts();
    let json = tidy_openapi(api)
        .to_pretty_json()
        .unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"));
    let _ = state.openapi.set(json);
    routes
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            crate::auth::authenticate,
        ))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            crate::metrics::track_requests,
        ))
        .with_state(state)
}

async fn not_found() -> ApiError {
    ApiError::not_found("no such route")
}

async fn method_not_allowed() -> ApiError {
    ApiError {
        status: StatusCode::METHOD_NOT_ALLOWED,
        code: "method_not_allowed",
        message: "method not allowed on this route".into(),
    }
}

/// Liveness (never needs a login).
#[utoipa::path(get, path = "/healthz", tag = "ops",
    responses((status = 200, description = "The daemon is up", body = dto::Health)))]
async fn healthz() -> Json<dto::Health> {
    Json(dto::Health { status: "ok" })
}

/// Prometheus metrics (text exposition format). With authentication enforced it needs a
/// session, a loopback client, or the scrape token (`Authorization: Bearer TOKEN`, from
/// `[http] metrics_token_file`).
#[utoipa::path(get, path = "/metrics", tag = "ops",
    responses((status = 200, description = "Prometheus text format 0.0.4", content_type = "text/plain; version=0.0.4", body = String),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn metrics(State(state): State<AppState>) -> Response {
    let status = state.service.status();
    let store = state.store.clone();
    let count = tokio::task::spawn_blocking(move || store.count(&CaptureFilter::default()))
        .await
        .ok()
        .and_then(Result::ok);
    let text = state.metrics.render(&status, count);
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        text,
    )
        .into_response()
}

/// This document.
#[utoipa::path(get, path = "/api/v1/openapi.json", tag = "ops",
    responses((status = 200, description = "OpenAPI 3.1 document", content_type = "application/json", body = Object)))]
async fn openapi_json(State(state): State<AppState>) -> Response {
    let json = state.openapi.get().cloned().unwrap_or_default();
    (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        json,
    )
        .into_response()
}

/// Devices, capture state, last error.
#[utoipa::path(get, path = "/api/v1/status", tag = "live",
    responses((status = 200, description = "Service status", body = dto::Status),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn status(State(state): State<AppState>) -> Json<dto::Status> {
    Json(dto::Status::from(&state.service.status()))
}

/// Runs a store call on a blocking thread.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
}

/// A path parameter, or a typed 400 (e.g. invalid percent-encoding).
pub(crate) fn path_param<T>(path: Result<Path<T>, PathRejection>) -> Result<T, ApiError> {
    path.map(|Path(v)| v)
        .map_err(|e| ApiError::bad_request("invalid_path", e.body_text()))
}

pub(crate) fn parse_id(raw: &str) -> Result<CaptureId, ApiError> {
    CaptureId::new(raw).map_err(|e| ApiError::bad_request("invalid_id", e.to_string()))
}

fn parse_subject(raw: String) -> Result<SubjectId, ApiError> {
    SubjectId::new(raw).map_err(|e| ApiError::bad_request("invalid_subject", e.to_string()))
}

/// Longest login body read.
const MAX_LOGIN_BODY: usize = 16 * 1024;

/// Logs in; sets the HttpOnly, SameSite=Strict `rigd_session` cookie. After 5 failures for an
/// account name or from a client address, attempts for it are refused (429, `Retry-After`) for
/// a back-off that doubles with each further failure, up to 15 minutes.
#[utoipa::path(post, path = "/api/v1/login", tag = "auth", request_body = dto::Login,
    responses((status = 200, description = "Logged in (Set-Cookie: rigd_session)", body = dto::Me),
              (status = 400, description = "Malformed body", body = ErrorBody),
              (status = 401, description = "Wrong name or password", body = ErrorBody),
              (status = 429, description = "Too many failed logins (`too_many_attempts`); see Retry-After", body = ErrorBody)))]
async fn login(State(state): State<AppState>, request: Request) -> Result<Response, ApiError> {
    let peer = crate::auth::peer(&request);
    let body = axum::body::to_bytes(request.into_body(), MAX_LOGIN_BODY)
        .await
        .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?;
    let login: dto::Login = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?;
    let keys = crate::auth::throttle_keys(&login.name, peer);
    if let Some(wait) = state.auth.login_wait(&keys) {
        return Ok(too_many_attempts(wait));
    }
    let _slot = state
        .login_slots
        .acquire()
        .await
        .map_err(ApiError::internal)?;
    let auth = state.auth.clone();
    let outcome = blocking(move || auth.login(&login.name, &login.password)).await;
    match &outcome {
        Err(e) if e.code == "invalid_credentials" => state.auth.login_outcome(&keys, false),
        Ok(_) => state.auth.login_outcome(&keys, true),
        Err(_) => {}
    }
    let (token, name, role) = outcome?;
    let cookie =
        HeaderValue::from_str(&state.auth.session_cookie(&token)).map_err(ApiError::internal)?;
    Ok((
        [(header::SET_COOKIE, cookie)],
        Json(dto::Me {
            auth_required: state.auth_required(),
            name: Some(name.to_string()),
            role: Some(role.to_string()),
        }),
    )
        .into_response())
}

/// 429 `too_many_attempts` with `Retry-After` (whole seconds, rounded up).
fn too_many_attempts(wait: std::time::Duration) -> Response {
    let seconds = wait.as_secs() + u64::from(wait.subsec_nanos() > 0);
    let mut response = ApiError {
        status: StatusCode::TOO_MANY_REQUESTS,
        code: "too_many_attempts",
        message: format!(
            "too many failed logins for this account or from this address; retry in {seconds} s"
        ),
    }
    .into_response();
    response
        .headers_mut()
        .insert(header::RETRY_AFTER, HeaderValue::from(seconds));
    response
}

/// Ends the caller's session and clears its cookie.
#[utoipa::path(post, path = "/api/v1/logout", tag = "auth",
    responses((status = 204, description = "Logged out"),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn logout(State(state): State<AppState>, headers: axum::http::HeaderMap) -> Response {
    if let Some(token) = crate::auth::session_token(&headers) {
        state.auth.logout(&token);
    }
    let cleared = HeaderValue::from_str(&state.auth.cleared_cookie())
        .unwrap_or_else(|_| HeaderValue::from_static("rigd_session=; Max-Age=0"));
    (StatusCode::NO_CONTENT, [(header::SET_COOKIE, cleared)]).into_response()
}

/// Who the caller is.
#[utoipa::path(get, path = "/api/v1/session", tag = "auth",
    responses((status = 200, description = "The caller", body = dto::Me),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn session(
    State(state): State<AppState>,
    Extension(caller): Extension<Caller>,
) -> Json<dto::Me> {
    let (name, role) = match caller {
        Caller::Open => (None, None),
        Caller::User { name, role } => (Some(name.to_string()), Some(role.to_string())),
    };
    Json(dto::Me {
        auth_required: state.auth_required(),
        name,
        role,
    })
}

#[derive(Debug, serde::Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
struct TriggerBody {
    /// Subject of the capture (default: the daemon's default subject).
    subject: Option<String>,
}

/// Triggers a capture (role `operator`).
#[utoipa::path(post, path = "/api/v1/captures", tag = "captures",
    request_body(content = Option<TriggerBody>, description = "Optional; empty body for the default subject"),
    responses((status = 202, description = "Capture started; follow the event stream", body = dto::Triggered),
              (status = 400, description = "Malformed body or subject", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 409, description = "A capture is in progress", body = ErrorBody),
              (status = 503, description = "A device is down", body = ErrorBody),
              (status = 507, description = "Disk floor reached", body = ErrorBody)))]
async fn trigger(
    State(state): State<AppState>,
    Extension(caller): Extension<Caller>,
    body: Bytes,
) -> Result<Response, ApiError> {
    caller.require(UserRole::Operator)?;
    let subject = if body.iter().all(u8::is_ascii_whitespace) {
        None
    } else {
        let parsed: TriggerBody = serde_json::from_slice(&body)
            .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?;
        parsed.subject.map(parse_subject).transpose()?
    };
    let id = state.service.trigger(subject).await?;
    let url = dto::capture_url(id.as_str());
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, url.clone())],
        Json(dto::Triggered {
            id: id.to_string(),
            url,
        }),
    )
        .into_response())
}

/// Filters and paging of the capture list.
#[derive(Debug, serde::Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
struct ListParams {
    /// Only this subject.
    subject: Option<String>,
    /// Only this session.
    session: Option<String>,
    /// Created at or after (`YYYY-MM-DD` or `YYYY-MM-DDTHH:MM:SS[.mmm]Z`, UTC).
    from: Option<String>,
    /// Created strictly before (same forms).
    before: Option<String>,
    /// Page size, 1..=1000 (default 50).
    limit: Option<String>,
    /// The `next` cursor of the previous page.
    after: Option<String>,
}

fn non_empty(v: Option<String>) -> Option<String> {
    v.filter(|s| !s.is_empty())
}

fn parse_time(raw: Option<String>) -> Result<Option<Timestamp>, ApiError> {
    non_empty(raw)
        .map(|s| {
            s.parse::<Timestamp>()
                .map_err(|e| ApiError::bad_request("invalid_date", e.to_string()))
        })
        .transpose()
}

impl ListParams {
    fn into_request(self) -> Result<(CaptureFilter, PageRequest), ApiError> {
        let filter = CaptureFilter {
            subject: non_empty(self.subject).map(parse_subject).transpose()?,
            session: non_empty(self.session)
                .map(|s| {
                    SessionId::new(s)
                        .map_err(|e| ApiError::bad_request("invalid_session", e.to_string()))
                })
                .transpose()?,
            created_from: parse_time(self.from)?,
            created_before: parse_time(self.before)?,
        };
        if let (Some(from), Some(before)) = (filter.created_from, filter.created_before)
            && from >= before
        {
            return Err(ApiError::bad_request(
                "invalid_date",
                "`from` must be earlier than `before`",
            ));
        }
        let limit = match non_empty(self.limit) {
            None => DEFAULT_LIMIT,
            Some(raw) => match raw.parse::<u32>() {
                Ok(n) if (1..=MAX_PAGE_LIMIT).contains(&n) => n,
                _ => {
                    return Err(ApiError::bad_request(
                        "invalid_limit",
                        format!("limit must be an integer in 1..={MAX_PAGE_LIMIT}"),
                    ));
                }
            },
        };
        let after = non_empty(self.after)
            .map(|raw| {
                raw.parse::<PageCursor>()
                    .map_err(|e| ApiError::bad_request("invalid_cursor", e.to_string()))
            })
            .transpose()?;
        Ok((filter, PageRequest { limit, after }))
    }
}

/// Captures, newest first, filtered and paged by cursor.
#[utoipa::path(get, path = "/api/v1/captures", tag = "captures", params(ListParams),
    responses((status = 200, description = "One page", body = dto::CapturePage),
              (status = 400, description = "Invalid filter, limit or cursor", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn list_captures(
    State(state): State<AppState>,
    params: Result<Query<ListParams>, QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(params) =
        params.map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?;
    let (filter, request) = params.into_request()?;
    // The parsed query, so that equivalent spellings share one kept answer.
    let query = format!("{filter:?} {request:?}");
    // Read before the query: an answer is kept under the generation it may be older than.
    let generation = state.store.index_generation();
    let body = match state.listings.get(generation, &query) {
        Some(body) => body,
        None => {
            let store = state.store.clone();
            let page = blocking(move || Ok(store.list(&filter, &request)?)).await?;
            let body = Bytes::from(
                serde_json::to_vec(&dto::CapturePage::from(&page)).map_err(ApiError::internal)?,
            );
            state.listings.put(generation, query, body.clone());
            body
        }
    };
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static(mime::APPLICATION_JSON.as_ref()),
        )],
        body,
    )
        .into_response())
}

/// One capture with its files.
#[utoipa::path(get, path = "/api/v1/captures/{id}", tag = "captures",
    params(("id" = String, Path, description = "Capture id (`YYYYMMDDTHHMMSSZ-xxxxxx`)")),
    responses((status = 200, description = "The capture", body = dto::Capture),
              (status = 400, description = "Invalid id", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 404, description = "No such capture", body = ErrorBody)))]
async fn get_capture(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<dto::Capture>, ApiError> {
    let id = parse_id(&path_param(path)?)?;
    let store = state.store.clone();
    let record = blocking(move || Ok(store.get(&id)?)).await?;
    Ok(Json(dto::Capture::from(&record)))
}

/// Deletes a capture (role `admin`).
#[utoipa::path(delete, path = "/api/v1/captures/{id}", tag = "captures",
    params(("id" = String, Path, description = "Capture id")),
    responses((status = 204, description = "Deleted"),
              (status = 400, description = "Invalid id", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 403, description = "Needs the admin role", body = ErrorBody),
              (status = 404, description = "No such capture", body = ErrorBody)))]
async fn delete_capture(
    State(state): State<AppState>,
    Extension(caller): Extension<Caller>,
    path: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    caller.require(UserRole::Admin)?;
    let id = parse_id(&path_param(path)?)?;
    let store = state.store.clone();
    blocking(move || Ok(store.delete(&id)?)).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// Subjects with their capture and session counts.
#[utoipa::path(get, path = "/api/v1/subjects", tag = "browse",
    responses((status = 200, description = "By subject id", body = dto::SubjectList),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn list_subjects(State(state): State<AppState>) -> Result<Json<dto::SubjectList>, ApiError> {
    let store = state.store.clone();
    let subjects = blocking(move || Ok(store.subjects()?)).await?;
    Ok(Json(dto::SubjectList {
        items: subjects.iter().map(dto::Subject::from).collect(),
    }))
}

/// Sessions of a subject, newest first.
#[utoipa::path(get, path = "/api/v1/subjects/{subject}/sessions", tag = "browse",
    params(("subject" = String, Path, description = "Subject id")),
    responses((status = 200, description = "Newest first (empty for an unknown subject)", body = dto::SessionList),
              (status = 400, description = "Invalid subject", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn list_sessions(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<dto::SessionList>, ApiError> {
    let subject = parse_subject(path_param(path)?)?;
    let store = state.store.clone();
    let sessions = blocking(move || Ok(store.sessions(&subject)?)).await?;
    Ok(Json(dto::SessionList {
        items: sessions.iter().map(dto::Session::from).collect(),
    }))
}

/// Live events (server-sent events): `capture_started`, `frames_grabbed`, `capture_stored`,
/// `capture_failed`, `device_down`, `device_up`; a client that falls behind gets `lagged` and
/// loses the oldest events (capture never waits for a client).
#[utoipa::path(get, path = "/api/v1/events", tag = "live",
    responses((status = 200, description = "text/event-stream; each event's data is the JSON of the service event", content_type = "text/event-stream", body = String),
              (status = 401, description = "Not logged in", body = ErrorBody)))]
async fn events(State(state): State<AppState>) -> Response {
    let stream = crate::events::sse(state.service.subscribe(), state.shutdown.subscribe());
    Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response()
}

fn simulated(state: &AppState) -> Result<&SimFaults, ApiError> {
    state.sim_faults.as_ref().ok_or_else(|| ApiError {
        status: StatusCode::NOT_FOUND,
        code: "not_simulated",
        message: "fault injection exists on the simulated booth only (rigd serve --simulate)"
            .into(),
    })
}

/// The simulated booth's fault switches.
#[utoipa::path(get, path = "/api/v1/sim/faults", tag = "sim",
    responses((status = 200, description = "The switches now", body = dto::SimFaultState),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 404, description = "Not the simulated booth (`not_simulated`)", body = ErrorBody)))]
async fn sim_faults(State(state): State<AppState>) -> Result<Json<dto::SimFaultState>, ApiError> {
    Ok(Json(dto::SimFaultState::from(&simulated(&state)?.state())))
}

/// Injects a fault into the simulated booth (role `admin`), now or after a number of camera
/// grabs (to land mid-capture). Faults: `camera_gone`, `camera_back`, `projector_gone`,
/// `projector_back`, `flip_stall`, `flip_ok`, `wrong_slide`, `right_slide`, `clear`. The daemon
/// reacts as to the real thing: the capture in flight fails, `/api/v1/status` and the event
/// stream report the device, triggers are refused until it is back. The pedal's faults are
/// rehearsed with `rigd pedal-sim` (`unplug`, `replug`, `stall`, `fault`).
#[utoipa::path(post, path = "/api/v1/sim/faults", tag = "sim", request_body = dto::InjectFault,
    responses((status = 200, description = "Injected (or armed); the switches now", body = dto::SimFaultState),
              (status = 400, description = "Unknown fault or malformed body", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 403, description = "Needs the admin role", body = ErrorBody),
              (status = 404, description = "Not the simulated booth (`not_simulated`)", body = ErrorBody)))]
async fn inject_sim_fault(
    State(state): State<AppState>,
    Extension(caller): Extension<Caller>,
    body: Bytes,
) -> Result<Json<dto::SimFaultState>, ApiError> {
    caller.require(UserRole::Admin)?;
    let faults = simulated(&state)?;
    let request: dto::InjectFault = serde_json::from_slice(&body)
        .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?;
    let fault: SimFault = request
        .fault
        .parse()
        .map_err(|e: rig_hal::sim::UnknownSimFault| {
            ApiError::bad_request("invalid_fault", e.to_string())
        })?;
    let after = request.after_grabs.unwrap_or(0);
    tracing::warn!(%fault, after_grabs = after, "simulated fault injected");
    faults.arm(fault, after);
    Ok(Json(dto::SimFaultState::from(&faults.state())))
}
