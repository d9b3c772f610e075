//! Prometheus metrics (`GET /metrics`, text exposition format 0.0.4), written by hand: a few
//! counters and fixed-bucket histograms.
//!
//! Fed from the capture service's event stream (a task subscribed when the API state is built)
//! and from an HTTP middleware; device and capture state are read from the service's status at
//! scrape time, and the number of stored captures from the store's index.
//!
//! | metric | type | labels |
//! |---|---|---|
//! | `rigd_captures_started_total` | counter | |
//! | `rigd_captures_stored_total` | counter | |
//! | `rigd_capture_failures_total` | counter | `reason` (the failure's stable code) |
//! | `rigd_capture_grab_seconds` | histogram | trigger to last frame grabbed |
//! | `rigd_capture_seconds` | histogram | trigger to stored |
//! | `rigd_capture_stage_seconds` | histogram | `stage` (from each capture's `timings_ms` report) |
//! | `rigd_device_up` | gauge | `device` (`camera`, `projector`) |
//! | `rigd_device_down_events_total` | counter | `device` |
//! | `rigd_capture_state` | gauge | `state` (1 for the current one) |
//! | `rigd_store_captures` | gauge | |
//! | `rigd_store_free_bytes`, `rigd_store_floor_bytes` | gauge | free space and the floor |
//! | `rigd_store_below_floor` | gauge | 1 while captures are refused for space |
//! | `rigd_event_stream_lagged_total` | counter | events the metrics task missed |
//! | `rigd_http_requests_total` | counter | `method`, `route` (the route template), `status` |
//! | `rigd_http_request_seconds` | histogram | `route` |

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;
use rig_capture::{ServiceEvent, ServiceStatus};
use rig_store::{CaptureId, Store};
use tokio::sync::broadcast;

use crate::routes::AppState;

/// Upper bounds (seconds) of the duration histograms' buckets.
const SECONDS_BUCKETS: [f64; 14] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];
/// The states of the capture service, for `rigd_capture_state`.
const CAPTURE_STATES: [&str; 4] = ["idle", "capturing", "decoding", "storing"];

/// A histogram with [`SECONDS_BUCKETS`].
#[derive(Debug, Clone, Default)]
struct Histogram {
    /// Per bucket (not cumulative), plus one for `+Inf`.
    counts: [u64; SECONDS_BUCKETS.len() + 1],
    sum: f64,
    count: u64,
}

impl Histogram {
    fn observe(&mut self, seconds: f64) {
        let bucket = SECONDS_BUCKETS
            .iter()
            .position(|&le| seconds <= le)
            .unwrap_or(SECONDS_BUCKETS.len());
        self.counts[bucket] += 1;
        self.sum += seconds;
        self.count += 1;
    }

    /// Writes the `_bucket`, `_sum` and `_count` lines; `labels` is `""` or `k="v",`.
    fn write(&self, out: &mut String, name: &str, labels: &str) {
        let mut cumulative = 0;
        for (i, count) in self.counts.iter().enumerate() {
            cumulative += count;
            let le = SECONDS_BUCKETS
                .get(i)
                .map_or_else(|| "+Inf".to_owned(), ToString::to_string);
            let _ = writeln!(out, "{name}_bucket{{{labels}le=\"{le}\"}} {cumulative}");
        }
        let plain = labels.trim_end_matches(',');
        let braces = if plain.is_empty() {
            String::new()
        } else {
            format!("{{{plain}}}")
        };
        let _ = writeln!(out, "{name}_sum{braces} {}", self.sum);
        let _ = writeln!(out, "{name}_count{braces} {}", self.count);
    }
}

