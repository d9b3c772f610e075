//! Building the booth the daemon captures with from its [`Settings`]: the simulated booth, or a
//! V4L2 camera + KMS projector with the calibration from the data folder's state. Either way
//! the result is the devices plus everything [`rig_capture::ServiceConfig`] needs that depends
//! on them (pattern, frame-code reader, machine tunables, calibration snapshot).

use crate::calibration_state::{self, InstalledCalibration};
use crate::config::{
    CameraTable, CaptureSettings, DeviceSettings, PixelDepth, ProjectorTable, Settings,
};
use anyhow::{Context, Result, bail};
use nalgebra::{Point2, Point3};
use rig_calibration::{Calibration, ImportHint};
use rig_capture::simulated::{SimObject, SimOptions, booth_pattern, build_sim_booth};
use rig_capture::{BinnedMode, FrameCodeBand, FrameCodeReader, MachineConfig};
use rig_devices::camera::{FrameInterval, V4l2Camera};
use rig_devices::hal::{HalCamera, HalProjector, KernelClock};
use rig_devices::projector::{KmsProjector, ModeRequest};
use rig_fringe::{PatternDescription, ProjectorSize};
use rig_hal::sim::{SimDeviceConfig, SimFaults};
use rig_hal::{Camera, Clock, FrameFormat, PixelFormat, Projector, SystemClock};
use std::path::Path;
use std::sync::Arc;

/// A booth ready for the capture service.
pub struct Booth {
    /// The camera.
    pub camera: Box<dyn Camera>,
    /// The projector.
    pub projector: Box<dyn Projector>,
    /// The clock the devices' timestamps share.
    pub clock: Arc<dyn Clock>,
    /// The pattern projected.
    pub pattern: PatternDescription,
    /// Reads frame codes from this booth's frames.
    pub reader: FrameCodeReader,
    /// Machine tunables.
    pub machine: MachineConfig,
    /// The calibration in force.
    pub calibration: InstalledCalibration,
    /// Metadata merged into every capture (`simulated`, `scene`, `calibration_id`).
    pub metadata: serde_json::Map<String, serde_json::Value>,
    /// The simulated devices' fault switches (served on `/api/v1/sim/faults`); `None` on a
    /// real booth.
    pub sim_faults: Option<SimFaults>,
    /// The camera's binned mode the live preview grabs in (only with `[capture] preview`;
    /// `None`: the preview grabs at full resolution).
    pub preview_mode: Option<BinnedMode>,
}

/// Live-preview depth maps are the camera's size divided by this (320×256 at 1280×1024): the
/// preview grabs binned by as much of it as the camera allows (the simulated camera: up to
/// this; a real one: `[devices.camera] preview_binning`) and shrinks the decoded map by the
/// rest (rounded down, at least 1).
pub const PREVIEW_REDUCTION: u32 = 4;

/// Builds the booth of `settings` (blocking: traces the simulated scene, opens devices).
pub fn build(settings: &Settings) -> Result<Booth> {
    let pattern = match &settings.capture.pattern {
        Some(path) => Some(crate::common::load_pattern(path)?),
        None => None,
    };
    match &settings.devices {
        DeviceSettings::Simulated {
            scene,
            latency_frames,
            exposure,
            seed,
            camera_binning,
        } => {
            let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
            let object = match scene {
                crate::config::Scene::Face => SimObject::Face,
                crate::config::Scene::Sphere => SimObject::Sphere,
                crate::config::Scene::Plane => SimObject::Plane,
            };
            let options = SimOptions {
                object,
                devices: SimDeviceConfig {
                    latency_frames: *latency_frames,
                    exposure: *exposure,
                },
                seed: seed.unwrap_or_else(|| u64::try_from(clock.wall_unix_ms()).unwrap_or(0)),
                camera_binning: *camera_binning,
                pattern,
            };
            let mut booth = build_sim_booth(options.clone(), clock.clone())
                .context("cannot build the simulated booth")?;
            // The preview grabs binned to a quarter of the booth camera's size (a camera
            // already binned that far has no further mode).
            let preview_binning = (PREVIEW_REDUCTION / (*camera_binning).max(1)).max(1);
            let preview_mode = if settings.capture.preview && preview_binning > 1 {
                Some(
                    booth
                        .add_binned_mode(&options, preview_binning)
                        .context("cannot trace the preview's binned camera")?,
                )
            } else {
                None
            };
            // The simulator's calibration is exact: it is the booth's calibration state.
            let file =
                rig_calibration::CalibrationFile::from(booth.world.rig().calibration.clone());
            let calibration = install(settings, &file, clock.as_ref())?;
            let mut metadata = serde_json::Map::new();
            metadata.insert("simulated".into(), true.into());
            metadata.insert("scene".into(), scene.name().into());
            metadata.insert("calibration_id".into(), calibration.id.clone().into());
            let machine = machine_config(
                &settings.capture,
                booth.pattern.frame_count(),
                booth.machine.band,
            );
            Ok(Booth {
                camera: Box::new(booth.devices.camera),
                projector: Box::new(booth.devices.projector),
                clock,
                pattern: booth.pattern,
                reader: booth.reader,
                machine,
                calibration,
                metadata,
                sim_faults: Some(booth.devices.faults),
                preview_mode,
            })
        }
        DeviceSettings::Real { camera, projector } => {
            build_real(settings, camera, projector, pattern)
        }
    }
}

