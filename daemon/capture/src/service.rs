//! The capture service: runs the [`CaptureMachine`] against real or simulated devices.
//!
//! One dedicated worker thread owns the camera and projector (blocking calls, see `rig-hal`),
//! performs the machine's actions, runs the reconstruction and writes the capture into a
//! [`StagedCapture`] which it commits. The async side ([`CaptureService`]) triggers captures,
//! reads the status and subscribes to [`ServiceEvent`]s (a tokio broadcast channel: slow
//! subscribers lag and lose events, they never hold up a capture).
//!
//! The machine sits behind a mutex held only for transitions, never across device I/O, so a
//! trigger during a capture is refused at once with [`TriggerError::Busy`].

use crate::framecode::FrameCodeReader;
use crate::machine::{
    Action, CaptureMachine, CaptureNumber, FailReason, Input, MachineConfig, Notice, Refusal,
    State, SyncReport,
};
use crate::outputs::{
    CaptureOutput, FileTiming, FinishedFile, FrameWriters, OutputSet, StageClock, small_outputs,
    write_outputs,
};
use rig_fringe::decode::EarlyDecode;
use rig_fringe::{GrayF32, PatternDescription, StageObserver};
use rig_hal::{Camera, Clock, DeviceError, DeviceKind, Frame, MonoTime, Projector};
use rig_recon::output::StageTiming;
use rig_recon::{EarlyDecoder, Reconstruction, Reconstructor};
use rig_store::{CaptureId, SessionId, StagedCapture, Store, SubjectId, Timestamp};
use std::collections::VecDeque;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;
use tokio::sync::{broadcast, oneshot};

/// Everything the service needs besides the devices.
pub struct ServiceConfig {
    /// Machine tunables (slide count must match `pattern`).
    pub machine: MachineConfig,
    /// The pattern projected.
    pub pattern: PatternDescription,
    /// Reads frame codes from camera frames.
    pub reader: FrameCodeReader,
    /// The reconstruction (built once for the calibration).
    pub reconstructor: Reconstructor,
    /// The calibration snapshot written into each capture (`calibration.json`).
    pub calibration_json: String,
    /// Which optional files each capture gets.
    pub outputs: OutputSet,
    /// Where captures go.
    pub store: Store,
    /// The session captures are filed under.
    pub session: SessionId,
    /// Subject used when a trigger names none.
    pub default_subject: SubjectId,
    /// Extra metadata merged into every capture's `capture.json` (e.g. the simulated scene).
    pub metadata: serde_json::Map<String, serde_json::Value>,
    /// Longest wait for a frame.
    pub grab_timeout: Duration,
    /// Longest wait for a flip.
    pub flip_timeout: Duration,
    /// How often devices are polled while idle.
    pub poll_interval: Duration,
    /// Capacity of the event channel (events beyond it are dropped for slow subscribers).
    pub event_capacity: usize,
    /// Live preview: while set, the worker runs preview captures back to back whenever no
    /// trigger is waiting (a trigger pre-empts the preview between two preview frames).
    pub preview: Option<PreviewConfig>,
}

/// The live preview: a short pattern, captured and decoded back to back, never stored; each
/// depth map goes out as a [`ServiceEvent::PreviewDepth`].
#[derive(Debug, Clone)]
pub struct PreviewConfig {
    /// The preview's pattern (few slides; must decode absolutely on its own).
    pub pattern: PatternDescription,
    /// Each streamed depth map is the decoded one shrunk by this factor (mean of the valid
    /// depths in each `k × k` block).
    pub shrink: u32,
    /// Grab the preview binned (`None`: at full resolution, e.g. a camera without a binned
    /// mode).
    pub camera: Option<PreviewCamera>,
}

/// The camera mode the preview grabs in: binned by [`PreviewCamera::binning`]
/// ([`Camera::set_binning`]), decoded at that size. A full capture switches back to full
/// resolution first.
#[derive(Debug, Clone)]
pub struct PreviewCamera {
    /// Each side of the camera divided by this.
    pub binning: u32,
    /// The reconstruction for the binned camera's calibration.
    pub reconstructor: Reconstructor,
    /// Reads the frame code from binned frames.
    pub reader: FrameCodeReader,
}

/// A binned camera mode of a booth (what the live preview captures with): the binning, the
/// calibration of the binned camera ([`rig_calibration::Calibration::with_binned_camera`]) and
/// its frame-code reader. [`PreviewCamera`] adds the reconstructor built from it.
#[derive(Debug, Clone)]
pub struct BinnedMode {
    /// Each side of the camera divided by this.
    pub binning: u32,
    /// The booth's calibration with the binned camera (same projector and pose).
    pub calibration: rig_calibration::Calibration,
    /// Reads the frame code from binned frames.
    pub reader: FrameCodeReader,
}

/// What the service tells subscribers.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServiceEvent {
    /// A capture started.
    CaptureStarted {
        /// Its id.
        id: CaptureId,
    },
    /// All frames are grabbed: the subject may move.
    FramesGrabbed {
        /// Capture id.
        id: CaptureId,
        /// Trigger to last frame (ms).
        elapsed_ms: u64,
        /// Per-slide sync measurements.
        sync: SyncReport,
    },
    /// The capture is stored.
    CaptureStored {
        /// Capture id.
        id: CaptureId,
        /// Trigger to stored (ms).
        elapsed_ms: u64,
    },
    /// The capture failed.
    CaptureFailed {
        /// Capture id.
        id: CaptureId,
        /// Stable code ([`FailReason::code`]).
        code: String,
        /// Human-readable reason.
        message: String,
    },
    /// A device went down.
    DeviceDown {
        /// Which (`camera`, `projector`).
        device: String,
    },
    /// A device came back.
    DeviceUp {
        /// Which.
        device: String,
    },
    /// Free space on the data filesystem fell below the store's floor: triggers are refused
    /// (507) until it returns.
    StoreFull {
        /// Bytes available.
        available_bytes: u64,
        /// The floor.
        floor_bytes: u64,
    },
    /// Free space is back above the floor: captures are accepted again.
    StoreOk {
        /// Bytes available.
        available_bytes: u64,
        /// The floor.
        floor_bytes: u64,
    },
    /// A live-preview depth map (preview mode only; not stored).
    PreviewDepth {
        /// Preview frame number since start.
        seq: u64,
        /// Width of the streamed map (px).
        width: u32,
        /// Height (px).
        height: u32,
        /// Depth shown as the bottom of the colour scale (mm).
        z_min_mm: f32,
        /// Depth shown as the top of the colour scale (mm).
        z_max_mm: f32,
        /// Fraction of the map's pixels with depth.
        depth_fraction: f32,
        /// Trigger to depth map (ms).
        elapsed_ms: u64,
        /// The depth map colour-mapped, as a PNG in base64.
        png_base64: String,
    },
}

