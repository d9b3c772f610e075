//! Tests against real kernel drivers: vivid (V4L2 capture + output with loopback; its scaled
//! smaller modes for [`HalCamera`]'s binning) and a KMS card with a `Virtual-1` connector (qemu's bochs-display). `.ci/vm-devices` runs them in a
//! VM with `RIGD_VM=1`, where a missing device is a failure; elsewhere they are skipped when
//! the devices are absent.
//!
//! Device paths: `RIGD_VM_CAMERA` (default `/dev/video0`), `RIGD_VM_OUTPUT` (`/dev/video1`),
//! `RIGD_VM_SCALING_CAMERA` (`/dev/video2`: a second vivid capture node with the scaler alone,
//! no crop or compose), `RIGD_VM_DRI` (`/dev/dri`).

// Test helpers outside #[test] functions: a panic is the failure report.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rig_devices::camera::{
    Adjustment, CameraError, CaptureRequest, SourceFormat, TimestampClock, TimestampSource,
    V4l2Camera,
};
use rig_devices::hal::{HalCamera, kernel_monotonic_now};
use rig_devices::projector::{KmsProjector, ModeRequest, ProjectorError};
use rig_hal::{Camera, DeviceError, FrameFormat, PixelFormat, Pixels};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use v4l::video::Output;

fn in_vm() -> bool {
    std::env::var_os("RIGD_VM").is_some_and(|v| v == "1")
}

/// The device path from `var` (or `default`) if it exists; panics inside the VM when it does
/// not, returns `None` (skip) elsewhere.
fn device(var: &str, default: &str) -> Option<PathBuf> {
    let path = std::env::var_os(var).map_or_else(|| PathBuf::from(default), PathBuf::from);
    if path.exists() {
        Some(path)
    } else if in_vm() {
        panic!("RIGD_VM=1 but {} does not exist", path.display());
    } else {
        eprintln!(
            "skipped: {} does not exist (set RIGD_VM=1 to make this an error)",
            path.display()
        );
        None
    }
}

const W: u32 = 1280;
const H: u32 = 720;

/// A GREY test slide whose every pixel depends on `code`, so frames identify their slide.
fn slide(code: u8) -> Vec<u8> {
    let mut v = Vec::with_capacity((W * H) as usize);
    for y in 0..H {
        for x in 0..W {
            let base = (x / 4) as u8 ^ ((y / 4) as u8).wrapping_mul(3);
            v.push(base.wrapping_add(code.wrapping_mul(97)));
        }
    }
    v
}

/// How many mmap buffers the feeder asks for on vivid's output node (vivid grants the count
/// asked for, at least 2; its output thread consumes a buffer only while 2 or more are queued).
const OUTPUT_BUFFERS: usize = 4;

/// Streams the current slide to vivid's output node through the `v4l` crate's mmap output
/// stream until dropped.
///
/// The crate's `OutputStream::queue` polls for POLLOUT before each `VIDIOC_QBUF`, and on a
/// streaming output queue vb2 signals POLLOUT only once a buffer is done — which vivid does
/// only once two buffers are queued. So buffers 1.. are queued *before* STREAMON (vb2's poll
/// then answers EPOLLERR at once, and the crate goes on to QBUF); the first `next()` starts
/// streaming and hands out buffer 0; every later `next()` queues the buffer just filled
/// (waiting for vivid to finish one) and hands out the done one, which is refilled with the
/// current slide. The buffers queued before STREAMON hold vivid's zeroed memory: the first
/// few looped frames are black, which [`grab_until`] skips by content.
struct OutputFeeder {
    current: Arc<Mutex<Vec<u8>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl OutputFeeder {
    fn start(path: &std::path::Path, first: Vec<u8>) -> Self {
        let dev = v4l::Device::with_path(path).unwrap();
        let fmt =
            Output::set_format(&dev, &v4l::Format::new(W, H, v4l::FourCC::new(b"GREY"))).unwrap();
        assert_eq!(
            (fmt.width, fmt.height, &fmt.fourcc.repr, fmt.stride),
            (W, H, b"GREY", W),
            "output format"
        );
        assert_eq!(first.len(), (W * H) as usize, "slide size");
        let current = Arc::new(Mutex::new(first));
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (current.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let r = Self::stream(&dev, &c, &s);
            // Said at once: the test's own failure (no matching frame) comes first, and the
            // thread's result is only read when the feeder is dropped.
            if let Err(e) = &r {
                eprintln!("vivid output feeder: streaming to the output node failed: {e}");
            }
            r
        });
        Self {
            current,
            stop,
            thread: Some(thread),
        }
    }

