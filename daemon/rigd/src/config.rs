//! The daemon's configuration: a TOML file (`rigd serve --config /etc/rigd/rigd.toml`,
//! checked by `rigd check-config FILE`) parsed at the edge into typed [`Settings`], with
//! defaults for every key and command-line overrides applied on top.
//!
//! ```toml
//! [http]                          # rig_web::HttpSettings
//! listen = "127.0.0.1:8750"       # non-loopback needs an account (`rigd user add`)
//! session_ttl_s = 43200
//! secure_cookies = false
//!
//! [store]
//! data_dir = "/var/lib/rigd"      # captures/, quarantine/, index.sqlite, users.json, calibration/
//! min_free_mb = 1024              # staging refused below this much free space
//!
//! [devices.simulated]             # either this table ...
//! scene = "face"                  # face | sphere | plane
//! latency_frames = 1              # grabs that still show the previous slide
//! exposure_ms = 0
//! camera_binning = 1              # 4: a 320×256 camera (fast tests)
//!
//! [devices.camera]                # ... or camera + projector
//! device = "/dev/rig-camera"
//! pixel_format = "gray8"          # gray8 (GREY, YUYV, MJPEG) | gray16 (Y16)
//! width = 1280
//! height = 1024
//! fps = 30
//! exposure_us = 16667             # manual exposure; absent: the driver's
//! gain = 0
//! preview_binning = 1             # 2..=8: the preview grabs width/K x height/K (see below)
//!
//! [devices.projector]
//! connector = "HDMI-A-1"
//! card = "/dev/dri"               # a card node, or a folder searched for the connector
//! width = 1280                    # mode; absent: the monitor's preferred mode
//! height = 1024
//! refresh_hz = 60
//!
//! [devices.pedal]                 # optional in both cases
//! port = "/dev/rig-pedal"
//!
//! [capture]
//! pattern = "/etc/rigd/pattern.json"  # absent: the booth's phase-shift pattern
//! calibration = "/etc/rigd/calib.json" # installed into the data folder's calibration state
//! settle_ms = 0
//! latency_frames = 1
//! max_sync_retries = 4
//! grab_timeout_ms = 1000
//! flip_timeout_ms = 500
//! backdrop_distance_mm = 750      # where the frame-code band is seen (real booth)
//! subject = "anonymous"
//! preview = false                 # live depth maps on the event stream, back to back
//! # optional files of each capture (pattern, calibration and report are always written);
//! # the default is all but mesh-ply (the GLB holds the same mesh)
//! outputs = ["frames", "depth", "depth-preview", "mask", "texture", "mesh-glb"]
//! ```
//!
//! Unknown keys are errors (`deny_unknown_fields`), reported with their key path.
//!
//! `[devices.camera] preview_binning = K` (1..=8, dividing `width` and `height`; default 1)
//! makes the live preview (`[capture] preview`) grab in the camera's `width/K × height/K` mode
//! (same pixel format) and decode it with the calibration binned by `K`. Setting it asserts
//! that this smaller mode bins or scales the whole sensor, keeping the field of view (many
//! UVC cameras do); a mode that crops would give wrong depth, and the driver cannot tell us
//! which it does. It also asserts that the format alone sets the camera's mode (as on UVC
//! cameras): a driver that keeps a crop/compose selection across format changes (e.g. vivid)
//! would keep the smaller view after the switch back. The daemon checks at start that the
//! driver sets exactly the binned size and then the full one again.

use anyhow::{Context, Result, bail};
use rig_capture::outputs::{CaptureOutput, OutputSet};
use serde::Deserialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Default data folder (relative: a laptop run from a checkout).
pub const DEFAULT_DATA_DIR: &str = "rigd-data";
/// Default free-space floor (MiB).
pub const DEFAULT_MIN_FREE_MB: u64 = 1024;

/// The file as written: every key optional.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConfigFile {
    /// `[http]`: the API's own settings type.
    pub http: rig_web::HttpSettings,
    /// `[store]`.
    pub store: StoreTable,
    /// `[devices]`.
    pub devices: DevicesTable,
    /// `[capture]`.
    pub capture: CaptureTable,
}