fn machine_config(
    capture: &CaptureSettings,
    slide_count: usize,
    band: FrameCodeBand,
) -> MachineConfig {
    MachineConfig {
        slide_count,
        latency_frames: capture.latency_frames,
        settle: capture.settle,
        max_sync_retries: capture.max_sync_retries,
        band,
    }
}

fn install(
    settings: &Settings,
    file: &rig_calibration::CalibrationFile,
    clock: &dyn Clock,
) -> Result<InstalledCalibration> {
    let now = rig_store::Timestamp::from_unix_ms(clock.wall_unix_ms()).context("system clock")?;
    let installed = calibration_state::install(&settings.data_dir, file, &now.to_compact())?;
    if installed.changed {
        tracing::info!(id = %installed.id, "calibration installed into {}", calibration_state::state_dir(&settings.data_dir).display());
    }
    Ok(installed)
}

/// The calibration of a real booth: the configured file (installed into the state when it
/// differs from the current one) or the current one.
fn real_calibration(settings: &Settings, clock: &dyn Clock) -> Result<InstalledCalibration> {
    if let Some(path) = &settings.capture.calibration {
        let file = crate::common::load_calibration(path, ImportHint::default())?;
        return install(settings, &file, clock);
    }
    calibration_state::load_current(&settings.data_dir)?.with_context(|| {
        format!(
            "no calibration: {} does not exist; calibrate (`rigd calibrate`) and name the file \
             in [capture] calibration",
            calibration_state::state_dir(&settings.data_dir)
                .join(calibration_state::CURRENT_FILE)
                .display()
        )
    })
}