    fn stream(
        dev: &v4l::Device,
        current: &Mutex<Vec<u8>>,
        stop: &AtomicBool,
    ) -> std::io::Result<()> {
        use v4l::io::traits::OutputStream as _;
        let mut stream = v4l::io::mmap::Stream::with_buffers(
            dev,
            v4l::buffer::Type::VideoOutput,
            OUTPUT_BUFFERS as u32,
        )?;
        // A done buffer is due every frame interval (1/60 s); 2 s without one means vivid's
        // output stopped consuming buffers.
        stream.set_timeout(Duration::from_secs(2));
        for index in 1..OUTPUT_BUFFERS {
            stream.queue(index).map_err(|e| {
                std::io::Error::new(
                    e.kind(),
                    format!("queueing buffer {index} before STREAMON: {e}"),
                )
            })?;
        }
        let mut handed_out = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let (buf, meta) = stream.next().map_err(|e| {
                let why = if e.kind() == std::io::ErrorKind::TimedOut {
                    " (vivid completed no output buffer within 2 s)"
                } else {
                    ""
                };
                std::io::Error::new(
                    e.kind(),
                    format!("after {handed_out} buffers handed out: {e}{why}"),
                )
            })?;
            let frame = current.lock().unwrap();
            buf[..frame.len()].copy_from_slice(&frame);
            meta.bytesused = frame.len() as u32;
            meta.field = v4l::format::FieldOrder::Progressive as u32;
            handed_out += 1;
        }
        Ok(())
    }

    fn show(&self, frame: Vec<u8>) {
        assert_eq!(frame.len(), (W * H) as usize, "slide size");
        *self.current.lock().unwrap() = frame;
    }
}

impl Drop for OutputFeeder {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let r = t.join();
            if !std::thread::panicking() {
                r.unwrap().unwrap();
            }
        }
    }
}

fn loop_controls(camera: &mut V4l2Camera) {
    // vivid: "Loop Video" on, "OSD Text Mode" 2 (no text over the frames).
    assert_eq!(camera.set_control("loop_video", 1).unwrap(), 1);
    assert_eq!(camera.set_control("0x00f0f001", 2).unwrap(), 2);
    // "Timestamp Source" (0x00f0f018) 1, Start of Exposure: vivid's default, End of Frame,
    // stamps a frame with the time it fills it *plus* 0.9 of a frame period, i.e. up to 15 ms
    // in the future at 60 Hz (seen: 13.5 ms ahead of CLOCK_MONOTONIC right after DQBUF),
    // which no real camera does; Start of Exposure stamps the fill time itself.
    assert_eq!(camera.set_control("timestamp_source", 1).unwrap(), 1);
}

/// Grabs until a frame equals `want` exactly; returns it and how many other frames came first.
fn grab_until(
    camera: &mut V4l2Camera,
    want: &[u8],
    within: Duration,
) -> (rig_devices::camera::CapturedFrame, usize) {
    let start = Instant::now();
    let mut others = 0;
    loop {
        let frame = camera.grab(Duration::from_secs(2)).unwrap();
        let last_diff = match &frame.pixels {
            Pixels::Gray8(px) if px.as_slice() == want => return (frame, others),
            Pixels::Gray8(px) => {
                others += 1;
                let same = px.iter().zip(want).filter(|(a, b)| a == b).count();
                format!(
                    "{same} of {} bytes match; got {:?}.., want {:?}..",
                    want.len(),
                    &px[..12.min(px.len())],
                    &want[..12]
                )
            }
            Pixels::Gray16(_) => panic!("GREY frame came back 16-bit"),
        };
        assert!(
            start.elapsed() < within,
            "no matching frame within {within:?} ({others} others; last: {last_diff})"
        );
    }
}

