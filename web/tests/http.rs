//! The API over real HTTP on 127.0.0.1 (and 0.0.0.0 for authentication): input validation with
//! typed error codes, path traversal attempts, content types, range requests, paging and
//! filters, subjects and sessions, the tar archive, deletion, logins and roles, `/metrics`, the
//! OpenAPI document, and an event-stream client that never reads while captures run.
//!
//! Captures for the browsing tests are written straight into the store (known bytes, known
//! times); the back-pressure test runs real captures on the simulated face booth.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed setup is a failed run

use rig_capture::simulated::{SimObject, SimOptions, build_sim_booth};
use rig_capture::{CaptureService, ServiceConfig};
use rig_hal::sim::SimDeviceConfig;
use rig_hal::{Clock, SystemClock};
use rig_store::{
    CaptureId, SessionId, Store, StoreConfig, SubjectId, Timestamp, UserName, UserRole,
};
use rig_tests::measure::{own_cpu_seconds, percentile};
use rig_web::HttpSettings;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// 2026-12-01T00:00:00Z.
const DEC_1_MS: i64 = 1_796_083_200_000;
const DAY_MS: i64 = 86_400_000;
const DEPTH_BYTES: &[u8] = b"II*\0 not really a tiff, but 46 bytes of depth.";

struct Api {
    base: String,
    addr: SocketAddr,
    store: Store,
    client: reqwest::Client,
    _dir: tempfile::TempDir,
}

#[derive(Clone, Copy)]
struct Options {
    /// Listen on a non-loopback address of this machine (0.0.0.0 if it has none) instead of
    /// 127.0.0.1, and talk to it there.
    any_address: bool,
    /// `[http] metrics_token_file` contents, if any.
    metrics_token: Option<&'static str>,
    /// Accounts to create before the API starts: (name, role, password).
    users: &'static [(&'static str, UserRole, &'static str)],
    session_ttl_s: u64,
    event_capacity: usize,
}

const OPEN: Options = Options {
    any_address: false,
    metrics_token: None,
    users: &[],
    session_ttl_s: 3600,
    event_capacity: 64,
};

const ACCOUNTS: &[(&str, UserRole, &str)] = &[
    ("ada", UserRole::Admin, "ada's long password"),
    ("otto", UserRole::Operator, "otto's long password"),
];

/// The capture service on the simulated face booth and its store (free-space floor 0).
fn service(store: &Store, event_capacity: usize) -> CaptureService {
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let options = SimOptions {
        object: SimObject::Face,
        devices: SimDeviceConfig::default(),
        seed: 5,
        camera_binning: 1,
        pattern: None,
    };
    let booth = build_sim_booth(options, clock.clone()).unwrap();
    let calibration = booth.world.rig().calibration.clone();
    let session = SessionId::generate(Timestamp::from_unix_ms(DEC_1_MS).unwrap()).unwrap();
    let reconstructor = rig_recon::Reconstructor::new(&calibration, Default::default()).unwrap();
    CaptureService::start(
        ServiceConfig {
            machine: booth.machine,
            pattern: booth.pattern,
            reader: booth.reader,
            reconstructor,
            calibration_json: "{}".into(),
            store: store.clone(),
            outputs: Default::default(),
            session,
            default_subject: SubjectId::new("http-test").unwrap(),
            metadata: Default::default(),
            grab_timeout: Duration::from_secs(2),
            flip_timeout: Duration::from_millis(500),
            poll_interval: Duration::from_millis(50),
            event_capacity,
            preview: None,
        },
        Box::new(booth.devices.camera),
        Box::new(booth.devices.projector),
        clock,
    )
    .unwrap()
}

async fn start(options: Options) -> Api {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    for (name, role, password) in options.users {
        rig_web::add_user(&root, &UserName::new(*name).unwrap(), *role, password).unwrap();
    }
    let mut config = StoreConfig::new(&root);
    config.min_free_bytes = 0;
    let store = Store::open(config).unwrap();
    let metrics_token_file = options.metrics_token.map(|token| {
        let path = dir.path().join("metrics.token");
        std::fs::write(&path, format!("{token}\n")).unwrap();
        path
    });
    let settings = HttpSettings {
        session_ttl_s: options.session_ttl_s,
        metrics_token_file,
        ..HttpSettings::default()
    };
    let state = rig_web::AppState::with_settings(
        service(&store, options.event_capacity),
        store.clone(),
        &settings,
    )
    .unwrap();
    let (bind, talk) = match (options.any_address, non_loopback_ip()) {
        (true, Some(ip)) => (ip, ip),
        (true, None) => ("0.0.0.0".parse().unwrap(), "127.0.0.1".parse().unwrap()),
        (false, _) => ("127.0.0.1".parse().unwrap(), "127.0.0.1".parse().unwrap()),
    };
    let listener = tokio::net::TcpListener::bind(SocketAddr::new(bind, 0))
        .await
        .unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(rig_web::serve_api(listener, state, std::future::pending()));
    Api {
        base: format!("http://{}", SocketAddr::new(talk, addr.port())),
        addr,
        store,
        client: reqwest::Client::new(),
        _dir: dir,
    }
}

