//! `rigd serve`: the daemon. Reads the configuration ([`crate::config`]), opens the store,
//! builds the booth ([`crate::booth`]: simulated, or V4L2 camera + KMS projector), starts the
//! capture service, the pedal driver and the HTTP API, and talks to systemd
//! ([`crate::notify`]): `READY=1` once store, devices and socket are up, `STATUS=` on every
//! state change, `WATCHDOG=1` only while the capture loop is alive, `STOPPING=1` on
//! SIGTERM/SIGINT, after which the capture in flight is finished (if it is being stored) or
//! aborted, and the projector blanked.

use crate::config::{ConfigFile, Overrides, Scene, Settings};
use crate::notify::{Notifier, status_line};
use anyhow::{Context, Result};
use rig_capture::{CaptureService, ServiceConfig, ServiceEvent};
use rig_store::{SessionId, Store, StoreConfig, SubjectId, Timestamp};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// `rigd serve` options: each overrides the configuration file.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Configuration file (TOML, see `systemd/rigd.toml`); without it, defaults apply.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run on the simulated booth (camera, projector on a simulated scene), whatever the
    /// configuration names.
    #[arg(long)]
    pub simulate: bool,
    /// Address of the HTTP API [default: 127.0.0.1:8750].
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Data folder: captures, index, accounts and calibration state (`calibration/`)
    /// [default: rigd-data].
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Simulated scene [default: face].
    #[arg(long, value_enum)]
    pub scene: Option<Scene>,
    /// Projector latency in grabs (the simulated one's and the machine's) [default: 1].
    #[arg(long)]
    pub latency_frames: Option<u32>,
    /// Serial port of the pedal box (protocol mode), e.g. the pty printed by `rigd pedal-sim`
    /// or `/dev/rig-pedal`. Without a pedal, captures are triggered over HTTP only.
    #[arg(long)]
    pub pedal: Option<PathBuf>,
    /// Pattern description to project (JSON, e.g. `examples/seed-1280x1024.pattern.json`);
    /// default: the booth's phase-shift pattern (`examples/phase-shift-1280x1024.pattern.json`).
    #[arg(long)]
    pub pattern: Option<PathBuf>,
    /// Subject of captures whose trigger names none [default: anonymous].
    #[arg(long)]
    pub subject: Option<String>,
    /// Preview mode: live depth maps on the event stream (`preview_depth`: a 3-slide pattern
    /// captured back to back, never stored); triggers still make full captures.
    #[arg(long)]
    pub preview: bool,
}

impl Args {
    fn overrides(&self) -> Overrides {
        Overrides {
            simulate: self.simulate,
            listen: self.listen,
            data_dir: self.data.clone(),
            scene: self.scene,
            latency_frames: self.latency_frames,
            pattern: self.pattern.clone(),
            pedal: self.pedal.clone(),
            subject: self.subject.clone(),
            preview: self.preview,
        }
    }
}

/// Runs the daemon until SIGINT/SIGTERM.
pub fn run(args: &Args) -> Result<()> {
    let file = match &args.config {
        Some(path) => ConfigFile::load(path)?,
        None => ConfigFile::default(),
    };
    let settings = file
        .settings(&args.overrides())
        .with_context(|| match &args.config {
            Some(path) => format!("config {}", path.display()),
            None => "settings (no --config)".to_owned(),
        })?;
    // A capture's decode frees ~150 MB of planes that the next capture allocates again:
    // mimalloc keeps them mapped between captures instead of purging them after 1 s idle
    // (rig-alloc; docs/NOTES.md, session 15).
    match rig_alloc::keep_freed_memory_for(rig_alloc::CAPTURE_PURGE_DELAY) {
        rig_alloc::PurgeDelay::Set(ms) => {
            tracing::debug!("freed memory is kept {ms} ms for reuse");
        }
        rig_alloc::PurgeDelay::FromEnvironment(value) => {
            tracing::info!(
                "freed memory purge delay from {}={value}",
                rig_alloc::PURGE_DELAY_ENV
            );
        }
    }
    // The capture pipeline's rayon pool is started here, on the main thread, so that its
    // threads keep the process's scheduling priority; the runtime's threads (HTTP, store
    // queries, file downloads) lower theirs as they start. A thread inherits its creator's
    // nice value, so the capture worker, which `serve` spawns from this thread, keeps it too.
    rayon::ThreadPoolBuilder::new()
        .thread_name(|i| format!("rigd-rayon-{i}"))
        .build_global()
        .context("cannot start the compute thread pool")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("rigd")
        // Every runtime thread, worker or blocking, sets the same absolute nice value.
        .on_thread_start(set_runtime_thread_priority)
        // Priority is per thread: fifty clients would otherwise run fifty blocking threads
        // (store queries, file reads) whose lowered shares add up to more than the capture's.
        .max_blocking_threads(MAX_BLOCKING_THREADS)
        .build()
        .context("cannot start the async runtime")?;
    let notifier = Notifier::from_env();
    let result = runtime.block_on(serve(settings, notifier.clone()));
    if let Err(e) = &result {
        notifier.status(&format!("failed: {e:#}"));
    }
    result
}