/// Why a trigger did not start a capture.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TriggerError {
    /// A capture is in progress.
    #[error("a capture is in progress")]
    Busy,
    /// A device is down.
    #[error("{0} is down")]
    DeviceDown(DeviceKind),
    /// Free space on the data filesystem is below the store's floor.
    #[error(
        "the store is full: {available_bytes} bytes free on the data filesystem, below the \
         floor of {floor_bytes} bytes; free some space (delete or export captures)"
    )]
    StoreFull {
        /// Bytes available.
        available_bytes: u64,
        /// The floor.
        floor_bytes: u64,
    },
    /// The capture could not be staged (store error).
    #[error("cannot stage the capture: {0}")]
    Store(String),
    /// The service has stopped.
    #[error("the capture service has stopped")]
    Stopped,
}

/// A snapshot of the service for status pages.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceStatus {
    /// `idle`, `capturing`, `decoding`, `storing`.
    pub state: &'static str,
    /// The capture in flight.
    pub capture: Option<CaptureId>,
    /// Slide being captured, when capturing.
    pub step: Option<usize>,
    /// Slides per capture.
    pub slide_count: usize,
    /// Camera up.
    pub camera_up: bool,
    /// Why the camera is down (the failure that took it down).
    pub camera_fault: Option<String>,
    /// Projector up.
    pub projector_up: bool,
    /// Why the projector is down.
    pub projector_fault: Option<String>,
    /// Free space against the store's floor, as last checked.
    pub store: StoreSpace,
    /// Pedal link up (`None`: no pedal configured). Captures do not need it (the API can
    /// trigger), so a pedal down refuses nothing.
    pub pedal_up: Option<bool>,
    /// The last failure: `(code, message)`.
    pub last_error: Option<(String, String)>,
    /// Captures stored since start.
    pub stored: u64,
    /// Captures failed since start.
    pub failed: u64,
}

/// Free space on the data filesystem against the store's floor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StoreSpace {
    /// Bytes available (`None`: could not be read).
    pub available_bytes: Option<u64>,
    /// The floor below which captures are refused.
    pub floor_bytes: u64,
    /// Whether free space is below the floor (captures refused).
    pub below_floor: bool,
}

struct Shared {
    machine: Mutex<CaptureMachine>,
    /// The store (for its free-space floor).
    store: Store,
    /// Free space as last checked; a change of `below_floor` is published.
    space: Mutex<StoreSpace>,
    current: Mutex<Option<CaptureId>>,
    counters: Mutex<(u64, u64)>,
    events: broadcast::Sender<ServiceEvent>,
    clock: Arc<dyn Clock>,
    stopping: AtomicBool,
    /// The pedal's link state, as last reported by [`CaptureService::set_pedal_up`].
    pedal_up: Mutex<Option<bool>>,
    /// When the worker loop last made progress (clock's monotonic time, µs).
    heartbeat_us: AtomicU64,
    /// Set when the worker thread has left its loop.
    worker_done: AtomicBool,
    /// Triggers waiting for a preview frame to end (the worker starts no new preview frame
    /// while this is non-zero).
    triggers_waiting: AtomicUsize,
    /// The capture in flight is a preview frame.
    previewing: AtomicBool,
}

impl Shared {
    /// Reads free space against the floor; publishes [`ServiceEvent::StoreFull`] /
    /// [`ServiceEvent::StoreOk`] when that changes.
    fn check_space(&self) -> StoreSpace {
        let floor_bytes = self.store.min_free_bytes();
        let available_bytes = match self.store.available_bytes() {
            Ok(bytes) => Some(bytes),
            Err(e) => {
                tracing::warn!("cannot read free space: {e}");
                None
            }
        };
        let space = StoreSpace {
            available_bytes,
            floor_bytes,
            below_floor: available_bytes.is_some_and(|a| a < floor_bytes),
        };
        let was_below = std::mem::replace(&mut *lock(&self.space), space).below_floor;
        if was_below != space.below_floor {
            let available_bytes = available_bytes.unwrap_or(0);
            let event = if space.below_floor {
                tracing::warn!(
                    available_bytes,
                    floor_bytes,
                    "store below its free-space floor"
                );
                ServiceEvent::StoreFull {
                    available_bytes,
                    floor_bytes,
                }
            } else {
                tracing::info!(
                    available_bytes,
                    floor_bytes,
                    "store above its free-space floor again"
                );
                ServiceEvent::StoreOk {
                    available_bytes,
                    floor_bytes,
                }
            };
            // No subscribers is fine.
            let _ = self.events.send(event);
        }
        space
    }

    /// [`TriggerError::StoreFull`] when free space is below the floor now.
    fn refuse_if_full(&self) -> Result<(), TriggerError> {
        let space = self.check_space();
        match space.available_bytes {
            Some(available_bytes) if space.below_floor => Err(TriggerError::StoreFull {
                available_bytes,
                floor_bytes: space.floor_bytes,
            }),
            _ => Ok(()),
        }
    }

