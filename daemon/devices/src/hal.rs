//! Adapters from the real backends to the [`rig_hal`] device traits, and a [`rig_hal::Clock`]
//! on the kernel's `CLOCK_MONOTONIC` so that [`MonoTime`]s from the clock, from camera frames
//! and from projector flips share one timeline.

use crate::camera::{
    Adjustment, CameraError, CaptureRequest, FrameInterval, Negotiation, SourceFormat, V4l2Camera,
};
use crate::projector::{KmsProjector, ProjectorError};
use rig_fringe::GrayF32;
use rig_hal::{
    Camera, Clock, DeviceError, DeviceKind, Frame, FrameFormat, MonoTime, PixelFormat, Projector,
    ShownSlide,
};
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// `CLOCK_MONOTONIC` as a [`MonoTime`] (time since boot, excluding suspend): the clock V4L2
/// buffer timestamps and DRM flip events use.
pub fn kernel_monotonic_now() -> MonoTime {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    MonoTime(
        Duration::from_secs(u64::try_from(t.tv_sec).unwrap_or(0))
            + Duration::from_nanos(u64::try_from(t.tv_nsec).unwrap_or(0)),
    )
}

/// A [`Clock`] whose monotonic time is the kernel's `CLOCK_MONOTONIC`, so it can be compared
/// with [`Frame::timestamp`] and [`ShownSlide::flipped_at`] from these backends.
#[derive(Debug, Clone, Copy, Default)]
pub struct KernelClock;

impl Clock for KernelClock {
    fn now(&self) -> MonoTime {
        kernel_monotonic_now()
    }

    fn wall_unix_ms(&self) -> i64 {
        match SystemTime::now().duration_since(UNIX_EPOCH) {
            Ok(d) => i64::try_from(d.as_millis()).unwrap_or(i64::MAX),
            // A clock set before 1970.
            Err(_) => 0,
        }
    }
}

/// Maps a camera error to the trait's error.
pub fn camera_device_error(e: &CameraError) -> DeviceError {
    let device = DeviceKind::Camera;
    match e {
        CameraError::Absent { .. } | CameraError::Disconnected => DeviceError::Disconnected(device),
        CameraError::Timeout { after } => DeviceError::Timeout {
            device,
            after: *after,
        },
        CameraError::FormatNotOffered { .. }
        | CameraError::FormatUnsupported { .. }
        | CameraError::BadMode(_) => DeviceError::Unsupported {
            device,
            what: e.to_string(),
        },
        _ => DeviceError::Failed {
            device,
            message: e.to_string(),
        },
    }
}

/// Maps a projector error to the trait's error.
pub fn projector_device_error(e: &ProjectorError) -> DeviceError {
    let device = DeviceKind::Projector;
    match e {
        ProjectorError::Absent { .. } | ProjectorError::Disconnected => {
            DeviceError::Disconnected(device)
        }
        ProjectorError::FlipTimeout { after } => DeviceError::Timeout {
            device,
            after: *after,
        },
        ProjectorError::Slide(_) => DeviceError::Unsupported {
            device,
            what: e.to_string(),
        },
        _ => DeviceError::Failed {
            device,
            message: e.to_string(),
        },
    }
}

/// The camera formats tried for a requested grey depth, in order.
pub fn formats_for(pixel_format: PixelFormat) -> &'static [SourceFormat] {
    match pixel_format {
        PixelFormat::Gray16 => &[SourceFormat::Y16],
        PixelFormat::Gray8 => &[SourceFormat::Grey, SourceFormat::Yuyv, SourceFormat::Mjpeg],
    }
}

