//! The simulated camera and projector, sharing one "screen" (what the projector shows and what
//! the camera can see of it), and the fault switches.

use super::world::{SimWorld, WorldSignal};
use crate::clock::Clock;
use crate::device::{Camera, DeviceError, DeviceKind, Projector, ShownSlide};
use crate::frame::{Frame, FrameFormat};
use rig_fringe::GrayF32;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

/// How the simulated devices behave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimDeviceConfig {
    /// After a slide change the camera sees the previous slide for this many grabs.
    pub latency_frames: u32,
    /// Simulated exposure: each grab sleeps this long (zero: as fast as rendering).
    pub exposure: Duration,
}

impl Default for SimDeviceConfig {
    fn default() -> Self {
        Self {
            latency_frames: 1,
            exposure: Duration::ZERO,
        }
    }
}

/// A fault to inject into the simulated booth (what an operator rehearses).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SimFault {
    /// The camera is unplugged: every camera call fails with [`DeviceError::Disconnected`].
    CameraGone,
    /// The camera is plugged back in.
    CameraBack,
    /// The projector is unplugged.
    ProjectorGone,
    /// The projector is plugged back in.
    ProjectorBack,
    /// Slide changes never complete: `show` waits its whole timeout and fails with
    /// [`DeviceError::Timeout`] (the screen keeps its image).
    FlipStall,
    /// Slide changes complete again.
    FlipOk,
    /// Every grab shows the previous slide (a projector that lags without end): the frame code
    /// never matches.
    WrongSlide,
    /// Grabs show the current slide again (after the configured latency).
    RightSlide,
    /// Every fault off, nothing armed.
    Clear,
}

impl SimFault {
    /// Every fault, in documentation order.
    pub const ALL: [SimFault; 9] = [
        SimFault::CameraGone,
        SimFault::CameraBack,
        SimFault::ProjectorGone,
        SimFault::ProjectorBack,
        SimFault::FlipStall,
        SimFault::FlipOk,
        SimFault::WrongSlide,
        SimFault::RightSlide,
        SimFault::Clear,
    ];

    /// Its stable name (`camera_gone`, `flip_stall`, …).
    pub fn name(self) -> &'static str {
        match self {
            SimFault::CameraGone => "camera_gone",
            SimFault::CameraBack => "camera_back",
            SimFault::ProjectorGone => "projector_gone",
            SimFault::ProjectorBack => "projector_back",
            SimFault::FlipStall => "flip_stall",
            SimFault::FlipOk => "flip_ok",
            SimFault::WrongSlide => "wrong_slide",
            SimFault::RightSlide => "right_slide",
            SimFault::Clear => "clear",
        }
    }
}

impl std::fmt::Display for SimFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a [`SimFault`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown simulated fault {0:?} (known: camera_gone, camera_back, projector_gone, projector_back, flip_stall, flip_ok, wrong_slide, right_slide, clear)"
)]
pub struct UnknownSimFault(pub String);

impl std::str::FromStr for SimFault {
    type Err = UnknownSimFault;
    /// Accepts the [`SimFault::name`]s, with `-` for `_` too (`camera-gone`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let wanted = s.replace('-', "_");
        SimFault::ALL
            .into_iter()
            .find(|f| f.name() == wanted)
            .ok_or_else(|| UnknownSimFault(s.to_owned()))
    }
}

/// The fault switches as they are now.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct SimFaultState {
    /// The camera is unplugged.
    pub camera_gone: bool,
    /// The projector is unplugged.
    pub projector_gone: bool,
    /// Slide changes never complete.
    pub flip_stalls: bool,
    /// Every grab shows the previous slide.
    pub wrong_slide: bool,
    /// One-off stale grabs still pending ([`SimFaults::add_stale_grabs`]).
    pub stale_grabs: u32,
    /// Faults armed to apply after that many more camera grabs, soonest first.
    pub armed: Vec<(SimFault, u32)>,
}