    fn beat(&self) {
        let now = u64::try_from(self.clock.now().0.as_micros()).unwrap_or(u64::MAX);
        self.heartbeat_us.store(now, Ordering::SeqCst);
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Every critical section leaves the data consistent, so a poisoned lock is still usable.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

enum Command {
    Start {
        capture: CaptureNumber,
        subject: SubjectId,
        actions: Vec<Action>,
        reply: oneshot::Sender<Result<CaptureId, TriggerError>>,
    },
}

/// Handle on the running service; cheap to clone.
#[derive(Clone)]
pub struct CaptureService {
    shared: Arc<Shared>,
    commands: mpsc::Sender<Command>,
    worker: Arc<Mutex<Option<JoinHandle<()>>>>,
    default_subject: SubjectId,
}

impl std::fmt::Debug for CaptureService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureService").finish_non_exhaustive()
    }
}

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The pattern and the machine disagree.
    #[error("pattern has {pattern} slides, the machine expects {machine}")]
    SlideCount {
        /// Pattern frames.
        pattern: usize,
        /// Machine slide count.
        machine: usize,
    },
    /// The worker thread could not be spawned.
    #[error("cannot spawn the capture thread: {0}")]
    Spawn(#[from] std::io::Error),
}

impl CaptureService {
    /// Starts the worker thread with `camera` and `projector`.
    pub fn start(
        config: ServiceConfig,
        camera: Box<dyn Camera>,
        projector: Box<dyn Projector>,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, StartError> {
        let pattern_frames = config.pattern.frame_count();
        if pattern_frames != config.machine.slide_count {
            return Err(StartError::SlideCount {
                pattern: pattern_frames,
                machine: config.machine.slide_count,
            });
        }
        let (events, _) = broadcast::channel(config.event_capacity.max(1));
        let shared = Arc::new(Shared {
            machine: Mutex::new(CaptureMachine::new(config.machine)),
            store: config.store.clone(),
            space: Mutex::new(StoreSpace::default()),
            current: Mutex::new(None),
            counters: Mutex::new((0, 0)),
            events,
            clock,
            stopping: AtomicBool::new(false),
            pedal_up: Mutex::new(None),
            heartbeat_us: AtomicU64::new(0),
            worker_done: AtomicBool::new(false),
            triggers_waiting: AtomicUsize::new(0),
            previewing: AtomicBool::new(false),
        });
        shared.beat();
        shared.check_space();
        let (commands, receiver) = mpsc::channel();
        let default_subject = config.default_subject.clone();
        let slide_images = |pattern: &PatternDescription| -> Vec<Arc<GrayF32>> {
            rig_fringe::slides(pattern)
                .into_iter()
                .map(|s| Arc::new(s.image))
                .collect()
        };
        let slides = slide_images(&config.pattern);
        let preview_slides = config
            .preview
            .as_ref()
            .map(|p| slide_images(&p.pattern))
            .unwrap_or_default();
        let early_decoder = config.reconstructor.early_decoder(&config.pattern);
        let early_groups = early_decoder.groups();
        let capture_reader = Arc::new(config.reader.clone());
        let worker = Worker {
            shared: shared.clone(),
            config,
            early_decoder,
            early_groups,
            capture_reader,
            early: Vec::new(),
            slides,
            preview_slides,
            preview: None,
            preview_seq: 0,
            camera,
            projector,
            staged: None,
            frames: Vec::new(),
            float_frames: Vec::new(),
            last_frame: None,
            reconstruction: None,
            capture: None,
            device_times: DeviceTimes::default(),
            frame_writers: FrameWriters::default(),
            written: Vec::new(),
            camera_binning: 1,
            preview_binned: true,
        };
        let handle = std::thread::Builder::new()
            .name("rigd-capture".into())
            .spawn(move || worker.run(receiver))?;
        Ok(Self {
            shared,
            commands,
            worker: Arc::new(Mutex::new(Some(handle))),
            default_subject,
        })
    }

    /// Starts a capture of `subject` (the default subject when `None`); returns its id once
    /// staged (the capture then runs in the background).
    pub async fn trigger(&self, subject: Option<SubjectId>) -> Result<CaptureId, TriggerError> {
        if self.shared.stopping.load(Ordering::SeqCst) {
            return Err(TriggerError::Stopped);
        }
        // One statvfs: the refusal is immediate and the event stream hears of the floor.
        self.shared.refuse_if_full()?;
        let (capture, actions) = self.trigger_machine().await?;
        let (reply, answer) = oneshot::channel();
        let command = Command::Start {
            capture,
            subject: subject.unwrap_or_else(|| self.default_subject.clone()),
            actions,
            reply,
        };
        if self.commands.send(command).is_err() {
            return Err(TriggerError::Stopped);
        }
        answer.await.unwrap_or(Err(TriggerError::Stopped))
    }

    /// Triggers the machine; a preview frame in flight is waited out (the worker starts no
    /// new one meanwhile), a real capture in flight refuses with [`TriggerError::Busy`].
    async fn trigger_machine(&self) -> Result<(CaptureNumber, Vec<Action>), TriggerError> {
        self.shared.triggers_waiting.fetch_add(1, Ordering::SeqCst);
        // A preview frame takes well under a second; beyond that the worker is stuck.
        let deadline = self.shared.clock.now().plus(Duration::from_secs(5));
        let result = loop {
            let now = self.shared.clock.now();
            let result = lock(&self.shared.machine).trigger(now);
            match result {
                Err(Refusal::Busy)
                    if self.shared.previewing.load(Ordering::SeqCst) && now < deadline =>
                {
                    tokio::time::sleep(Duration::from_millis(2)).await;
                }
                other => break other,
            }
        };
        self.shared.triggers_waiting.fetch_sub(1, Ordering::SeqCst);
        result.map_err(|r| match r {
            Refusal::Busy => TriggerError::Busy,
            Refusal::DeviceDown(d) => TriggerError::DeviceDown(d),
        })
    }

    /// Subscribes to events from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<ServiceEvent> {
        self.shared.events.subscribe()
    }

