//! The router and its handlers. Store calls (SQLite, files) run on blocking threads.

use crate::dto;
use crate::error::ApiError;
use axum::body::{Body, Bytes};
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use futures_util::Stream;
use rig_capture::CaptureService;
use rig_store::{
    CaptureFilter, CaptureId, FileName, MAX_PAGE_LIMIT, PageCursor, PageRequest, Store, SubjectId,
};
use std::convert::Infallible;
use std::sync::Arc;
use tokio::sync::{broadcast, watch};

/// What the handlers share.
#[derive(Clone)]
pub struct AppState {
    service: CaptureService,
    store: Store,
    shutdown: Arc<watch::Sender<bool>>,
}

impl std::fmt::Debug for AppState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AppState").finish_non_exhaustive()
    }
}

impl AppState {
    /// State for `service` and `store`.
    pub fn new(service: CaptureService, store: Store) -> Self {
        Self {
            service,
            store,
            shutdown: Arc::new(watch::Sender::new(false)),
        }
    }

    /// Ends every open event stream (call before a graceful shutdown, which waits for open
    /// connections).
    pub fn close_streams(&self) {
        self.shutdown.send_replace(true);
    }
}

/// Default page size of `GET /api/v1/captures`.
const DEFAULT_LIMIT: u32 = 50;

/// The API router.
pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/api/v1/status", get(status))
        .route("/api/v1/captures", get(list_captures).post(trigger))
        .route(
            "/api/v1/captures/{id}",
            get(get_capture).delete(delete_capture),
        )
        .route("/api/v1/captures/{id}/files/{*name}", get(get_file))
        .route("/api/v1/events", get(events))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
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

async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({"status": "ok"}))
}

async fn status(State(state): State<AppState>) -> Json<serde_json::Value> {
    Json(dto::status(&state.service.status()))
}

/// Runs a store call on a blocking thread.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(ApiError::internal)?
}

/// A path parameter, or a typed 400 (e.g. invalid percent-encoding).
fn path_param<T>(path: Result<Path<T>, PathRejection>) -> Result<T, ApiError> {
    path.map(|Path(v)| v)
        .map_err(|e| ApiError::bad_request("invalid_path", e.body_text()))
}

fn parse_id(raw: &str) -> Result<CaptureId, ApiError> {
    CaptureId::new(raw).map_err(|e| ApiError::bad_request("invalid_id", e.to_string()))
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct TriggerBody {
    subject: Option<String>,
}

async fn trigger(State(state): State<AppState>, body: Bytes) -> Result<Response, ApiError> {
    let subject = if body.iter().all(u8::is_ascii_whitespace) {
        None
    } else {
        let parsed: TriggerBody = serde_json::from_slice(&body)
            .map_err(|e| ApiError::bad_request("invalid_body", e.to_string()))?;
        match parsed.subject {
            Some(s) => Some(
                SubjectId::new(s)
                    .map_err(|e| ApiError::bad_request("invalid_subject", e.to_string()))?,
            ),
            None => None,
        }
    };
    let id = state.service.trigger(subject).await?;
    let url = dto::capture_url(id.as_str());
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, url.clone())],
        Json(serde_json::json!({"id": id.as_str(), "url": url})),
    )
        .into_response())
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ListParams {
    subject: Option<String>,
    limit: Option<String>,
    after: Option<String>,
}

async fn list_captures(
    State(state): State<AppState>,
    params: Result<Query<ListParams>, QueryRejection>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let Query(params) =
        params.map_err(|e| ApiError::bad_request("invalid_query", e.body_text()))?;
    let mut filter = CaptureFilter::default();
    if let Some(s) = params.subject.filter(|s| !s.is_empty()) {
        filter.subject = Some(
            SubjectId::new(s)
                .map_err(|e| ApiError::bad_request("invalid_subject", e.to_string()))?,
        );
    }
    let limit = match params.limit.as_deref() {
        None | Some("") => DEFAULT_LIMIT,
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
    let after = match params.after.as_deref() {
        None | Some("") => None,
        Some(raw) => Some(
            raw.parse::<PageCursor>()
                .map_err(|e| ApiError::bad_request("invalid_cursor", e.to_string()))?,
        ),
    };
    let store = state.store.clone();
    let page = blocking(move || Ok(store.list(&filter, &PageRequest { limit, after })?)).await?;
    Ok(Json(dto::page(&page)))
}

async fn get_capture(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Json<serde_json::Value>, ApiError> {
    let id = parse_id(&path_param(path)?)?;
    let store = state.store.clone();
    let record = blocking(move || Ok(store.get(&id)?)).await?;
    Ok(Json(dto::record(&record)))
}

async fn delete_capture(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let id = parse_id(&path_param(path)?)?;
    let store = state.store.clone();
    blocking(move || Ok(store.delete(&id)?)).await?;
    Ok(StatusCode::NO_CONTENT)
}

async fn get_file(
    State(state): State<AppState>,
    path: Result<Path<(String, String)>, PathRejection>,
) -> Result<Response, ApiError> {
    let (raw_id, raw_name) = path_param(path)?;
    let id = parse_id(&raw_id)?;
    let name = FileName::new(raw_name)
        .map_err(|e| ApiError::bad_request("invalid_file_name", e.to_string()))?;
    let store = state.store.clone();
    let (file, entry) = blocking(move || Ok(store.open_file(&id, name.as_str())?)).await?;
    let stream = tokio_util::io::ReaderStream::new(tokio::fs::File::from_std(file));
    Ok((
        [
            (header::CONTENT_TYPE, entry.content_type.clone()),
            (header::CONTENT_LENGTH, entry.size.to_string()),
            (
                header::CACHE_CONTROL,
                "private, max-age=31536000, immutable".to_owned(),
            ),
        ],
        Body::from_stream(stream),
    )
        .into_response())
}

async fn events(
    State(state): State<AppState>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let receiver = state.service.subscribe();
    let closing = state.shutdown.subscribe();
    let stream =
        futures_util::stream::unfold((receiver, closing), |(mut rx, mut closing)| async move {
            if *closing.borrow_and_update() {
                return None;
            }
            let received = tokio::select! {
                r = rx.recv() => r,
                _ = closing.changed() => return None,
            };
            let event = match received {
                Ok(ev) => {
                    let kind = match &ev {
                        rig_capture::ServiceEvent::CaptureStarted { .. } => "capture_started",
                        rig_capture::ServiceEvent::FramesGrabbed { .. } => "frames_grabbed",
                        rig_capture::ServiceEvent::CaptureStored { .. } => "capture_stored",
                        rig_capture::ServiceEvent::CaptureFailed { .. } => "capture_failed",
                        rig_capture::ServiceEvent::DeviceDown { .. } => "device_down",
                        rig_capture::ServiceEvent::DeviceUp { .. } => "device_up",
                    };
                    let data = serde_json::to_string(&ev).unwrap_or_else(|_| "{}".into());
                    Event::default().event(kind).data(data)
                }
                Err(broadcast::error::RecvError::Lagged(missed)) => Event::default()
                    .event("lagged")
                    .data(serde_json::json!({"type": "lagged", "missed": missed}).to_string()),
                Err(broadcast::error::RecvError::Closed) => return None,
            };
            Some((Ok(event), (rx, closing)))
        });
    Sse::new(stream).keep_alive(KeepAlive::default())
}