fn build_real(
    settings: &Settings,
    camera_settings: &CameraTable,
    projector_settings: &ProjectorTable,
    pattern: Option<PatternDescription>,
) -> Result<Booth> {
    let clock: Arc<dyn Clock> = Arc::new(KernelClock);
    let calibration = real_calibration(settings, clock.as_ref())?;
    let cal = calibration.file.calibration.clone();
    let pattern = match pattern {
        Some(p) => p,
        None => booth_pattern().context("the booth's default pattern")?,
    };

    let mut camera = open_camera(camera_settings)?;
    let projector = open_projector(projector_settings, settings)?;
    let (pw, ph) = projector.size();
    if (pw, ph) != (cal.projector.width, cal.projector.height) {
        bail!(
            "the projector runs at {pw}x{ph} but the calibration is for {}x{}",
            cal.projector.width,
            cal.projector.height
        );
    }
    if pattern.projector
        != (ProjectorSize {
            width: pw,
            height: ph,
        })
    {
        bail!(
            "the pattern is for a {}x{} projector, the projector runs at {pw}x{ph}",
            pattern.projector.width,
            pattern.projector.height
        );
    }
    if (camera_settings.width, camera_settings.height) != (cal.camera.width, cal.camera.height) {
        bail!(
            "devices.camera is {}x{} but the calibration is for a {}x{} camera",
            camera_settings.width,
            camera_settings.height,
            cal.camera.width,
            cal.camera.height
        );
    }
    let band = FrameCodeBand::booth_default();
    band.validate(pw, ph).context("frame-code band")?;
    let (px, py) = projector_map_on_plane(&cal, settings.capture.backdrop_distance_mm);
    let reader = FrameCodeReader::from_projector_map(
        band,
        cal.camera.width,
        cal.camera.height,
        &px,
        &py,
    )
    .with_context(|| {
        format!(
            "the frame-code band does not land in the camera's view on a backdrop {} mm away \
                 ([capture] backdrop_distance_mm)",
            settings.capture.backdrop_distance_mm
        )
    })?;
    let preview_binning = camera_settings.preview_binning();
    let preview_mode = if settings.capture.preview && preview_binning > 1 {
        Some(real_preview_mode(
            &mut camera,
            camera_settings,
            &cal,
            band,
            settings.capture.backdrop_distance_mm,
        )?)
    } else {
        None
    };
    let mut metadata = serde_json::Map::new();
    metadata.insert("simulated".into(), false.into());
    metadata.insert("calibration_id".into(), calibration.id.clone().into());
    Ok(Booth {
        camera: Box::new(camera),
        projector: Box::new(projector),
        clock,
        machine: machine_config(&settings.capture, pattern.frame_count(), band),
        pattern,
        reader,
        calibration,
        metadata,
        sim_faults: None,
        preview_mode,
    })
}

/// The real camera's binned mode for the preview (`[devices.camera] preview_binning`): checks
/// once, now, that the driver sets exactly the binned size and then the full one again (so a
/// camera without that mode fails the start, not the first preview), and builds the binned
/// calibration and its frame-code reader (the band seen on the backdrop, as for full frames).
fn real_preview_mode(
    camera: &mut HalCamera,
    camera_settings: &CameraTable,
    cal: &Calibration,
    band: FrameCodeBand,
    backdrop_distance_mm: f64,
) -> Result<BinnedMode> {
    let k = camera_settings.preview_binning();
    let device = camera_settings.device.display();
    camera.set_binning(k).with_context(|| {
        format!(
            "camera {device}: devices.camera.preview_binning = {k} needs a {}x{} mode in the same pixel format",
            camera_settings.width / k,
            camera_settings.height / k
        )
    })?;
    camera.set_binning(1).with_context(|| {
        format!(
            "camera {device}: back to {}x{} after checking devices.camera.preview_binning",
            camera_settings.width, camera_settings.height
        )
    })?;
    let binned = cal
        .with_binned_camera(k)
        .with_context(|| format!("devices.camera.preview_binning = {k}"))?;
    let (px, py) = projector_map_on_plane(&binned, backdrop_distance_mm);
    let reader = FrameCodeReader::from_projector_map(
        band,
        binned.camera.width,
        binned.camera.height,
        &px,
        &py,
    )
    .with_context(|| {
        format!(
            "the frame-code band cannot be read in the camera's frames binned by {k} (devices.camera.preview_binning) on a backdrop {backdrop_distance_mm} mm away"
        )
    })?;
    tracing::info!(
        binning = k,
        width = binned.camera.width,
        height = binned.camera.height,
        "the preview grabs binned"
    );
    Ok(BinnedMode {
        binning: k,
        calibration: binned,
        reader,
    })
}

fn open_camera(c: &CameraTable) -> Result<HalCamera> {
    let v4l2 = V4l2Camera::open(&c.device)
        .with_context(|| format!("camera {} (devices.camera.device)", c.device.display()))?;
    let mut camera = HalCamera::new(v4l2, c.fps.map(FrameInterval::from_fps));
    let requested = FrameFormat {
        width: c.width,
        height: c.height,
        pixel_format: match c.pixel_format {
            PixelDepth::Gray8 => PixelFormat::Gray8,
            PixelDepth::Gray16 => PixelFormat::Gray16,
        },
    };
    let got = camera.configure(requested).with_context(|| {
        format!(
            "camera {}: cannot set {}x{}",
            c.device.display(),
            c.width,
            c.height
        )
    })?;
    if (got.width, got.height) != (c.width, c.height) {
        bail!(
            "camera {}: asked for {}x{}, the driver set {}x{}",
            c.device.display(),
            c.width,
            c.height,
            got.width,
            got.height
        );
    }
    if let Some(us) = c.exposure_us {
        let set = camera
            .camera_mut()
            .set_manual_exposure(i64::from(us.div_ceil(100)))
            .with_context(|| format!("camera {}: exposure", c.device.display()))?;
        tracing::info!(exposure_100us = set.exposure_100us, "camera exposure set");
    }
    if let Some(gain) = c.gain {
        let set = camera
            .camera_mut()
            .set_gain(gain)
            .with_context(|| format!("camera {}: gain", c.device.display()))?;
        tracing::info!(gain = set, "camera gain set");
    }
    Ok(camera)
}

