//! The simulated camera and projector, sharing one "screen" (what the projector shows and what
//! the camera can see of it), and the fault switches.

use super::world::SimWorld;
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

/// Fault switches shared by the simulated devices; flip them from a test or a debug route.
#[derive(Debug, Clone, Default)]
pub struct SimFaults {
    inner: Arc<FaultState>,
}

#[derive(Debug, Default)]
struct FaultState {
    camera_gone: AtomicBool,
    projector_gone: AtomicBool,
    flip_stalls: AtomicBool,
    stale_grabs: AtomicU32,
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
    /// The next `count` grabs show the previous slide (on top of the configured latency).
    pub fn add_stale_grabs(&self, count: u32) {
        self.inner.stale_grabs.fetch_add(count, Ordering::SeqCst);
    }
    /// Cancels pending stale grabs.
    pub fn clear_stale_grabs(&self) {
        self.inner.stale_grabs.store(0, Ordering::SeqCst);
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
        self.inner
            .stale_grabs
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
            .is_ok()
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
    fn format(&self) -> FrameFormat {
        let (width, height) = self.world.camera_size();
        FrameFormat {
            width,
            height,
            pixel_format: self.world.pixel_format(),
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
        let pixels = self
            .world
            .render(&slide, self.seed.wrapping_mul(1_000_003) ^ self.sequence);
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
