//! The JSON shapes of the API, built from the store's and the service's types. Each is a typed
//! struct so that the OpenAPI document (`/api/v1/openapi.json`) is derived from the same types the
//! handlers serialize.

use rig_capture::ServiceStatus;
use rig_store::{CaptureRecord, CaptureSummary, Page, SessionSummary, SubjectSummary};
use serde::Serialize;
use utoipa::ToSchema;

/// URL of a capture.
pub fn capture_url(id: &str) -> String {
    format!("/api/v1/captures/{id}")
}

/// `GET /healthz`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: &'static str,
}

/// A device's state.
#[derive(Debug, Serialize, ToSchema)]
pub struct DeviceState {
    /// Whether it works.
    pub up: bool,
    /// Why it is down (the failure that took it down); absent while up.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
}

impl DeviceState {
    fn new(up: bool, fault: Option<&String>) -> Self {
        Self {
            up,
            fault: fault.cloned(),
        }
    }
}

/// Free space of the data filesystem against the store's floor.
#[derive(Debug, Serialize, ToSchema)]
pub struct StoreState {
    /// Bytes free (absent: could not be read).
    pub free_bytes: Option<u64>,
    /// The floor below which captures are refused (507 `store_full`).
    pub floor_bytes: u64,
    /// Whether free space is below the floor now.
    pub full: bool,
}

/// The booth's devices.
#[derive(Debug, Serialize, ToSchema)]
pub struct Devices {
    /// The camera.
    pub camera: DeviceState,
    /// The projector.
    pub projector: DeviceState,
    /// Pedal link (absent: no pedal configured).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pedal: Option<DeviceState>,
}

/// A failure with its stable code.
#[derive(Debug, Serialize, ToSchema)]
pub struct Failure {
    /// Stable machine-readable code.
    pub code: String,
    /// Human-readable message.
    pub message: String,
}

/// `GET /api/v1/status`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Status {
    /// `idle`, `capturing`, `decoding` or `storing`.
    pub state: &'static str,
    /// The capture in flight.
    pub capture: Option<String>,
    /// Slide being captured.
    pub step: Option<usize>,
    /// Slides per capture.
    pub slide_count: usize,
    /// Device states.
    pub devices: Devices,
    /// Free space against the floor.
    pub store: StoreState,
    /// The last capture failure.
    pub last_error: Option<Failure>,
    /// Captures stored since start.
    pub stored: u64,
    /// Captures failed since start.
    pub failed: u64,
}

impl From<&ServiceStatus> for Status {
    fn from(s: &ServiceStatus) -> Self {
        Self {
            state: s.state,
            capture: s.capture.as_ref().map(ToString::to_string),
            step: s.step,
            slide_count: s.slide_count,
            devices: Devices {
                camera: DeviceState::new(s.camera_up, s.camera_fault.as_ref()),
                projector: DeviceState::new(s.projector_up, s.projector_fault.as_ref()),
                pedal: s.pedal_up.map(|up| DeviceState::new(up, None)),
            },
            store: StoreState {
                free_bytes: s.store.available_bytes,
                floor_bytes: s.store.floor_bytes,
                full: s.store.below_floor,
            },
            last_error: s.last_error.as_ref().map(|(code, message)| Failure {
                code: code.clone(),
                message: message.clone(),
            }),
            stored: s.stored,
            failed: s.failed,
        }
    }
}

/// `POST /api/v1/captures` answer.
#[derive(Debug, Serialize, ToSchema)]
pub struct Triggered {
    /// The capture's id.
    pub id: String,
    /// Its URL (it exists once the `capture_stored` event came).
    pub url: String,
}

/// One listed capture.
#[derive(Debug, Serialize, ToSchema)]
pub struct Summary {
    /// Capture id (`YYYYMMDDTHHMMSSZ-xxxxxx`).
    pub id: String,
    /// Subject.
    pub subject: String,
    /// Session.
    pub session: String,
    /// Creation time, RFC 3339 UTC.
    pub created: String,
    /// Files besides `capture.json`.
    pub file_count: u64,
    /// Their total size in bytes.
    pub total_bytes: u64,
    /// The daemon's metadata (codec, sync report, timings, …).
    #[schema(value_type = Object)]
    pub metadata: serde_json::Map<String, serde_json::Value>,
    /// URL of the capture.
    pub url: String,
}

impl From<&CaptureSummary> for Summary {
    fn from(c: &CaptureSummary) -> Self {
        Self {
            id: c.id.to_string(),
            subject: c.subject.to_string(),
            session: c.session.to_string(),
            created: c.created.to_rfc3339(),
            file_count: c.file_count,
            total_bytes: c.total_bytes,
            metadata: c.metadata.clone(),
            url: capture_url(c.id.as_str()),
        }
    }
}

/// A page of captures, newest first.
#[derive(Debug, Serialize, ToSchema)]
pub struct CapturePage {
    /// The captures.
    pub items: Vec<Summary>,
    /// Pass as `after` for the next page; `null` on the last.
    pub next: Option<String>,
}

impl From<&Page> for CapturePage {
    fn from(p: &Page) -> Self {
        Self {
            items: p.items.iter().map(Summary::from).collect(),
            next: p.next.as_ref().map(ToString::to_string),
        }
    }
}

/// A file of a capture.
#[derive(Debug, Serialize, ToSchema)]
pub struct File {
    /// Name inside the capture (`depth.tiff`, `frames/000.png`).
    pub name: String,
    /// Size in bytes.
    pub size: u64,
    /// Content type served.
    pub content_type: String,
    /// SHA-256, lower-case hex.
    pub sha256: String,
    /// Download URL (supports `Range`).
    pub url: String,
}