/// `[store]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StoreTable {
    /// Data folder.
    pub data_dir: Option<PathBuf>,
    /// Free-space floor, MiB.
    pub min_free_mb: Option<u64>,
}

/// `[devices]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DevicesTable {
    /// `[devices.simulated]`.
    pub simulated: Option<SimulatedTable>,
    /// `[devices.camera]`.
    pub camera: Option<CameraTable>,
    /// `[devices.projector]`.
    pub projector: Option<ProjectorTable>,
    /// `[devices.pedal]`.
    pub pedal: Option<PedalTable>,
}

/// The object of the simulated booth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Scene {
    /// The ICT face.
    #[default]
    Face,
    /// A sphere.
    Sphere,
    /// A plane.
    Plane,
}

impl Scene {
    /// The name used in files and metadata.
    pub fn name(self) -> &'static str {
        match self {
            Scene::Face => "face",
            Scene::Sphere => "sphere",
            Scene::Plane => "plane",
        }
    }
}

/// `[devices.simulated]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulatedTable {
    /// Object in front of the camera.
    pub scene: Option<Scene>,
    /// Grabs after a flip that still show the previous slide.
    pub latency_frames: Option<u32>,
    /// Simulated exposure per grab (ms).
    pub exposure_ms: Option<u64>,
    /// Camera noise seed (absent: from the clock).
    pub seed: Option<u64>,
    /// Camera binning (1: 1280×1024; 4: 320×256 — fast, for tests).
    pub camera_binning: Option<u32>,
}

/// Grey depth asked of the camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PixelDepth {
    /// 8-bit (GREY, else YUYV's luma, else MJPEG).
    #[default]
    Gray8,
    /// 16-bit (Y16).
    Gray16,
}

/// `[devices.camera]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTable {
    /// V4L2 node, e.g. `/dev/rig-camera`.
    pub device: PathBuf,
    /// Grey depth.
    #[serde(default)]
    pub pixel_format: PixelDepth,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Frame rate (absent: the driver's).
    pub fps: Option<u32>,
    /// Manual exposure (µs; absent: the driver's setting).
    pub exposure_us: Option<u32>,
    /// Analogue gain (absent: the driver's).
    pub gain: Option<i64>,
    /// The live preview grabs in the camera's mode of `width / K × height / K` (1..=8,
    /// dividing both; absent: 1, full resolution) and decodes with the calibration binned by
    /// `K`. The operator asserts that this mode bins or scales the sensor with the same field
    /// of view (many UVC cameras do; a mode that crops would give wrong depth) — the driver
    /// cannot tell us.
    pub preview_binning: Option<u32>,
}

/// Largest `[devices.camera] preview_binning`.
pub const MAX_PREVIEW_BINNING: u32 = 8;

impl CameraTable {
    /// `preview_binning`, 1 when absent.
    pub fn preview_binning(&self) -> u32 {
        self.preview_binning.unwrap_or(1)
    }
}

/// `[devices.projector]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectorTable {
    /// Connector name, e.g. `HDMI-A-1`.
    pub connector: String,
    /// A DRM card node, or a folder whose `card*` nodes are searched (default `/dev/dri`).
    pub card: Option<PathBuf>,
    /// Mode width (with `height`; absent: the preferred mode).
    pub width: Option<u32>,
    /// Mode height.
    pub height: Option<u32>,
    /// Mode refresh rate (Hz).
    pub refresh_hz: Option<u32>,
}

/// `[devices.pedal]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PedalTable {
    /// Serial port (protocol mode), e.g. `/dev/rig-pedal`.
    pub port: PathBuf,
}

