//! `rigd serve`: the daemon. Opens the store, builds the devices (only the simulated booth for
//! now: `--simulate`), starts the capture service and the HTTP API on loopback, and shuts down
//! cleanly on SIGINT/SIGTERM (the capture in flight is aborted, the projector blanked).

use anyhow::{Context, Result, bail};
use rig_capture::simulated::{SimObject, SimOptions, build_sim_booth};
use rig_capture::{CaptureService, ServiceConfig};
use rig_hal::sim::SimDeviceConfig;
use rig_hal::{Clock, SystemClock};
use rig_store::{SessionId, Store, StoreConfig, SubjectId, Timestamp};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// The object of the simulated booth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneArg {
    /// The ICT face.
    Face,
    /// A sphere.
    Sphere,
    /// A plane.
    Plane,
}

/// `rigd serve` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Run on the simulated booth (camera, projector on a simulated scene). Required until the
    /// V4L2/KMS backends exist.
    #[arg(long)]
    pub simulate: bool,
    /// Address of the HTTP API (loopback only: there is no authentication yet).
    #[arg(long, default_value = "127.0.0.1:8750")]
    pub listen: SocketAddr,
    /// Data folder (the capture store).
    #[arg(long, default_value = "rigd-data")]
    pub data: PathBuf,
    /// Simulated scene.
    #[arg(long, value_enum, default_value = "face")]
    pub scene: SceneArg,
    /// Simulated projector latency: grabs that still show the previous slide.
    #[arg(long, default_value_t = 1)]
    pub latency_frames: u32,
    /// Serial port of the pedal box (protocol mode), e.g. the pty printed by `rigd pedal-sim`
    /// or a `/dev/serial/by-id/...` link. Without it, captures are triggered over HTTP only.
    #[arg(long)]
    pub pedal: Option<PathBuf>,
    /// Pattern description to project (JSON, e.g. `examples/seed-1280x1024.pattern.json`);
    /// default: the booth's phase-shift pattern (`examples/phase-shift-1280x1024.pattern.json`).
    #[arg(long)]
    pub pattern: Option<PathBuf>,
    /// Subject of captures whose trigger names none.
    #[arg(long, default_value = "anonymous")]
    pub subject: String,
}

/// Runs the daemon until SIGINT/SIGTERM.
pub fn run(args: &Args) -> Result<()> {
    if !args.simulate {
        bail!("only the simulated booth is available yet: run `rigd serve --simulate`");
    }
    rig_web::check_listen_address(args.listen)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("rigd")
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(serve(args))
}

async fn serve(args: &Args) -> Result<()> {
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let data = args.data.clone();
    let store = tokio::task::spawn_blocking(move || Store::open(StoreConfig::new(data)))
        .await?
        .with_context(|| format!("cannot open the capture store in {}", args.data.display()))?;
    let report = store.startup_report();
    tracing::info!(
        captures = report.captures,
        quarantined = report.quarantined.len(),
        "store open at {}",
        args.data.display()
    );

    let object = match args.scene {
        SceneArg::Face => SimObject::Face,
        SceneArg::Sphere => SimObject::Sphere,
        SceneArg::Plane => SimObject::Plane,
    };
    let options = SimOptions {
        object,
        devices: SimDeviceConfig {
            latency_frames: args.latency_frames,
            exposure: Duration::ZERO,
        },
        seed: u64::try_from(clock.wall_unix_ms()).unwrap_or(0),
        pattern: args
            .pattern
            .as_deref()
            .map(crate::common::load_pattern)
            .transpose()?,
    };
    let booth_clock = clock.clone();
    let booth = tokio::task::spawn_blocking(move || build_sim_booth(options, booth_clock))
        .await?
        .context("cannot build the simulated booth")?;
    let calibration = booth.world.rig().calibration.clone();
    let reconstructor =
        rig_recon::Reconstructor::new(&calibration, rig_recon::ReconOptions::default())
            .context("calibration of the simulated booth")?;
    let calibration_json = rig_calibration::CalibrationFile::from(calibration.clone())
        .to_json()
        .context("calibration of the simulated booth")?;
    let now = Timestamp::from_unix_ms(clock.wall_unix_ms()).context("system clock")?;
    let session = SessionId::generate(now).context("session id")?;
    let default_subject = SubjectId::new(args.subject.clone()).context("--subject")?;
    let mut metadata = serde_json::Map::new();
    metadata.insert("simulated".into(), true.into());
    metadata.insert(
        "scene".into(),
        format!("{:?}", args.scene).to_lowercase().into(),
    );
    let config = ServiceConfig {
        machine: booth.machine,
        pattern: booth.pattern,
        reader: booth.reader,
        reconstructor,
        calibration_json,
        store: store.clone(),
        session,
        default_subject,
        metadata,
        grab_timeout: Duration::from_secs(1),
        flip_timeout: Duration::from_millis(500),
        poll_interval: Duration::from_millis(500),
        event_capacity: 256,
    };
    let devices = booth.devices;
    let service = CaptureService::start(
        config,
        Box::new(devices.camera),
        Box::new(devices.projector),
        clock,
    )?;

    let _pedal = match &args.pedal {
        Some(path) => Some(start_pedal(path, service.clone())?),
        None => None,
    };

    let state = rig_web::AppState::new(service.clone(), store);
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    tracing::info!("rigd serving on http://{}", listener.local_addr()?);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(rig_web::serve(
        listener,
        rig_web::router(state.clone()),
        async move {
            let _ = stop_rx.await;
        },
    ));

    let signal = shutdown_signal().await?;
    tracing::info!("{signal}: shutting down");
    state.close_streams();
    service.shutdown().await;
    let _ = stop_tx.send(());
    match tokio::time::timeout(Duration::from_secs(5), server).await {
        Ok(joined) => joined?.context("HTTP server")?,
        Err(_) => tracing::warn!("HTTP connections still open after 5 s; exiting anyway"),
    }
    Ok(())
}

/// Starts the pedal driver; every press triggers a capture (refusals are logged). The returned
/// handle keeps the driver running.
fn start_pedal(path: &std::path::Path, service: CaptureService) -> Result<rig_pedal::PedalHandle> {
    let (handle, mut events) = rig_pedal::spawn(rig_pedal::PedalConfig::protocol(path))
        .with_context(|| format!("cannot start the pedal on {}", path.display()))?;
    tokio::spawn(async move {
        while let Some(event) = events.recv().await {
            match event {
                rig_pedal::PedalEvent::Edge(edge) if edge.pressed => {
                    match service.trigger(None).await {
                        Ok(id) => tracing::info!(%id, "pedal press: capture started"),
                        Err(e) => tracing::warn!("pedal press ignored: {e}"),
                    }
                }
                rig_pedal::PedalEvent::Link(status) => tracing::info!("pedal link: {status:?}"),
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