/// The request for the full-resolution mode `full` binned by `k`: the same pixel format and
/// frame interval, each side divided by `k`. [`DeviceError::Unsupported`] when `k` is 0 or
/// does not divide the size (no device is asked).
pub fn binned_request(full: &CaptureRequest, k: u32) -> Result<CaptureRequest, DeviceError> {
    if k == 0 || !full.width.is_multiple_of(k) || !full.height.is_multiple_of(k) {
        return Err(DeviceError::Unsupported {
            device: DeviceKind::Camera,
            what: format!(
                "binning by {k}: it does not divide the camera's {}x{}",
                full.width, full.height
            ),
        });
    }
    Ok(CaptureRequest {
        width: full.width / k,
        height: full.height / k,
        ..*full
    })
}

/// Checks that the driver set exactly the requested size and pixel format (a different frame
/// rate is accepted); the error names what the driver offered instead.
pub fn check_exact_mode(negotiation: &Negotiation) -> Result<(), String> {
    let changed = negotiation
        .adjustments
        .iter()
        .any(|a| matches!(a, Adjustment::Size { .. } | Adjustment::PixelFormat { .. }));
    if changed {
        let r = &negotiation.requested;
        Err(format!(
            "asked for {} {}x{}, the driver offered {negotiation}",
            r.format.fourcc(),
            r.width,
            r.height
        ))
    } else {
        Ok(())
    }
}

/// Setting a capture mode: [`V4l2Camera::configure`], or a fake driver in the tests.
trait SetMode {
    fn set_mode(&mut self, request: CaptureRequest) -> Result<Negotiation, CameraError>;
}

impl SetMode for V4l2Camera {
    fn set_mode(&mut self, request: CaptureRequest) -> Result<Negotiation, CameraError> {
        self.configure(request)
    }
}

/// Sets `request` and checks the driver set exactly it.
fn set_exact_mode(camera: &mut impl SetMode, request: CaptureRequest) -> Result<(), DeviceError> {
    let negotiation = camera
        .set_mode(request)
        .map_err(|e| camera_device_error(&e))?;
    check_exact_mode(&negotiation).map_err(|what| DeviceError::Unsupported {
        device: DeviceKind::Camera,
        what,
    })
}

/// Switches a camera whose full-resolution mode is `full` and whose binning is `current`
/// (`None`: unknown) to binning `k`. When the binned mode cannot be set exactly, the full
/// mode is set again so the camera stays usable. Returns the binning the camera is in
/// afterwards (`None`: unknown, the full mode could not be restored) and the outcome.
fn switch_binning(
    camera: &mut impl SetMode,
    full: &CaptureRequest,
    current: Option<u32>,
    k: u32,
) -> (Option<u32>, Result<(), DeviceError>) {
    let request = match binned_request(full, k) {
        Ok(request) => request,
        // The device was not asked: at full resolution it still is.
        Err(e) if current == Some(1) => return (current, Err(e)),
        Err(e) => return restore_full(camera, full, e),
    };
    match set_exact_mode(camera, request) {
        Ok(()) => (Some(k), Ok(())),
        Err(e) if k == 1 => (
            None,
            Err(match e {
                DeviceError::Unsupported { what, .. } => DeviceError::Failed {
                    device: DeviceKind::Camera,
                    message: format!("cannot restore full resolution: {what}"),
                },
                other => other,
            }),
        ),
        Err(DeviceError::Unsupported { device, what }) => {
            let failure = DeviceError::Unsupported {
                device,
                what: format!("binning by {k} ({what})"),
            };
            restore_full(camera, full, failure)
        }
        Err(e) => restore_full(camera, full, e),
    }
}

/// After `failure` to switch binning: sets the full mode again; `failure` is reported either
/// way (with the restore's own error when that failed too).
fn restore_full(
    camera: &mut impl SetMode,
    full: &CaptureRequest,
    failure: DeviceError,
) -> (Option<u32>, Result<(), DeviceError>) {
    match set_exact_mode(camera, *full) {
        Ok(()) => (Some(1), Err(failure)),
        Err(disconnected @ DeviceError::Disconnected(_)) => (None, Err(disconnected)),
        Err(restore) => (
            None,
            Err(DeviceError::Failed {
                device: DeviceKind::Camera,
                message: format!(
                    "{failure}; restoring full resolution {}x{} then failed: {restore}",
                    full.width, full.height
                ),
            }),
        ),
    }
}