/// Fault switches shared by the simulated devices; flip them from a test, or from outside the
/// process through the daemon's `/api/v1/sim/faults` route. Faults can also be *armed* to
/// apply after a number of camera grabs ([`SimFaults::arm`]), which is how a fault lands in
/// the middle of a capture deterministically.
#[derive(Debug, Clone, Default)]
pub struct SimFaults {
    inner: Arc<FaultState>,
}

#[derive(Debug, Default)]
struct FaultState {
    camera_gone: AtomicBool,
    projector_gone: AtomicBool,
    flip_stalls: AtomicBool,
    wrong_slide: AtomicBool,
    stale_grabs: AtomicU32,
    /// `(fault, grabs left before it applies)`.
    armed: Mutex<Vec<(SimFault, u32)>>,
}

fn lock_armed(m: &Mutex<Vec<(SimFault, u32)>>) -> MutexGuard<'_, Vec<(SimFault, u32)>> {
    // Every critical section is a single push, retain or clear: consistent after a panic.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl SimFaults {
    /// Unplugs (`true`) or replugs (`false`) the camera.
    pub fn set_camera_gone(&self, gone: bool) {
        self.inner.camera_gone.store(gone, Ordering::SeqCst);
    }
    /// Unplugs or replugs the projector.
    pub fn set_projector_gone(&self, gone: bool) {
        self.inner.projector_gone.store(gone, Ordering::SeqCst);
    }
    /// While set, slide changes never complete (`show` times out, the screen keeps its image).
    pub fn set_flip_stalls(&self, stalls: bool) {
        self.inner.flip_stalls.store(stalls, Ordering::SeqCst);
    }
    /// While set, every grab shows the previous slide.
    pub fn set_wrong_slide(&self, wrong: bool) {
        self.inner.wrong_slide.store(wrong, Ordering::SeqCst);
    }
    /// The next `count` grabs show the previous slide (on top of the configured latency).
    pub fn add_stale_grabs(&self, count: u32) {
        self.inner.stale_grabs.fetch_add(count, Ordering::SeqCst);
    }
    /// Cancels pending stale grabs.
    pub fn clear_stale_grabs(&self) {
        self.inner.stale_grabs.store(0, Ordering::SeqCst);
    }

    /// Applies `fault` now.
    pub fn apply(&self, fault: SimFault) {
        match fault {
            SimFault::CameraGone => self.set_camera_gone(true),
            SimFault::CameraBack => self.set_camera_gone(false),
            SimFault::ProjectorGone => self.set_projector_gone(true),
            SimFault::ProjectorBack => self.set_projector_gone(false),
            SimFault::FlipStall => self.set_flip_stalls(true),
            SimFault::FlipOk => self.set_flip_stalls(false),
            SimFault::WrongSlide => self.set_wrong_slide(true),
            SimFault::RightSlide => self.set_wrong_slide(false),
            SimFault::Clear => {
                lock_armed(&self.inner.armed).clear();
                self.set_camera_gone(false);
                self.set_projector_gone(false);
                self.set_flip_stalls(false);
                self.set_wrong_slide(false);
                self.clear_stale_grabs();
            }
        }
    }

    /// Applies `fault` once `grabs` more camera grabs have been made (`0`: now). A capture
    /// grabs at least one frame per slide, so e.g. `CameraGone` after 3 grabs unplugs the
    /// camera in the middle of a capture's first slides.
    pub fn arm(&self, fault: SimFault, grabs: u32) {
        if grabs == 0 {
            self.apply(fault);
        } else {
            lock_armed(&self.inner.armed).push((fault, grabs));
        }
    }

    /// The switches now.
    pub fn state(&self) -> SimFaultState {
        let mut armed = lock_armed(&self.inner.armed).clone();
        armed.sort_by_key(|&(_, grabs)| grabs);
        SimFaultState {
            camera_gone: self.camera_gone(),
            projector_gone: self.projector_gone(),
            flip_stalls: self.flip_stalls(),
            wrong_slide: self.inner.wrong_slide.load(Ordering::SeqCst),
            stale_grabs: self.inner.stale_grabs.load(Ordering::SeqCst),
            armed,
        }
    }

    /// Counts one camera grab against the armed faults, applying those that are due.
    fn count_grab(&self) {
        let due: Vec<SimFault> = {
            let mut armed = lock_armed(&self.inner.armed);
            if armed.is_empty() {
                return;
            }
            armed.iter_mut().for_each(|(_, left)| *left -= 1);
            let due = armed
                .iter()
                .filter(|(_, left)| *left == 0)
                .map(|(f, _)| *f)
                .collect();
            armed.retain(|(_, left)| *left > 0);
            due
        };
        due.into_iter().for_each(|f| self.apply(f));
    }

    fn camera_gone(&self) -> bool {
        self.inner.camera_gone.load(Ordering::SeqCst)
    }
    fn projector_gone(&self) -> bool {
        self.inner.projector_gone.load(Ordering::SeqCst)
    }
    fn flip_stalls(&self) -> bool {
        self.inner.flip_stalls.load(Ordering::SeqCst)
    }
    fn take_stale_grab(&self) -> bool {
        self.inner.wrong_slide.load(Ordering::SeqCst)
            || self
                .inner
                .stale_grabs
                .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
                .is_ok()
    }
}

