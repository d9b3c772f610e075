//! [`KmsProjector`]: one connector of a DRM/KMS card, driven with two XRGB8888 dumb buffers and
//! event-completed page flips.

use super::error::ProjectorError;
use super::select::{
    ConnectorState, ConnectorSummary, ModeRequest, ModeSummary, connector_name, select_connector,
    select_crtc, select_mode,
};
use super::slide::{SlideError, grey8_from_f32, write_xrgb8888};
use drm::buffer::{Buffer as _, DrmFourcc};
use drm::control::{
    Device as ControlDevice, Event, Mode, ModeTypeFlags, PageFlipFlags, connector, crtc,
    dumbbuffer::DumbBuffer, framebuffer,
};
use drm::{Device as DrmDevice, DriverCapability};
use rig_fringe::GrayF32;
use rustix::event::{PollFd, PollFlags, Timespec, poll};
use std::fs::File;
use std::os::fd::{AsFd, BorrowedFd};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// An open DRM card node.
#[derive(Debug)]
struct Card(File);

impl AsFd for Card {
    fn as_fd(&self) -> BorrowedFd<'_> {
        self.0.as_fd()
    }
}

impl DrmDevice for Card {}
impl ControlDevice for Card {}

/// What a completed page flip reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlipReport {
    /// When the flip completed (the vblank it latched on), from the kernel's event;
    /// `CLOCK_MONOTONIC` when [`KmsProjector::timestamps_monotonic`] holds.
    pub completed_at: Duration,
    /// The CRTC's vblank counter at completion.
    pub vblank_sequence: u32,
}

/// One scan-out buffer: the dumb buffer and its framebuffer object.
#[derive(Debug)]
struct ScanoutBuffer {
    dumb: DumbBuffer,
    framebuffer: framebuffer::Handle,
}

/// A connector on a KMS card, mode set and showing one of two buffers.
#[derive(Debug)]
pub struct KmsProjector {
    card: Card,
    path: PathBuf,
    driver: String,
    connector: connector::Handle,
    connector_name: String,
    crtc: crtc::Handle,
    mode: ModeSummary,
    buffers: Vec<ScanoutBuffer>,
    /// Index in `buffers` of the one being scanned out.
    front: usize,
    /// A flip was queued and its event not yet seen (a timed-out `show`).
    flip_pending: bool,
    timestamps_monotonic: bool,
}

fn summarize_mode(mode: &Mode) -> ModeSummary {
    let (w, h) = mode.size();
    ModeSummary {
        width: u32::from(w),
        height: u32::from(h),
        refresh_hz: mode.vrefresh(),
        preferred: mode.mode_type().contains(ModeTypeFlags::PREFERRED),
    }
}

/// Opens a card and checks it is a KMS device; returns it with its driver name.
fn open_card(path: &Path) -> Result<(Card, String), ProjectorError> {
    let file = File::options()
        .read(true)
        .write(true)
        .open(path)
        .map_err(|e| ProjectorError::from_open(path, e))?;
    let card = Card(file);
    let driver = match card.get_driver() {
        Ok(d) => d.name().to_string_lossy().into_owned(),
        Err(e) if ProjectorError::is_not_drm(&e) => {
            return Err(ProjectorError::NotDrm {
                path: path.to_path_buf(),
            });
        }
        Err(e) => return Err(ProjectorError::from_ioctl("DRM_IOCTL_VERSION", e)),
    };
    Ok((card, driver))
}