    /// The current status.
    pub fn status(&self) -> ServiceStatus {
        let machine = lock(&self.shared.machine);
        let previewing = self.shared.previewing.load(Ordering::SeqCst);
        let (state, step) = match machine.state() {
            _ if previewing => ("idle", None),
            State::Idle => ("idle", None),
            State::Capturing { step, .. } => ("capturing", Some(*step)),
            State::Decoding { .. } => ("decoding", None),
            State::Storing { .. } => ("storing", None),
        };
        let capture = if state == "idle" {
            None
        } else {
            lock(&self.shared.current).clone()
        };
        let (stored, failed) = *lock(&self.shared.counters);
        ServiceStatus {
            state,
            capture,
            step,
            slide_count: machine.config().slide_count,
            camera_up: machine.device_up(DeviceKind::Camera),
            camera_fault: machine.device_fault(DeviceKind::Camera).map(str::to_owned),
            projector_up: machine.device_up(DeviceKind::Projector),
            projector_fault: machine
                .device_fault(DeviceKind::Projector)
                .map(str::to_owned),
            store: *lock(&self.shared.space),
            pedal_up: *lock(&self.shared.pedal_up),
            last_error: machine
                .last_failure()
                .map(|f| (f.code().to_owned(), f.to_string())),
            stored,
            failed,
        }
    }

    /// Records the pedal's link state (from the pedal driver); a change is published as
    /// [`ServiceEvent::DeviceUp`] / [`ServiceEvent::DeviceDown`] with device `pedal`.
    pub fn set_pedal_up(&self, up: bool) {
        let previous = lock(&self.shared.pedal_up).replace(up);
        if previous != Some(up) {
            let device = "pedal".to_owned();
            let event = if up {
                ServiceEvent::DeviceUp { device }
            } else {
                ServiceEvent::DeviceDown { device }
            };
            // No subscribers is fine.
            let _ = self.shared.events.send(event);
        }
    }

    /// Whether the capture loop is alive: its thread is running and it made progress (a loop
    /// turn or a capture step) within `within`. What the systemd watchdog is fed from.
    pub fn loop_alive(&self, within: Duration) -> bool {
        if self.shared.worker_done.load(Ordering::SeqCst) {
            return false;
        }
        let last = Duration::from_micros(self.shared.heartbeat_us.load(Ordering::SeqCst));
        self.shared.clock.now().0.saturating_sub(last) <= within
    }

    /// Stops the service: the capture in flight is aborted at its next step, the projector
    /// blanked, the worker joined (on a blocking thread).
    pub async fn shutdown(&self) {
        self.shared.stopping.store(true, Ordering::SeqCst);
        let handle = lock(&self.worker).take();
        if let Some(handle) = handle {
            let _ = tokio::task::spawn_blocking(move || handle.join()).await;
        }
    }
}

struct Worker {
    shared: Arc<Shared>,
    config: ServiceConfig,
    /// The pattern's slides, each stamped in place with its latest frame code before it is
    /// shown (only the band's rows change; the projector has let go of a slide by the time
    /// it comes round again, so no slide is copied).
    slides: Vec<Arc<GrayF32>>,
    /// The preview pattern's slides (empty without preview), stamped the same way.
    preview_slides: Vec<Arc<GrayF32>>,
    /// The preview frame in flight: when it started, its depth map once reconstructed.
    preview: Option<(MonoTime, Option<rig_recon::DepthMap>)>,
    /// Preview frames published.
    preview_seq: u64,
    camera: Box<dyn Camera>,
    projector: Box<dyn Projector>,
    staged: Option<StagedCapture>,
    frames: Vec<Option<Frame>>,
    /// Each kept frame converted to float on the rayon pool as soon as it is kept (while
    /// the next slides are shown and grabbed); taken by the reconstruction.
    float_frames: Vec<Option<mpsc::Receiver<Option<GrayF32>>>>,
    /// The capture pattern's early decode: every group of frames but the last is decoded
    /// as far as it can be on its own (a phase-shift level's wrapped phase) while the later
    /// slides are shown and grabbed.
    early_decoder: EarlyDecoder,
    /// Its groups of frames (capture order).
    early_groups: Vec<Range<usize>>,
    /// The capture's frame-code reader, for the early decode threads.
    capture_reader: Arc<FrameCodeReader>,
    /// The early decodes of the capture in flight, one per group (its frames' range), taken
    /// by the reconstruction.
    early: Vec<(Range<usize>, mpsc::Receiver<EarlyResult>)>,
    last_frame: Option<Frame>,
    reconstruction: Option<(
        rig_recon::Reconstruction,
        Vec<rig_recon::output::StageTiming>,
    )>,
    capture: Option<(CaptureNumber, CaptureId, MonoTime)>,
    /// Device time of the capture in flight (see [`DeviceTimes`]).
    device_times: DeviceTimes,
    /// The kept frames' PNGs, being written in the background.
    frame_writers: FrameWriters,
    /// The outputs written while the capture was reconstructed (handed to the staged
    /// capture when it is stored; errors fail the store).
    written: Vec<Result<FinishedFile, String>>,
    /// The camera's binning now ([`Camera::set_binning`]).
    camera_binning: u32,
    /// The preview grabs binned (cleared if the camera refuses its binned mode).
    preview_binned: bool,
}

/// What an early decode thread hands back: its group's frames (converted, the band masked;
/// `None` where one was missing) and its part of the decode (`None` if it could not be done:
/// the reconstruction then does it).
struct EarlyResult {
    group: Range<usize>,
    frames: Vec<Option<GrayF32>>,
    part: Option<EarlyDecode>,
}

/// Where a capture's time goes before the reconstruction: summed over its slides (and
/// re-grabs). With the simulated camera `grab` is the simulated exposure (rendering).
#[derive(Debug, Clone, Copy, Default)]
struct DeviceTimes {
    /// Projector flips (`show`).
    show: Duration,
    /// Camera grabs (exposure and transfer; rendering on the simulator).
    grab: Duration,
    /// Reading and checking the frame code of every grab.
    frame_code: Duration,
    /// Settle waits.
    wait: Duration,
}

impl DeviceTimes {
    /// As `timings_ms` entries (stages `show`, `grab`, `frame_code`, `wait`).
    fn timings(&self) -> Vec<StageTiming> {
        [
            ("show", self.show),
            ("grab", self.grab),
            ("frame_code", self.frame_code),
            ("wait", self.wait),
        ]
        .into_iter()
        .map(|(stage, d)| stage_timing(stage, d))
        .collect()
    }
}

