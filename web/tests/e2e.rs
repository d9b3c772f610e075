//! End to end over real HTTP: the capture service on the simulated face booth plus the router on
//! 127.0.0.1:0. Triggers a capture, follows the event stream until it is stored, downloads the
//! depth map and a mesh, compares the depth with the simulator's ground truth, and checks the
//! API's validation and error bodies. Prints the trigger-to-stored times (not asserted).
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use rig_capture::simulated::{SimObject, SimOptions, build_sim_booth};
use rig_capture::{CaptureService, ServiceConfig};
use rig_hal::sim::{SimDeviceConfig, SimWorld};
use rig_hal::{Clock, SystemClock};
use rig_store::{SessionId, Store, StoreConfig, SubjectId, Timestamp};
use rig_tests::measure::median;
use std::sync::Arc;
use std::time::{Duration, Instant};

struct Server {
    base: String,
    world: Arc<SimWorld>,
    client: reqwest::Client,
    _dir: tempfile::TempDir,
}

async fn start() -> Server {
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let booth = build_sim_booth(
        SimOptions {
            object: SimObject::Face,
            devices: SimDeviceConfig::default(),
            seed: 3,
            camera_binning: 1,
            pattern: None,
        },
        clock.clone(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    // A 1 MiB floor: the test must not depend on how full the machine's disk is.
    let store = Store::open(StoreConfig {
        min_free_bytes: 1 << 20,
        ..StoreConfig::new(dir.path().join("store"))
    })
    .unwrap();
    let calibration = booth.world.rig().calibration.clone();
    let now = Timestamp::from_unix_ms(clock.wall_unix_ms()).unwrap();
    let config = ServiceConfig {
        machine: booth.machine,
        pattern: booth.pattern,
        reader: booth.reader,
        reconstructor: rig_recon::Reconstructor::new(&calibration, Default::default()).unwrap(),
        calibration_json: serde_json::to_string(&calibration).unwrap(),
        store: store.clone(),
        outputs: Default::default(),
        session: SessionId::generate(now).unwrap(),
        default_subject: SubjectId::new("e2e").unwrap(),
        metadata: Default::default(),
        grab_timeout: Duration::from_secs(1),
        flip_timeout: Duration::from_millis(200),
        poll_interval: Duration::from_millis(50),
        event_capacity: 64,
        preview: None,
    };
    let service = CaptureService::start(
        config,
        Box::new(booth.devices.camera),
        Box::new(booth.devices.projector),
        clock,
    )
    .unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let router = rig_web::router(rig_web::AppState::new(service, store));
    tokio::spawn(rig_web::serve(listener, router, std::future::pending()));
    Server {
        base,
        world: booth.world,
        client: reqwest::Client::new(),
        _dir: dir,
    }
}

impl Server {
    /// `GET path` (`/...` on this server), expecting a JSON body.
    async fn get_json(&self, path: &str) -> serde_json::Value {
        self.client
            .get(format!("{}{path}", self.base))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap()
    }
}

/// Reads server-sent events until one of type `kind`; returns its data.
async fn wait_event(
    events: &mut reqwest::Response,
    buffer: &mut String,
    kind: &str,
) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        while let Some(end) = buffer.find("\n\n") {
            let block: String = buffer.drain(..end + 2).collect();
            let mut event = "";
            let mut data = String::new();
            for line in block.lines() {
                if let Some(v) = line.strip_prefix("event:") {
                    event = v.trim();
                } else if let Some(v) = line.strip_prefix("data:") {
                    data.push_str(v.trim());
                }
            }
            if event == kind {
                return serde_json::from_str(&data).unwrap();
            }
            assert_ne!(event, "capture_failed", "{data}");
        }
        let left = deadline.saturating_duration_since(Instant::now());
        let chunk = tokio::time::timeout(left, events.chunk())
            .await
            .expect("event not seen within 60 s")
            .unwrap()
            .expect("event stream ended");
        buffer.push_str(std::str::from_utf8(&chunk).unwrap());
    }
}

async fn error_code(resp: reqwest::Response, status: u16) -> String {
    assert_eq!(resp.status().as_u16(), status);
    let body: serde_json::Value = resp.json().await.unwrap();
    body["error"]["code"].as_str().unwrap().to_owned()
}

/// Depth error figures over one ground-truth mask.
#[derive(Debug, Clone, Copy)]
struct Accuracy {
    pixels: usize,
    coverage: f64,
    median_mm: f64,
    rms_mm: f64,
    max_mm: f64,
    /// Measured pixels off by more than 2 mm.
    gross: usize,
}

impl std::fmt::Display for Accuracy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} px, coverage {:.2} %, median |dz| {:.3} mm, RMS {:.3} mm, max {:.2} mm, {} px > 2 mm",
            self.pixels,
            100.0 * self.coverage,
            self.median_mm,
            self.rms_mm,
            self.max_mm,
            self.gross
        )
    }
}

