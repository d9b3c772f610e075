//! Assembling a simulated booth: the traced [`SimWorld`] (object + backdrop carrying the frame
//! code), the simulated devices, the frame-code reader learned from the world's projector map,
//! and the matching machine configuration. Used by `rigd serve --simulate` and the tests.

use crate::framecode::{FrameCodeBand, FrameCodeError, FrameCodeReader};
use crate::machine::MachineConfig;
use crate::service::BinnedMode;
use rig_fringe::{PatternDescription, PatternError, ProjectorSize};
use rig_hal::Clock;
use rig_hal::sim::{Backdrop, SimDeviceConfig, SimDevices, SimWorld, sim_devices};
use rig_sim::{Scene, SimError, SimRig};
use std::sync::Arc;
use std::time::Duration;

/// The object in front of the simulated camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimObject {
    /// The ICT face, nose 560 mm away, [`FACE_LOWERED_MM`] below the optical axis.
    Face,
    /// A sphere of radius 80 mm at 600 mm.
    Sphere,
    /// A fronto-parallel plane at 600 mm.
    Plane,
}

/// Distance of the backdrop card (mm): on the wall behind the head, where the code band is
/// seen.
pub const BACKDROP_DISTANCE_MM: f64 = 750.0;

/// How to build the simulated booth.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    /// The object.
    pub object: SimObject,
    /// Device behaviour (latency frames, exposure).
    pub devices: SimDeviceConfig,
    /// Noise seed.
    pub seed: u64,
    /// Camera binning: 1 = the booth's 1280×1024 camera; `k` divides its size and focal
    /// lengths by `k` (e.g. 4: 320×256), same field of view — cheaper to trace and render,
    /// for tests that need many fast captures rather than accuracy.
    pub camera_binning: u32,
    /// The pattern projected (its projector size must be the booth's, 1280×1024); `None`:
    /// [`booth_pattern`], the codec that meets the accuracy targets on the simulated face.
    pub pattern: Option<PatternDescription>,
}

/// The booth's default pattern, `examples/phase-shift-1280x1024.pattern.json`: 4-step phase
/// shift over projector columns at 100, 10 and 1 periods across (12 slides), 8-bit slides.
/// Chosen over the seed codec because it meets the face accuracy on the simulated booth (see
/// docs/NOTES.md); pass the seed pattern explicitly to use that.
pub const BOOTH_PATTERN_JSON: &str =
    include_str!("../../../examples/phase-shift-1280x1024.pattern.json");

/// The live preview's pattern: a 3-step phase shift with one period across the projector
/// (3 slides, absolute without unwrapping). Its depth is noisier than the booth pattern's
/// (one period instead of a hundred: about 100× the phase-to-column gain), which the
/// preview's block averaging (see [`crate::PreviewConfig::shrink`]) partly recovers.
pub const PREVIEW_PATTERN_JSON: &str = r#"{"format": "rigd-pattern", "version": 1,
  "projector": {"width": 1280, "height": 1024},
  "codec": {"name": "phase-shift",
            "axes": [{"axis": "columns", "steps": 3, "periods_across": [1.0]}],
            "white_frame": false, "step_sign": "negative", "phase_offset_rad": 0.0,
            "quantization": "8-bit"}}"#;

/// [`PREVIEW_PATTERN_JSON`], parsed and validated.
pub fn preview_pattern() -> Result<PatternDescription, PatternError> {
    PatternDescription::from_json(PREVIEW_PATTERN_JSON)
}

/// [`BOOTH_PATTERN_JSON`], parsed and validated.
pub fn booth_pattern() -> Result<PatternDescription, PatternError> {
    PatternDescription::from_json(BOOTH_PATTERN_JSON)
}

/// A simulated booth ready to hand to the capture service.
pub struct SimBooth {
    /// The traced world (ground truth of the object).
    pub world: Arc<SimWorld>,
    /// Camera, projector and their fault switches.
    pub devices: SimDevices,
    /// Reads the frame code from this booth's frames.
    pub reader: FrameCodeReader,
    /// Machine configuration for this booth.
    pub machine: MachineConfig,
    /// The pattern for the booth's projector.
    pub pattern: PatternDescription,
}

/// Why the simulated booth could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimBoothError {
    /// The simulator refused the scene.
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    /// The frame-code band is not visible in this booth.
    #[error("frame code: {0}")]
    FrameCode(#[from] FrameCodeError),
    /// The pattern is invalid.
    #[error("pattern: {0}")]
    Pattern(#[from] PatternError),
    /// The booth camera cannot be binned that far.
    #[error("camera binning: {0}")]
    Binning(#[from] rig_calibration::BinningError),
    /// The pattern is for another projector.
    #[error(
        "the pattern is for a {pattern_width}x{pattern_height} projector, the booth's is \
         {projector_width}x{projector_height}"
    )]
    PatternSize {
        /// Pattern projector width (px).
        pattern_width: u32,
        /// Pattern projector height (px).
        pattern_height: u32,
        /// Booth projector width (px).
        projector_width: u32,
        /// Booth projector height (px).
        projector_height: u32,
    },
}