/// One capture with its files.
#[derive(Debug, Serialize, ToSchema)]
pub struct Capture {
    /// Capture id.
    pub id: String,
    /// Subject.
    pub subject: String,
    /// Session.
    pub session: String,
    /// Creation time, RFC 3339 UTC.
    pub created: String,
    /// The daemon's metadata.
    #[schema(value_type = Object)]
    pub metadata: serde_json::Map<String, serde_json::Value>,
    /// Total size of the files.
    pub total_bytes: u64,
    /// The files.
    pub files: Vec<File>,
    /// URL of the whole capture as one tar archive.
    pub archive_url: String,
}

impl From<&CaptureRecord> for Capture {
    fn from(r: &CaptureRecord) -> Self {
        let url = capture_url(r.id.as_str());
        Self {
            id: r.id.to_string(),
            subject: r.subject.to_string(),
            session: r.session.to_string(),
            created: r.created.to_rfc3339(),
            metadata: r.metadata.clone(),
            total_bytes: r.total_bytes(),
            files: r
                .files
                .iter()
                .map(|f| File {
                    name: f.name.to_string(),
                    size: f.size,
                    content_type: f.content_type.clone(),
                    sha256: f.sha256.to_hex(),
                    url: format!("{url}/files/{}", f.name),
                })
                .collect(),
            archive_url: format!("{url}/archive"),
        }
    }
}

/// A subject with its counts.
#[derive(Debug, Serialize, ToSchema)]
pub struct Subject {
    /// Subject id.
    pub subject: String,
    /// Its captures.
    pub capture_count: u64,
    /// Its sessions.
    pub session_count: u64,
    /// Oldest capture, RFC 3339.
    pub first_capture: String,
    /// Newest capture, RFC 3339.
    pub last_capture: String,
    /// URL of its sessions.
    pub sessions_url: String,
}

impl From<&SubjectSummary> for Subject {
    fn from(s: &SubjectSummary) -> Self {
        Self {
            subject: s.subject.to_string(),
            capture_count: s.capture_count,
            session_count: s.session_count,
            first_capture: s.first_capture.to_rfc3339(),
            last_capture: s.last_capture.to_rfc3339(),
            sessions_url: format!("/api/v1/subjects/{}/sessions", s.subject),
        }
    }
}

/// `GET /api/v1/subjects`.
#[derive(Debug, Serialize, ToSchema)]
pub struct SubjectList {
    /// By subject id.
    pub items: Vec<Subject>,
}

/// A session of a subject.
#[derive(Debug, Serialize, ToSchema)]
pub struct Session {
    /// Subject id.
    pub subject: String,
    /// Session id.
    pub session: String,
    /// Its captures.
    pub capture_count: u64,
    /// First capture, RFC 3339.
    pub first_capture: String,
    /// Last capture, RFC 3339.
    pub last_capture: String,
    /// URL listing its captures.
    pub captures_url: String,
}

impl From<&SessionSummary> for Session {
    fn from(s: &SessionSummary) -> Self {
        Self {
            subject: s.subject.to_string(),
            session: s.session.to_string(),
            capture_count: s.capture_count,
            first_capture: s.first_capture.to_rfc3339(),
            last_capture: s.last_capture.to_rfc3339(),
            captures_url: format!(
                "/api/v1/captures?subject={}&session={}",
                s.subject, s.session
            ),
        }
    }
}

/// `GET /api/v1/subjects/{subject}/sessions`.
#[derive(Debug, Serialize, ToSchema)]
pub struct SessionList {
    /// Newest first.
    pub items: Vec<Session>,
}

/// `POST /api/v1/login` body.
#[derive(Debug, serde::Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Login {
    /// User name.
    pub name: String,
    /// Password.
    pub password: String,
}

/// Who the caller is.
#[derive(Debug, Serialize, ToSchema)]
pub struct Me {
    /// Whether the API requires a login.
    pub auth_required: bool,
    /// The logged-in account (`null` when the API is open).
    pub name: Option<String>,
    /// Its role, `operator` or `admin` (`null` when the API is open).
    pub role: Option<String>,
}

/// `POST /api/v1/sim/faults` body.
#[derive(Debug, serde::Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct InjectFault {
    /// `camera_gone`, `camera_back`, `projector_gone`, `projector_back`, `flip_stall`,
    /// `flip_ok`, `wrong_slide`, `right_slide` or `clear`.
    pub fault: String,
    /// Apply it after this many more camera grabs (absent or 0: now).
    pub after_grabs: Option<u32>,
}

/// A fault armed to apply later.
#[derive(Debug, Serialize, ToSchema)]
pub struct ArmedFault {
    /// The fault.
    pub fault: String,
    /// Camera grabs left before it applies.
    pub after_grabs: u32,
}

/// The simulated booth's fault switches.
#[derive(Debug, Serialize, ToSchema)]
pub struct SimFaultState {
    /// The camera is unplugged.
    pub camera_gone: bool,
    /// The projector is unplugged.
    pub projector_gone: bool,
    /// Slide changes never complete.
    pub flip_stalls: bool,
    /// Every grab shows the previous slide.
    pub wrong_slide: bool,
    /// Faults waiting for their grab count, soonest first.
    pub armed: Vec<ArmedFault>,
}

impl From<&rig_hal::sim::SimFaultState> for SimFaultState {
    fn from(s: &rig_hal::sim::SimFaultState) -> Self {
        Self {
            camera_gone: s.camera_gone,
            projector_gone: s.projector_gone,
            flip_stalls: s.flip_stalls,
            wrong_slide: s.wrong_slide,
            armed: s
                .armed
                .iter()
                .map(|(fault, after_grabs)| ArmedFault {
                    fault: fault.to_string(),
                    after_grabs: *after_grabs,
                })
                .collect(),
        }
    }
}
