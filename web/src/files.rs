//! Downloads: one file of a capture (with its manifest content type and `Range` support), and the
//! whole capture as one streamed tar archive.
//!
//! The URL's file name is only ever looked up in the capture's manifest; the path on disk comes
//! from the manifest entry (see `rig_store::Store::locate_file`), so `..`, absolute paths or
//! encoded separators cannot reach anything else: they are not names of the manifest.

use std::io::{self, Write};

use axum::body::{Body, Bytes};
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use rig_store::FileName;
use tokio::sync::mpsc;
use tower::ServiceExt;
use tower_http::services::ServeFile;

use crate::error::{ApiError, ErrorBody};
use crate::routes::{AppState, blocking, parse_id, path_param};

/// Bytes the archive writer hands to the HTTP body at a time.
const ARCHIVE_CHUNK: usize = 256 * 1024;
/// Chunks buffered between the archive writer and a slow client.
const ARCHIVE_QUEUE: usize = 4;

/// One file of a capture. `Range: bytes=...` gets `206 Partial Content` (a range past the end
/// gets `416` with `Content-Range: bytes */<size>`); `HEAD` gives the headers only.
#[utoipa::path(get, path = "/api/v1/captures/{id}/files/{*name}", tag = "captures",
    params(("id" = String, Path, description = "Capture id"),
           ("name" = String, Path, description = "File name as listed in the capture (may contain `/`)"),
           ("Range" = Option<String>, Header, description = "e.g. `bytes=0-1023`")),
    responses((status = 200, description = "The file, with its content type", content_type = "application/octet-stream", body = Vec<u8>),
              (status = 206, description = "The requested range", body = Vec<u8>),
              (status = 400, description = "Invalid id or file name", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 404, description = "No such capture or file", body = ErrorBody),
              (status = 416, description = "Range not satisfiable")))]
pub(crate) async fn get_file(
    State(state): State<AppState>,
    path: Result<Path<(String, String)>, PathRejection>,
    request: Request,
) -> Result<Response, ApiError> {
    let (raw_id, raw_name) = path_param(path)?;
    let id = parse_id(&raw_id)?;
    let name = FileName::new(raw_name)
        .map_err(|e| ApiError::bad_request("invalid_file_name", e.to_string()))?;
    let store = state.store().clone();
    let (file_path, entry) = blocking(move || Ok(store.locate_file(&id, name.as_str())?)).await?;
    let mime: mime::Mime = entry
        .content_type
        .parse()
        .unwrap_or(mime::APPLICATION_OCTET_STREAM);
    let mut response = match ServeFile::new_with_mime(&file_path, &mime)
        .oneshot(request)
        .await
    {
        Ok(r) => r.map(Body::new),
        Err(infallible) => match infallible {},
    };
    if response.status() == StatusCode::NOT_FOUND {
        // Deleted between the manifest lookup and the open.
        return Err(ApiError::not_found(format!("file {} is gone", entry.name)));
    }
    let headers = response.headers_mut();
    headers.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, max-age=31536000, immutable"),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    Ok(response)
}

/// The whole capture as one tar archive (`<id>/capture.json`, then every file), streamed while
/// each file is checked against its size and SHA-256: a capture found corrupt mid-way ends the
/// stream with an error (the client sees a truncated, failed transfer, never a bad archive
/// that looks whole).
#[utoipa::path(get, path = "/api/v1/captures/{id}/archive", tag = "captures",
    params(("id" = String, Path, description = "Capture id")),
    responses((status = 200, description = "application/x-tar, `<id>.tar`", content_type = "application/x-tar", body = Vec<u8>),
              (status = 400, description = "Invalid id", body = ErrorBody),
              (status = 401, description = "Not logged in", body = ErrorBody),
              (status = 404, description = "No such capture", body = ErrorBody)))]
pub(crate) async fn get_archive(
    State(state): State<AppState>,
    path: Result<Path<String>, PathRejection>,
) -> Result<Response, ApiError> {
    let id = parse_id(&path_param(path)?)?;
    let store = state.store().clone();
    let lookup = id.clone();
    blocking(move || Ok(store.get(&lookup)?)).await?;

    let (tx, mut rx) = mpsc::channel::<Result<Bytes, io::Error>>(ARCHIVE_QUEUE);
    let store = state.store().clone();
    let export_id = id.clone();
    tokio::task::spawn_blocking(move || {
        let writer = ChannelWriter {
            tx: tx.clone(),
            buffer: Vec::with_capacity(ARCHIVE_CHUNK),
        };
        let outcome = store
            .export_tar(&export_id, writer)
            .map_err(|e| io::Error::other(e.to_string()))
            .and_then(|mut w| w.flush());
        if let Err(e) = outcome {
            tracing::warn!(id = %export_id, "archive export ended early: {e}");
            let _ = tx.blocking_send(Err(e));
        }
    });
    let stream = futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx));
    let disposition = HeaderValue::from_str(&format!("attachment; filename=\"{id}.tar\""))
        .map_err(ApiError::internal)?;
    Ok((
        [
            (
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/x-tar"),
            ),
            (header::CONTENT_DISPOSITION, disposition),
        ],
        Body::from_stream(stream),
    )
        .into_response())
}

/// A blocking writer feeding a bounded channel: the exporter runs at the client's pace, and
/// stops (write error) when the client goes away.
struct ChannelWriter {
    tx: mpsc::Sender<Result<Bytes, io::Error>>,
    buffer: Vec<u8>,
}

impl ChannelWriter {
    fn send_buffer(&mut self) -> io::Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let chunk = std::mem::replace(&mut self.buffer, Vec::with_capacity(ARCHIVE_CHUNK));
        self.tx
            .blocking_send(Ok(Bytes::from(chunk)))
            .map_err(|_| io::Error::new(io::ErrorKind::BrokenPipe, "client went away"))
    }
}

impl Write for ChannelWriter {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        self.buffer.extend_from_slice(data);
        if self.buffer.len() >= ARCHIVE_CHUNK {
            self.send_buffer()?;
        }
        Ok(data.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.send_buffer()
    }
}
