//! The JSON shapes of the API (built from the store's and the service's types).

use rig_capture::ServiceStatus;
use rig_store::{CaptureRecord, CaptureSummary, Page};
use serde_json::{Value, json};

/// URL of a capture.
pub fn capture_url(id: &str) -> String {
    format!("/api/v1/captures/{id}")
}

/// `GET /api/v1/status`.
pub fn status(s: &ServiceStatus) -> Value {
    json!({
        "state": s.state,
        "capture": s.capture.as_ref().map(|id| id.as_str()),
        "step": s.step,
        "slide_count": s.slide_count,
        "devices": {
            "camera": {"up": s.camera_up},
            "projector": {"up": s.projector_up},
        },
        "last_error": s.last_error.as_ref().map(|(code, message)| json!({"code": code, "message": message})),
        "stored": s.stored,
        "failed": s.failed,
    })
}

/// One listed capture.
pub fn summary(c: &CaptureSummary) -> Value {
    json!({
        "id": c.id.as_str(),
        "subject": c.subject.as_str(),
        "session": c.session.as_str(),
        "created": c.created.to_rfc3339(),
        "file_count": c.file_count,
        "total_bytes": c.total_bytes,
        "metadata": c.metadata,
        "url": capture_url(c.id.as_str()),
    })
}

/// A page of captures.
pub fn page(p: &Page) -> Value {
    json!({
        "items": p.items.iter().map(summary).collect::<Vec<_>>(),
        "next": p.next.as_ref().map(ToString::to_string),
    })
}

/// One capture with its files.
pub fn record(r: &CaptureRecord) -> Value {
    let id = r.id.as_str();
    json!({
        "id": id,
        "subject": r.subject.as_str(),
        "session": r.session.as_str(),
        "created": r.created.to_rfc3339(),
        "metadata": r.metadata,
        "total_bytes": r.total_bytes(),
        "files": r.files.iter().map(|f| json!({
            "name": f.name.as_str(),
            "size": f.size,
            "content_type": f.content_type,
            "sha256": f.sha256.to_hex(),
            "url": format!("{}/files/{}", capture_url(id), f.name.as_str()),
        })).collect::<Vec<_>>(),
    })
}
