//! [`V4l2Camera`]: a V4L2 video-capture node opened by path, streaming through mmap buffers.

use super::convert;
use super::drain::{BufferMeta, DrainReport, ReadyQueue, drain_ready};
use super::error::CameraError;
use super::format::{
    CaptureMode, CaptureRequest, FourCc, FrameInterval, Negotiation, SourceFormat, is_offered,
};
use rig_hal::Pixels;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;
use v4l::buffer::{Flags as BufferFlags, Type as BufferType};
use v4l::capability::Flags as CapFlags;
use v4l::control::{Control, Type as ControlType, Value};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, Format, Fraction};

/// `POLLIN` (Linux, all architectures).
const POLLIN: i16 = 0x001;
/// Longest timeout handed to the kernel; longer ones are clamped (the v4l crate takes `i32` ms).
const MAX_TIMEOUT: Duration = Duration::from_secs(3600);

/// Well-known V4L2 control ids.
pub mod cid {
    /// `V4L2_CID_EXPOSURE_AUTO` (menu: 0 auto, 1 manual, 2 shutter priority, 3 aperture priority).
    pub const EXPOSURE_AUTO: u32 = 0x009a_0901;
    /// `V4L2_EXPOSURE_MANUAL`, the value of [`EXPOSURE_AUTO`] for manual exposure.
    pub const EXPOSURE_MANUAL: i64 = 1;
    /// `V4L2_CID_EXPOSURE_ABSOLUTE` (units of 100 µs).
    pub const EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
    /// `V4L2_CID_AUTOGAIN` (boolean).
    pub const AUTOGAIN: u32 = 0x0098_0912;
    /// `V4L2_CID_GAIN`.
    pub const GAIN: u32 = 0x0098_0913;
    /// `V4L2_CID_ANALOGUE_GAIN` (image-source class, sensor drivers).
    pub const ANALOGUE_GAIN: u32 = 0x009e_0903;
}

/// What `VIDIOC_QUERYCAP` said about the device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraInfo {
    /// The path it was opened by.
    pub path: PathBuf,
    /// Driver name (e.g. `uvcvideo`, `vivid`).
    pub driver: String,
    /// Card name.
    pub card: String,
    /// Bus info.
    pub bus: String,
    /// `device_caps` of this node.
    pub device_caps: u32,
}

/// The type of a control, as far as this backend can set it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlKind {
    /// Integer (32 or 64 bit).
    Integer,
    /// Boolean.
    Boolean,
    /// Menu (integer index).
    Menu,
    /// Anything else (buttons, strings, compound): listed but not settable here.
    Other,
}

/// One control the driver offers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlInfo {
    /// Control id.
    pub id: u32,
    /// The driver's name (e.g. `Exposure Time, Absolute`).
    pub name: String,
    /// The name as `v4l2-ctl` spells it (e.g. `exposure_time_absolute`).
    pub key: String,
    /// Type.
    pub kind: ControlKind,
    /// Minimum.
    pub minimum: i64,
    /// Maximum.
    pub maximum: i64,
    /// Step.
    pub step: u64,
    /// Default.
    pub default: i64,
    /// Whether the driver marks it read-only, disabled or inactive.
    pub read_only: bool,
}

/// How the driver stamps its buffers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimestampClock {
    /// `CLOCK_MONOTONIC` (the normal case; comparable with DRM flip timestamps).
    Monotonic,
    /// Copied from an output buffer (memory-to-memory devices).
    Copied,
    /// Unknown clock.
    Unknown,
}

/// Which moment the buffer timestamp marks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimestampSource {
    /// End of frame (the last pixel read out).
    EndOfFrame,
    /// Start of exposure.
    StartOfExposure,
}

/// One grabbed frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CapturedFrame {
    /// Grey samples, `width × height`, row-major: 16-bit for Y16, 8-bit otherwise.
    pub pixels: Pixels,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The driver's sequence number (gaps mean dropped frames).
    pub sequence: u32,
    /// The buffer timestamp.
    pub timestamp: Duration,
    /// The clock of [`CapturedFrame::timestamp`].
    pub timestamp_clock: TimestampClock,
    /// The moment the timestamp marks.
    pub timestamp_source: TimestampSource,
}

