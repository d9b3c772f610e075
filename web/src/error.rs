//! API errors and their JSON body `{"error": {"code", "message"}}`.

use axum::Json;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use rig_capture::TriggerError;
use rig_store::StoreError;

/// An error answered to an API client.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// Stable machine-readable code.
    pub code: &'static str,
    /// Human-readable message.
    pub message: String,
}

impl ApiError {
    /// A 400 with `code`.
    pub fn bad_request(code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status: StatusCode::BAD_REQUEST,
            code,
            message: message.into(),
        }
    }

    /// A 404.
    pub fn not_found(message: impl Into<String>) -> Self {
        Self {
            status: StatusCode::NOT_FOUND,
            code: "not_found",
            message: message.into(),
        }
    }

    /// A 401 with `code` (no or expired session, wrong credentials).
    pub fn unauthorized(code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status: StatusCode::UNAUTHORIZED,
            code,
            message: message.into(),
        }
    }

    /// A 403: the caller's role may not do this.
    pub fn forbidden(message: impl Into<String>) -> Self {
        Self {
            status: StatusCode::FORBIDDEN,
            code: "forbidden",
            message: message.into(),
        }
    }

    /// A 500 (the details go to the log, not the client).
    pub fn internal(message: impl std::fmt::Display) -> Self {
        tracing::error!("internal error: {message}");
        Self {
            status: StatusCode::INTERNAL_SERVER_ERROR,
            code: "internal",
            message: "internal error (see the daemon log)".into(),
        }
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        let (status, code) = match &e {
            StoreError::NotFound(_) | StoreError::FileNotFound { .. } => {
                (StatusCode::NOT_FOUND, "not_found")
            }
            StoreError::InvalidFileName { .. } | StoreError::ReservedFileName(_) => {
                (StatusCode::BAD_REQUEST, "invalid_file_name")
            }
            StoreError::InvalidSubjectId { .. } => (StatusCode::BAD_REQUEST, "invalid_subject"),
            StoreError::InvalidSessionId { .. } => (StatusCode::BAD_REQUEST, "invalid_session"),
            StoreError::InvalidCaptureId { .. } => (StatusCode::BAD_REQUEST, "invalid_id"),
            StoreError::InvalidCursor(_) => (StatusCode::BAD_REQUEST, "invalid_cursor"),
            StoreError::InvalidPageLimit(_) => (StatusCode::BAD_REQUEST, "invalid_limit"),
            StoreError::InvalidTimestamp(_) => (StatusCode::BAD_REQUEST, "invalid_date"),
            StoreError::LowDiskSpace { .. } | StoreError::DiskFull { .. } => {
                (StatusCode::INSUFFICIENT_STORAGE, "disk_full")
            }
            StoreError::Corrupt { .. } => (StatusCode::INTERNAL_SERVER_ERROR, "corrupt"),
            _ => return ApiError::internal(&e),
        };
        Self {
            status,
            code,
            message: e.to_string(),
        }
    }
}

impl From<TriggerError> for ApiError {
    fn from(e: TriggerError) -> Self {
        let (status, code) = match &e {
            TriggerError::Busy => (StatusCode::CONFLICT, "busy"),
            TriggerError::DeviceDown(_) => (StatusCode::SERVICE_UNAVAILABLE, "device_down"),
            TriggerError::Stopped => (StatusCode::SERVICE_UNAVAILABLE, "stopped"),
            TriggerError::StoreFull { .. } => (StatusCode::INSUFFICIENT_STORAGE, "store_full"),
            TriggerError::Store(_) => (StatusCode::INSUFFICIENT_STORAGE, "store"),
        };
        Self {
            status,
            code,
            message: e.to_string(),
        }
    }
}

/// The body of every error answer: `{"error": {"code": "...", "message": "..."}}`.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// What went wrong.
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code (`invalid_id`, `not_found`, `busy`, `unauthenticated`, …).
    pub code: String,
    /// Human-readable message.
    pub message: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_owned(),
                message: self.message,
            },
        };
        (self.status, Json(body)).into_response()
    }
}