#[test]
fn vivid_loopback_negotiation_drain_and_controls() {
    let (Some(cap), Some(out)) = (
        device("RIGD_VM_CAMERA", "/dev/video0"),
        device("RIGD_VM_OUTPUT", "/dev/video1"),
    ) else {
        return;
    };
    // The output node is not a camera.
    let err = V4l2Camera::open(&out).unwrap_err();
    assert!(matches!(err, CameraError::NotCapture { .. }), "{err:?}");

    let mut camera = V4l2Camera::open(&cap).unwrap();
    assert_eq!(camera.info().driver, "vivid");
    let offered = camera.offered_formats().unwrap();
    for f in [SourceFormat::Grey, SourceFormat::Y16, SourceFormat::Yuyv] {
        assert!(
            offered.contains(&f.fourcc()),
            "vivid offers {f:?}: {offered:?}"
        );
    }
    // Far larger than any driver allows: the driver clamps the size, and the negotiation says so.
    // (vivid scales, so moderately odd sizes such as 5000x5000 are accepted as they are.)
    let adjusted = camera
        .configure(CaptureRequest {
            format: SourceFormat::Grey,
            width: 100_000,
            height: 100_000,
            interval: None,
        })
        .unwrap();
    eprintln!("asked for 100000x100000: {adjusted}");
    assert!(
        adjusted.adjustments.iter().any(|a| matches!(a,
            Adjustment::Size { requested: (100_000, 100_000), got } if *got == (adjusted.got.width, adjusted.got.height) && got.0 < 100_000 && got.1 < 100_000)),
        "{adjusted}"
    );
    // A format vivid does not offer is refused before S_FMT.
    assert!(matches!(
        camera.configure(CaptureRequest {
            format: SourceFormat::Mjpeg,
            width: W,
            height: H,
            interval: None
        }),
        Err(CameraError::FormatNotOffered { .. })
    ));
    let exact = camera
        .configure(CaptureRequest {
            format: SourceFormat::Grey,
            width: W,
            height: H,
            interval: None,
        })
        .unwrap();
    assert!(exact.is_exact(), "{exact}");
    assert_eq!(camera.set_gain(42).unwrap(), 42);
    loop_controls(&mut camera);

    let a = slide(1);
    let b = slide(2);
    let feeder = OutputFeeder::start(&out, a.clone());
    let (fa, before) = grab_until(&mut camera, &a, Duration::from_secs(10));
    eprintln!(
        "first looped slide after {before} other frames (sequence {})",
        fa.sequence
    );
    assert_eq!((fa.width, fa.height), (W, H));
    assert_eq!(fa.timestamp_clock, TimestampClock::Monotonic);
    assert_eq!(fa.timestamp_source, TimestampSource::StartOfExposure);
    let now = kernel_monotonic_now().0;
    assert!(
        fa.timestamp <= now && now - fa.timestamp < Duration::from_secs(2),
        "{:?} vs {now:?}",
        fa.timestamp
    );

    // A second handle cannot take the streaming device.
    let mut second = V4l2Camera::open(&cap).unwrap();
    let err = second
        .configure(CaptureRequest {
            format: SourceFormat::Grey,
            width: W,
            height: H,
            interval: None,
        })
        .unwrap_err();
    assert!(matches!(err, CameraError::Busy { .. }), "{err:?}");
    drop(second);

    // Let frames pile up, change the slide, drain: then the new slide shows up.
    std::thread::sleep(Duration::from_millis(200));
    feeder.show(b.clone());
    let drained = camera.drain().unwrap();
    eprintln!(
        "drained {} stale buffers (last {:?})",
        drained.dropped, drained.last
    );
    assert!(
        drained.dropped >= 1,
        "frames were queued during the 200 ms pause"
    );
    let (fb, stale) = grab_until(&mut camera, &b, Duration::from_secs(10));
    eprintln!("{stale} frames after the drain still showed the old slide");
    assert!(fb.sequence > fa.sequence);
    assert!(fb.timestamp > fa.timestamp);
    drop(feeder);
    assert!(matches!(
        camera.grab(Duration::from_millis(0)),
        Ok(_) | Err(CameraError::Timeout { .. })
    ));
}

#[test]
fn vivid_y16_and_yuyv_frames() {
    let Some(cap) = device("RIGD_VM_CAMERA", "/dev/video0") else {
        return;
    };
    let mut camera = V4l2Camera::open(&cap).unwrap();
    for (format, sixteen) in [(SourceFormat::Y16, true), (SourceFormat::Yuyv, false)] {
        let n = camera
            .configure(CaptureRequest {
                format,
                width: W,
                height: H,
                interval: None,
            })
            .unwrap();
        assert!(n.is_exact(), "{n}");
        let frame = camera.grab(Duration::from_secs(5)).unwrap();
        assert_eq!(matches!(frame.pixels, Pixels::Gray16(_)), sixteen);
        assert_eq!(frame.pixels.len(), (W * H) as usize);
        let distinct = match &frame.pixels {
            Pixels::Gray8(v) => v.iter().collect::<std::collections::HashSet<_>>().len(),
            Pixels::Gray16(v) => v.iter().collect::<std::collections::HashSet<_>>().len(),
        };
        // vivid's test pattern, not a constant buffer.
        assert!(distinct > 4, "{format:?}: {distinct} distinct values");
    }
}