/// Counts a grab against the armed faults when dropped (after the frame is rendered).
struct CountOnDrop<'a>(&'a SimFaults);

impl Drop for CountOnDrop<'_> {
    fn drop(&mut self) {
        self.0.count_grab();
    }
}

/// What is on the projector and how long ago it changed (in camera grabs).
#[derive(Debug)]
struct Screen {
    current: Arc<GrayF32>,
    previous: Arc<GrayF32>,
    grabs_since_change: u32,
}

fn lock(screen: &Mutex<Screen>) -> MutexGuard<'_, Screen> {
    // A panic while holding the lock leaves the screen consistent (plain assignments).
    screen
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// The simulated camera.
pub struct SimCamera {
    world: Arc<SimWorld>,
    /// Binned modes: `(k, the same scene traced with the camera binned by k)`.
    binned: Vec<(u32, Arc<SimWorld>)>,
    /// The binning in use (1: `world`).
    binning: u32,
    /// The noise-free signal of the slides seen last (the current and the previous one) in
    /// the binning they were seen with, so that a slide is lit and blurred once, not once per
    /// grab: a grab only adds its own noise.
    signals: Vec<(Arc<GrayF32>, u32, Arc<WorldSignal>)>,
    screen: Arc<Mutex<Screen>>,
    faults: SimFaults,
    clock: Arc<dyn Clock>,
    config: SimDeviceConfig,
    sequence: u64,
    seed: u64,
}

/// The simulated projector.
pub struct SimProjector {
    size: (u32, u32),
    screen: Arc<Mutex<Screen>>,
    faults: SimFaults,
    clock: Arc<dyn Clock>,
}

/// A camera and projector on one simulated screen, with their fault switches.
pub struct SimDevices {
    /// The camera.
    pub camera: SimCamera,
    /// The projector.
    pub projector: SimProjector,
    /// Fault injection for both.
    pub faults: SimFaults,
}

/// Builds the simulated camera and projector of `world`'s rig. `seed` varies the camera noise
/// between runs.
pub fn sim_devices(
    world: Arc<SimWorld>,
    config: SimDeviceConfig,
    clock: Arc<dyn Clock>,
    seed: u64,
) -> SimDevices {
    let projector = &world.rig().calibration.projector;
    let size = (projector.width, projector.height);
    let black = Arc::new(GrayF32::new(size.0, size.1));
    let screen = Arc::new(Mutex::new(Screen {
        current: black.clone(),
        previous: black,
        grabs_since_change: u32::MAX,
    }));
    let faults = SimFaults::default();
    SimDevices {
        camera: SimCamera {
            world,
            binned: Vec::new(),
            binning: 1,
            signals: Vec::new(),
            screen: screen.clone(),
            faults: faults.clone(),
            clock: clock.clone(),
            config,
            sequence: 0,
            seed,
        },
        projector: SimProjector {
            size,
            screen,
            faults: faults.clone(),
            clock,
        },
        faults,
    }
}