/// The card's connectors, probed, with their kernel handles.
fn list_connectors(
    card: &Card,
    path: &Path,
    driver: &str,
) -> Result<Vec<(connector::Handle, connector::Info, ConnectorSummary)>, ProjectorError> {
    let resources = card
        .resource_handles()
        .map_err(|e| match e.raw_os_error() {
            // EOPNOTSUPP / EINVAL: a render node or a driver without modesetting.
            Some(95 | 22) => ProjectorError::NoModesetting {
                path: path.to_path_buf(),
                driver: driver.to_owned(),
            },
            _ => ProjectorError::from_ioctl("DRM_IOCTL_MODE_GETRESOURCES", e),
        })?;
    let mut out = Vec::new();
    for &handle in resources.connectors() {
        let info = card
            .get_connector(handle, true)
            .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_GETCONNECTOR", e))?;
        let summary = ConnectorSummary {
            name: connector_name(info.interface().as_str(), info.interface_id()),
            state: match info.state() {
                connector::State::Connected => ConnectorState::Connected,
                connector::State::Disconnected => ConnectorState::Disconnected,
                connector::State::Unknown => ConnectorState::Unknown,
            },
            modes: info.modes().iter().map(summarize_mode).collect(),
        };
        out.push((handle, info, summary));
    }
    Ok(out)
}

/// Waits up to `timeout` for the card fd to be readable.
fn wait_readable(card: &Card, timeout: Duration) -> Result<bool, ProjectorError> {
    let spec = Timespec {
        tv_sec: i64::try_from(timeout.as_secs()).unwrap_or(i64::MAX),
        tv_nsec: i64::from(timeout.subsec_nanos()),
    };
    let mut fds = [PollFd::new(card, PollFlags::IN)];
    loop {
        match poll(&mut fds, Some(&spec)) {
            Ok(n) => return Ok(n > 0),
            Err(rustix::io::Errno::INTR) => continue,
            Err(e) => return Err(ProjectorError::from_ioctl("poll", e.into())),
        }
    }
}

impl KmsProjector {
    /// Opens the card at `path`, becomes DRM master, finds `connector` (e.g. `HDMI-A-1`), sets
    /// the requested mode on a CRTC that can drive it and shows black.
    pub fn open(
        path: impl AsRef<Path>,
        connector: &str,
        mode: ModeRequest,
    ) -> Result<Self, ProjectorError> {
        let path = path.as_ref();
        let (card, driver) = open_card(path)?;
        Self::set_up(card, path, driver, connector, mode)
    }