/// How many columns of two profiles agree within 4 grey levels.
fn same_columns(a: &[f64], b: &[f64]) -> usize {
    a.iter()
        .zip(b)
        .filter(|(a, b)| (*a - *b).abs() <= 4.0)
        .count()
}

/// Mean grey level of each column over the middle half of the rows (vivid's colour bars are
/// vertical, so this profile shows where they are).
fn column_profile(frame: &rig_hal::Frame) -> Vec<f64> {
    let Pixels::Gray8(px) = &frame.pixels else {
        panic!("GREY frame came back 16-bit");
    };
    let (w, h) = (frame.width as usize, frame.height as usize);
    assert_eq!(px.len(), w * h);
    let rows = h / 4..3 * h / 4;
    let n = rows.len() as f64;
    (0..w)
        .map(|x| rows.clone().map(|y| f64::from(px[y * w + x])).sum::<f64>() / n)
        .collect()
}

/// Binning on a scaling camera: vivid's capture node with the scaler alone (no crop or
/// compose), where the frame size alone sets a scaled view of the whole source, as on a
/// camera whose smaller modes bin or scale. (On a node that also composes, such as
/// `/dev/video0`, `VIDIOC_S_FMT` back to the full size keeps the smaller compose rectangle:
/// only 160 of 1280 columns matched the first frame — `HalCamera` cannot restore the view on
/// such drivers, see its docs.)
#[test]
fn vivid_binning_switches_the_frame_size_and_back_with_the_same_field_of_view() {
    let Some(cap) = device("RIGD_VM_SCALING_CAMERA", "/dev/video2") else {
        return;
    };
    let mut camera = HalCamera::new(V4l2Camera::open(&cap).unwrap(), None);
    assert_eq!(camera.camera_mut().info().driver, "vivid");
    // Before any configure there is no mode to bin.
    assert!(camera.set_binning(2).is_err());
    let full = FrameFormat {
        width: W,
        height: H,
        pixel_format: PixelFormat::Gray8,
    };
    assert_eq!(camera.configure(full).unwrap(), full);
    // "OSD Text Mode" 2: no text over the test pattern.
    assert_eq!(camera.camera_mut().set_control("0x00f0f001", 2).unwrap(), 2);
    let timeout = Duration::from_secs(5);
    let grab = |camera: &mut HalCamera| {
        let frame = camera.grab(timeout).unwrap();
        assert_eq!(frame.pixels.len(), (frame.width * frame.height) as usize);
        frame
    };
    let first = grab(&mut camera);
    assert_eq!((first.width, first.height), (W, H));
    let pf = column_profile(&first);
    // Full-resolution frames after a switch back show what the first one showed (the test
    // pattern does not move): at least 95 % of the columns within 4 grey levels.
    let check_full = |camera: &mut HalCamera, after: &str| {
        assert_eq!(camera.binning(), Some(1), "{after}");
        let frame = grab(camera);
        assert_eq!((frame.width, frame.height), (W, H), "{after}");
        let same = same_columns(&column_profile(&frame), &pf);
        eprintln!("{after}: {same} of {W} columns as in the first frame");
        assert!(same * 100 >= pf.len() * 95, "{after}: {same} of {W}");
    };

    camera.set_binning(2).unwrap();
    assert_eq!(camera.binning(), Some(2));
    let binned = grab(&mut camera);
    assert_eq!((binned.width, binned.height), (W / 2, H / 2));
    let negotiation = camera.camera_mut().negotiation().unwrap().clone();
    assert_eq!(
        negotiation.got.fourcc,
        rig_devices::camera::SourceFormat::Grey.fourcc(),
        "{negotiation}"
    );
    // The same field of view, scaled: binned column x shows what full columns 2x and 2x + 1
    // show. Columns next to a colour-bar edge may blend; at least 90 % agree within 4 grey
    // levels. A crop would show the left half of the full frame at full scale instead.
    let pb = column_profile(&binned);
    let halved: Vec<f64> = (0..pb.len())
        .map(|x| (pf[2 * x] + pf[2 * x + 1]) / 2.0)
        .collect();
    let agree = same_columns(&pb, &halved);
    let cropped = same_columns(&pb, &pf[..pb.len()]);
    eprintln!(
        "binned 2: {agree} of {} columns agree with the full frame's, {cropped} with its left half",
        pb.len()
    );
    assert!(agree * 10 >= pb.len() * 9, "{agree} of {}", pb.len());
    assert!(cropped < agree, "{cropped} vs {agree}");
    camera.set_binning(1).unwrap();
    check_full(&mut camera, "back from binning 2");

    // A binning that does not divide 1280x720 is refused (full resolution kept).
    camera.set_binning(2).unwrap();
    let err = camera.set_binning(3).unwrap_err();
    assert!(
        matches!(&err, DeviceError::Unsupported { what, .. } if what.contains("binning by 3")),
        "{err:?}"
    );
    check_full(&mut camera, "after refusing binning 3");

    // 1280x720 / 80 = 16x9, below vivid's smallest height: the driver adjusts the size, the
    // switch is refused naming what the driver set, and full resolution is restored.
    let err = camera.set_binning(80).unwrap_err();
    eprintln!("binning by 80: {err}");
    assert!(
        matches!(&err, DeviceError::Unsupported { what, .. } if what.contains("asked for GREY 16x9") && what.contains("driver offered")),
        "{err:?}"
    );
    check_full(&mut camera, "after refusing binning 80");

    // And binning works again afterwards.
    camera.set_binning(2).unwrap();
    let binned = grab(&mut camera);
    assert_eq!((binned.width, binned.height), (W / 2, H / 2));
    assert!(same_columns(&column_profile(&binned), &halved) * 10 >= pb.len() * 9);
}