/// Errors of the measured depth (`measured` = mask.png as read, 1 = measured) over `mask`.
fn accuracy(
    depth: &[f32],
    measured: &[f32],
    mask: &[bool],
    truth: &rig_sim::GroundTruth,
) -> Accuracy {
    let mut errors = Vec::new();
    let mut pixels = 0usize;
    for i in 0..depth.len() {
        if !mask[i] {
            continue;
        }
        pixels += 1;
        let z = f64::from(depth[i]);
        if measured[i] > 0.5 && z.is_finite() {
            errors.push((z - truth.depth_mm[i]).abs());
        }
    }
    assert!(!errors.is_empty(), "no measured pixel over the mask");
    let rms_mm = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    Accuracy {
        pixels,
        coverage: errors.len() as f64 / pixels.max(1) as f64,
        max_mm: errors.iter().copied().fold(0.0, f64::max),
        gross: errors.iter().filter(|&&e| e > 2.0).count(),
        rms_mm,
        median_mm: median(&errors),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn capture_over_http_matches_ground_truth() {
    let s = start().await;
    let c = &s.client;
    let health = s.get_json("/healthz").await;
    assert_eq!(health["status"], "ok");

    let mut events = c
        .get(format!("{}/api/v1/events", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(events.headers()["content-type"], "text/event-stream");
    let mut buffer = String::new();

    let resp = c
        .post(format!("{}/api/v1/captures", s.base))
        .body(r#"{"subject": "S-0001"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 202);
    let body: serde_json::Value = resp.json().await.unwrap();
    let id = body["id"].as_str().unwrap().to_owned();
    // One capture at a time.
    let busy = c
        .post(format!("{}/api/v1/captures", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(busy, 409).await, "busy");
    let status = s.get_json("/api/v1/status").await;
    assert_ne!(status["state"], "idle");
    assert_eq!(status["devices"]["camera"]["up"], true);

    let grabbed = wait_event(&mut events, &mut buffer, "frames_grabbed").await;
    assert_eq!(grabbed["id"], id.as_str());
    let stored = wait_event(&mut events, &mut buffer, "capture_stored").await;
    assert_eq!(stored["id"], id.as_str());

    // Listed, with its files.
    let list = s.get_json("/api/v1/captures?subject=S-0001&limit=10").await;
    assert_eq!(list["items"].as_array().unwrap().len(), 1);
    assert_eq!(list["items"][0]["id"], id.as_str());
    let record = s.get_json(&format!("/api/v1/captures/{id}")).await;
    assert_eq!(record["subject"], "S-0001");
    assert!(
        record["files"]
            .as_array()
            .unwrap()
            .iter()
            .any(|f| f["name"] == "frames/001.png")
    );

    for (name, content_type) in [
        ("mesh.glb", "model/gltf-binary"),
        ("depth.tiff", "image/tiff"),
        ("frames/000.png", "image/png"),
    ] {
        let resp = c
            .get(format!("{}/api/v1/captures/{id}/files/{name}", s.base))
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status().as_u16(), 200, "{name}");
        assert_eq!(resp.headers()["content-type"], content_type, "{name}");
        assert!(!resp.bytes().await.unwrap().is_empty());
    }
    let resp = c
        .get(format!("{}/api/v1/captures/{id}/files/depth.tiff", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.headers()["content-type"], "image/tiff");
    let tiff = resp.bytes().await.unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("depth.tiff");
    std::fs::write(&path, &tiff).unwrap();
    let depth = rig_recon::output::read_f32_tiff(&path).unwrap();

    let report = s
        .get_json(&format!("/api/v1/captures/{id}/files/report.json"))
        .await;
    eprintln!("report: {report}");
    let mask_png = c
        .get(format!("{}/api/v1/captures/{id}/files/mask.png", s.base))
        .send()
        .await
        .unwrap()
        .bytes()
        .await
        .unwrap();
    let mask_path = tmp.path().join("mask.png");
    std::fs::write(&mask_path, &mask_png).unwrap();
    let measured = rig_recon::output::read_frame(&mask_path).unwrap();
    assert_eq!(measured.dimensions(), depth.dimensions());

    // Measured depth (not hole-filled) over the face against the simulator's ground truth.
    let truth = s.world.object_truth();
    let interior = truth.both_see_interior(2);
    let both = accuracy(depth.as_raw(), measured.as_raw(), &truth.both_see, truth);
    let inner = accuracy(depth.as_raw(), measured.as_raw(), &interior, truth);
    eprintln!("face over both_see: {both}\nface over both_see_interior(2): {inner}");
    // The foundation issue's face targets are RMS ≤ 0.15 mm, ≥ 97 % of both_see reconstructed
    // and no pixel off by more than 2 mm. Measured through the daemon (phase-shift codec, 12
    // slides, this noise seed): both_see RMS 0.057 mm, 97.30 %, 0 px > 2 mm (max 1.66 mm);
    // interior RMS 0.048 mm, 98.68 %, 0 px. (Before the decoder's blended-fringe test, two
    // silhouette pixels were at 2.08 and 2.22 mm.)
    assert!(both.rms_mm <= 0.15, "both_see RMS {both}");
    assert!(inner.rms_mm <= 0.15, "interior RMS {inner}");
    assert!(inner.coverage >= 0.97, "interior coverage {inner}");
    assert!(both.coverage >= 0.97, "both_see coverage {both}");
    assert!(both.median_mm <= 0.10, "both_see median {both}");
    assert_eq!(both.gross, 0, "both_see: pixels beyond 2 mm: {both}");

    // Validation and errors: typed JSON bodies, no path escapes the store.
    let get = |path: &str| c.get(format!("{}{path}", s.base)).send();
    let bad_gets = [
        ("/api/v1/captures/not-an-id".to_owned(), 400, "invalid_id"),
        (
            "/api/v1/captures/..%2F..%2Fetc".to_owned(),
            400,
            "invalid_id",
        ),
        (
            format!("/api/v1/captures/{id}/files/..%2Fcapture.json"),
            400,
            "invalid_file_name",
        ),
        (
            format!("/api/v1/captures/{id}/files/nope.png"),
            404,
            "not_found",
        ),
        (
            "/api/v1/captures/20200101T000000Z-aaaaaa".to_owned(),
            404,
            "not_found",
        ),
        ("/api/v1/captures?limit=0".to_owned(), 400, "invalid_limit"),
        (
            "/api/v1/captures?limit=abc".to_owned(),
            400,
            "invalid_limit",
        ),
        (
            "/api/v1/captures?after=garbage".to_owned(),
            400,
            "invalid_cursor",
        ),
        (
            "/api/v1/captures?subject=..".to_owned(),
            400,
            "invalid_subject",
        ),
        ("/api/v1/captures?bogus=1".to_owned(), 400, "invalid_query"),
        ("/nope".to_owned(), 404, "not_found"),
    ];
    for (path, status, code) in &bad_gets {
        let resp = get(path).await.unwrap();
        assert_eq!(error_code(resp, *status).await, *code, "GET {path}");
    }
    for (body, code) in [
        ("{not json", "invalid_body"),
        (r#"{"subject": "../x"}"#, "invalid_subject"),
    ] {
        let resp = c
            .post(format!("{}/api/v1/captures", s.base))
            .body(body)
            .send()
            .await
            .unwrap();
        assert_eq!(error_code(resp, 400).await, code, "POST {body}");
    }
    let put = c
        .put(format!("{}/api/v1/status", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(put, 405).await, "method_not_allowed");

    // Trigger-to-stored timing over a few more captures (reported, not asserted), and the time
    // the simulator spends rendering the frames of one capture (the "exposure").
    let mut totals = Vec::new();
    let mut grabs_per_capture = 0u64;
    for _ in 0..3 {
        let started = Instant::now();
        let resp = c
            .post(format!("{}/api/v1/captures", s.base))
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status().as_u16(), 202);
        let grabbed = wait_event(&mut events, &mut buffer, "frames_grabbed").await;
        grabs_per_capture = grabbed["sync"]["steps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["grabs"].as_u64().unwrap() + s["discarded"].as_u64().unwrap())
            .sum();
        let stored = wait_event(&mut events, &mut buffer, "capture_stored").await;
        totals.push((
            started.elapsed().as_secs_f64() * 1e3,
            stored["elapsed_ms"].as_f64().unwrap(),
            grabbed["elapsed_ms"].as_f64().unwrap(),
        ));
    }
    let slide = Arc::new(rig_fringe::GrayF32::new(1280, 1024));
    let render_start = Instant::now();
    for k in 0..4 {
        std::hint::black_box(s.world.render(&slide, k));
    }
    let render_ms = render_start.elapsed().as_secs_f64() * 1e3 / 4.0;
    let http = median(&totals.iter().map(|t| t.0).collect::<Vec<_>>());
    let service = median(&totals.iter().map(|t| t.1).collect::<Vec<_>>());
    let frames = median(&totals.iter().map(|t| t.2).collect::<Vec<_>>());
    eprintln!(
        "1280x1024 face, 3 captures: median trigger-to-stored {service:.0} ms (service), {http:.0} ms (HTTP client), \
         trigger-to-frames-grabbed {frames:.0} ms; {grabs_per_capture} grabs/capture at {render_ms:.0} ms render each \
         => {:.0} ms excluding simulated exposure",
        service - render_ms * grabs_per_capture as f64
    );

    // Delete.
    let resp = c
        .delete(format!("{}/api/v1/captures/{id}", s.base))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 204);
    assert_eq!(
        error_code(get(&format!("/api/v1/captures/{id}")).await.unwrap(), 404).await,
        "not_found"
    );
}