/// Removes a capture that will not be stored. A folder that cannot be removed now is only
/// logged: it was never visible, and the store's startup reconciliation removes it.
fn abort_staged(staged: StagedCapture) {
    if let Err(e) = staged.abort() {
        tracing::warn!("cannot remove a failed capture's staging folder: {e}");
    }
}

fn stage_timing(stage: &str, d: Duration) -> StageTiming {
    StageTiming {
        stage: stage.to_owned(),
        ms: d.as_secs_f64() * 1e3,
    }
}

impl Worker {
    /// The binned preview camera, while a preview frame runs in it.
    fn preview_camera(&self) -> Option<&PreviewCamera> {
        let camera = self.config.preview.as_ref()?.camera.as_ref()?;
        (self.preview.is_some() && self.camera_binning == camera.binning).then_some(camera)
    }

    /// The frame-code reader for the frames grabbed now.
    fn reader(&self) -> &FrameCodeReader {
        self.preview_camera()
            .map_or(&self.config.reader, |camera| &camera.reader)
    }

    /// Switches the camera to `binning` unless it is there already.
    fn use_binning(&mut self, binning: u32) -> Result<(), DeviceError> {
        if self.camera_binning != binning {
            self.camera.set_binning(binning)?;
            self.camera_binning = binning;
        }
        Ok(())
    }

    fn run(self, commands: mpsc::Receiver<Command>) {
        let shared = self.shared.clone();
        self.run_loop(commands);
        shared.worker_done.store(true, Ordering::SeqCst);
    }