/// How far the face sits below the simulator's default position (mm, camera y is down): the
/// subject's head then stays clear of the code band above it.
pub const FACE_LOWERED_MM: f64 = 30.0;

fn lowered(scene: Scene) -> Scene {
    match scene {
        Scene::Face {
            mut camera_from_mesh,
            albedo,
        } => {
            camera_from_mesh.translation_mm.y += FACE_LOWERED_MM;
            Scene::Face {
                camera_from_mesh,
                albedo,
            }
        }
        other => other,
    }
}

/// The world of `options` traced with the booth's camera binned by `binning` (on top of
/// [`SimOptions::camera_binning`]), and the frame-code reader learned from it.
fn trace_world(
    options: &SimOptions,
    binning: u32,
) -> Result<(SimWorld, FrameCodeReader), SimBoothError> {
    let mut rig = SimRig::default_booth();
    let k = options.camera_binning.max(1) * binning.max(1);
    rig.calibration.camera = rig.calibration.camera.binned(k)?;
    let object = match options.object {
        SimObject::Face => lowered(Scene::default_face()?),
        SimObject::Sphere => Scene::default_sphere(),
        SimObject::Plane => Scene::default_plane(),
    };
    let projector = &rig.calibration.projector;
    let band = FrameCodeBand::booth_default();
    band.validate(projector.width, projector.height)?;
    // A white card strip on the wall behind the head, a little larger than the code band.
    let rows = band.rows();
    let backdrop = Backdrop {
        scene: Scene::plane_at(BACKDROP_DISTANCE_MM, nalgebra::Rotation3::identity()),
        projector_rows: Some((f64::from(rows.start) - 10.0, f64::from(rows.end) + 10.0)),
    };
    let world = SimWorld::trace(rig, &object, Some(&backdrop))?;
    let (width, height) = world.camera_size();
    let (px, py) = world.projector_map();
    let reader = FrameCodeReader::from_projector_map(band, width, height, &px, &py)?;
    Ok((world, reader))
}

/// Builds the booth: traces the object and the backdrop (a second or so), learns where the code
/// band's cells land in the camera and configures the machine for the pattern.
pub fn build_sim_booth(
    options: SimOptions,
    clock: Arc<dyn Clock>,
) -> Result<SimBooth, SimBoothError> {
    let (world, reader) = trace_world(&options, 1)?;
    let world = Arc::new(world);
    let projector = &world.rig().calibration.projector;
    let size = ProjectorSize {
        width: projector.width,
        height: projector.height,
    };
    let pattern = match options.pattern {
        Some(pattern) => {
            pattern.validate()?;
            pattern
        }
        None => booth_pattern()?,
    };
    if pattern.projector != size {
        return Err(SimBoothError::PatternSize {
            pattern_width: pattern.projector.width,
            pattern_height: pattern.projector.height,
            projector_width: size.width,
            projector_height: size.height,
        });
    }
    let machine = MachineConfig {
        slide_count: pattern.frame_count(),
        latency_frames: options.devices.latency_frames,
        settle: Duration::ZERO,
        max_sync_retries: 4,
        band: *reader.band(),
    };
    let devices = sim_devices(world.clone(), options.devices, clock, options.seed);
    Ok(SimBooth {
        world,
        devices,
        reader,
        machine,
        pattern,
    })
}

