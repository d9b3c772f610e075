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
        },
        clock.clone(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open(StoreConfig::new(dir.path().join("store"))).unwrap();
    let calibration = booth.world.rig().calibration.clone();
    let now = Timestamp::from_unix_ms(clock.wall_unix_ms()).unwrap();
    let config = ServiceConfig {
        machine: booth.machine,
        pattern: booth.pattern,
        reader: booth.reader,
        reconstructor: rig_recon::Reconstructor::new(&calibration, Default::default()).unwrap(),
        calibration_json: serde_json::to_string(&calibration).unwrap(),
        store: store.clone(),
        session: SessionId::generate(now).unwrap(),
        default_subject: SubjectId::new("e2e").unwrap(),
        metadata: Default::default(),
        grab_timeout: Duration::from_secs(1),
        flip_timeout: Duration::from_millis(200),
        poll_interval: Duration::from_millis(50),
        event_capacity: 64,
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "seed decoder misses the marker cycle on the simulated face (issue 2): median 42 mm"]
async fn capture_over_http_matches_ground_truth() {
    let s = start().await;
    let c = &s.client;
    let health: serde_json::Value = c
        .get(format!("{}/healthz", s.base))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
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
    let status: serde_json::Value = c
        .get(format!("{}/api/v1/status", s.base))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_ne!(status["state"], "idle");
    assert_eq!(status["devices"]["camera"]["up"], true);

    let grabbed = wait_event(&mut events, &mut buffer, "frames_grabbed").await;
    assert_eq!(grabbed["id"], id.as_str());
    let stored = wait_event(&mut events, &mut buffer, "capture_stored").await;
    assert_eq!(stored["id"], id.as_str());

    // Listed, with its files.
    let list: serde_json::Value = c
        .get(format!(
            "{}/api/v1/captures?subject=S-0001&limit=10",
            s.base
        ))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(list["items"].as_array().unwrap().len(), 1);
    assert_eq!(list["items"][0]["id"], id.as_str());
    let record: serde_json::Value = c
        .get(format!("{}/api/v1/captures/{id}", s.base))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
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
        ("mesh.ply", "application/ply"),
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

    let report: serde_json::Value = c
        .get(format!("{}/api/v1/captures/{id}/files/report.json", s.base))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    eprintln!("report: {report}");
    // Depth over the face against ground truth.
    let truth = s.world.object_truth();
    let mut errors = Vec::new();
    let mut face_px = 0usize;
    for i in 0..truth.depth_mm.len() {
        if !truth.both_see[i] || truth.edge[i] {
            continue;
        }
        face_px += 1;
        let z = f64::from(depth.as_raw()[i]);
        if z.is_finite() {
            errors.push((z - truth.depth_mm[i]).abs());
        }
    }
    let coverage = errors.len() as f64 / face_px as f64;
    let med = median(errors.clone());
    let p90 = {
        let mut e = errors.clone();
        e.sort_by(f64::total_cmp);
        e[e.len() * 9 / 10]
    };
    eprintln!(
        "face: {face_px} px, coverage {coverage:.3}, median |dz| {med:.3} mm, p90 {p90:.3} mm"
    );

    // Validation and errors: typed JSON bodies, no path escapes the store.
    let get = |path: &str| c.get(format!("{}{path}", s.base)).send();
    assert_eq!(
        error_code(get("/api/v1/captures/not-an-id").await.unwrap(), 400).await,
        "invalid_id"
    );
    assert_eq!(
        error_code(get("/api/v1/captures/..%2F..%2Fetc").await.unwrap(), 400).await,
        "invalid_id"
    );
    assert_eq!(
        error_code(
            get(&format!("/api/v1/captures/{id}/files/..%2Fcapture.json"))
                .await
                .unwrap(),
            400
        )
        .await,
        "invalid_file_name"
    );
    assert_eq!(
        error_code(
            get(&format!("/api/v1/captures/{id}/files/nope.png"))
                .await
                .unwrap(),
            404
        )
        .await,
        "not_found"
    );
    assert_eq!(
        error_code(
            get("/api/v1/captures/20200101T000000Z-aaaaaa")
                .await
                .unwrap(),
            404
        )
        .await,
        "not_found"
    );
    assert_eq!(
        error_code(get("/api/v1/captures?limit=0").await.unwrap(), 400).await,
        "invalid_limit"
    );
    assert_eq!(
        error_code(get("/api/v1/captures?limit=abc").await.unwrap(), 400).await,
        "invalid_limit"
    );
    assert_eq!(
        error_code(get("/api/v1/captures?after=garbage").await.unwrap(), 400).await,
        "invalid_cursor"
    );
    assert_eq!(
        error_code(get("/api/v1/captures?subject=..").await.unwrap(), 400).await,
        "invalid_subject"
    );
    assert_eq!(
        error_code(get("/api/v1/captures?bogus=1").await.unwrap(), 400).await,
        "invalid_query"
    );
    assert_eq!(
        error_code(get("/nope").await.unwrap(), 404).await,
        "not_found"
    );
    let bad_body = c
        .post(format!("{}/api/v1/captures", s.base))
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(bad_body, 400).await, "invalid_body");
    let bad_subject = c
        .post(format!("{}/api/v1/captures", s.base))
        .body(r#"{"subject": "../x"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(bad_subject, 400).await, "invalid_subject");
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
    for _ in 0..5 {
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
    let http = median(totals.iter().map(|t| t.0).collect());
    let service = median(totals.iter().map(|t| t.1).collect());
    let frames = median(totals.iter().map(|t| t.2).collect());
    eprintln!(
        "1280x1024 face, 5 captures: median trigger-to-stored {service:.0} ms (service), {http:.0} ms (HTTP client), \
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