impl SimCamera {
    /// Adds a binned mode ([`Camera::set_binning`]`(k)`): `world` must be the same scene and
    /// rig traced with the camera binned by `k` (a real sensor bins in hardware; the simulator
    /// renders the binned geometry, at 1/k² of the cost).
    pub fn add_binned_mode(&mut self, k: u32, world: Arc<SimWorld>) {
        self.binned.retain(|(b, _)| *b != k);
        self.binned.push((k, world));
    }

    /// The signal of `slide` in the current mode (the same slide object as a recent grab's:
    /// reused; a slide is never changed while this holds it, see `Arc::make_mut`).
    fn signal(&mut self, slide: &Arc<GrayF32>) -> Arc<WorldSignal> {
        let binning = self.binning;
        if let Some((_, _, signal)) = self
            .signals
            .iter()
            .find(|(s, b, _)| Arc::ptr_eq(s, slide) && *b == binning)
        {
            return signal.clone();
        }
        let world = self.active_world();
        let signal = Arc::new(world.signal(&world.light(slide)));
        if self.signals.len() >= 2 {
            self.signals.remove(0);
        }
        self.signals.push((slide.clone(), binning, signal.clone()));
        signal
    }

    /// The world rendered in the current mode.
    fn active_world(&self) -> &SimWorld {
        self.binned
            .iter()
            .find(|(k, _)| *k == self.binning)
            .map_or(&self.world, |(_, world)| world)
    }

    fn format(&self) -> FrameFormat {
        let world = self.active_world();
        let (width, height) = world.camera_size();
        FrameFormat {
            width,
            height,
            pixel_format: world.pixel_format(),
        }
    }
}

impl Camera for SimCamera {
    fn configure(&mut self, _requested: FrameFormat) -> Result<FrameFormat, DeviceError> {
        if self.faults.camera_gone() {
            return Err(DeviceError::Disconnected(DeviceKind::Camera));
        }
        // The simulated sensor has one mode: report it, the caller checks.
        Ok(self.format())
    }

    fn grab(&mut self, _timeout: Duration) -> Result<Frame, DeviceError> {
        if self.faults.camera_gone() {
            return Err(DeviceError::Disconnected(DeviceKind::Camera));
        }
        // A fault armed for "after n grabs" applies once this grab is delivered.
        let faults = self.faults.clone();
        let _count = CountOnDrop(&faults);
        let slide = {
            let mut screen = lock(&self.screen);
            let lagging = screen.grabs_since_change < self.config.latency_frames;
            screen.grabs_since_change = screen.grabs_since_change.saturating_add(1);
            if lagging || self.faults.take_stale_grab() {
                screen.previous.clone()
            } else {
                screen.current.clone()
            }
        };
        if !self.config.exposure.is_zero() {
            std::thread::sleep(self.config.exposure);
        }
        self.sequence += 1;
        let signal = self.signal(&slide);
        let pixels = self
            .active_world()
            .render_signal(&signal, self.seed.wrapping_mul(1_000_003) ^ self.sequence)
            .map_err(|e| DeviceError::Failed {
                device: DeviceKind::Camera,
                message: format!("simulated frame: {e}"),
            })?;
        let format = self.format();
        Ok(Frame {
            pixels,
            width: format.width,
            height: format.height,
            sequence: self.sequence,
            timestamp: self.clock.now(),
        })
    }

    fn drain(&mut self) -> Result<usize, DeviceError> {
        if self.faults.camera_gone() {
            return Err(DeviceError::Disconnected(DeviceKind::Camera));
        }
        // Frames are rendered on demand: nothing is ever queued.
        Ok(0)
    }