/// A non-loopback address of this machine that a listener can bind, if it has one (the
/// source address of its default route; no packet is sent).
fn non_loopback_ip() -> Option<std::net::IpAddr> {
    let probe = std::net::UdpSocket::bind("0.0.0.0:0").ok()?;
    probe.connect("192.0.2.1:9").ok()?;
    let ip = probe.local_addr().ok()?.ip();
    let bindable = std::net::TcpListener::bind(SocketAddr::new(ip, 0)).is_ok();
    (!ip.is_loopback() && !ip.is_unspecified() && bindable).then_some(ip)
}

/// Stores a capture of `subject` in `session` at `created_ms` with three files.
fn put_capture(store: &Store, subject: &str, session: &str, created_ms: i64) -> CaptureId {
    let created = Timestamp::from_unix_ms(created_ms).unwrap();
    let report = format!("{{\"subject\": \"{subject}\"}}");
    store
        .store_capture(
            SubjectId::new(subject).unwrap(),
            SessionId::new(session).unwrap(),
            created,
            [
                ("depth.tiff", DEPTH_BYTES),
                ("frames/000.png", b"\x89PNG fake".as_slice()),
                ("report.json", report.as_bytes()),
            ],
            serde_json::json!({"timings_ms": [{"stage": "decode", "ms": 12.5}]}),
        )
        .unwrap()
}

impl Api {
    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn get(&self, path: &str) -> reqwest::Response {
        self.client.get(self.url(path)).send().await.unwrap()
    }

    async fn json(&self, path: &str) -> serde_json::Value {
        let resp = self.get(path).await;
        assert_eq!(resp.status(), 200, "GET {path}");
        resp.json().await.unwrap()
    }
}

/// Asserts the status and returns the error body's `code`.
async fn error_code(resp: reqwest::Response, status: u16) -> String {
    let url = resp.url().to_string();
    assert_eq!(resp.status().as_u16(), status, "{url}");
    assert_eq!(resp.headers()["content-type"], "application/json", "{url}");
    let body: serde_json::Value = resp.json().await.unwrap();
    body["error"]["code"].as_str().unwrap().to_owned()
}

fn ids(page: &serde_json::Value) -> Vec<String> {
    page["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap().to_owned())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_input_gets_typed_errors() {
    let api = start(OPEN).await;
    let id = put_capture(&api.store, "S-1", "visit-1", DEC_1_MS);
    let cases: &[(&str, u16, &str)] = &[
        ("/api/v1/captures/not-an-id", 400, "invalid_id"),
        (
            "/api/v1/captures/20261213T120102Z-UPPER1",
            400,
            "invalid_id",
        ),
        ("/api/v1/captures/%FF", 400, "invalid_path"),
        ("/api/v1/captures/20261213T120102Z-000000", 404, "not_found"),
        ("/api/v1/captures?limit=0", 400, "invalid_limit"),
        ("/api/v1/captures?limit=1001", 400, "invalid_limit"),
        ("/api/v1/captures?limit=ten", 400, "invalid_limit"),
        ("/api/v1/captures?limit=1&limit=2", 400, "invalid_query"),
        ("/api/v1/captures?after=garbage", 400, "invalid_cursor"),
        ("/api/v1/captures?subject=..%2Fetc", 400, "invalid_subject"),
        ("/api/v1/captures?session=a%20b", 400, "invalid_session"),
        ("/api/v1/captures?from=2026-02-30", 400, "invalid_date"),
        ("/api/v1/captures?before=yesterday", 400, "invalid_date"),
        (
            "/api/v1/captures?from=2026-12-02&before=2026-12-01",
            400,
            "invalid_date",
        ),
        ("/api/v1/captures?colour=red", 400, "invalid_query"),
        ("/api/v1/subjects/-x/sessions", 400, "invalid_subject"),
        ("/api/v1/nothing-here", 404, "not_found"),
    ];
    for (path, status, code) in cases {
        assert_eq!(
            error_code(api.get(path).await, *status).await,
            *code,
            "{path}"
        );
    }
    let url = api.url(&format!("/api/v1/captures/{id}"));
    let resp = api.client.put(&url).send().await.unwrap();
    assert_eq!(error_code(resp, 405).await, "method_not_allowed");
    let trigger = api.url("/api/v1/captures");
    for body in ["{", "[]", "{\"subject\": \"../x\"}", "{\"subjekt\": \"a\"}"] {
        let resp = api.client.post(&trigger).body(body).send().await.unwrap();
        let code = error_code(resp, 400).await;
        assert!(
            code == "invalid_body" || code == "invalid_subject",
            "{body}: {code}"
        );
    }
    let login = api.url("/api/v1/login");
    let resp = api
        .client
        .post(&login)
        .body("{\"name\": 1}")
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(resp, 400).await, "invalid_body");
}