impl SimBooth {
    /// Gives the simulated camera a mode binned by `k` ([`rig_hal::Camera::set_binning`]):
    /// traces the scene of `options` again with the binned camera (1/k² of the first trace's
    /// cost). `options` must be the ones the booth was built with.
    pub fn add_binned_mode(
        &mut self,
        options: &SimOptions,
        k: u32,
    ) -> Result<BinnedMode, SimBoothError> {
        let (world, reader) = trace_world(options, k)?;
        let calibration = world.rig().calibration.clone();
        self.devices.camera.add_binned_mode(k, Arc::new(world));
        Ok(BinnedMode {
            binning: k,
            calibration,
            reader,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_hal::SystemClock;

    #[test]
    fn the_face_never_sees_the_code_band_and_the_backdrop_carries_every_cell() {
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
        let truth = booth.world.object_truth();
        let rows = booth.machine.band.rows();
        let (start, end) = (f64::from(rows.start), f64::from(rows.end));
        let mut face_px = 0;
        let mut top_face_row = u32::MAX;
        let face_min_projector_row = (0..truth.projector_y.len())
            .filter(|&i| truth.camera_sees_surface[i] && truth.projector_lights[i])
            .map(|i| truth.projector_y[i])
            .fold(f64::INFINITY, f64::min);
        let row0: Vec<f64> = (0..truth.width as usize)
            .step_by(160)
            .map(|x| booth.world.projector_map().1[x])
            .collect();
        eprintln!("face min projector row {face_min_projector_row}; camera row 0 sees {row0:?}");
        for i in 0..truth.projector_y.len() {
            if truth.camera_sees_surface[i] && truth.projector_lights[i] {
                face_px += 1;
                top_face_row = top_face_row.min(i as u32 / truth.width);
                let y = truth.projector_y[i];
                assert!(
                    !(start - 2.0..end + 2.0).contains(&y),
                    "face pixel {i} sees projector row {y}"
                );
            }
        }
        assert!(face_px > 300_000, "{face_px}");
        for i in booth.reader.sampled_pixels() {
            assert!(
                !truth.camera_sees_surface[i],
                "cell pixel {i} is on the face"
            );
        }
        eprintln!("face from camera row {top_face_row}; band rows {rows:?}");
    }

    #[test]
    fn a_binned_camera_keeps_the_field_of_view_and_still_reads_the_code() {
        let booth = build_sim_booth(
            SimOptions {
                object: SimObject::Face,
                devices: SimDeviceConfig::default(),
                seed: 1,
                camera_binning: 4,
                pattern: None,
            },
            Arc::new(SystemClock::new()),
        )
        .unwrap();
        let camera = &booth.world.rig().calibration.camera;
        assert_eq!((camera.width, camera.height), (320, 256));
        // The image corners see the same directions as the full camera's (within 0.01 px of
        // the full-resolution camera, i.e. 0.04 binned px).
        let full = SimRig::default_booth().calibration.camera;
        let corner = camera.ray(nalgebra::Point2::new(-0.5, -0.5)).unwrap();
        let full_corner = full.ray(nalgebra::Point2::new(-0.5, -0.5)).unwrap();
        assert!(
            ((corner - full_corner).norm() * full.fx) < 0.01,
            "{corner} vs {full_corner}"
        );
        assert!(booth.reader.sampled_pixels().count() >= 12 * 20);
    }

    #[test]
    fn a_binned_mode_grabs_smaller_frames_of_the_same_scene_with_a_readable_code() {
        use rig_hal::{Camera, Projector};
        let options = SimOptions {
            object: SimObject::Sphere,
            devices: SimDeviceConfig {
                latency_frames: 0,
                ..SimDeviceConfig::default()
            },
            seed: 3,
            camera_binning: 2,
            pattern: None,
        };
        let mut booth = build_sim_booth(options.clone(), Arc::new(SystemClock::new())).unwrap();
        let mode = booth.add_binned_mode(&options, 2).unwrap();
        let camera = &mode.calibration.camera;
        assert_eq!((camera.width, camera.height), (320, 256));
        let timeout = Duration::from_secs(1);
        let slide = rig_fringe::GrayF32::from_pixel(1280, 1024, image::Luma([0.5]));
        let code = crate::FrameCode(5);
        let shown = Arc::new(booth.machine.band.stamp(&slide, code));
        booth.devices.projector.show(shown, timeout).unwrap();
        // Unsupported binnings are refused and change nothing.
        assert!(booth.devices.camera.set_binning(3).is_err());
        let full = booth.devices.camera.grab(timeout).unwrap();
        assert_eq!((full.width, full.height), (640, 512));
        assert_eq!(booth.reader.read(&full).ok(), Some(code));
        booth.devices.camera.set_binning(2).unwrap();
        let binned = booth.devices.camera.grab(timeout).unwrap();
        assert_eq!((binned.width, binned.height), (320, 256));
        assert_eq!(mode.reader.read(&binned).ok(), Some(code));
        // Binned pixels see what the 2×2 full pixels around the same direction see: the mean
        // of the two frames over the image agrees within 1 %.
        let mean = |f: &rig_hal::Frame| {
            let v = f.to_gray_f32().unwrap();
            v.as_raw().iter().map(|&x| f64::from(x)).sum::<f64>() / v.as_raw().len() as f64
        };
        let (m_full, m_binned) = (mean(&full), mean(&binned));
        assert!(
            (m_full - m_binned).abs() < 0.01 * m_full,
            "{m_full} vs {m_binned}"
        );
        booth.devices.camera.set_binning(1).unwrap();
        let again = booth.devices.camera.grab(timeout).unwrap();
        assert_eq!((again.width, again.height), (640, 512));
    }
}