/// `[capture]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureTable {
    /// Pattern description file.
    pub pattern: Option<PathBuf>,
    /// Calibration file to install into the data folder's calibration state.
    pub calibration: Option<PathBuf>,
    /// Wait after each flip before grabbing (ms).
    pub settle_ms: Option<u64>,
    /// Grabs discarded unchecked after each flip.
    pub latency_frames: Option<u32>,
    /// Frame-code mismatches tolerated per slide.
    pub max_sync_retries: Option<u32>,
    /// Longest wait for a frame (ms).
    pub grab_timeout_ms: Option<u64>,
    /// Longest wait for a flip (ms).
    pub flip_timeout_ms: Option<u64>,
    /// Distance of the surface behind the subject that shows the frame-code band (mm; real
    /// booth).
    pub backdrop_distance_mm: Option<f64>,
    /// Subject of captures whose trigger names none.
    pub subject: Option<String>,
    /// Preview mode: captures back to back.
    pub preview: Option<bool>,
    /// Optional files each capture gets (absent: [`OutputSet::default`]).
    pub outputs: Option<Vec<CaptureOutput>>,
}

/// The typed settings the daemon runs with.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// HTTP settings (listen address after overrides, session lifetime, cookies).
    pub http: rig_web::HttpSettings,
    /// Data folder.
    pub data_dir: PathBuf,
    /// Free-space floor (bytes).
    pub min_free_bytes: u64,
    /// Camera and projector.
    pub devices: DeviceSettings,
    /// Pedal port.
    pub pedal: Option<PathBuf>,
    /// Capture tunables.
    pub capture: CaptureSettings,
}

/// Which camera and projector.
#[derive(Debug, Clone, PartialEq)]
pub enum DeviceSettings {
    /// The simulated booth.
    Simulated {
        /// Object.
        scene: Scene,
        /// Simulated projector latency (grabs).
        latency_frames: u32,
        /// Simulated exposure per grab.
        exposure: Duration,
        /// Noise seed (`None`: from the clock).
        seed: Option<u64>,
        /// Camera binning factor (1 = full resolution).
        camera_binning: u32,
    },
    /// V4L2 camera + KMS projector.
    Real {
        /// Camera.
        camera: CameraTable,
        /// Projector.
        projector: ProjectorTable,
    },
}

/// Capture tunables.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureSettings {
    /// Pattern file (`None`: the booth's default).
    pub pattern: Option<PathBuf>,
    /// Calibration file to install.
    pub calibration: Option<PathBuf>,
    /// Settle time after each flip.
    pub settle: Duration,
    /// Latency frames (`None`: the simulated booth's latency, else 1).
    pub latency_frames: u32,
    /// Sync retries per slide.
    pub max_sync_retries: u32,
    /// Frame wait.
    pub grab_timeout: Duration,
    /// Flip wait.
    pub flip_timeout: Duration,
    /// Backdrop distance (mm).
    pub backdrop_distance_mm: f64,
    /// Default subject.
    pub subject: String,
    /// Preview mode.
    pub preview: bool,
    /// Optional files each capture gets.
    pub outputs: OutputSet,
}

/// Command-line overrides (each `Some` wins over the file).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `--simulate`: use the simulated booth whatever the file says.
    pub simulate: bool,
    /// `--listen`.
    pub listen: Option<SocketAddr>,
    /// `--data`.
    pub data_dir: Option<PathBuf>,
    /// `--scene`.
    pub scene: Option<Scene>,
    /// `--latency-frames` (simulated latency and the machine's).
    pub latency_frames: Option<u32>,
    /// `--pattern`.
    pub pattern: Option<PathBuf>,
    /// `--pedal`.
    pub pedal: Option<PathBuf>,
    /// `--subject`.
    pub subject: Option<String>,
    /// `--preview`.
    pub preview: bool,
}