fn open_projector(p: &ProjectorTable, settings: &Settings) -> Result<HalProjector> {
    let mode = match (p.width, p.height) {
        (Some(width), Some(height)) => ModeRequest::Size {
            width,
            height,
            refresh_hz: p.refresh_hz,
        },
        _ => ModeRequest::Preferred,
    };
    let card = p.card.as_deref().unwrap_or(Path::new("/dev/dri"));
    let kms = if card.is_dir() {
        KmsProjector::find(card, &p.connector, mode)
    } else {
        KmsProjector::open(card, &p.connector, mode)
    }
    .with_context(|| {
        format!(
            "projector {} on {} (devices.projector)",
            p.connector,
            card.display()
        )
    })?;
    Ok(HalProjector::new(kms, settings.capture.flip_timeout))
}

/// Per camera pixel (row-major), the projector pixel its ray sees on a fronto-parallel plane
/// `distance_mm` in front of the camera (NaN where the ray misses the projector image): where
/// the frame-code band lands on the backdrop behind the subject.
pub fn projector_map_on_plane(cal: &Calibration, distance_mm: f64) -> (Vec<f64>, Vec<f64>) {
    let (w, h) = (cal.camera.width, cal.camera.height);
    let mut xs = Vec::with_capacity(w as usize * h as usize);
    let mut ys = Vec::with_capacity(w as usize * h as usize);
    for y in 0..h {
        for x in 0..w {
            let hit = cal
                .camera
                .ray(Point2::new(f64::from(x), f64::from(y)))
                .map(|ray| Point3::from(ray * distance_mm))
                .map(|p| cal.projector_from_camera.apply(&p))
                .and_then(|p| cal.projector.project(&p))
                .filter(|q| cal.projector.contains(*q));
            match hit {
                Some(q) => {
                    xs.push(q.x);
                    ys.push(q.y);
                }
                None => {
                    xs.push(f64::NAN);
                    ys.push(f64::NAN);
                }
            }
        }
    }
    (xs, ys)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plane_map_matches_the_simulated_backdrop_where_the_backdrop_is_seen() {
        // The simulated booth's backdrop is a fronto-parallel plane at 750 mm: the map from
        // the calibration alone must agree with the traced one there (within 0.05 projector
        // px: the simulator traces the pixel-centre ray exactly).
        let booth = build_sim_booth(
            SimOptions {
                object: SimObject::Face,
                devices: SimDeviceConfig::default(),
                seed: 1,
                camera_binning: 1,
                pattern: None,
            },
            Arc::new(SystemClock::new()),
        )
        .unwrap();
        let cal = booth.world.rig().calibration.clone();
        let (px, _) = projector_map_on_plane(&cal, rig_capture::simulated::BACKDROP_DISTANCE_MM);
        let reader = FrameCodeReader::from_projector_map(
            booth.machine.band,
            cal.camera.width,
            cal.camera.height,
            &px,
            &projector_map_on_plane(&cal, rig_capture::simulated::BACKDROP_DISTANCE_MM).1,
        )
        .unwrap();
        let (traced_x, _) = booth.world.projector_map();
        let mut compared = 0;
        for i in reader.sampled_pixels() {
            compared += 1;
            assert!(
                (px[i] - traced_x[i]).abs() < 0.05,
                "pixel {i}: {} vs {}",
                px[i],
                traced_x[i]
            );
        }
        assert!(compared > 100, "{compared}");
    }
}