    fn is_connected(&self) -> bool {
        !self.faults.camera_gone()
    }

    fn set_binning(&mut self, binning: u32) -> Result<(), DeviceError> {
        if self.faults.camera_gone() {
            return Err(DeviceError::Disconnected(DeviceKind::Camera));
        }
        if binning != 1 && !self.binned.iter().any(|(k, _)| *k == binning) {
            return Err(DeviceError::Unsupported {
                device: DeviceKind::Camera,
                what: format!("binning by {binning} (no binned mode traced)"),
            });
        }
        self.binning = binning;
        Ok(())
    }
}

impl Projector for SimProjector {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn show(&mut self, slide: Arc<GrayF32>, timeout: Duration) -> Result<ShownSlide, DeviceError> {
        if self.faults.projector_gone() {
            return Err(DeviceError::Disconnected(DeviceKind::Projector));
        }
        if slide.dimensions() != self.size {
            return Err(DeviceError::Unsupported {
                device: DeviceKind::Projector,
                what: format!(
                    "a {}x{} slide on a {}x{} projector",
                    slide.width(),
                    slide.height(),
                    self.size.0,
                    self.size.1
                ),
            });
        }
        if self.faults.flip_stalls() {
            std::thread::sleep(timeout);
            return Err(DeviceError::Timeout {
                device: DeviceKind::Projector,
                after: timeout,
            });
        }
        let mut screen = lock(&self.screen);
        screen.previous = std::mem::replace(&mut screen.current, slide);
        screen.grabs_since_change = 0;
        Ok(ShownSlide {
            flipped_at: self.clock.now(),
        })
    }

    fn blank(&mut self) -> Result<(), DeviceError> {
        if self.faults.projector_gone() {
            return Err(DeviceError::Disconnected(DeviceKind::Projector));
        }
        let black = Arc::new(GrayF32::new(self.size.0, self.size.1));
        let mut screen = lock(&self.screen);
        screen.previous = std::mem::replace(&mut screen.current, black);
        screen.grabs_since_change = 0;
        Ok(())
    }

    fn is_connected(&self) -> bool {
        !self.faults.projector_gone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_names_round_trip_and_unknown_names_are_refused() {
        for fault in SimFault::ALL {
            assert_eq!(fault.name().parse::<SimFault>(), Ok(fault));
        }
        assert_eq!("flip-stall".parse::<SimFault>(), Ok(SimFault::FlipStall));
        let err = "camera_on_fire".parse::<SimFault>().unwrap_err();
        assert!(err.to_string().contains("camera_gone"), "{err}");
    }

    #[test]
    fn armed_faults_apply_after_their_grab_count_and_clear_cancels_them() {
        let faults = SimFaults::default();
        faults.arm(SimFault::CameraGone, 2);
        faults.arm(SimFault::WrongSlide, 1);
        assert_eq!(
            faults.state().armed,
            vec![(SimFault::WrongSlide, 1), (SimFault::CameraGone, 2)]
        );
        faults.count_grab();
        let state = faults.state();
        assert!(state.wrong_slide && !state.camera_gone, "{state:?}");
        faults.count_grab();
        let state = faults.state();
        assert!(state.camera_gone && state.armed.is_empty(), "{state:?}");
        faults.arm(SimFault::FlipStall, 0);
        assert!(faults.state().flip_stalls, "0 grabs: now");
        faults.arm(SimFault::ProjectorGone, 5);
        faults.apply(SimFault::Clear);
        assert_eq!(faults.state(), SimFaultState::default());
    }

    #[test]
    fn wrong_slide_shows_the_previous_slide_until_right_slide() {
        let faults = SimFaults::default();
        assert!(!faults.take_stale_grab());
        faults.apply(SimFault::WrongSlide);
        assert!(faults.take_stale_grab() && faults.take_stale_grab());
        faults.apply(SimFault::RightSlide);
        assert!(!faults.take_stale_grab());
    }
}