/// [`V4l2Camera`] as a [`rig_hal::Camera`].
///
/// Binning ([`Camera::set_binning`]) is done by the driver's own smaller mode: binning by `k`
/// sets the configured mode's size divided by `k` (same pixel format, `VIDIOC_S_FMT` with the
/// stream stopped; the next grab restarts it) and accepts it only when the driver sets exactly
/// that size. Whether the smaller mode bins or scales the whole sensor (the same field of
/// view, what a binned calibration assumes) or crops it, the driver does not say: whoever
/// turns binning on asserts it. Only the format is set: on drivers that keep a crop or
/// compose selection across format changes (vivid with its compose rectangle, some capture
/// bridges), going back to the full size keeps the smaller selection and the full-size frames
/// then show less than the calibrated view — binning is for cameras whose modes are set by
/// the format alone (UVC cameras).
#[derive(Debug)]
pub struct HalCamera {
    camera: V4l2Camera,
    interval: Option<FrameInterval>,
    disconnected: bool,
    /// The full-resolution mode the last successful [`Camera::configure`] set (what binned
    /// modes divide and `set_binning(1)` restores).
    full: Option<CaptureRequest>,
    /// The binning now (1: the full mode); `None` when a configure failed, or a switch failed
    /// and the full mode could not be restored either.
    binning: Option<u32>,
}

impl HalCamera {
    /// Wraps an opened camera; `interval` is the frame interval asked for at each
    /// [`Camera::configure`] (`None`: the driver's).
    pub fn new(camera: V4l2Camera, interval: Option<FrameInterval>) -> Self {
        Self {
            camera,
            interval,
            disconnected: false,
            full: None,
            binning: Some(1),
        }
    }

    /// The binning the camera is in (1: full resolution; `None`: unknown, after a failed
    /// [`Camera::configure`] or a failed switch whose restore failed too — after the latter
    /// the next [`Camera::set_binning`] or [`Camera::probe`] sets the full mode again).
    pub fn binning(&self) -> Option<u32> {
        self.binning
    }

    /// The wrapped camera (negotiation details, controls).
    pub fn camera_mut(&mut self) -> &mut V4l2Camera {
        &mut self.camera
    }

    fn track<T>(&mut self, r: Result<T, CameraError>) -> Result<T, DeviceError> {
        r.map_err(|e| {
            if matches!(e, CameraError::Disconnected | CameraError::Absent { .. }) {
                self.disconnected = true;
            }
            camera_device_error(&e)
        })
    }
}