/// The settings [`V4l2Camera::set_manual_exposure`] ended up with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExposureSettings {
    /// Exposure, units of 100 µs, as read back from the driver.
    pub exposure_100us: i64,
    /// Whether an auto-exposure control existed and was switched to manual.
    pub auto_exposure_disabled: bool,
}

/// The name of a control as `v4l2-ctl` spells it: lower case, runs of other characters
/// replaced by one `_`, no leading or trailing `_`.
pub fn control_key(name: &str) -> String {
    let mut key = String::with_capacity(name.len());
    let mut gap = false;
    for c in name.chars() {
        if c.is_ascii_alphanumeric() {
            if gap && !key.is_empty() {
                key.push('_');
            }
            gap = false;
            key.push(c.to_ascii_lowercase());
        } else {
            gap = true;
        }
    }
    key
}

/// Finds a control by id, `v4l2-ctl` key or driver name (case-insensitive).
pub fn find_control<'a>(controls: &'a [ControlInfo], name_or_id: &str) -> Option<&'a ControlInfo> {
    let id = parse_id(name_or_id);
    let key = control_key(name_or_id);
    controls
        .iter()
        .find(|c| Some(c.id) == id || c.key == key || c.name.eq_ignore_ascii_case(name_or_id))
}

fn parse_id(s: &str) -> Option<u32> {
    let s = s.trim();
    match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(hex) => u32::from_str_radix(hex, 16).ok(),
        None => s.parse().ok(),
    }
}

/// Checks `value` against a control's range.
pub fn check_control_value(control: &ControlInfo, value: i64) -> Result<(), CameraError> {
    if control.kind == ControlKind::Other || control.read_only {
        return Err(CameraError::ControlNotFound(format!(
            "{} (not a settable integer, boolean or menu control)",
            control.name
        )));
    }
    if value < control.minimum || value > control.maximum {
        return Err(CameraError::ControlOutOfRange {
            name: control.name.clone(),
            value,
            minimum: control.minimum,
            maximum: control.maximum,
        });
    }
    Ok(())
}

fn duration_from_timestamp(t: v4l::Timestamp) -> Duration {
    let sec = u64::try_from(t.sec).unwrap_or(0);
    let usec = u64::try_from(t.usec).unwrap_or(0);
    Duration::from_secs(sec) + Duration::from_micros(usec)
}

fn timestamp_kind(flags: BufferFlags) -> (TimestampClock, TimestampSource) {
    let clock = match flags.bits() & BufferFlags::TIMESTAMP_MASK.bits() {
        x if x == BufferFlags::TIMESTAMP_MONOTONIC.bits() => TimestampClock::Monotonic,
        x if x == BufferFlags::TIMESTAMP_COPY.bits() => TimestampClock::Copied,
        _ => TimestampClock::Unknown,
    };
    let source = if flags.bits() & BufferFlags::TSTAMP_SRC_MASK.bits()
        == BufferFlags::TSTAMP_SRC_SOE.bits()
    {
        TimestampSource::StartOfExposure
    } else {
        TimestampSource::EndOfFrame
    };
    (clock, source)
}

fn timeout_ms(timeout: Duration) -> i32 {
    // Clamped to an hour, so the conversion cannot overflow.
    i32::try_from(timeout.min(MAX_TIMEOUT).as_millis()).unwrap_or(i32::MAX)
}

/// An open V4L2 capture device.
///
/// Usage: [`V4l2Camera::open`], [`V4l2Camera::configure`], optionally exposure/gain, then
/// [`V4l2Camera::grab`] repeatedly (the first grab starts streaming) with
/// [`V4l2Camera::drain`] after each slide change.
pub struct V4l2Camera {
    // Field order matters: the stream (buffers, STREAMOFF) goes before the device handle.
    stream: Option<Stream<'static>>,
    /// Whether userspace holds a dequeued buffer (true after the first successful grab).
    holding_buffer: bool,
    device: Device,
    info: CameraInfo,
    negotiated: Option<(Negotiation, SourceFormat)>,
    buffer_count: u32,
}