/// The nice value of the HTTP runtime's threads: 19, the lowest priority of Linux's normal
/// scheduling class, whatever the main thread's (the unit starts the daemon at `Nice=-5`).
/// Fifty clients listing and downloading as fast as they can then take the CPU the capture
/// leaves, not a share of the CPU it needs; the capture's threads (the rayon pool, the capture
/// worker) keep the main thread's priority. The trade-off between the listing's tail latency
/// and the capture's slow-down (absolute 17 and 19, relative +9 and +14, `SCHED_IDLE`) is
/// measured in docs/NOTES.md: at +9 a waking runtime thread still held a core the capture's
/// rayon threads were queued for (they waited 37 % of their time), under `SCHED_IDLE` it never
/// did but listings waited out whole parallel phases.
pub const RUNTIME_THREAD_NICE: i32 = 19;

/// The runtime's blocking pool (store queries, file reads, archive streams): bounded so that
/// fifty clients cannot start fifty threads that each compete for the CPU.
pub const MAX_BLOCKING_THREADS: usize = 4;

/// `on_thread_start` hook of the async runtime: sets the calling thread's nice value to
/// [`RUNTIME_THREAD_NICE`] (Linux's `setpriority` applies to one thread when given its id).
/// Raising a priority needs a privilege, lowering it never does (the unit's system-call filter
/// lets `setpriority` through for this); a failure is logged once and the threads run at their
/// inherited priority.
fn set_runtime_thread_priority() {
    let thread = rustix::thread::gettid();
    let set = rustix::process::setpriority_process(Some(thread), RUNTIME_THREAD_NICE);
    static WARNED: std::sync::Once = std::sync::Once::new();
    if let Err(e) = set {
        WARNED.call_once(|| {
            tracing::warn!("cannot lower the priority of the HTTP runtime's threads: {e}");
        });
    }
}

/// The store's folder: the data folder itself (`captures/`, `quarantine/`, `index.sqlite`,
/// `users.json`; the calibration state sits beside them in `calibration/`).
pub fn store_dir(settings: &Settings) -> PathBuf {
    settings.data_dir.clone()
}

async fn serve(settings: Settings, notifier: Notifier) -> Result<()> {
    let settings = Arc::new(settings);
    notifier.status("opening the store");
    let store_config = StoreConfig {
        min_free_bytes: settings.min_free_bytes,
        ..StoreConfig::new(store_dir(&settings))
    };
    let store = tokio::task::spawn_blocking(move || Store::open(store_config))
        .await?
        .with_context(|| {
            format!(
                "cannot open the capture store in {}",
                store_dir(&settings).display()
            )
        })?;
    let report = store.startup_report();
    tracing::info!(
        captures = report.captures,
        removed_temporary = report.removed_temporary.len(),
        quarantined = report.quarantined.len(),
        "store open at {}",
        store.root().display()
    );

    notifier.status("opening devices");
    let booth_settings = settings.clone();
    let booth = tokio::task::spawn_blocking(move || crate::booth::build(&booth_settings)).await??;
    // The codecs decode linear intensities: undo the calibrated radiometric response on the
    // camera frames when the calibration has one (`rigd calibrate response`). The column table
    // is built once here (a second or two of CPU at start at 1280×1024) and halves the
    // triangulation of every capture.
    let recon_options = rig_recon::ReconOptions {
        linearise_with: booth.calibration.file.response.clone(),
        column_table: true,
        ..rig_recon::ReconOptions::default()
    };
    if recon_options.linearise_with.is_some() {
        tracing::info!("linearising camera frames with the calibration's response curve");
    }
    let calibration = booth.calibration.file.calibration.clone();
    let preview_mode = booth.preview_mode.clone();
    let (reconstructor, preview_camera) = tokio::task::spawn_blocking(move || {
        let full = rig_recon::Reconstructor::new(&calibration, recon_options.clone())?;
        // The preview's binned camera has its own calibration (same field of view).
        let preview = preview_mode
            .map(|mode| {
                rig_recon::Reconstructor::new(&mode.calibration, recon_options).map(
                    |reconstructor| rig_capture::PreviewCamera {
                        binning: mode.binning,
                        reconstructor,
                        reader: mode.reader,
                    },
                )
            })
            .transpose()?;
        Ok::<_, rig_recon::ReconError>((full, preview))
    })
    .await?
    .context("the calibration cannot be used for reconstruction")?;
    let now = Timestamp::from_unix_ms(booth.clock.wall_unix_ms()).context("system clock")?;
    let session = SessionId::generate(now).context("session id")?;
    let default_subject =
        SubjectId::new(settings.capture.subject.clone()).context("capture.subject")?;
    let config = ServiceConfig {
        machine: booth.machine,
        pattern: booth.pattern,
        reader: booth.reader,
        reconstructor,
        calibration_json: booth.calibration.json.clone(),
        outputs: settings.capture.outputs.clone(),
        store: store.clone(),
        session,
        default_subject,
        metadata: booth.metadata,
        grab_timeout: settings.capture.grab_timeout,
        flip_timeout: settings.capture.flip_timeout,
        poll_interval: Duration::from_millis(500),
        event_capacity: 256,
        // Preview mode: the 3-slide preview pattern back to back, depth maps (320×256 at the
        // booth's 1280×1024: grabbed binned where the camera can, shrunk by the rest) on the
        // event stream, nothing stored; triggers pre-empt it.
        preview: if settings.capture.preview {
            Some(rig_capture::PreviewConfig {
                pattern: rig_capture::simulated::preview_pattern()
                    .context("the preview pattern")?,
                shrink: (crate::booth::PREVIEW_REDUCTION
                    / preview_camera.as_ref().map_or(1, |c| c.binning))
                .max(1),
                camera: preview_camera,
            })
        } else {
            None
        },
    };
    let sim_faults = booth.sim_faults;
    let service = CaptureService::start(config, booth.camera, booth.projector, booth.clock)?;

    let _pedal = match &settings.pedal {
        Some(path) => Some(start_pedal(path, service.clone())?),
        None => None,
    };

    let state = rig_web::AppState::with_settings(service.clone(), store, &settings.http)
        .context("cannot read the operator accounts")?;
    // Operators rehearse faults on the simulated booth through `/api/v1/sim/faults`.
    let state = match sim_faults {
        Some(faults) => state.with_sim_faults(faults),
        None => state,
    };
    // Non-loopback only with authentication configured (`rigd user add`).
    state.check_listen(settings.http.listen)?;
    let listener = tokio::net::TcpListener::bind(settings.http.listen)
        .await
        .with_context(|| format!("cannot listen on {}", settings.http.listen))?;
    tracing::info!(
        authentication = state.auth_required(),
        "rigd serving on http://{}",
        listener.local_addr()?
    );
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(rig_web::serve_api(listener, state.clone(), async move {
        let _ = stop_rx.await;
    }));

    // Store, devices and socket are up.
    notifier.ready(&status_line(&service.status()));
    tokio::spawn(report_status(service.clone(), notifier.clone()));
    if let Some(period) = notifier.watchdog_period() {
        tokio::spawn(feed_watchdog(service.clone(), notifier.clone(), period));
    }

    let signal = shutdown_signal().await?;
    tracing::info!("{signal}: shutting down");
    notifier.stopping();
    state.close_streams();
    service.shutdown().await;
    let _ = stop_tx.send(());
    match tokio::time::timeout(Duration::from_secs(5), server).await {
        Ok(joined) => joined?.context("HTTP server")?,
        Err(_) => tracing::warn!("HTTP connections still open after 5 s; exiting anyway"),
    }
    Ok(())
}