impl Camera for HalCamera {
    fn configure(&mut self, requested: FrameFormat) -> Result<FrameFormat, DeviceError> {
        let offered = self.camera.offered_formats();
        let offered = self.track(offered)?;
        let candidates = formats_for(requested.pixel_format);
        let format = candidates
            .iter()
            .copied()
            .find(|f| offered.contains(&f.fourcc()))
            .ok_or_else(|| DeviceError::Unsupported {
                device: DeviceKind::Camera,
                what: format!(
                    "{:?} (offered: {})",
                    requested.pixel_format,
                    offered
                        .iter()
                        .map(|c| c.to_string())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            })?;
        let request = CaptureRequest {
            format,
            width: requested.width,
            height: requested.height,
            interval: self.interval,
        };
        // Until the driver has set the new mode, neither the old full mode nor any binning
        // describes the camera: `set_binning` then refuses (not configured).
        self.full = None;
        self.binning = None;
        let negotiated = self.camera.configure(request);
        let negotiated = self.track(negotiated)?;
        let source = negotiated.source_format().unwrap_or(format);
        self.full = Some(CaptureRequest {
            format: source,
            width: negotiated.got.width,
            height: negotiated.got.height,
            interval: self.interval,
        });
        self.binning = Some(1);
        Ok(FrameFormat {
            width: negotiated.got.width,
            height: negotiated.got.height,
            pixel_format: if source.is_16_bit() {
                PixelFormat::Gray16
            } else {
                PixelFormat::Gray8
            },
        })
    }

    fn grab(&mut self, timeout: Duration) -> Result<Frame, DeviceError> {
        let frame = self.camera.grab(timeout);
        let frame = self.track(frame)?;
        Ok(Frame {
            pixels: frame.pixels,
            width: frame.width,
            height: frame.height,
            sequence: u64::from(frame.sequence),
            timestamp: MonoTime(frame.timestamp),
        })
    }

    fn drain(&mut self) -> Result<usize, DeviceError> {
        let report = self.camera.drain();
        Ok(self.track(report)?.dropped)
    }

    fn is_connected(&self) -> bool {
        !self.disconnected && self.camera.info().path.exists()
    }

    /// Sets the full mode again first when a failed binning switch left the mode unknown,
    /// then grabs one frame.
    fn probe(&mut self, timeout: Duration) -> Result<(), DeviceError> {
        if self.binning.is_none() {
            self.set_binning(1)?;
        }
        self.grab(timeout).map(|_| ())
    }

    /// `1` sets the configured full mode again; `k > 1` the full mode's size divided by `k` in
    /// the same pixel format. Nothing happens when the camera is in binning `k` already.
    /// [`DeviceError::Unsupported`] (naming what the driver offered) when `k` does not divide
    /// the size or the driver does not set exactly that size and format; the full mode is
    /// then set again.
    fn set_binning(&mut self, binning: u32) -> Result<(), DeviceError> {
        if self.binning == Some(binning) {
            return Ok(());
        }
        let Some(full) = self.full else {
            return Err(camera_device_error(&CameraError::NotConfigured));
        };
        let (now, result) = switch_binning(&mut self.camera, &full, self.binning, binning);
        self.binning = now;
        if matches!(result, Err(DeviceError::Disconnected(_))) {
            self.disconnected = true;
        }
        result
    }
}

/// [`KmsProjector`] as a [`rig_hal::Projector`].
#[derive(Debug)]
pub struct HalProjector {
    projector: KmsProjector,
    blank_timeout: Duration,
    disconnected: bool,
}

impl HalProjector {
    /// Wraps an opened projector; [`Projector::blank`] waits at most `blank_timeout` for its
    /// flip.
    pub fn new(projector: KmsProjector, blank_timeout: Duration) -> Self {
        Self {
            projector,
            blank_timeout,
            disconnected: false,
        }
    }

    /// The wrapped projector.
    pub fn projector_mut(&mut self) -> &mut KmsProjector {
        &mut self.projector
    }

    fn track<T>(&mut self, r: Result<T, ProjectorError>) -> Result<T, DeviceError> {
        r.map_err(|e| {
            if matches!(e, ProjectorError::Disconnected) {
                self.disconnected = true;
            }
            projector_device_error(&e)
        })
    }
}

impl Projector for HalProjector {
    fn size(&self) -> (u32, u32) {
        self.projector.size()
    }

    fn show(&mut self, slide: Arc<GrayF32>, timeout: Duration) -> Result<ShownSlide, DeviceError> {
        let report = self.projector.show(&slide, timeout);
        let report = self.track(report)?;
        Ok(ShownSlide {
            flipped_at: MonoTime(report.completed_at),
        })
    }

    fn blank(&mut self) -> Result<(), DeviceError> {
        let r = self.projector.blank(self.blank_timeout);
        self.track(r).map(|_| ())
    }