    fn run_loop(mut self, commands: mpsc::Receiver<Command>) {
        loop {
            self.shared.beat();
            if self.shared.stopping.load(Ordering::SeqCst) {
                break;
            }
            let wait = if self.config.preview.is_some() {
                // Preview: only a short look for commands between preview frames.
                Duration::from_millis(1)
            } else {
                self.config.poll_interval
            };
            match commands.recv_timeout(wait) {
                Ok(Command::Start {
                    capture,
                    subject,
                    actions,
                    reply,
                }) => self.run_capture(capture, subject, actions, reply),
                Err(mpsc::RecvTimeoutError::Timeout) => self.run_preview_frame(),
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            // While idle: device presence, recovery of devices that are down, free space.
            self.watch_device(DeviceKind::Camera);
            self.watch_device(DeviceKind::Projector);
            self.shared.check_space();
        }
        if let Err(e) = self.projector.blank() {
            tracing::warn!("cannot blank the projector at shutdown: {e}");
        }
    }

    /// One preview frame, unless no preview is configured, a trigger is waiting or the
    /// machine refuses (device down: the device poll below notices its return).
    fn run_preview_frame(&mut self) {
        let Some(preview) = &self.config.preview else {
            return;
        };
        if self.shared.triggers_waiting.load(Ordering::SeqCst) > 0 {
            return;
        }
        let slide_count = preview.pattern.frame_count();
        let binning = match &preview.camera {
            Some(camera) if self.preview_binned => camera.binning,
            _ => 1,
        };
        match self.use_binning(binning) {
            Ok(()) => {}
            Err(e @ DeviceError::Unsupported { .. }) => {
                tracing::warn!("preview at full resolution: {e}");
                self.preview_binned = false;
                return;
            }
            // Down: the device poll notices and probes it.
            Err(_) => {
                std::thread::sleep(self.config.poll_interval);
                return;
            }
        }
        let now = self.shared.clock.now();
        let mut machine = lock(&self.shared.machine);
        // Set before the machine leaves idle, so a trigger seeing it busy knows to wait.
        self.shared.previewing.store(true, Ordering::SeqCst);
        let Ok((capture, actions)) = machine.trigger_with_slides(now, slide_count) else {
            self.shared.previewing.store(false, Ordering::SeqCst);
            drop(machine);
            std::thread::sleep(self.config.poll_interval);
            return;
        };
        drop(machine);
        // No capture id: the capture notices of a preview frame are not published.
        self.preview = Some((now, None));
        self.frames = vec![None; slide_count];
        self.float_frames = (0..slide_count).map(|_| None).collect();
        self.device_times = DeviceTimes::default();
        self.execute(actions.into());
        if lock(&self.shared.machine).capture_in_flight() == Some(capture) {
            self.feed(
                VecDeque::new(),
                Input::Abort("the preview loop stopped early".into()),
            );
        }
        self.preview = None;
        self.frames.clear();
        self.float_frames.clear();
        self.early.clear();
        self.last_frame = None;
        self.shared.previewing.store(false, Ordering::SeqCst);
    }

    fn run_capture(
        &mut self,
        capture: CaptureNumber,
        subject: SubjectId,
        actions: Vec<Action>,
        reply: oneshot::Sender<Result<CaptureId, TriggerError>>,
    ) {
        let started = self.shared.clock.now();
        let created = Timestamp::from_unix_ms(self.shared.clock.wall_unix_ms());
        let staged = created.and_then(|created| {
            self.config
                .store
                .stage(subject, self.config.session.clone(), created)
        });
        let staged = match staged {
            Ok(s) => s,
            Err(e) => {
                let now = self.shared.clock.now();
                // Not announced as a failed capture: the trigger's caller gets the error
                // instead (and the event stream `store_full` if that is why).
                let _ = lock(&self.shared.machine).handle(now, Input::Abort(error_chain(&e)));
                let refusal = match (e.is_out_of_space(), self.shared.refuse_if_full()) {
                    (true, Err(full)) => full,
                    _ => TriggerError::Store(error_chain(&e)),
                };
                let _ = reply.send(Err(refusal));
                return;
            }
        };
        let id = staged.id().clone();
        *lock(&self.shared.current) = Some(id.clone());
        self.staged = Some(staged);
        self.frames = vec![None; self.config.machine.slide_count];
        self.float_frames = (0..self.config.machine.slide_count).map(|_| None).collect();
        self.early.clear();
        self.capture = Some((capture, id.clone(), started));
        self.device_times = DeviceTimes::default();
        let _ = reply.send(Ok(id));
        // Full resolution (the preview may have left the camera binned).
        match self.use_binning(1) {
            Ok(()) => self.execute(actions.into()),
            Err(e) => self.feed(VecDeque::new(), device_failed(&e)),
        }
        let state = lock(&self.shared.machine).state().clone();
        // A new trigger may already have started the next capture: only this one counts.
        if lock(&self.shared.machine).capture_in_flight() == Some(capture) {
            // Every action feeds the machine until it is idle; this is a safety net.
            self.feed(
                VecDeque::new(),
                Input::Abort(format!("the capture loop stopped early in {state:?}")),
            );
        }
        self.capture = None;
        // A capture that failed on the floor has it published at once.
        self.shared.check_space();
        self.frame_writers.clear();
        self.written.clear();
        self.frames.clear();
        self.float_frames.clear();
        self.early.clear();
        self.last_frame = None;
        self.reconstruction = None;
        if let Some(staged) = self.staged.take() {
            // Left over only if the machine never reached Stored or Discard.
            abort_staged(staged);
        }
    }

    /// An up device that disappeared is reported down; a down device that is present is
    /// probed ([`Camera::probe`], [`Projector::probe`]) and reported up once the probe works.
    fn watch_device(&mut self, device: DeviceKind) {
        let up = lock(&self.shared.machine).device_up(device);
        let connected = match device {
            DeviceKind::Camera => self.camera.is_connected(),
            DeviceKind::Projector => self.projector.is_connected(),
        };
        if up && !connected {
            let reason = DeviceError::Disconnected(device).to_string();
            self.feed(
                VecDeque::new(),
                Input::DeviceFailed {
                    device,
                    gone: true,
                    reason,
                },
            );
        } else if !up && connected {
            let probed = match device {
                DeviceKind::Camera => self.camera.probe(self.config.grab_timeout),
                DeviceKind::Projector => self.projector.probe(self.config.flip_timeout),
            };
            match probed {
                Ok(()) => self.feed(VecDeque::new(), Input::DeviceUp(device)),
                Err(e) => tracing::debug!("{device} still down: {e}"),
            }
        }
    }

    /// Feeds `input` to the machine, then executes the resulting actions (and `pending`).
    fn feed(&mut self, mut pending: VecDeque<Action>, input: Input) {
        let now = self.shared.clock.now();
        pending.extend(lock(&self.shared.machine).handle(now, input));
        self.execute(pending);
    }

    fn execute(&mut self, mut queue: VecDeque<Action>) {
        while let Some(action) = queue.pop_front() {
            self.shared.beat();
            let input = if self.shared.stopping.load(Ordering::SeqCst)
                && !matches!(
                    action,
                    Action::Notify(_) | Action::Blank | Action::Discard | Action::Store
                ) {
                Some(Input::Abort("the daemon is shutting down".into()))
            } else {
                self.perform(action)
            };
            if let Some(input) = input {
                let now = self.shared.clock.now();
                queue.extend(lock(&self.shared.machine).handle(now, input));
            }
        }
    }

    fn perform(&mut self, action: Action) -> Option<Input> {
        match action {
            Action::Show { step, code } => {
                let slides = if self.preview.is_some() {
                    &mut self.preview_slides
                } else {
                    &mut self.slides
                };
                let Some(slide) = slides.get_mut(step) else {
                    return Some(Input::Abort(format!("the pattern has no slide {step}")));
                };
                let started = self.shared.clock.now();
                // Copies the slide only if the projector still holds it.
                self.config
                    .machine
                    .band
                    .stamp_in_place(Arc::make_mut(slide), code);
                let shown = self.projector.show(slide.clone(), self.config.flip_timeout);
                self.device_times.show += self.shared.clock.now().since(started);
                Some(match shown {
                    Ok(shown) => Input::Shown {
                        flipped_at: shown.flipped_at,
                    },
                    Err(e) => device_failed(&e),
                })
            }
            Action::WaitUntil(at) => {
                let wait = at.since(self.shared.clock.now());
                std::thread::sleep(wait);
                self.device_times.wait += wait;
                Some(Input::Timer)
            }
            Action::Grab => Some(match self.timed_grab() {
                Ok(frame) => {
                    let started = self.shared.clock.now();
                    let code = self.reader().read(&frame).ok();
                    self.device_times.frame_code += self.shared.clock.now().since(started);
                    let frame_time = frame.timestamp;
                    self.last_frame = Some(frame);
                    Input::Grabbed { frame_time, code }
                }
                Err(e) => device_failed(&e),
            }),
            Action::KeepFrame { step } => {
                // A step kept again invalidates the early decode that used its old frame (the
                // reconstruction then converts that group's frames itself).
                self.early.retain(|(group, _)| !group.contains(&step));
                if let Some(slot) = self.frames.get_mut(step) {
                    *slot = self.last_frame.take();
                    if let (Some(frame), Some(float)) =
                        (slot.as_ref(), self.float_frames.get_mut(step))
                    {
                        let (done, converted) = mpsc::sync_channel(1);
                        let frame = frame.clone();
                        rayon::spawn(move || {
                            // The capture may be gone (discarded) by now: nobody waits then.
                            let _ = done.send(frame.to_gray_f32());
                        });
                        *float = Some(converted);
                    }
                    if let (Some(frame), Some(staged)) = (slot, self.staged.as_mut())
                        && self.preview.is_none()
                        && self.config.outputs.contains(CaptureOutput::Frames)
                    {
                        self.frame_writers.start(
                            staged,
                            step,
                            frame.clone(),
                            self.shared.clock.clone(),
                        );
                    }
                }
                if self.preview.is_none() {
                    self.start_early_decode(step);
                }
                None
            }
            Action::Blank => {
                if let Err(e) = self.projector.blank() {
                    tracing::warn!("cannot blank the projector: {e}");
                }
                None
            }
            Action::Reconstruct => Some(self.reconstruct()),
            Action::Store => Some(self.store()),
            Action::Discard => {
                self.frames.iter_mut().for_each(|f| *f = None);
                self.float_frames.iter_mut().for_each(|f| *f = None);
                self.early.clear();
                self.frame_writers.clear();
                self.written.clear();
                self.reconstruction = None;
                if let Some(staged) = self.staged.take() {
                    abort_staged(staged);
                }
                None
            }
            Action::Notify(notice) => {
                self.publish(notice);
                None
            }
        }
    }

    fn timed_grab(&mut self) -> Result<Frame, DeviceError> {
        let started = self.shared.clock.now();
        let grabbed = self.camera.grab(self.config.grab_timeout);
        self.device_times.grab += self.shared.clock.now().since(started);
        grabbed
    }

    /// Starts the early decode of the group of frames that `step` completes, if any, on a
    /// thread of its own: it takes the group's float conversions, masks their band and
    /// decodes them as far as they go on their own.
    fn start_early_decode(&mut self, step: usize) {
        let Some(group) = self
            .early_groups
            .iter()
            .find(|g| g.end == step + 1)
            .cloned()
        else {
            return;
        };
        let Some(slots) = self.float_frames.get_mut(group.clone()) else {
            return;
        };
        // A missing conversion leaves the whole group to the reconstruction (checked before
        // any is taken: a taken one would be lost to it).
        if slots.iter().any(Option::is_none) {
            return;
        }
        let conversions: Vec<_> = slots.iter_mut().filter_map(Option::take).collect();
        let (decoder, reader) = (self.early_decoder.clone(), self.capture_reader.clone());
        let group_steps = group.clone();
        let (done, result) = mpsc::sync_channel(1);
        let spawned = std::thread::Builder::new()
            .name("rigd-early-decode".into())
            .spawn(move || {
                let frames: Vec<Option<GrayF32>> = conversions
                    .into_iter()
                    .map(|conversion| {
                        let mut image = conversion.recv().ok().flatten()?;
                        reader.mask_band(&mut image);
                        Some(image)
                    })
                    .collect();
                let (frames, part) = if frames.iter().all(Option::is_some) {
                    let all: Vec<GrayF32> = frames.into_iter().flatten().collect();
                    let part = match decoder.decode(group.clone(), &all) {
                        Ok(part) => Some(part),
                        Err(e) => {
                            // The reconstruction decodes these steps again and reports why.
                            tracing::debug!("early decode of steps {group:?} failed: {e}");
                            None
                        }
                    };
                    (all.into_iter().map(Some).collect(), part)
                } else {
                    (frames, None)
                };
                // The capture may be gone (discarded) by now: nobody waits then.
                let _ = done.send(EarlyResult {
                    group,
                    frames,
                    part,
                });
            });
        // Without the thread the reconstruction converts the group's frames itself.
        if spawned.is_ok() {
            self.early.push((group_steps, result));
        }
    }

    fn reconstruct(&mut self) -> Input {
        let mut clock = StageClock::new(self.shared.clock.as_ref());
        // The early decodes' frames and parts (waiting for them).
        let mut prepared: Vec<Option<GrayF32>> = vec![None; self.frames.len()];
        let mut early_parts = Vec::new();
        for (_, job) in std::mem::take(&mut self.early) {
            if let Ok(result) = job.recv() {
                for (i, frame) in result.group.zip(result.frames) {
                    if let Some(slot) = prepared.get_mut(i) {
                        *slot = frame;
                    }
                }
                early_parts.extend(result.part);
            }
        }
        // The other frames in float, converted in the background as they were kept
        // (waiting for the last ones), the frame-code band masked out.
        let mut float_frames = std::mem::take(&mut self.float_frames);
        let reader = self.reader();
        let mut images = Vec::with_capacity(self.frames.len());
        for (i, frame) in self.frames.iter().enumerate() {
            if let Some(image) = prepared.get_mut(i).and_then(Option::take) {
                images.push(image);
                continue;
            }
            let converted = match float_frames.get_mut(i).and_then(Option::take) {
                Some(pending) => pending.recv().ok().flatten(),
                None => frame.as_ref().and_then(Frame::to_gray_f32),
            };
            match converted {
                Some(mut image) => {
                    reader.mask_band(&mut image);
                    images.push(image);
                }
                None => return Input::ReconstructFailed(format!("frame {i} missing or malformed")),
            }
        }
        clock.stage_done("frames_to_float");
        let binned = self.preview_camera().is_some();
        if let (Some((_, depth)), Some(preview)) = (&mut self.preview, &self.config.preview) {
            let reconstructor = match &preview.camera {
                Some(camera) if binned => &camera.reconstructor,
                _ => &self.config.reconstructor,
            };
            return match reconstructor.depth_map(&preview.pattern, &images, &mut clock) {
                Ok(map) => {
                    *depth = Some(map);
                    Input::Reconstructed
                }
                Err(e) => Input::ReconstructFailed(error_chain(&e)),
            };
        }
        let reconstructor = &self.config.reconstructor;
        let depth = match reconstructor.depth_map_with_early(
            &self.config.pattern,
            &images,
            early_parts,
            &mut clock,
        ) {
            Ok(depth) => depth,
            Err(e) => return Input::ReconstructFailed(error_chain(&e)),
        };
        drop(images);
        let Some(staged) = self.staged.as_mut() else {
            return Input::ReconstructFailed("nothing staged".into());
        };
        // The depth map's files are written while the mesh is built, the mesh's after.
        let (mesh, written) = write_outputs(
            staged,
            &depth,
            &self.config.outputs,
            self.shared.clock.as_ref(),
            || reconstructor.mesh(&depth, &mut clock),
            |(mesh, _)| mesh,
        );
        clock.stage_done("outputs_written");
        match mesh {
            Ok(mesh) => {
                let rec = Reconstruction::assemble(depth, mesh);
                self.reconstruction = Some((rec, clock.into_timings()));
                self.written = written;
                Input::Reconstructed
            }
            Err(e) => Input::ReconstructFailed(error_chain(&e)),
        }
    }

    /// A preview frame's "store": its depth map goes out on the event stream.
    fn publish_preview(&mut self, started: MonoTime, depth: &rig_recon::DepthMap) -> Input {
        let shrink = self.config.preview.as_ref().map_or(1, |p| p.shrink);
        match crate::outputs::preview_png(&depth.depth_mm, shrink) {
            Ok(png) => {
                self.preview_seq += 1;
                let elapsed = self.shared.clock.now().since(started);
                // No subscribers is fine; slow ones lose frames (bounded channel).
                let _ = self.shared.events.send(ServiceEvent::PreviewDepth {
                    seq: self.preview_seq,
                    width: png.width,
                    height: png.height,
                    z_min_mm: png.z_min_mm,
                    z_max_mm: png.z_max_mm,
                    depth_fraction: png.depth_fraction,
                    elapsed_ms: elapsed.as_millis() as u64,
                    png_base64: png.base64,
                });
                Input::Stored
            }
            Err(e) => Input::StoreFailed(e),
        }
    }

    fn store(&mut self) -> Input {
        if let Some((started, depth)) = self.preview.take() {
            let input = match &depth {
                Some(depth) => self.publish_preview(started, depth),
                None => Input::StoreFailed("no preview depth map".into()),
            };
            self.preview = Some((started, None));
            return input;
        }
        let (Some(mut staged), Some((rec, timings))) =
            (self.staged.take(), self.reconstruction.take())
        else {
            return Input::StoreFailed("nothing staged".into());
        };
        let collecting = self.shared.clock.now();
        // The frames' and outputs' files, written and fsynced in the background.
        let mut finished = self.frame_writers.finish();
        finished.append(&mut self.written);
        let mut file_timings: Vec<FileTiming> = Vec::with_capacity(finished.len());
        for file in finished {
            let added = file.and_then(|f| {
                file_timings.push(f.timing);
                staged
                    .add_written(f.written)
                    .map(|_| ())
                    .map_err(|e| error_chain(&e))
            });
            if let Err(e) = added {
                abort_staged(staged);
                return Input::StoreFailed(e);
            }
        }
        let writing = self.shared.clock.now();
        let small = small_outputs(
            &rec,
            &self.config.pattern,
            &self.config.calibration_json,
            &timings,
        );
        let small = match small {
            Ok(files) => files,
            Err(e) => {
                abort_staged(staged);
                return Input::StoreFailed(e);
            }
        };
        for (name, bytes) in &small {
            if let Err(e) = staged.write_file(name, bytes) {
                abort_staged(staged);
                return Input::StoreFailed(error_chain(&e));
            }
        }
        let written = self.shared.clock.now();
        // Device steps, then the reconstruction's stages (the outputs are written meanwhile),
        // then collecting the written files and writing the small ones (the commit's fsyncs
        // and rename come after `capture.json` is written: the stored event's `elapsed_ms`
        // includes them).
        let mut all_timings = self.device_times.timings();
        all_timings.extend(timings.iter().cloned());
        all_timings.push(stage_timing("collect_files", writing.since(collecting)));
        all_timings.push(stage_timing("write", written.since(writing)));
        let machine = lock(&self.shared.machine);
        let (sync, timings_json, files_json) = match (
            serde_json::to_value(machine.sync_report()),
            serde_json::to_value(&all_timings),
            serde_json::to_value(&file_timings),
        ) {
            (Ok(sync), Ok(timings), Ok(files)) => (sync, timings, files),
            (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
                return Input::StoreFailed(format!("capture.json metadata: {e}"));
            }
        };
        drop(machine);
        let mut metadata = self.config.metadata.clone();
        metadata.insert("codec".into(), rec.report.decode.codec.clone().into());
        metadata.insert(
            "capture_number".into(),
            self.capture.as_ref().map(|c| c.0).unwrap_or(0).into(),
        );
        metadata.insert("sync".into(), sync);
        metadata.insert(
            "depth_fraction".into(),
            serde_json::json!(rec.report.depth_fraction),
        );
        metadata.insert("timings_ms".into(), timings_json);
        metadata.insert("files_ms".into(), files_json);
        match staged.commit(serde_json::Value::Object(metadata)) {
            Ok(_) => Input::Stored,
            Err(e) => Input::StoreFailed(error_chain(&e)),
        }
    }

    fn publish(&mut self, notice: Notice) {
        let id = self.capture.as_ref().map(|c| c.1.clone());
        let event = match (notice, id) {
            (Notice::Started(_), Some(id)) => ServiceEvent::CaptureStarted { id },
            (Notice::FramesGrabbed { sync, elapsed, .. }, Some(id)) => {
                ServiceEvent::FramesGrabbed {
                    id,
                    elapsed_ms: elapsed.as_millis() as u64,
                    sync,
                }
            }
            (Notice::Stored { elapsed, .. }, Some(id)) => {
                lock(&self.shared.counters).0 += 1;
                tracing::info!(%id, elapsed_ms = elapsed.as_millis() as u64, "capture stored");
                ServiceEvent::CaptureStored {
                    id,
                    elapsed_ms: elapsed.as_millis() as u64,
                }
            }
            (Notice::Failed { reason, .. }, Some(id)) => {
                lock(&self.shared.counters).1 += 1;
                tracing::warn!(%id, "capture failed: {reason}");
                fail_event(id, &reason)
            }
            (Notice::DeviceDown(d), _) => ServiceEvent::DeviceDown {
                device: d.to_string(),
            },
            (Notice::DeviceUp(d), _) => ServiceEvent::DeviceUp {
                device: d.to_string(),
            },
            // Capture notices always come with a capture in flight.
            (_, None) => return,
        };
        // No subscribers is fine.
        let _ = self.shared.events.send(event);
    }
}

fn fail_event(id: CaptureId, reason: &FailReason) -> ServiceEvent {
    ServiceEvent::CaptureFailed {
        id,
        code: reason.code().to_owned(),
        message: reason.to_string(),
    }
}

/// `error: cause: cause…` (the whole `source()` chain on one line).
fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

/// A device call's failure as the machine's input: a device that is gone or does not answer
/// within its timeout (a flip that never completes, no frame) is down until it is back
/// ([`Worker::watch_device`] probes it while idle).
fn device_failed(e: &DeviceError) -> Input {
    Input::DeviceFailed {
        device: e.device(),
        gone: matches!(
            e,
            DeviceError::Disconnected(_) | DeviceError::Timeout { .. }
        ),
        reason: e.to_string(),
    }
}