impl std::fmt::Debug for V4l2Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Camera")
            .field("info", &self.info)
            .field("negotiated", &self.negotiated)
            .field("streaming", &self.stream.is_some())
            .finish()
    }
}

impl V4l2Camera {
    /// Opens `path` and checks it is a video-capture device with streaming I/O.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, CameraError> {
        let path = path.as_ref();
        let device = Device::with_path(path).map_err(|e| CameraError::from_open(path, e))?;
        let caps = device.query_caps().map_err(|e| match e.raw_os_error() {
            Some(super::error::errno::ENOTTY | super::error::errno::EINVAL) => {
                CameraError::NotV4l2 {
                    path: path.to_path_buf(),
                }
            }
            _ => CameraError::from_ioctl(path, "VIDIOC_QUERYCAP", e),
        })?;
        let info = CameraInfo {
            path: path.to_path_buf(),
            driver: caps.driver.clone(),
            card: caps.card.clone(),
            bus: caps.bus.clone(),
            device_caps: caps.capabilities.bits(),
        };
        check_capabilities(&info)?;
        Ok(Self {
            stream: None,
            holding_buffer: false,
            device,
            info,
            negotiated: None,
            buffer_count: 4,
        })
    }

    /// What the device reported at open.
    pub fn info(&self) -> &CameraInfo {
        &self.info
    }

    /// Sets how many mmap buffers to request at the next stream start (default 4, at least 2).
    pub fn set_buffer_count(&mut self, count: u32) {
        self.buffer_count = count.max(2);
    }

    /// The pixel formats the driver offers (`VIDIOC_ENUM_FMT`).
    pub fn offered_formats(&self) -> Result<Vec<FourCc>, CameraError> {
        let list = self
            .device
            .enum_formats()
            .map_err(|e| self.ioctl_error("VIDIOC_ENUM_FMT", e))?;
        Ok(list.into_iter().map(|d| FourCc(d.fourcc.repr)).collect())
    }

    /// Negotiates format, size and (if asked) frame interval. Stops streaming first.
    ///
    /// Fails when the format is not offered, when the driver switches to a format that cannot
    /// be converted, or when its buffer layout cannot hold a frame. Any other change (size,
    /// interval, or a switch between convertible formats) is accepted and listed in
    /// [`Negotiation::adjustments`]: the caller decides whether it is acceptable.
    pub fn configure(&mut self, request: CaptureRequest) -> Result<Negotiation, CameraError> {
        self.stop();
        self.negotiated = None;
        let offered = self.offered_formats()?;
        if !is_offered(request.format, &offered) {
            return Err(CameraError::FormatNotOffered {
                requested: request.format.fourcc(),
                offered,
            });
        }
        let want = Format::new(
            request.width,
            request.height,
            v4l::FourCC::new(&request.format.fourcc().0),
        );
        let got = self
            .device
            .set_format(&want)
            .map_err(|e| self.ioctl_error("VIDIOC_S_FMT", e))?;
        let interval = self.negotiate_interval(request.interval)?;
        let mode = CaptureMode {
            fourcc: FourCc(got.fourcc.repr),
            width: got.width,
            height: got.height,
            bytes_per_line: got.stride,
            size_image: got.size,
            interval,
        };
        let negotiation = Negotiation::between(request, mode);
        let Some(source) = negotiation.source_format() else {
            return Err(CameraError::FormatUnsupported {
                requested: request.format.fourcc(),
                got: mode.fourcc,
            });
        };
        mode.check_layout(source)?;
        self.negotiated = Some((negotiation.clone(), source));
        Ok(negotiation)
    }

    /// Sets the frame interval when asked and the driver allows it; returns the interval the
    /// driver reports (`None` when it cannot report one).
    fn negotiate_interval(
        &self,
        requested: Option<FrameInterval>,
    ) -> Result<Option<FrameInterval>, CameraError> {
        let current = match self.device.params() {
            Ok(p) => p,
            // Drivers without VIDIOC_G_PARM: no rate to set or report.
            Err(e) if e.raw_os_error() == Some(super::error::errno::ENOTTY) => return Ok(None),
            Err(e) => return Err(self.ioctl_error("VIDIOC_G_PARM", e)),
        };
        let settable = current
            .capabilities
            .contains(v4l::parameters::Capabilities::TIME_PER_FRAME);
        let params = match requested {
            Some(want) if settable => self
                .device
                .set_params(&Parameters::new(Fraction::new(
                    want.numerator,
                    want.denominator,
                )))
                .map_err(|e| self.ioctl_error("VIDIOC_S_PARM", e))?,
            Some(_) => return Ok(None),
            None => current,
        };
        let interval = FrameInterval {
            numerator: params.interval.numerator,
            denominator: params.interval.denominator,
        };
        Ok((interval.numerator != 0 && interval.denominator != 0).then_some(interval))
    }

    /// The current negotiation, if configured.
    pub fn negotiation(&self) -> Option<&Negotiation> {
        self.negotiated.as_ref().map(|(n, _)| n)
    }

    /// Every control the driver offers.
    pub fn controls(&self) -> Result<Vec<ControlInfo>, CameraError> {
        let list = self
            .device
            .query_controls()
            .map_err(|e| self.ioctl_error("VIDIOC_QUERY_EXT_CTRL", e))?;
        Ok(list
            .into_iter()
            .filter(|d| d.typ != ControlType::CtrlClass)
            .map(|d| {
                let flags = d.flags.bits();
                // V4L2_CTRL_FLAG_DISABLED | READ_ONLY | INACTIVE
                let read_only = flags & (0x0001 | 0x0004 | 0x0010) != 0;
                ControlInfo {
                    id: d.id,
                    key: control_key(&d.name),
                    name: d.name,
                    kind: match d.typ {
                        ControlType::Integer | ControlType::Integer64 => ControlKind::Integer,
                        ControlType::Boolean => ControlKind::Boolean,
                        ControlType::Menu | ControlType::IntegerMenu => ControlKind::Menu,
                        _ => ControlKind::Other,
                    },
                    minimum: d.minimum,
                    maximum: d.maximum,
                    step: d.step,
                    default: d.default,
                    read_only,
                }
            })
            .collect())
    }

    /// Reads a control's current value.
    pub fn control_value(&self, id: u32) -> Result<i64, CameraError> {
        let c = self
            .device
            .control(id)
            .map_err(|e| self.ioctl_error("VIDIOC_G_EXT_CTRLS", e))?;
        match c.value {
            Value::Integer(v) => Ok(v),
            Value::Boolean(b) => Ok(i64::from(b)),
            _ => Err(CameraError::ControlNotFound(format!(
                "{id:#010x} (not an integer)"
            ))),
        }
    }

    /// Sets a control by id, `v4l2-ctl` key or driver name, after a range check; returns the
    /// value read back (drivers round to their step).
    pub fn set_control(&mut self, name_or_id: &str, value: i64) -> Result<i64, CameraError> {
        let controls = self.controls()?;
        let control = find_control(&controls, name_or_id)
            .ok_or_else(|| CameraError::ControlNotFound(name_or_id.to_owned()))?;
        self.write_control(control, value)
    }

    fn write_control(&mut self, control: &ControlInfo, value: i64) -> Result<i64, CameraError> {
        check_control_value(control, value)?;
        let value = match control.kind {
            ControlKind::Boolean => Value::Boolean(value != 0),
            _ => Value::Integer(value),
        };
        self.device
            .set_control(Control {
                id: control.id,
                value,
            })
            .map_err(|e| self.ioctl_error("VIDIOC_S_EXT_CTRLS", e))?;
        self.control_value(control.id)
    }

    /// Switches auto exposure off (when the driver has it) and sets the absolute exposure
    /// (`V4L2_CID_EXPOSURE_ABSOLUTE`, units of 100 µs).
    pub fn set_manual_exposure(
        &mut self,
        exposure_100us: i64,
    ) -> Result<ExposureSettings, CameraError> {
        let controls = self.controls()?;
        let mut auto_exposure_disabled = false;
        if let Some(auto) = controls.iter().find(|c| c.id == cid::EXPOSURE_AUTO) {
            self.write_control(auto, cid::EXPOSURE_MANUAL)?;
            auto_exposure_disabled = true;
        }
        // Re-read: switching to manual activates the absolute control on most drivers.
        let controls = self.controls()?;
        let absolute = controls
            .iter()
            .find(|c| c.id == cid::EXPOSURE_ABSOLUTE)
            .ok_or_else(|| CameraError::ControlNotFound("exposure_time_absolute".to_owned()))?;
        let exposure_100us = self.write_control(absolute, exposure_100us)?;
        Ok(ExposureSettings {
            exposure_100us,
            auto_exposure_disabled,
        })
    }

    /// Switches auto gain off (when present) and sets the gain (`V4L2_CID_GAIN`, or
    /// `V4L2_CID_ANALOGUE_GAIN` on sensor drivers); returns the value read back.
    pub fn set_gain(&mut self, gain: i64) -> Result<i64, CameraError> {
        let controls = self.controls()?;
        if let Some(auto) = controls.iter().find(|c| c.id == cid::AUTOGAIN) {
            self.write_control(auto, 0)?;
        }
        let controls = self.controls()?;
        let control = controls
            .iter()
            .find(|c| c.id == cid::GAIN)
            .or_else(|| controls.iter().find(|c| c.id == cid::ANALOGUE_GAIN))
            .ok_or_else(|| CameraError::ControlNotFound("gain".to_owned()))?;
        self.write_control(control, gain)
    }

    /// Stops streaming and frees the buffers (a later grab restarts). Safe to call when not
    /// streaming.
    pub fn stop(&mut self) {
        if let Some(mut stream) = self.stream.take() {
            // STREAMOFF now, so the v4l crate's own stop in its drop is a no-op.
            match v4l::io::traits::Stream::stop(&mut stream) {
                Ok(()) => drop(stream),
                // Device gone: the v4l crate's drop ignores ENODEV too.
                Err(e) if e.raw_os_error() == Some(super::error::errno::ENODEV) => drop(stream),
                // The v4l crate's drop panics when STREAMOFF fails: leak the mappings and its
                // reference to the file handle instead (freed when the process exits).
                Err(_) => std::mem::forget(stream),
            }
        }
        self.holding_buffer = false;
    }

    /// Whether buffers are allocated and streaming.
    pub fn is_streaming(&self) -> bool {
        self.stream.is_some()
    }

    fn ioctl_error(&self, op: &'static str, e: io::Error) -> CameraError {
        CameraError::from_ioctl(&self.info.path, op, e)
    }

    fn ensure_stream(&mut self) -> Result<&mut Stream<'static>, CameraError> {
        if self.stream.is_none() {
            if self.negotiated.is_none() {
                return Err(CameraError::NotConfigured);
            }
            let stream =
                Stream::with_buffers(&self.device, BufferType::VideoCapture, self.buffer_count)
                    .map_err(|e| self.ioctl_error("VIDIOC_REQBUFS", e))?;
            self.stream = Some(stream);
            self.holding_buffer = false;
        }
        self.stream.as_mut().ok_or(CameraError::NotConfigured)
    }

    /// Drops every frame the driver has already filled (exposed before the last slide change),
    /// without waiting; returns what was dropped. Does nothing before streaming started.
    pub fn drain(&mut self) -> Result<DrainReport, CameraError> {
        if self.stream.is_none() || !self.holding_buffer {
            return Ok(DrainReport::default());
        }
        let limit = 4 * self.buffer_count as usize;
        let result = match self.stream.as_mut() {
            Some(stream) => drain_ready(&mut StreamQueue { stream }, limit),
            None => Ok(DrainReport::default()),
        };
        result.map_err(|e| {
            let err = self.ioctl_error("VIDIOC_DQBUF", e);
            // The stream's queue state is unknown after a failed dequeue: restart next time.
            self.stop();
            err
        })
    }

    /// Waits at most `timeout` for the next frame and converts it to grey. The first call
    /// starts streaming.
    pub fn grab(&mut self, timeout: Duration) -> Result<CapturedFrame, CameraError> {
        let (negotiation, source) = self
            .negotiated
            .as_ref()
            .map(|(n, s)| (n.got, *s))
            .ok_or(CameraError::NotConfigured)?;
        let holding = self.holding_buffer;
        let path = self.info.path.clone();
        let stream = self.ensure_stream()?;
        if holding {
            // Wait here rather than inside the v4l crate's `next`, which would requeue the
            // held buffer before waiting and lose track of it on a timeout.
            let ready = stream
                .handle()
                .poll(POLLIN, timeout_ms(timeout))
                .map_err(|e| CameraError::from_ioctl(&path, "poll", e));
            match ready {
                Ok(0) => return Err(CameraError::Timeout { after: timeout }),
                Ok(_) => {}
                Err(e) => return Err(e),
            }
        }
        // First grab: `next` queues every buffer, starts streaming and waits up to `timeout`.
        stream.set_timeout(timeout.min(MAX_TIMEOUT));
        // Outer error: the dequeue failed. Inner error: a buffer came but its content is unusable.
        let result: io::Result<Result<CapturedFrame, CameraError>> = CaptureStream::next(stream)
            .map(|(data, meta)| {
                if meta.flags.contains(BufferFlags::ERROR) {
                    return Err(CameraError::CorruptFrame {
                        sequence: meta.sequence,
                    });
                }
                let used = match meta.bytesused as usize {
                    0 => data.len(),
                    n => n.min(data.len()),
                };
                let (timestamp_clock, timestamp_source) = timestamp_kind(meta.flags);
                let pixels = convert::to_pixels(
                    source,
                    &data[..used],
                    negotiation.width,
                    negotiation.height,
                    negotiation.bytes_per_line as usize,
                )?;
                Ok(CapturedFrame {
                    pixels,
                    width: negotiation.width,
                    height: negotiation.height,
                    sequence: meta.sequence,
                    timestamp: duration_from_timestamp(meta.timestamp),
                    timestamp_clock,
                    timestamp_source,
                })
            });
        match result {
            Ok(frame) => {
                // A buffer is held now, also when its content was unusable.
                self.holding_buffer = true;
                frame
            }
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                // Only the first grab can time out inside `next`: restart streaming next time.
                self.stop();
                Err(CameraError::Timeout { after: timeout })
            }
            Err(e) => {
                let err = self.ioctl_error("VIDIOC_DQBUF", e);
                self.stop();
                Err(err)
            }
        }
    }
}