impl ConfigFile {
    /// Parses TOML; errors name the key path (`devices.camera.width: invalid type ...`).
    pub fn parse(text: &str) -> Result<Self> {
        let deserializer = toml::Deserializer::parse(text).context("not valid TOML")?;
        serde_path_to_error::deserialize(deserializer).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let message = inner.message().to_owned();
            match path.as_str() {
                "" | "." => anyhow::anyhow!("{message}"),
                _ => anyhow::anyhow!("{path}: {message}"),
            }
        })
    }

    /// Reads and parses a file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        Self::parse(&text).with_context(|| format!("config {}", path.display()))
    }

    /// Applies defaults and `overrides`, and checks what cannot be typed.
    pub fn settings(&self, overrides: &Overrides) -> Result<Settings> {
        let d = &self.devices;
        let devices = if overrides.simulate || (d.camera.is_none() && d.projector.is_none()) {
            if !overrides.simulate && d.simulated.is_none() {
                bail!(
                    "devices: name the simulated booth ([devices.simulated] or --simulate) or a \
                     real one ([devices.camera] and [devices.projector])"
                );
            }
            let sim = d.simulated.clone().unwrap_or_default();
            let camera_binning = sim.camera_binning.unwrap_or(1);
            if !(1..=8).contains(&camera_binning) {
                bail!("devices.simulated.camera_binning: {camera_binning} is outside 1..=8");
            }
            DeviceSettings::Simulated {
                camera_binning,
                scene: overrides.scene.or(sim.scene).unwrap_or_default(),
                latency_frames: overrides.latency_frames.or(sim.latency_frames).unwrap_or(1),
                exposure: Duration::from_millis(sim.exposure_ms.unwrap_or(0)),
                seed: sim.seed,
            }
        } else {
            if d.simulated.is_some() {
                bail!("devices: [devices.simulated] and real devices are exclusive");
            }
            let (Some(camera), Some(projector)) = (&d.camera, &d.projector) else {
                bail!("devices: a real booth needs both [devices.camera] and [devices.projector]");
            };
            if camera.width == 0 || camera.height == 0 {
                bail!("devices.camera: width and height must be positive");
            }
            if camera.fps == Some(0) {
                bail!("devices.camera.fps: must be positive");
            }
            let k = camera.preview_binning();
            if !(1..=MAX_PREVIEW_BINNING).contains(&k) {
                bail!("devices.camera.preview_binning: {k} is outside 1..={MAX_PREVIEW_BINNING}");
            }
            if !camera.width.is_multiple_of(k) || !camera.height.is_multiple_of(k) {
                bail!(
                    "devices.camera.preview_binning: {k} does not divide the camera's {}x{}",
                    camera.width,
                    camera.height
                );
            }
            if projector.width.is_some() != projector.height.is_some() {
                bail!("devices.projector: give both width and height, or neither");
            }
            if projector.connector.trim().is_empty() {
                bail!("devices.projector.connector: must not be empty");
            }
            DeviceSettings::Real {
                camera: camera.clone(),
                projector: projector.clone(),
            }
        };
        let c = &self.capture;
        let simulated_latency = match &devices {
            DeviceSettings::Simulated { latency_frames, .. } => Some(*latency_frames),
            DeviceSettings::Real { .. } => None,
        };
        let backdrop_distance_mm = c.backdrop_distance_mm.unwrap_or(750.0);
        if !(backdrop_distance_mm.is_finite() && backdrop_distance_mm > 0.0) {
            bail!("capture.backdrop_distance_mm: must be a positive distance");
        }
        let grab_timeout = Duration::from_millis(c.grab_timeout_ms.unwrap_or(1000));
        let flip_timeout = Duration::from_millis(c.flip_timeout_ms.unwrap_or(500));
        if grab_timeout.is_zero() {
            bail!("capture.grab_timeout_ms: must be positive");
        }
        if flip_timeout.is_zero() {
            bail!("capture.flip_timeout_ms: must be positive");
        }
        let subject = overrides
            .subject
            .clone()
            .or_else(|| c.subject.clone())
            .unwrap_or_else(|| "anonymous".to_owned());
        rig_store::SubjectId::new(subject.clone())
            .with_context(|| format!("capture.subject: {subject:?} is not a valid subject"))?;
        let min_free_mb = self.store.min_free_mb.unwrap_or(DEFAULT_MIN_FREE_MB);
        Ok(Settings {
            http: rig_web::HttpSettings {
                listen: overrides.listen.unwrap_or(self.http.listen),
                ..self.http.clone()
            },
            data_dir: overrides
                .data_dir
                .clone()
                .or_else(|| self.store.data_dir.clone())
                .unwrap_or_else(|| PathBuf::from(DEFAULT_DATA_DIR)),
            min_free_bytes: min_free_mb
                .checked_mul(1024 * 1024)
                .context("store.min_free_mb: too large")?,
            pedal: overrides
                .pedal
                .clone()
                .or_else(|| d.pedal.as_ref().map(|p| p.port.clone())),
            capture: CaptureSettings {
                pattern: overrides.pattern.clone().or_else(|| c.pattern.clone()),
                calibration: c.calibration.clone(),
                settle: Duration::from_millis(c.settle_ms.unwrap_or(0)),
                latency_frames: overrides
                    .latency_frames
                    .or(c.latency_frames)
                    .or(simulated_latency)
                    .unwrap_or(1),
                max_sync_retries: c.max_sync_retries.unwrap_or(4),
                grab_timeout,
                flip_timeout,
                backdrop_distance_mm,
                subject,
                preview: overrides.preview || c.preview.unwrap_or(false),
                outputs: c.outputs.clone().map(OutputSet::new).unwrap_or_default(),
            },
            devices,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../../systemd/rigd.toml");

    #[test]
    fn empty_file_with_simulate_gives_the_defaults() {
        let s = ConfigFile::parse("")
            .unwrap()
            .settings(&Overrides {
                simulate: true,
                ..Overrides::default()
            })
            .unwrap();
        assert_eq!(s.http.listen, rig_web::DEFAULT_LISTEN);
        assert_eq!(s.data_dir, PathBuf::from(DEFAULT_DATA_DIR));
        assert_eq!(s.min_free_bytes, DEFAULT_MIN_FREE_MB * 1024 * 1024);
        assert_eq!(
            s.devices,
            DeviceSettings::Simulated {
                scene: Scene::Face,
                latency_frames: 1,
                exposure: Duration::ZERO,
                seed: None,
                camera_binning: 1,
            }
        );
        assert_eq!(s.capture.max_sync_retries, 4);
        assert!(!s.capture.preview);
    }

    #[test]
    fn no_devices_at_all_is_an_error() {
        let err = ConfigFile::parse("")
            .unwrap()
            .settings(&Overrides::default())
            .unwrap_err();
        assert!(err.to_string().starts_with("devices:"), "{err}");
    }

    #[test]
    fn unknown_keys_and_bad_types_name_their_key_path() {
        let err = ConfigFile::parse(
            "[devices.camera]\ndevice = \"/dev/video0\"\nwidth = 1280\nheight = 1024\nfsp = 30\n",
        )
        .unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("devices.camera") && text.contains("fsp"),
            "{text}"
        );
        let err = ConfigFile::parse("[store]\nmin_free_mb = \"lots\"\n").unwrap_err();
        assert!(format!("{err:#}").contains("store.min_free_mb"), "{err:#}");
        let err = ConfigFile::parse("[nope]\n").unwrap_err();
        assert!(format!("{err:#}").contains("nope"), "{err:#}");
    }

    #[test]
    fn overrides_win_over_the_file() {
        let file = ConfigFile::parse(
            "[http]\nlisten = \"127.0.0.1:9000\"\n[store]\ndata_dir = \"/srv/rig\"\n\
             [devices.simulated]\nscene = \"sphere\"\nlatency_frames = 2\n",
        )
        .unwrap();
        let s = file.settings(&Overrides::default()).unwrap();
        assert_eq!(s.http.listen.port(), 9000);
        assert_eq!(s.capture.latency_frames, 2);
        let s = file
            .settings(&Overrides {
                listen: Some("127.0.0.1:9100".parse().unwrap()),
                data_dir: Some("/tmp/d".into()),
                scene: Some(Scene::Plane),
                ..Overrides::default()
            })
            .unwrap();
        assert_eq!(s.http.listen.port(), 9100);
        assert_eq!(s.data_dir, PathBuf::from("/tmp/d"));
        assert!(matches!(
            s.devices,
            DeviceSettings::Simulated {
                scene: Scene::Plane,
                ..
            }
        ));
    }

    #[test]
    fn real_devices_need_camera_and_projector_and_exclude_simulation() {
        let camera = "[devices.camera]\ndevice = \"/dev/video0\"\nwidth = 1280\nheight = 1024\n";
        let err = ConfigFile::parse(camera)
            .unwrap()
            .settings(&Overrides::default())
            .unwrap_err();
        assert!(err.to_string().contains("both"), "{err}");
        let both = format!("{camera}[devices.projector]\nconnector = \"HDMI-A-1\"\n");
        let s = ConfigFile::parse(&both)
            .unwrap()
            .settings(&Overrides::default())
            .unwrap();
        assert!(matches!(s.devices, DeviceSettings::Real { .. }));
        let err = ConfigFile::parse(&format!("{both}[devices.simulated]\n"))
            .unwrap()
            .settings(&Overrides::default())
            .unwrap_err();
        assert!(err.to_string().contains("exclusive"), "{err}");
    }

    #[test]
    fn preview_binning_is_checked_against_its_range_and_the_camera_size() {
        let settings = |binning: &str| {
            ConfigFile::parse(&format!(
                "[devices.camera]\ndevice = \"/dev/video0\"\nwidth = 1280\nheight = 1024\n\
                 {binning}[devices.projector]\nconnector = \"HDMI-A-1\"\n"
            ))
            .and_then(|f| f.settings(&Overrides::default()))
        };
        let binning = |s: Settings| match s.devices {
            DeviceSettings::Real { camera, .. } => camera.preview_binning(),
            other => panic!("{other:?}"),
        };
        assert_eq!(binning(settings("").unwrap()), 1);
        for k in [1, 2, 4, 8] {
            let s = settings(&format!("preview_binning = {k}\n")).unwrap();
            assert_eq!(binning(s), k);
        }
        for (k, says) in [
            (0, "outside 1..=8"),
            (16, "outside 1..=8"),
            (3, "does not divide the camera's 1280x1024"),
            (5, "does not divide"),
        ] {
            let err = settings(&format!("preview_binning = {k}\n")).unwrap_err();
            let text = err.to_string();
            assert!(
                text.starts_with("devices.camera.preview_binning") && text.contains(says),
                "{k}: {text}"
            );
        }
        // 1280x1020: 4 divides it, 8 does not.
        let tall = |k: u32| {
            ConfigFile::parse(&format!(
                "[devices.camera]\ndevice = \"/dev/video0\"\nwidth = 1280\nheight = 1020\n\
                 preview_binning = {k}\n[devices.projector]\nconnector = \"HDMI-A-1\"\n"
            ))
            .unwrap()
            .settings(&Overrides::default())
        };
        assert!(tall(4).is_ok());
        assert!(tall(8).is_err());
        let err = settings("preview_binning = -2\n").unwrap_err();
        assert!(
            format!("{err:#}").contains("devices.camera.preview_binning"),
            "{err:#}"
        );
    }

    #[test]
    fn the_shipped_example_parses_into_a_real_booth() {
        let s = ConfigFile::parse(EXAMPLE)
            .unwrap()
            .settings(&Overrides::default())
            .unwrap();
        let DeviceSettings::Real { camera, projector } = &s.devices else {
            panic!("{s:?}")
        };
        assert_eq!(camera.device, PathBuf::from("/dev/rig-camera"));
        assert_eq!(projector.connector, "HDMI-A-1");
        assert_eq!(s.pedal, Some(PathBuf::from("/dev/rig-pedal")));
        assert_eq!(s.data_dir, PathBuf::from("/var/lib/rigd"));
        assert!(s.http.listen.ip().is_loopback());
    }
}