#[test]
fn kms_modeset_and_page_flips() {
    let Some(dri) = device("RIGD_VM_DRI", "/dev/dri") else {
        return;
    };
    let mut projector = KmsProjector::find(&dri, "Virtual-1", ModeRequest::Preferred).unwrap();
    assert_eq!(projector.connector_name(), "Virtual-1");
    assert_eq!(projector.size(), (1280, 1024), "{:?}", projector.mode());
    assert!(projector.timestamps_monotonic());

    // Someone else is master now.
    let (card, _) = projector.card();
    let card = card.to_path_buf();
    let err = KmsProjector::open(&card, "Virtual-1", ModeRequest::Preferred).unwrap_err();
    assert!(matches!(err, ProjectorError::NotMaster { .. }), "{err:?}");

    let (w, h) = projector.size();
    let mut last = Duration::ZERO;
    for k in 0..6u32 {
        let grey: Vec<u8> = (0..w * h).map(|i| ((i % w + k * 40) % 256) as u8).collect();
        let flip = projector
            .show_grey8(&grey, w, h, Duration::from_secs(2))
            .unwrap();
        let now = kernel_monotonic_now().0;
        assert!(
            flip.completed_at >= last,
            "flip {k}: {:?} before {last:?}",
            flip.completed_at
        );
        assert!(flip.completed_at <= now && now - flip.completed_at < Duration::from_secs(2));
        last = flip.completed_at;
    }
    let slide = rig_fringe::GrayF32::from_pixel(w, h, image::Luma([0.5]));
    projector.show(&slide, Duration::from_secs(2)).unwrap();
    let wrong = rig_fringe::GrayF32::from_pixel(w / 2, h, image::Luma([0.5]));
    assert!(matches!(
        projector.show(&wrong, Duration::from_secs(2)),
        Err(ProjectorError::Slide(_))
    ));
    projector.blank(Duration::from_secs(2)).unwrap();
    drop(projector);

    let err = KmsProjector::open(&card, "HDMI-A-7", ModeRequest::Preferred).unwrap_err();
    assert!(
        err.to_string()
            .contains("no connector \"HDMI-A-7\" (available: Virtual-1"),
        "{err}"
    );
    let err = KmsProjector::open(
        &card,
        "Virtual-1",
        ModeRequest::Size {
            width: 1281,
            height: 1024,
            refresh_hz: None,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("has no mode 1281x1024"), "{err}");
    // Reopening after drop works (master released, buffers freed).
    let p = KmsProjector::open(&card, "Virtual-1", ModeRequest::Preferred).unwrap();
    assert_eq!(p.size(), (1280, 1024));
}