impl Drop for V4l2Camera {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Checks that `device_caps` describe a streaming video-capture node.
pub fn check_capabilities(info: &CameraInfo) -> Result<(), CameraError> {
    let caps = CapFlags::from_bits_truncate(info.device_caps);
    if !caps.contains(CapFlags::VIDEO_CAPTURE) {
        return Err(CameraError::NotCapture {
            path: info.path.clone(),
            driver: info.driver.clone(),
            card: info.card.clone(),
            caps: info.device_caps,
        });
    }
    if !caps.contains(CapFlags::STREAMING) {
        return Err(CameraError::NoStreaming {
            path: info.path.clone(),
            driver: info.driver.clone(),
            card: info.card.clone(),
        });
    }
    Ok(())
}

/// The v4l mmap stream as a [`ReadyQueue`] for [`drain_ready`].
struct StreamQueue<'s> {
    stream: &'s mut Stream<'static>,
}

impl ReadyQueue for StreamQueue<'_> {
    fn wait_ready(&mut self, timeout: Duration) -> io::Result<bool> {
        Ok(self.stream.handle().poll(POLLIN, timeout_ms(timeout))? > 0)
    }

    fn take_next(&mut self) -> io::Result<BufferMeta> {
        let (_, meta) = CaptureStream::next(self.stream)?;
        Ok(BufferMeta {
            sequence: meta.sequence,
            timestamp: duration_from_timestamp(meta.timestamp),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(caps: u32) -> CameraInfo {
        CameraInfo {
            path: PathBuf::from("/dev/video0"),
            driver: "vivid".into(),
            card: "vivid".into(),
            bus: "platform:vivid-000".into(),
            device_caps: caps,
        }
    }

    #[test]
    fn capability_checks() {
        let capture = CapFlags::VIDEO_CAPTURE.bits();
        let streaming = CapFlags::STREAMING.bits();
        assert!(check_capabilities(&info(capture | streaming)).is_ok());
        assert!(matches!(
            check_capabilities(&info(CapFlags::VIDEO_OUTPUT.bits() | streaming)),
            Err(CameraError::NotCapture { .. })
        ));
        assert!(matches!(
            check_capabilities(&info(CapFlags::VIDEO_CAPTURE_MPLANE.bits() | streaming)),
            Err(CameraError::NotCapture { .. })
        ));
        assert!(matches!(
            check_capabilities(&info(capture | CapFlags::READ_WRITE.bits())),
            Err(CameraError::NoStreaming { .. })
        ));
    }

    fn control(id: u32, name: &str) -> ControlInfo {
        ControlInfo {
            id,
            name: name.into(),
            key: control_key(name),
            kind: ControlKind::Integer,
            minimum: 1,
            maximum: 5000,
            step: 1,
            default: 100,
            read_only: false,
        }
    }

    #[test]
    fn control_keys_match_v4l2_ctl() {
        assert_eq!(
            control_key("Exposure Time, Absolute"),
            "exposure_time_absolute"
        );
        assert_eq!(control_key("Auto Exposure"), "auto_exposure");
        assert_eq!(control_key("  Gain (dB) "), "gain_db");
    }

    #[test]
    fn controls_are_found_by_key_name_or_id() {
        let list = [
            control(cid::GAIN, "Gain"),
            control(cid::EXPOSURE_ABSOLUTE, "Exposure Time, Absolute"),
        ];
        let id = |s| find_control(&list, s).map(|c| c.id);
        assert_eq!(id("exposure_time_absolute"), Some(cid::EXPOSURE_ABSOLUTE));
        assert_eq!(id("Exposure Time, Absolute"), Some(cid::EXPOSURE_ABSOLUTE));
        assert_eq!(id("0x00980913"), Some(cid::GAIN));
        assert_eq!(id("9963795"), Some(cid::GAIN));
        assert_eq!(id("brightness"), None);
    }

    #[test]
    fn control_ranges_are_checked() {
        let c = control(cid::GAIN, "Gain");
        assert!(check_control_value(&c, 1).is_ok());
        assert!(check_control_value(&c, 5000).is_ok());
        assert!(matches!(
            check_control_value(&c, 5001),
            Err(CameraError::ControlOutOfRange { maximum: 5000, .. })
        ));
        let mut ro = c.clone();
        ro.read_only = true;
        assert!(check_control_value(&ro, 10).is_err());
    }

    #[test]
    fn timestamp_flags() {
        let f = BufferFlags::from_bits_truncate(0x2000);
        assert_eq!(
            timestamp_kind(f),
            (TimestampClock::Monotonic, TimestampSource::EndOfFrame)
        );
        let f = BufferFlags::from_bits_truncate(0x2000 | 0x1_0000);
        assert_eq!(timestamp_kind(f).1, TimestampSource::StartOfExposure);
        assert_eq!(
            timestamp_kind(BufferFlags::from_bits_truncate(0)).0,
            TimestampClock::Unknown
        );
        assert_eq!(
            duration_from_timestamp(v4l::Timestamp::new(3, 250_000)),
            Duration::from_millis(3250)
        );
        assert_eq!(timeout_ms(Duration::from_secs(1 << 40)), 3_600_000);
    }
}
