//! Adapters from the real backends to the [`rig_hal`] device traits, and a [`rig_hal::Clock`]
//! on the kernel's `CLOCK_MONOTONIC` so that [`MonoTime`]s from the clock, from camera frames
//! and from projector flips share one timeline.

use crate::camera::{CameraError, CaptureRequest, FrameInterval, SourceFormat, V4l2Camera};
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

/// [`V4l2Camera`] as a [`rig_hal::Camera`].
#[derive(Debug)]
pub struct HalCamera {
    camera: V4l2Camera,
    interval: Option<FrameInterval>,
    disconnected: bool,
}

impl HalCamera {
    /// Wraps an opened camera; `interval` is the frame interval asked for at each
    /// [`Camera::configure`] (`None`: the driver's).
    pub fn new(camera: V4l2Camera, interval: Option<FrameInterval>) -> Self {
        Self {
            camera,
            interval,
            disconnected: false,
        }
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
        let negotiated = self.camera.configure(request);
        let negotiated = self.track(negotiated)?;
        let source = negotiated.source_format().unwrap_or(format);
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

    #[test]
    fn kernel_clock_is_monotonic() {
        let a = KernelClock.now();
        let b = KernelClock.now();
        assert!(b >= a);
        assert!(KernelClock.wall_unix_ms() > 1_600_000_000_000);
    }
}