/// A GET sent byte for byte as given (no normalisation); returns status and body.
async fn raw_get(api: &Api, target: &str) -> (u16, Vec<u8>) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let port = api.addr.port();
    let mut stream = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    let request = format!("GET {target} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).await.unwrap();
    let head_end = response.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = std::str::from_utf8(&response[..head_end]).unwrap();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    assert!(
        !head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked"),
        "{head}"
    );
    (status, response[head_end + 4..].to_vec())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn traversal_attempts_never_reach_a_file_outside_the_manifest() {
    let api = start(OPEN).await;
    let id = put_capture(&api.store, "S-1", "visit-1", DEC_1_MS);
    std::fs::write(api.store.root().join("secret.txt"), b"secret").unwrap();
    let attempts = [
        "../secret.txt",
        "..%2Fsecret.txt",
        "%2e%2e/%2e%2e/secret.txt",
        "frames/../../secret.txt",
        "frames/%2e%2e/%2e%2e/%2e%2e/secret.txt",
        "/etc/passwd",
        "%2Fetc%2Fpasswd",
        "capture.json",
        "frames",
        "frames/",
        "depth.tiff%00.png",
        "DEPTH.TIFF",
        "..\\secret.txt",
    ];
    for name in attempts {
        // Sent as raw bytes: an HTTP client library would resolve the dot segments itself.
        let (status, body) = raw_get(&api, &format!("/api/v1/captures/{id}/files/{name}")).await;
        // Refused with a typed error body (which may quote the name, never the file).
        assert!(status == 400 || status == 404, "{name}: status {status}");
        let body: serde_json::Value = serde_json::from_slice(&body).unwrap();
        let code = body["error"]["code"].as_str().unwrap();
        assert!(
            code == "invalid_file_name" || code == "not_found",
            "{name}: {code}"
        );
    }
    // The id is validated too: it can never name a folder outside `captures/`.
    for raw in ["..", "%2e%2e", "..%2F..%2Fdata"] {
        let (status, body) =
            raw_get(&api, &format!("/api/v1/captures/{raw}/files/depth.tiff")).await;
        assert_eq!(status, 400, "{raw}");
        let body: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(body["error"]["code"], "invalid_id", "{raw}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn files_download_with_content_types_and_ranges() {
    let api = start(OPEN).await;
    let id = put_capture(&api.store, "S-1", "visit-1", DEC_1_MS);
    let detail = api.json(&format!("/api/v1/captures/{id}")).await;
    let files = detail["files"].as_array().unwrap();
    let types: Vec<(&str, &str)> = files
        .iter()
        .map(|f| {
            (
                f["name"].as_str().unwrap(),
                f["content_type"].as_str().unwrap(),
            )
        })
        .collect();
    assert!(types.contains(&("depth.tiff", "image/tiff")), "{types:?}");
    assert!(
        types.contains(&("frames/000.png", "image/png")),
        "{types:?}"
    );
    for f in files {
        let resp = api.get(f["url"].as_str().unwrap()).await;
        assert_eq!(resp.status(), 200);
        assert_eq!(
            resp.headers()["content-type"],
            f["content_type"].as_str().unwrap()
        );
        assert_eq!(resp.headers()["accept-ranges"], "bytes");
        assert_eq!(resp.headers()["x-content-type-options"], "nosniff");
        let body = resp.bytes().await.unwrap();
        assert_eq!(body.len() as u64, f["size"].as_u64().unwrap());
    }
    let url = api.url(&format!("/api/v1/captures/{id}/files/depth.tiff"));
    let size = DEPTH_BYTES.len();
    let range = |r: &'static str| api.client.get(&url).header("range", r).send();

    let resp = range("bytes=4-9").await.unwrap();
    assert_eq!(resp.status(), 206);
    assert_eq!(resp.headers()["content-range"], format!("bytes 4-9/{size}"));
    assert_eq!(resp.bytes().await.unwrap(), &DEPTH_BYTES[4..10]);

    let resp = range("bytes=40-").await.unwrap();
    assert_eq!(resp.status(), 206);
    assert_eq!(resp.bytes().await.unwrap(), &DEPTH_BYTES[40..]);

    let resp = range("bytes=-5").await.unwrap();
    assert_eq!(resp.status(), 206);
    assert_eq!(resp.bytes().await.unwrap(), &DEPTH_BYTES[size - 5..]);

    let resp = range("bytes=1000-2000").await.unwrap();
    assert_eq!(resp.status(), 416);
    assert_eq!(resp.headers()["content-range"], format!("bytes */{size}"));

    let resp = api.client.head(&url).send().await.unwrap();
    assert_eq!(resp.status(), 200);
    assert_eq!(resp.headers()["content-length"], size.to_string());
    assert!(resp.bytes().await.unwrap().is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn listing_pages_and_filters_by_subject_session_and_date() {
    let api = start(OPEN).await;
    let mut all = Vec::new();
    for day in 0..6 {
        let subject = if day % 2 == 0 { "S-even" } else { "S-odd" };
        let session = if day < 3 { "early" } else { "late" };
        all.push(put_capture(
            &api.store,
            subject,
            session,
            DEC_1_MS + day * DAY_MS,
        ));
    }
    all.reverse(); // newest first

    let mut seen = Vec::new();
    let mut path = "/api/v1/captures?limit=4".to_owned();
    loop {
        let page = api.json(&path).await;
        seen.extend(ids(&page));
        match page["next"].as_str() {
            Some(next) => path = format!("/api/v1/captures?limit=4&after={next}"),
            None => break,
        }
    }
    let all_strings: Vec<String> = all.iter().map(ToString::to_string).collect();
    let pick = |indices: &[usize]| -> Vec<String> {
        indices.iter().map(|&i| all_strings[i].clone()).collect()
    };
    assert_eq!(seen, all_strings);

    let even = api.json("/api/v1/captures?subject=S-even").await;
    assert_eq!(ids(&even), pick(&[1, 3, 5]));
    let late_odd = api
        .json("/api/v1/captures?subject=S-odd&session=late")
        .await;
    assert_eq!(ids(&late_odd), pick(&[0, 2]));
    // Dec 2 (inclusive) to Dec 4 (exclusive): days 1 and 2.
    let window = api
        .json("/api/v1/captures?from=2026-12-02&before=2026-12-04T00:00:00Z")
        .await;
    assert_eq!(ids(&window), pick(&[3, 4]));
    let item = &window["items"][0];
    assert_eq!(item["subject"], "S-even");
    assert_eq!(item["created"], "2026-12-03T00:00:00.000Z");
    assert_eq!(item["file_count"], 3);

    let subjects = api.json("/api/v1/subjects").await;
    let names: Vec<&str> = subjects["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["subject"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["S-even", "S-odd"]);
    assert_eq!(subjects["items"][0]["capture_count"], 3);
    assert_eq!(subjects["items"][0]["session_count"], 2);
    let sessions = api
        .json(subjects["items"][0]["sessions_url"].as_str().unwrap())
        .await;
    let sessions: Vec<&str> = sessions["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["session"].as_str().unwrap())
        .collect();
    assert_eq!(sessions, ["late", "early"]);
    let none = api.json("/api/v1/subjects/S-nobody/sessions").await;
    assert!(none["items"].as_array().unwrap().is_empty());
}

/// Listings are kept as sent while the index is unchanged; every capture stored or deleted
/// shows in the next listing at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_listing_shows_every_change_to_the_store_at_once() {
    let api = start(OPEN).await;
    let first = put_capture(&api.store, "S-1", "v", DEC_1_MS).to_string();
    let path = "/api/v1/captures?subject=S-1&limit=10";
    let page = api.json(path).await;
    assert_eq!(ids(&page), std::slice::from_ref(&first));
    // The same query spelt otherwise gets the same answer.
    assert_eq!(
        api.json("/api/v1/captures?limit=10&subject=S-1").await,
        page
    );
    let second = put_capture(&api.store, "S-1", "v", DEC_1_MS + DAY_MS).to_string();
    assert_eq!(ids(&api.json(path).await), [second.clone(), first.clone()]);
    let resp = api
        .client
        .delete(api.url(&format!("/api/v1/captures/{second}")))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 204);
    assert_eq!(ids(&api.json(path).await), [first]);
    let resp = api.get(path).await;
    assert_eq!(
        resp.headers()[reqwest::header::CONTENT_TYPE],
        "application/json"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_capture_exports_as_one_tar_and_deletes() {
    let api = start(OPEN).await;
    let id = put_capture(&api.store, "S-1", "visit-1", DEC_1_MS);
    let resp = api.get(&format!("/api/v1/captures/{id}/archive")).await;
    assert_eq!(resp.status(), 200);
    assert_eq!(resp.headers()["content-type"], "application/x-tar");
    assert_eq!(
        resp.headers()["content-disposition"],
        format!("attachment; filename=\"{id}.tar\"")
    );
    let bytes = resp.bytes().await.unwrap();
    let mut archive = tar::Archive::new(bytes.as_ref());
    let mut entries = Vec::new();
    for entry in archive.entries().unwrap() {
        let mut entry = entry.unwrap();
        let path = entry.path().unwrap().to_string_lossy().into_owned();
        let mut content = Vec::new();
        std::io::Read::read_to_end(&mut entry, &mut content).unwrap();
        entries.push((path, content));
    }
    let names: Vec<&str> = entries.iter().map(|(p, _)| p.as_str()).collect();
    let expected: Vec<String> = [
        "capture.json",
        "depth.tiff",
        "frames/000.png",
        "report.json",
    ]
    .iter()
    .map(|n| format!("{id}/{n}"))
    .collect();
    assert_eq!(names, expected);
    assert_eq!(entries[1].1, DEPTH_BYTES);

    let missing = api
        .get("/api/v1/captures/20261213T120102Z-000000/archive")
        .await;
    assert_eq!(error_code(missing, 404).await, "not_found");

    let url = api.url(&format!("/api/v1/captures/{id}"));
    assert_eq!(api.client.delete(&url).send().await.unwrap().status(), 204);
    assert_eq!(
        error_code(api.get(&format!("/api/v1/captures/{id}")).await, 404).await,
        "not_found"
    );
    let again = api.client.delete(&url).send().await.unwrap();
    assert_eq!(error_code(again, 404).await, "not_found");
    assert!(ids(&api.json("/api/v1/captures").await).is_empty());
}

/// Every route of the API: (method, path with sample parameters, documented path).
const ROUTES: &[(&str, &str, &str)] = &[
    ("get", "/", "/"),
    ("get", "/healthz", "/healthz"),
    ("get", "/metrics", "/metrics"),
    ("get", "/api/v1/openapi.json", "/api/v1/openapi.json"),
    ("get", "/api/v1/status", "/api/v1/status"),
    ("post", "/api/v1/login", "/api/v1/login"),
    ("post", "/api/v1/logout", "/api/v1/logout"),
    ("get", "/api/v1/session", "/api/v1/session"),
    ("get", "/api/v1/captures", "/api/v1/captures"),
    ("post", "/api/v1/captures", "/api/v1/captures"),
    ("get", "/api/v1/captures/ID", "/api/v1/captures/{id}"),
    ("delete", "/api/v1/captures/ID", "/api/v1/captures/{id}"),
    (
        "get",
        "/api/v1/captures/ID/files/depth.tiff",
        "/api/v1/captures/{id}/files/{name}",
    ),
    (
        "get",
        "/api/v1/captures/ID/archive",
        "/api/v1/captures/{id}/archive",
    ),
    ("get", "/api/v1/subjects", "/api/v1/subjects"),
    (
        "get",
        "/api/v1/subjects/S-1/sessions",
        "/api/v1/subjects/{subject}/sessions",
    ),
    ("get", "/api/v1/events", "/api/v1/events"),
    ("get", "/api/v1/sim/faults", "/api/v1/sim/faults"),
    ("post", "/api/v1/sim/faults", "/api/v1/sim/faults"),
];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_lists_every_route() {
    let api = start(OPEN).await;
    let doc = api.json("/api/v1/openapi.json").await;
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let paths = doc["paths"].as_object().unwrap();
    let documented: usize = paths.values().map(|p| p.as_object().unwrap().len()).sum();
    assert_eq!(
        documented,
        ROUTES.len(),
        "{:?}",
        paths.keys().collect::<Vec<_>>()
    );
    for (method, _, path) in ROUTES {
        assert!(
            paths[*path][*method].is_object(),
            "{method} {path} is not documented"
        );
    }
    // And every documented route is served (not the router's "no such route").
    for (path, item) in paths {
        for method in item.as_object().unwrap().keys() {
            let concrete = path
                .replace("{id}", "20261213T120102Z-000000")
                .replace("{name}", "depth.tiff")
                .replace("{subject}", "S-1");
            let method = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
            let request = api.client.request(method.clone(), api.url(&concrete));
            let resp = tokio::time::timeout(Duration::from_secs(5), request.send())
                .await
                .unwrap()
                .unwrap();
            if resp.status() == 404 {
                let body: serde_json::Value = resp.json().await.unwrap();
                assert_ne!(
                    body["error"]["message"], "no such route",
                    "{method} {concrete}"
                );
            }
        }
    }
    assert_eq!(doc, serde_json::to_value(rig_web::openapi()).unwrap());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_expose_store_devices_http_and_stage_timings() {
    let api = start(OPEN).await;
    put_capture(&api.store, "S-1", "visit-1", DEC_1_MS);
    put_capture(&api.store, "S-1", "visit-1", DEC_1_MS + 1);
    api.json("/api/v1/captures").await;
    error_code(api.get("/api/v1/captures/bad").await, 400).await;
    let resp = api.get("/metrics").await;
    assert_eq!(resp.status(), 200);
    assert!(
        resp.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain; version=0.0.4")
    );
    let text = resp.text().await.unwrap();
    for line in [
        "rigd_store_captures 2",
        "rigd_device_up{device=\"camera\"} 1",
        "rigd_device_up{device=\"projector\"} 1",
        "rigd_capture_state{state=\"idle\"} 1",
        "rigd_http_requests_total{method=\"GET\",route=\"/api/v1/captures\",status=\"200\"} 1",
        "rigd_http_requests_total{method=\"GET\",route=\"/api/v1/captures/{id}\",status=\"400\"} 1",
        "rigd_captures_stored_total 0",
        "# TYPE rigd_capture_seconds histogram",
        "# TYPE rigd_capture_failures_total counter",
    ] {
        assert!(
            text.lines().any(|l| l == line),
            "missing {line:?} in\n{text}"
        );
    }
    // Every sample line is `name{labels} value` with a numeric value.
    for line in text.lines().filter(|l| !l.starts_with('#')) {
        let value = line.rsplit_once(' ').unwrap().1;
        assert!(value.parse::<f64>().is_ok(), "{line}");
    }
}

/// Reads server-sent events until one named in `kinds`; returns its name and data.
async fn next_event(
    events: &mut reqwest::Response,
    buffer: &mut String,
    kinds: &[&str],
) -> (String, String) {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        while let Some(end) = buffer.find("\n\n") {
            let block: String = buffer.drain(..end + 2).collect();
            let name = block.lines().find_map(|l| l.strip_prefix("event:"));
            if let Some(name) = name.map(str::trim).filter(|n| kinds.contains(n)) {
                let data = block.lines().find_map(|l| l.strip_prefix("data:"));
                return (name.to_owned(), data.unwrap_or_default().trim().to_owned());
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        let chunk = tokio::time::timeout(left, events.chunk())
            .await
            .expect("event not seen in time")
            .unwrap()
            .expect("event stream ended");
        buffer.push_str(std::str::from_utf8(&chunk).unwrap());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_reads_events_does_not_stall_capture() {
    let api = start(Options {
        event_capacity: 4,
        ..OPEN
    })
    .await;
    // The stalled client: connected, headers read, body never read again.
    let stalled = api.get("/api/v1/events").await;
    assert_eq!(stalled.headers()["content-type"], "text/event-stream");
    let mut watcher = api.get("/api/v1/events").await;
    let mut buffer = String::new();
    let captures = 3;
    let mut outcomes = Vec::new();
    for _ in 0..captures {
        let resp = api
            .client
            .post(api.url("/api/v1/captures"))
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status(), 202);
        // Whether the simulated face decodes is the pipeline's business; here it matters that
        // each capture runs to its end while a client is stalled.
        let finished = ["capture_stored", "capture_failed"];
        let (name, data) = next_event(&mut watcher, &mut buffer, &finished).await;
        let event: serde_json::Value = serde_json::from_str(&data).unwrap();
        outcomes.push((name, event["elapsed_ms"].as_u64(), event["code"].clone()));
    }
    println!("captures with a stalled SSE client (face booth, test build): {outcomes:?}");
    let status = api.json("/api/v1/status").await;
    let finished = status["stored"].as_u64().unwrap() + status["failed"].as_u64().unwrap();
    assert_eq!(finished, captures);
    // The metrics collector follows the event stream on its own task: wait until it caught up.
    let stored = outcomes.iter().filter(|o| o.0 == "capture_stored").count();
    let mut expected = vec![
        format!("rigd_captures_started_total {captures}"),
        format!("rigd_captures_stored_total {stored}"),
    ];
    if stored > 0 {
        expected.push(format!("rigd_capture_seconds_count {stored}"));
        expected.push("rigd_capture_stage_seconds_count{stage=".to_owned());
    }
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let metrics = api.get("/metrics").await.text().await.unwrap();
        if expected.iter().all(|e| metrics.contains(e.as_str())) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "{expected:?} not all in\n{metrics}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    drop(stalled);
}

// ---- authentication ----

async fn login(api: &Api, name: &str, password: &str) -> reqwest::Response {
    api.client
        .post(api.url("/api/v1/login"))
        .json(&serde_json::json!({"name": name, "password": password}))
        .send()
        .await
        .unwrap()
}

/// Logs in and returns the `Cookie` header value.
async fn cookie(api: &Api, name: &str, password: &str) -> String {
    let resp = login(api, name, password).await;
    assert_eq!(resp.status(), 200);
    let set = resp.headers()["set-cookie"].to_str().unwrap().to_owned();
    for attribute in ["HttpOnly", "SameSite=Strict", "Path=/", "Max-Age="] {
        assert!(set.contains(attribute), "{set}");
    }
    assert!(!set.contains("Secure"), "plain http: {set}");
    set.split(';').next().unwrap().to_owned()
}

async fn request(api: &Api, method: &str, path: &str, cookie: Option<&str>) -> reqwest::Response {
    let method = reqwest::Method::from_bytes(method.to_uppercase().as_bytes()).unwrap();
    let mut req = api.client.request(method, api.url(path));
    if let Some(c) = cookie {
        req = req.header("cookie", c);
    }
    tokio::time::timeout(Duration::from_secs(10), req.send())
        .await
        .unwrap()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_accounts_a_non_loopback_listener_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = StoreConfig::new(dir.path());
    config.min_free_bytes = 0;
    let store = Store::open(config).unwrap();
    let state = rig_web::AppState::with_settings(
        service(&store, 8),
        store.clone(),
        &HttpSettings::default(),
    )
    .unwrap();
    assert!(!state.auth_required());
    let listener = tokio::net::TcpListener::bind("0.0.0.0:0").await.unwrap();
    let err = rig_web::serve_api(listener, state, std::future::pending())
        .await
        .unwrap_err();
    assert!(matches!(err, rig_web::ListenError::NotLoopback(_)), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_a_non_loopback_listener_every_route_but_healthz_needs_a_login() {
    let api = start(Options {
        any_address: true,
        users: ACCOUNTS,
        ..OPEN
    })
    .await;
    assert!(!api.addr.ip().is_loopback());
    let id = put_capture(&api.store, "S-1", "visit-1", DEC_1_MS);
    let concrete = |p: &str| p.replace("ID", id.as_str());
    for (method, path, _) in ROUTES {
        let resp = request(&api, method, &concrete(path), None).await;
        match *path {
            "/healthz" => assert_eq!(resp.status(), 200),
            // The UI shell holds no data: it answers, and its API calls then need the login.
            "/" => {
                assert_eq!(resp.status(), 200);
                assert!(
                    resp.headers()["content-type"]
                        .to_str()
                        .unwrap()
                        .starts_with("text/html")
                );
                let page = resp.text().await.unwrap();
                assert!(page.contains("id=\"login-form\""));
            }
            // The login itself answers (here: a malformed body), never anything else.
            "/api/v1/login" => assert_eq!(error_code(resp, 400).await, "invalid_body"),
            // Without a non-loopback address here the client is on loopback, where scrapes
            // are allowed.
            "/metrics" if non_loopback_ip().is_none() => assert_eq!(resp.status(), 200),
            _ => {
                assert_eq!(resp.headers()["www-authenticate"], "Cookie realm=\"rigd\"");
                assert_eq!(
                    error_code(resp, 401).await,
                    "unauthenticated",
                    "{method} {path}"
                );
            }
        }
    }
    let resp = request(&api, "get", "/no/such/route", None).await;
    assert_eq!(error_code(resp, 401).await, "unauthenticated");
    let resp = request(&api, "get", "/api/v1/status", Some("rigd_session=forged")).await;
    assert_eq!(error_code(resp, 401).await, "unauthenticated");

    // Wrong password, unknown user: the same refusal.
    assert_eq!(
        error_code(login(&api, "otto", "wrong").await, 401).await,
        "invalid_credentials"
    );
    assert_eq!(
        error_code(login(&api, "nobody", "x").await, 401).await,
        "invalid_credentials"
    );
    assert_eq!(
        error_code(login(&api, "Bad Name", "x").await, 401).await,
        "invalid_credentials"
    );

    // An operator reviews and may trigger, but may not delete.
    let otto = cookie(&api, "otto", "otto's long password").await;
    let me: serde_json::Value = request(&api, "get", "/api/v1/session", Some(&otto))
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(me["name"], "otto");
    assert_eq!(me["role"], "operator");
    assert_eq!(me["auth_required"], true);
    for path in [
        "/api/v1/status",
        "/api/v1/captures",
        "/api/v1/subjects",
        "/metrics",
        "/api/v1/openapi.json",
    ] {
        assert_eq!(
            request(&api, "get", path, Some(&otto)).await.status(),
            200,
            "{path}"
        );
    }
    let file = concrete("/api/v1/captures/ID/files/depth.tiff");
    let body = request(&api, "get", &file, Some(&otto))
        .await
        .bytes()
        .await
        .unwrap();
    assert_eq!(body, DEPTH_BYTES);
    let capture = concrete("/api/v1/captures/ID");
    let resp = request(&api, "delete", &capture, Some(&otto)).await;
    assert_eq!(error_code(resp, 403).await, "forbidden");

    // An admin may delete.
    let ada = cookie(&api, "ada", "ada's long password").await;
    assert_eq!(
        request(&api, "delete", &capture, Some(&ada)).await.status(),
        204
    );

    // Logging out ends the session (and clears the cookie).
    let resp = request(&api, "post", "/api/v1/logout", Some(&otto)).await;
    assert_eq!(resp.status(), 204);
    assert!(
        resp.headers()["set-cookie"]
            .to_str()
            .unwrap()
            .contains("Max-Age=0")
    );
    let resp = request(&api, "get", "/api/v1/status", Some(&otto)).await;
    assert_eq!(error_code(resp, 401).await, "unauthenticated");
    assert_eq!(
        request(&api, "get", "/api/v1/status", Some(&ada))
            .await
            .status(),
        200
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_expire() {
    let api = start(Options {
        users: ACCOUNTS,
        session_ttl_s: 1,
        ..OPEN
    })
    .await;
    // Accounts exist: logins are required on loopback too.
    let resp = request(&api, "get", "/api/v1/status", None).await;
    assert_eq!(error_code(resp, 401).await, "unauthenticated");
    let ada = cookie(&api, "ada", "ada's long password").await;
    assert_eq!(
        request(&api, "get", "/api/v1/status", Some(&ada))
            .await
            .status(),
        200
    );
    tokio::time::sleep(Duration::from_millis(1200)).await;
    let resp = request(&api, "get", "/api/v1/status", Some(&ada)).await;
    assert_eq!(error_code(resp, 401).await, "unauthenticated");
}

// ---- load (measured, not asserted) ----

/// 50 clients listing and downloading on loopback while captures run back to back; prints
/// latency percentiles, errors and capture timings. `RIGD_LOAD_SECONDS` (default 30) sets the
/// duration. Run with `cargo test --release -p rig-web --test http -- --ignored --nocapture`.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "load measurement: prints figures, asserts nothing about time"]
async fn api_under_load() {
    let seconds: u64 = std::env::var("RIGD_LOAD_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let api = Arc::new(start(OPEN).await);
    let stored_ids: Vec<CaptureId> = (0..1000)
        .map(|i| {
            put_capture(
                &api.store,
                &format!("S-{}", i % 40),
                "load",
                DEC_1_MS + i * 1000,
            )
        })
        .collect();
    let file = format!("/api/v1/captures/{}/files/depth.tiff", stored_ids[500]);

    let cpu_start = own_cpu_seconds();
    let stop = Instant::now() + Duration::from_secs(seconds);
    let capture_api = api.clone();
    let captures = tokio::spawn(async move {
        let mut elapsed = Vec::new();
        let mut watcher = capture_api.get("/api/v1/events").await;
        let mut buffer = String::new();
        while Instant::now() < stop {
            let resp = capture_api
                .client
                .post(capture_api.url("/api/v1/captures"))
                .send()
                .await
                .unwrap();
            if resp.status() != 202 {
                continue;
            }
            let finished = ["capture_stored", "capture_failed"];
            let (_, data) = next_event(&mut watcher, &mut buffer, &finished).await;
            let event: serde_json::Value = serde_json::from_str(&data).unwrap();
            elapsed.push(event["elapsed_ms"].as_u64().unwrap_or(0));
        }
        elapsed
    });
    let mut clients = Vec::new();
    for c in 0..50u32 {
        let api = api.clone();
        let file = file.clone();
        clients.push(tokio::spawn(async move {
            let (mut list_ms, mut file_ms, mut errors) = (Vec::new(), Vec::new(), 0u32);
            let mut n = 0u32;
            while Instant::now() < stop {
                let listing = c.is_multiple_of(2) || n.is_multiple_of(2);
                let path = if listing {
                    format!("/api/v1/captures?limit=50&subject=S-{}", n % 40)
                } else {
                    file.clone()
                };
                let t = Instant::now();
                let ok = match api.client.get(api.url(&path)).send().await {
                    Ok(resp) => resp.status() == 200 && resp.bytes().await.is_ok(),
                    Err(_) => false,
                };
                let ms = t.elapsed().as_secs_f64() * 1e3;
                if !ok {
                    errors += 1;
                } else if listing {
                    list_ms.push(ms);
                } else {
                    file_ms.push(ms);
                }
                n += 1;
            }
            (list_ms, file_ms, errors)
        }));
    }
    let (mut list_ms, mut file_ms, mut errors) = (Vec::new(), Vec::new(), 0);
    for c in clients {
        let (l, f, e) = c.await.unwrap();
        list_ms.extend(l);
        file_ms.extend(f);
        errors += e;
    }
    let capture_ms = captures.await.unwrap();
    let cpu = own_cpu_seconds() - cpu_start;
    list_ms.sort_by(f64::total_cmp);
    file_ms.sort_by(f64::total_cmp);
    println!(
        "load {seconds} s, 50 clients, 1000 captures indexed: listing n={} p50 {:.2} ms p99 {:.2} ms; \
         download n={} p50 {:.2} ms p99 {:.2} ms; errors {errors}; captures during load (ms): {capture_ms:?}; \
         process CPU {cpu:.1} s",
        list_ms.len(),
        percentile(&list_ms, 0.5),
        percentile(&list_ms, 0.99),
        file_ms.len(),
        percentile(&file_ms, 0.5),
        percentile(&file_ms, 0.99),
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn repeated_failed_logins_are_throttled_with_retry_after() {
    let api = start(Options {
        users: ACCOUNTS,
        ..OPEN
    })
    .await;
    for _ in 0..5 {
        assert_eq!(
            error_code(login(&api, "otto", "guess").await, 401).await,
            "invalid_credentials"
        );
    }
    // Locked: even the right password is refused, without a password check.
    let resp = login(&api, "otto", "otto's long password").await;
    let retry: u64 = resp.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        (1..=1).contains(&retry),
        "first back-off is 1 s, got {retry}"
    );
    assert_eq!(error_code(resp, 429).await, "too_many_attempts");
    // The client address is held too: another account from here waits as well.
    assert_eq!(
        error_code(login(&api, "ada", "ada's long password").await, 429).await,
        "too_many_attempts"
    );
    tokio::time::sleep(Duration::from_millis(1100)).await;
    // After the back-off the right password works and clears the count.
    cookie(&api, "otto", "otto's long password").await;
    assert_eq!(
        error_code(login(&api, "otto", "guess").await, 401).await,
        "invalid_credentials"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_first_account_takes_effect_without_a_restart() {
    let api = start(OPEN).await;
    assert_eq!(api.get("/api/v1/status").await.status(), 200, "open");
    let root = api.store.root().to_path_buf();
    rig_web::add_user(
        &root,
        &UserName::new("ada").unwrap(),
        UserRole::Admin,
        "ada's long password",
    )
    .unwrap();
    assert_eq!(
        error_code(api.get("/api/v1/status").await, 401).await,
        "unauthenticated"
    );
    let ada = cookie(&api, "ada", "ada's long password").await;
    let resp = request(&api, "get", "/api/v1/status", Some(&ada)).await;
    assert_eq!(resp.status(), 200);
    // The client is on loopback: scrapes need no session.
    assert_eq!(api.get("/metrics").await.status(), 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_a_non_loopback_listener_metrics_need_the_scrape_token() {
    let Some(_) = non_loopback_ip() else {
        eprintln!("no non-loopback address on this machine: skipped");
        return;
    };
    let api = start(Options {
        any_address: true,
        users: ACCOUNTS,
        metrics_token: Some("scrape-me-7f3a"),
        ..OPEN
    })
    .await;
    assert!(!api.addr.ip().is_loopback() && !api.addr.ip().is_unspecified());
    assert_eq!(
        error_code(api.get("/metrics").await, 401).await,
        "unauthenticated"
    );
    let with = |token: &'static str| {
        api.client
            .get(api.url("/metrics"))
            .header("authorization", format!("Bearer {token}"))
            .send()
    };
    let resp = with("scrape-me-7f3a").await.unwrap();
    assert_eq!(resp.status(), 200);
    assert!(
        resp.text()
            .await
            .unwrap()
            .contains("rigd_store_below_floor 0")
    );
    assert_eq!(
        error_code(with("scrape-me-7f3b").await.unwrap(), 401).await,
        "unauthenticated"
    );
    // The token opens /metrics only.
    let resp = api
        .client
        .get(api.url("/api/v1/status"))
        .header("authorization", "Bearer scrape-me-7f3a")
        .send()
        .await
        .unwrap();
    assert_eq!(error_code(resp, 401).await, "unauthenticated");
}