/// Escapes a label value (backslash, double quote, newline).
fn escape(value: &str) -> String {
    value
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

#[derive(Debug, Default)]
struct Data {
    started: u64,
    stored: u64,
    failures: BTreeMap<String, u64>,
    grab: Histogram,
    total: Histogram,
    stages: BTreeMap<String, Histogram>,
    device_down: BTreeMap<String, u64>,
    lagged: u64,
    /// `(method, route, status)`.
    requests: BTreeMap<(String, String, u16), u64>,
    request_seconds: BTreeMap<String, Histogram>,
}

/// The metrics registry of one API.
#[derive(Debug, Default)]
pub(crate) struct Metrics {
    data: Mutex<Data>,
}

impl Metrics {
    fn data(&self) -> MutexGuard<'_, Data> {
        // Every update is a few additions: the data stays consistent after a panic.
        self.data
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Counts a service event.
    pub(crate) fn observe_event(&self, event: &ServiceEvent) {
        let mut d = self.data();
        match event {
            ServiceEvent::CaptureStarted { .. } => d.started += 1,
            ServiceEvent::FramesGrabbed { elapsed_ms, .. } => {
                d.grab.observe(*elapsed_ms as f64 / 1e3);
            }
            ServiceEvent::CaptureStored { elapsed_ms, .. } => {
                d.stored += 1;
                d.total.observe(*elapsed_ms as f64 / 1e3);
            }
            ServiceEvent::CaptureFailed { code, .. } => {
                *d.failures.entry(code.clone()).or_default() += 1;
            }
            ServiceEvent::DeviceDown { device } => {
                *d.device_down.entry(device.clone()).or_default() += 1;
            }
            ServiceEvent::DeviceUp { .. }
            | ServiceEvent::StoreFull { .. }
            | ServiceEvent::StoreOk { .. }
            | ServiceEvent::PreviewDepth { .. } => {}
        }
    }

    /// Counts the stage timings of a stored capture's report (`metadata.timings_ms`, a list of
    /// `{"stage": name, "ms": duration}`).
    pub(crate) fn observe_stages(&self, metadata: &serde_json::Map<String, serde_json::Value>) {
        let Some(timings) = metadata.get("timings_ms").and_then(|t| t.as_array()) else {
            return;
        };
        let mut d = self.data();
        for t in timings {
            if let (Some(stage), Some(ms)) = (
                t.get("stage").and_then(|s| s.as_str()),
                t.get("ms").and_then(serde_json::Value::as_f64),
            ) {
                d.stages
                    .entry(stage.to_owned())
                    .or_default()
                    .observe(ms / 1e3);
            }
        }
    }

    fn observe_lag(&self, missed: u64) {
        self.data().lagged += missed;
    }

    /// Counts one answered HTTP request.
    pub(crate) fn observe_request(&self, method: &str, route: &str, status: u16, seconds: f64) {
        let mut d = self.data();
        *d.requests
            .entry((method.to_owned(), route.to_owned(), status))
            .or_default() += 1;
        d.request_seconds
            .entry(route.to_owned())
            .or_default()
            .observe(seconds);
    }

    /// The exposition text, with the scrape-time `status` and `stored_captures`.
    pub(crate) fn render(&self, status: &ServiceStatus, stored_captures: Option<u64>) -> String {
        let d = self.data();
        let mut out = String::new();
        header(
            &mut out,
            "rigd_captures_started_total",
            "counter",
            "Captures started since the daemon started.",
        );
        let _ = writeln!(out, "rigd_captures_started_total {}", d.started);
        header(
            &mut out,
            "rigd_captures_stored_total",
            "counter",
            "Captures stored since the daemon started.",
        );
        let _ = writeln!(out, "rigd_captures_stored_total {}", d.stored);
        header(
            &mut out,
            "rigd_capture_failures_total",
            "counter",
            "Failed captures by reason.",
        );
        for (reason, n) in &d.failures {
            let _ = writeln!(
                out,
                "rigd_capture_failures_total{{reason=\"{}\"}} {n}",
                escape(reason)
            );
        }
        header(
            &mut out,
            "rigd_capture_grab_seconds",
            "histogram",
            "Trigger to last frame grabbed.",
        );
        d.grab.write(&mut out, "rigd_capture_grab_seconds", "");
        header(
            &mut out,
            "rigd_capture_seconds",
            "histogram",
            "Trigger to capture stored.",
        );
        d.total.write(&mut out, "rigd_capture_seconds", "");
        header(
            &mut out,
            "rigd_capture_stage_seconds",
            "histogram",
            "Reconstruction stage durations from each stored capture's report.",
        );
        for (stage, h) in &d.stages {
            h.write(
                &mut out,
                "rigd_capture_stage_seconds",
                &format!("stage=\"{}\",", escape(stage)),
            );
        }
        header(
            &mut out,
            "rigd_device_up",
            "gauge",
            "Whether a device works (1) or is down (0).",
        );
        for (device, up) in [
            ("camera", status.camera_up),
            ("projector", status.projector_up),
        ] {
            let _ = writeln!(
                out,
                "rigd_device_up{{device=\"{device}\"}} {}",
                u8::from(up)
            );
        }
        header(
            &mut out,
            "rigd_device_down_events_total",
            "counter",
            "Times a device went down.",
        );
        for (device, n) in &d.device_down {
            let _ = writeln!(
                out,
                "rigd_device_down_events_total{{device=\"{}\"}} {n}",
                escape(device)
            );
        }
        header(
            &mut out,
            "rigd_capture_state",
            "gauge",
            "The capture service's state (1 for the current one).",
        );
        for state in CAPTURE_STATES {
            let _ = writeln!(
                out,
                "rigd_capture_state{{state=\"{state}\"}} {}",
                u8::from(status.state == state)
            );
        }
        if let Some(n) = stored_captures {
            header(
                &mut out,
                "rigd_store_captures",
                "gauge",
                "Captures in the store.",
            );
            let _ = writeln!(out, "rigd_store_captures {n}");
        }
        if let Some(free) = status.store.available_bytes {
            header(
                &mut out,
                "rigd_store_free_bytes",
                "gauge",
                "Bytes free on the data filesystem.",
            );
            let _ = writeln!(out, "rigd_store_free_bytes {free}");
        }
        header(
            &mut out,
            "rigd_store_floor_bytes",
            "gauge",
            "Free-space floor below which captures are refused.",
        );
        let _ = writeln!(out, "rigd_store_floor_bytes {}", status.store.floor_bytes);
        header(
            &mut out,
            "rigd_store_below_floor",
            "gauge",
            "1 while free space is below the floor (captures refused).",
        );
        let _ = writeln!(
            out,
            "rigd_store_below_floor {}",
            u8::from(status.store.below_floor)
        );
        header(
            &mut out,
            "rigd_event_stream_lagged_total",
            "counter",
            "Service events the metrics collector missed (it fell behind).",
        );
        let _ = writeln!(out, "rigd_event_stream_lagged_total {}", d.lagged);
        header(
            &mut out,
            "rigd_http_requests_total",
            "counter",
            "HTTP requests answered.",
        );
        for ((method, route, status), n) in &d.requests {
            let _ = writeln!(
                out,
                "rigd_http_requests_total{{method=\"{}\",route=\"{}\",status=\"{status}\"}} {n}",
                escape(method),
                escape(route)
            );
        }
        header(
            &mut out,
            "rigd_http_request_seconds",
            "histogram",
            "HTTP request handling time (to the response head).",
        );
        for (route, h) in &d.request_seconds {
            h.write(
                &mut out,
                "rigd_http_request_seconds",
                &format!("route=\"{}\",", escape(route)),
            );
        }
        out
    }
}

/// Feeds `metrics` from the service's events until the channel closes; stage timings are read
/// from each stored capture's manifest.
pub(crate) async fn collect(
    metrics: Arc<Metrics>,
    mut events: broadcast::Receiver<ServiceEvent>,
    store: Store,
) {
    loop {
        match events.recv().await {
            Ok(event) => {
                metrics.observe_event(&event);
                if let ServiceEvent::CaptureStored { id, .. } = &event {
                    observe_stored(&metrics, &store, id.clone()).await;
                }
            }
            Err(broadcast::error::RecvError::Lagged(missed)) => metrics.observe_lag(missed),
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

async fn observe_stored(metrics: &Metrics, store: &Store, id: CaptureId) {
    let store = store.clone();
    match tokio::task::spawn_blocking(move || store.get(&id)).await {
        Ok(Ok(record)) => metrics.observe_stages(&record.metadata),
        // Deleted before we looked, or unreadable: its stage timings are simply not counted.
        Ok(Err(e)) => tracing::debug!("metrics: cannot read the stored capture: {e}"),
        Err(e) => tracing::warn!("metrics: {e}"),
    }
}

/// Middleware counting every request by method, route template and status.
pub(crate) async fn track_requests(
    State(state): State<AppState>,
    request: Request,
    next: Next,
) -> Response {
    let started = Instant::now();
    let method = request.method().as_str().to_owned();
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let response = next.run(request).await;
    state.metrics().observe_request(
        &method,
        &route,
        response.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    response
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_buckets_are_cumulative() {
        let mut h = Histogram::default();
        for s in [0.0005, 0.02, 0.02, 100.0] {
            h.observe(s);
        }
        let mut out = String::new();
        h.write(&mut out, "x", "a=\"b\",");
        assert!(out.contains("x_bucket{a=\"b\",le=\"0.001\"} 1\n"), "{out}");
        assert!(out.contains("x_bucket{a=\"b\",le=\"0.025\"} 3\n"), "{out}");
        assert!(out.contains("x_bucket{a=\"b\",le=\"30\"} 3\n"), "{out}");
        assert!(out.contains("x_bucket{a=\"b\",le=\"+Inf\"} 4\n"), "{out}");
        assert!(out.contains("x_count{a=\"b\"} 4\n"), "{out}");
        assert!(out.contains("x_sum{a=\"b\"} 100.0405"), "{out}");
    }

    #[test]
    fn events_and_stage_reports_are_counted() {
        let m = Metrics::default();
        let id = CaptureId::new("20261213T120102Z-000000").unwrap();
        m.observe_event(&ServiceEvent::CaptureStarted { id: id.clone() });
        m.observe_event(&ServiceEvent::CaptureStored {
            id: id.clone(),
            elapsed_ms: 180,
        });
        m.observe_event(&ServiceEvent::CaptureFailed {
            id,
            code: "wrong_slide".into(),
            message: "m".into(),
        });
        let report = serde_json::json!({"timings_ms": [
            {"stage": "decode", "ms": 40.0}, {"stage": "triangulate", "ms": 8.0}, {"bad": 1}
        ]});
        m.observe_stages(report.as_object().unwrap());
        let status = ServiceStatus {
            state: "capturing",
            capture: None,
            step: Some(2),
            slide_count: 12,
            camera_up: false,
            camera_fault: None,
            projector_up: true,
            projector_fault: None,
            store: Default::default(),
            pedal_up: None,
            last_error: None,
            stored: 1,
            failed: 1,
        };
        let text = m.render(&status, Some(7));
        for line in [
            "rigd_captures_started_total 1",
            "rigd_captures_stored_total 1",
            "rigd_capture_failures_total{reason=\"wrong_slide\"} 1",
            "rigd_capture_seconds_bucket{le=\"0.25\"} 1",
            "rigd_capture_seconds_bucket{le=\"0.1\"} 0",
            "rigd_capture_stage_seconds_bucket{stage=\"decode\",le=\"0.05\"} 1",
            "rigd_capture_stage_seconds_count{stage=\"triangulate\"} 1",
            "rigd_device_up{device=\"camera\"} 0",
            "rigd_capture_state{state=\"capturing\"} 1",
            "rigd_capture_state{state=\"idle\"} 0",
            "rigd_store_captures 7",
        ] {
            assert!(
                text.lines().any(|l| l == line),
                "missing {line:?} in\n{text}"
            );
        }
    }

    #[test]
    fn label_values_are_escaped() {
        assert_eq!(escape("a\"b\\c\nd"), "a\\\"b\\\\c\\nd");
    }
}