    /// Tries every `card*` node in `dir` (normally `/dev/dri`) in name order and opens the first
    /// that has `connector`.
    pub fn find(
        dir: impl AsRef<Path>,
        connector: &str,
        mode: ModeRequest,
    ) -> Result<Self, ProjectorError> {
        let dir = dir.as_ref();
        let entries = std::fs::read_dir(dir).map_err(|e| ProjectorError::from_open(dir, e))?;
        let mut cards: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("card"))
            })
            .collect();
        cards.sort();
        let mut seen = Vec::new();
        for path in cards {
            let opened = open_card(&path).and_then(|(card, driver)| {
                list_connectors(&card, &path, &driver).map(|c| (card, driver, c))
            });
            match opened {
                Ok((card, driver, list)) => {
                    if list
                        .iter()
                        .any(|(_, _, s)| s.name.eq_ignore_ascii_case(connector))
                    {
                        return Self::set_up(card, &path, driver, connector, mode);
                    }
                    let names: Vec<_> = list.into_iter().map(|(_, _, s)| s.name).collect();
                    seen.push(format!("{}: {}", path.display(), names.join(" ")));
                }
                Err(e) => seen.push(format!("{}: {e}", path.display())),
            }
        }
        Err(ProjectorError::NoCardWithConnector {
            dir: dir.to_path_buf(),
            name: connector.to_owned(),
            seen,
        })
    }

    fn set_up(
        card: Card,
        path: &Path,
        driver: String,
        connector_wanted: &str,
        request: ModeRequest,
    ) -> Result<Self, ProjectorError> {
        // The first opener of a card node is master already; this fails when someone else is.
        card.acquire_master_lock()
            .map_err(|source| ProjectorError::NotMaster {
                path: path.to_path_buf(),
                source,
            })?;
        let timestamps_monotonic = card
            .get_driver_capability(DriverCapability::MonotonicTimestamp)
            .is_ok_and(|v| v == 1);
        let connectors = list_connectors(&card, path, &driver)?;
        let summaries: Vec<ConnectorSummary> =
            connectors.iter().map(|(_, _, s)| s.clone()).collect();
        let index = select_connector(&summaries, connector_wanted)?;
        let (connector, info, summary) = &connectors[index];
        let mode_index = select_mode(summary, request)?;
        let mode = info.modes()[mode_index];

        let resources = card
            .resource_handles()
            .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_GETRESOURCES", e))?;
        let crtcs = resources.crtcs();
        let index_of = |h: crtc::Handle| crtcs.iter().position(|&c| c == h);
        let current = info
            .current_encoder()
            .and_then(|e| card.get_encoder(e).ok())
            .and_then(|e| e.crtc())
            .and_then(index_of);
        let mut encoder_crtcs = Vec::new();
        for &e in info.encoders() {
            let enc = card
                .get_encoder(e)
                .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_GETENCODER", e))?;
            encoder_crtcs.push(
                resources
                    .filter_crtcs(enc.possible_crtcs())
                    .into_iter()
                    .filter_map(index_of)
                    .collect::<Vec<_>>(),
            );
        }
        let crtc = select_crtc(current, &encoder_crtcs)
            .and_then(|i| crtcs.get(i).copied())
            .ok_or_else(|| ProjectorError::NoCrtc {
                connector: summary.name.clone(),
            })?;

        let mut projector = KmsProjector {
            card,
            path: path.to_path_buf(),
            driver,
            connector: *connector,
            connector_name: summary.name.clone(),
            crtc,
            mode: summarize_mode(&mode),
            buffers: Vec::with_capacity(2),
            front: 0,
            flip_pending: false,
            timestamps_monotonic,
        };
        let size = (projector.mode.width, projector.mode.height);
        for _ in 0..2 {
            let mut dumb = projector
                .card
                .create_dumb_buffer(size, DrmFourcc::Xrgb8888, 32)
                .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_CREATE_DUMB", e))?;
            projector.fill_black(&mut dumb)?;
            let framebuffer = match projector.card.add_framebuffer(&dumb, 24, 32) {
                Ok(fb) => fb,
                Err(e) => {
                    let _ = projector.card.destroy_dumb_buffer(dumb);
                    return Err(ProjectorError::from_ioctl("DRM_IOCTL_MODE_ADDFB", e));
                }
            };
            projector.buffers.push(ScanoutBuffer { dumb, framebuffer });
        }
        projector
            .card
            .set_crtc(
                crtc,
                Some(projector.buffers[0].framebuffer),
                (0, 0),
                &[projector.connector],
                Some(mode),
            )
            .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_SETCRTC", e))?;
        Ok(projector)
    }

    fn fill_black(&self, dumb: &mut DumbBuffer) -> Result<(), ProjectorError> {
        let mut map = self
            .card
            .map_dumb_buffer(dumb)
            .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_MAP_DUMB", e))?;
        map.as_mut().fill(0);
        Ok(())
    }

    /// The mode being shown.
    pub fn mode(&self) -> &ModeSummary {
        &self.mode
    }

    /// `(width, height)` of the mode.
    pub fn size(&self) -> (u32, u32) {
        (self.mode.width, self.mode.height)
    }

    /// The connector's name, as the kernel spells it.
    pub fn connector_name(&self) -> &str {
        &self.connector_name
    }

    /// The card's path and driver name.
    pub fn card(&self) -> (&Path, &str) {
        (&self.path, &self.driver)
    }

    /// Whether the driver stamps flip events with `CLOCK_MONOTONIC` (`DRM_CAP_TIMESTAMP_MONOTONIC`).
    pub fn timestamps_monotonic(&self) -> bool {
        self.timestamps_monotonic
    }

    /// Writes `grey` (`width × height` 8-bit samples, the mode's size) into the back buffer,
    /// page-flips to it and waits at most `timeout` for the flip to complete.
    pub fn show_grey8(
        &mut self,
        grey: &[u8],
        width: u32,
        height: u32,
        timeout: Duration,
    ) -> Result<FlipReport, ProjectorError> {
        if (width, height) != self.size() {
            return Err(SlideError::Size {
                got_width: width,
                got_height: height,
                width: self.mode.width,
                height: self.mode.height,
            }
            .into());
        }
        let deadline = Instant::now() + timeout;
        self.finish_pending_flip(timeout)?;
        let back = 1 - self.front;
        let card = &self.card;
        let buffer = &mut self.buffers[back];
        let pitch = buffer.dumb.pitch() as usize;
        {
            let mut map = card
                .map_dumb_buffer(&mut buffer.dumb)
                .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_MAP_DUMB", e))?;
            write_xrgb8888(map.as_mut(), pitch, grey, width, height)?;
        }
        let framebuffer = buffer.framebuffer;
        self.flip_to(
            back,
            framebuffer,
            deadline.saturating_duration_since(Instant::now()),
            timeout,
        )
    }

    /// Shows a `[0, 1]` slide (rounded to 8 bits); see [`KmsProjector::show_grey8`].
    pub fn show(
        &mut self,
        slide: &GrayF32,
        timeout: Duration,
    ) -> Result<FlipReport, ProjectorError> {
        let grey = grey8_from_f32(slide);
        self.show_grey8(&grey, slide.width(), slide.height(), timeout)
    }

    /// Shows black (page flip, waits at most `timeout`).
    pub fn blank(&mut self, timeout: Duration) -> Result<FlipReport, ProjectorError> {
        let (w, h) = self.size();
        let black = vec![0u8; w as usize * h as usize];
        self.show_grey8(&black, w, h, timeout)
    }

    fn flip_to(
        &mut self,
        back: usize,
        framebuffer: framebuffer::Handle,
        remaining: Duration,
        timeout: Duration,
    ) -> Result<FlipReport, ProjectorError> {
        self.card
            .page_flip(self.crtc, framebuffer, PageFlipFlags::EVENT, None)
            .map_err(|e| ProjectorError::from_ioctl("DRM_IOCTL_MODE_PAGE_FLIP", e))?;
        self.flip_pending = true;
        let report = self.wait_flip(remaining).map_err(|e| match e {
            ProjectorError::FlipTimeout { .. } => ProjectorError::FlipTimeout { after: timeout },
            other => other,
        })?;
        self.front = back;
        Ok(report)
    }

    /// Consumes the event of a flip that timed out earlier, so the next flip is not refused.
    fn finish_pending_flip(&mut self, timeout: Duration) -> Result<(), ProjectorError> {
        if self.flip_pending {
            self.wait_flip(timeout)?;
            // The old flip did complete: the buffer it showed is the front now.
            self.front = 1 - self.front;
        }
        Ok(())
    }

    /// Reads events until this CRTC's page-flip event arrives or `timeout` passes.
    fn wait_flip(&mut self, timeout: Duration) -> Result<FlipReport, ProjectorError> {
        let deadline = Instant::now() + timeout;
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if !wait_readable(&self.card, remaining)? {
                return Err(ProjectorError::FlipTimeout { after: timeout });
            }
            let events = self
                .card
                .receive_events()
                .map_err(|e| ProjectorError::from_ioctl("read events", e))?;
            for event in events {
                if let Event::PageFlip(flip) = event
                    && flip.crtc == self.crtc
                {
                    self.flip_pending = false;
                    return Ok(FlipReport {
                        completed_at: flip.duration,
                        vblank_sequence: flip.frame,
                    });
                }
            }
        }
    }
}

impl Drop for KmsProjector {
    fn drop(&mut self) {
        // Blank: black into both buffers (the front one is being scanned out, so the display
        // goes black without waiting for a flip), then free them, which switches the CRTC off.
        // When the file closes, the kernel may hand the display back to its console (fbcon).
        // Errors are ignored: the kernel frees everything when the file closes.
        if self.flip_pending {
            let _ = self.wait_flip(Duration::from_millis(100));
        }
        for buffer in &mut self.buffers {
            if let Ok(mut map) = self.card.map_dumb_buffer(&mut buffer.dumb) {
                map.as_mut().fill(0);
            }
        }
        for buffer in self.buffers.drain(..) {
            let _ = self.card.destroy_framebuffer(buffer.framebuffer);
            let _ = self.card.destroy_dumb_buffer(buffer.dumb);
        }
        let _ = self.card.release_master_lock();
    }
}