/// `STATUS=` on every service event but preview depth maps.
async fn report_status(service: CaptureService, notifier: Notifier) {
    let mut events = service.subscribe();
    loop {
        match events.recv().await {
            // Preview depth maps change nothing the status line shows.
            Ok(ServiceEvent::PreviewDepth { .. }) => {}
            Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {
                notifier.status(&status_line(&service.status()));
            }
            Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
        }
    }
}

/// `WATCHDOG=1` every half period, but only while the capture loop made progress within the
/// last half period: a stuck or dead capture thread lets systemd restart the daemon.
async fn feed_watchdog(service: CaptureService, notifier: Notifier, period: Duration) {
    let half = period / 2;
    let mut ticks = tokio::time::interval(half);
    loop {
        ticks.tick().await;
        if service.loop_alive(half) {
            notifier.watchdog();
        } else {
            tracing::error!("capture loop made no progress for {half:?}: not feeding the watchdog");
        }
    }
}

/// Starts the pedal driver; every press triggers a capture (refusals are logged) and link
/// changes are reported to the service (status and event stream). The returned handle keeps
/// the driver running.
fn start_pedal(path: &std::path::Path, service: CaptureService) -> Result<rig_pedal::PedalHandle> {
    let (handle, mut events) = rig_pedal::spawn(rig_pedal::PedalConfig::protocol(path))
        .with_context(|| format!("cannot start the pedal on {}", path.display()))?;
    service.set_pedal_up(false);
    tokio::spawn(async move {
        while let Some(event) = events.recv().await {
            match event {
                rig_pedal::PedalEvent::Edge(edge) if edge.pressed => {
                    match service.trigger(None).await {
                        Ok(id) => tracing::info!(%id, "pedal press: capture started"),
                        Err(e) => tracing::warn!("pedal press ignored: {e}"),
                    }
                }
                rig_pedal::PedalEvent::Link(status) => {
                    tracing::info!("pedal link: {status:?}");
                    service.set_pedal_up(matches!(status, rig_pedal::LinkStatus::Up(_)));
                }
                _ => {}
            }
        }
    });
    Ok(handle)
}

/// Waits for SIGINT or SIGTERM; returns which.
async fn shutdown_signal() -> Result<&'static str> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).context("SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("SIGINT handler")?;
    Ok(tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = int.recv() => "SIGINT",
    })
}