    fn is_connected(&self) -> bool {
        !self.disconnected && self.projector.card().0.exists()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CaptureMode;
    use std::path::PathBuf;

    #[test]
    fn camera_errors_map_to_trait_errors() {
        let absent = CameraError::Absent {
            path: PathBuf::from("/dev/video7"),
        };
        assert_eq!(
            camera_device_error(&absent),
            DeviceError::Disconnected(DeviceKind::Camera)
        );
        let t = CameraError::Timeout {
            after: Duration::from_millis(5),
        };
        assert!(matches!(
            camera_device_error(&t),
            DeviceError::Timeout { .. }
        ));
        let f = CameraError::FormatNotOffered {
            requested: SourceFormat::Y16.fourcc(),
            offered: vec![],
        };
        assert!(matches!(
            camera_device_error(&f),
            DeviceError::Unsupported { .. }
        ));
        let busy = CameraError::Busy {
            path: PathBuf::from("/dev/video7"),
        };
        assert!(matches!(
            camera_device_error(&busy),
            DeviceError::Failed { message, .. } if message.contains("busy")
        ));
    }

    #[test]
    fn projector_errors_map_to_trait_errors() {
        let t = ProjectorError::FlipTimeout {
            after: Duration::from_millis(50),
        };
        assert_eq!(
            projector_device_error(&t),
            DeviceError::Timeout {
                device: DeviceKind::Projector,
                after: Duration::from_millis(50)
            }
        );
        assert_eq!(
            projector_device_error(&ProjectorError::Disconnected),
            DeviceError::Disconnected(DeviceKind::Projector)
        );
    }

    #[test]
    fn grey_depth_picks_formats() {
        assert_eq!(formats_for(PixelFormat::Gray16), &[SourceFormat::Y16]);
        assert_eq!(formats_for(PixelFormat::Gray8)[0], SourceFormat::Grey);
    }

    /// A driver that sets what it is asked for, except the sizes in `adjust` (asked → set)
    /// and the pixel format at the sizes in `yuyv_at`; every call fails while `unplugged`.
    #[derive(Default)]
    struct FakeDriver {
        adjust: Vec<((u32, u32), (u32, u32))>,
        yuyv_at: Vec<(u32, u32)>,
        unplugged: bool,
        asked: Vec<(u32, u32)>,
    }

    impl SetMode for FakeDriver {
        fn set_mode(&mut self, request: CaptureRequest) -> Result<Negotiation, CameraError> {
            let size = (request.width, request.height);
            self.asked.push(size);
            if self.unplugged {
                return Err(CameraError::Disconnected);
            }
            let (width, height) = self
                .adjust
                .iter()
                .find(|(asked, _)| *asked == size)
                .map_or(size, |(_, set)| *set);
            let format = if self.yuyv_at.contains(&size) {
                SourceFormat::Yuyv
            } else {
                request.format
            };
            let bpp = format.bytes_per_pixel().unwrap_or(1);
            Ok(Negotiation::between(
                request,
                CaptureMode {
                    fourcc: format.fourcc(),
                    width,
                    height,
                    bytes_per_line: width * bpp,
                    size_image: width * bpp * height,
                    interval: Some(FrameInterval::from_fps(15)),
                },
            ))
        }
    }

    fn full() -> CaptureRequest {
        CaptureRequest {
            format: SourceFormat::Grey,
            width: 1280,
            height: 1024,
            interval: Some(FrameInterval::from_fps(30)),
        }
    }

    #[test]
    fn binned_requests_divide_the_size_and_keep_format_and_rate() {
        let r = binned_request(&full(), 4).unwrap();
        assert_eq!(
            (r.width, r.height, r.format),
            (320, 256, SourceFormat::Grey)
        );
        assert_eq!(r.interval, full().interval);
        assert_eq!(binned_request(&full(), 1).unwrap(), full());
        for k in [0, 3, 1280] {
            assert!(
                matches!(
                    binned_request(&full(), k),
                    Err(DeviceError::Unsupported { .. })
                ),
                "{k}"
            );
        }
    }

    #[test]
    fn binning_switches_to_the_divided_size_and_back() {
        let mut driver = FakeDriver::default();
        // A different frame rate (15 fps asked 30) is accepted; size and format are exact.
        let (now, r) = switch_binning(&mut driver, &full(), Some(1), 2);
        assert_eq!((now, r), (Some(2), Ok(())));
        let (now, r) = switch_binning(&mut driver, &full(), Some(2), 1);
        assert_eq!((now, r), (Some(1), Ok(())));
        assert_eq!(driver.asked, vec![(640, 512), (1280, 1024)]);
    }

    #[test]
    fn a_driver_adjusted_binned_size_is_refused_by_name_and_full_resolution_restored() {
        let mut driver = FakeDriver {
            adjust: vec![((640, 512), (640, 480))],
            ..FakeDriver::default()
        };
        let (now, r) = switch_binning(&mut driver, &full(), Some(1), 2);
        assert_eq!(now, Some(1));
        match r {
            Err(e @ DeviceError::Unsupported { .. }) => {
                let text = e.to_string();
                assert!(
                    text.starts_with(
                        "camera does not support binning by 2 (asked for GREY 640x512"
                    ) && text.contains("the driver offered GREY 640x480"),
                    "{text}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(driver.asked, vec![(640, 512), (1280, 1024)]);
    }

    #[test]
    fn a_binned_mode_in_another_pixel_format_is_refused() {
        let mut driver = FakeDriver {
            yuyv_at: vec![(320, 256)],
            ..FakeDriver::default()
        };
        let (now, r) = switch_binning(&mut driver, &full(), Some(1), 4);
        assert_eq!(now, Some(1));
        assert!(
            matches!(&r, Err(DeviceError::Unsupported { what, .. }) if what.contains("YUYV 320x256")),
            "{r:?}"
        );
    }

    #[test]
    fn a_binning_that_does_not_divide_the_size_is_refused_without_asking_at_full_resolution() {
        let mut driver = FakeDriver::default();
        let (now, r) = switch_binning(&mut driver, &full(), Some(1), 3);
        assert_eq!(now, Some(1));
        assert!(
            matches!(&r, Err(DeviceError::Unsupported { what, .. }) if what.contains("binning by 3") && what.contains("1280x1024")),
            "{r:?}"
        );
        assert!(driver.asked.is_empty());
        // From a binned mode it goes back to full resolution.
        let (now, r) = switch_binning(&mut driver, &full(), Some(2), 3);
        assert_eq!(now, Some(1));
        assert!(matches!(r, Err(DeviceError::Unsupported { .. })));
        assert_eq!(driver.asked, vec![(1280, 1024)]);
    }

    #[test]
    fn a_failed_restore_leaves_the_mode_unknown_and_says_both() {
        let mut driver = FakeDriver {
            adjust: vec![((640, 512), (640, 480)), ((1280, 1024), (1280, 960))],
            ..FakeDriver::default()
        };
        let (now, r) = switch_binning(&mut driver, &full(), Some(1), 2);
        assert_eq!(now, None);
        match r {
            Err(DeviceError::Failed { message, .. }) => {
                assert!(
                    message.contains("GREY 640x480") && message.contains("GREY 1280x960"),
                    "{message}"
                );
            }
            other => panic!("{other:?}"),
        }
        // Restoring full resolution directly fails the same way, as a failure (not a missing
        // feature): the camera is not usable as configured.
        let (now, r) = switch_binning(&mut driver, &full(), None, 1);
        assert_eq!(now, None);
        assert!(matches!(r, Err(DeviceError::Failed { .. })), "{r:?}");
    }

    #[test]
    fn a_camera_unplugged_during_a_switch_is_reported_disconnected() {
        let mut driver = FakeDriver {
            unplugged: true,
            ..FakeDriver::default()
        };
        let (now, r) = switch_binning(&mut driver, &full(), Some(1), 2);
        assert_eq!(now, None);
        assert_eq!(r, Err(DeviceError::Disconnected(DeviceKind::Camera)));
    }

    #[test]
    fn kernel_clock_is_monotonic() {
        let a = KernelClock.now();
        let b = KernelClock.now();
        assert!(b >= a);
        assert!(KernelClock.wall_unix_ms() > 1_600_000_000_000);
    }
}
