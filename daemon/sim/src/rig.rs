//! The simulated rig: a calibration (the default booth or any other), camera settings (pixel
//! integration, PSF, response, noise, bit depth, ambient light) and projector settings (gain,
//! gamma, black level).

use crate::SimError;
use crate::capture::BitDepth;
use nalgebra::{Point3, Rotation3, Vector3};
use rig_calibration::{Calibration, Distortion, Intrinsics, RigidTransform};

/// The projector's irradiance falls off with the square of distance; `gain` is defined at this
/// distance from the projector centre (mm).
pub const FALLOFF_REFERENCE_MM: f64 = 600.0;

/// The booth of the issue: camera 1280×1024 at the origin, projector 1280×1024 200 mm to its
/// right (+x), both converging on the point 600 mm in front of the camera, mild barrel
/// distortion on both lenses.
///
/// Camera fx = fy = 2200 px: at 600 mm the image spans 349 × 279 mm, so a face (≈160 × 230 mm)
/// fills most of it (≈840 px tall). Projector fx = fy = 1900 px at ≈632 mm: 426 × 341 mm, so it
/// covers the face and most of the camera's view; λ = 20 projector px is ≈6.6 mm on the face,
/// ≈24 camera px. The projector's principal point is off-centre (cx = 511, an offset-lens
/// projector) so that projector column 480 (the seed pattern's marker band) falls mid-face.
/// The projector is rolled 0.5° so its rows are not exactly epipolar-aligned.
pub fn default_booth() -> Calibration {
    let camera = Intrinsics {
        width: 1280,
        height: 1024,
        fx: 2200.0,
        fy: 2200.0,
        cx: 641.2,
        cy: 510.6,
        skew: 0.0,
        distortion: Distortion {
            k1: -0.05,
            k2: 0.02,
            p1: 0.0005,
            p2: -0.0003,
            k3: 0.0,
        },
    };
    let projector = Intrinsics {
        width: 1280,
        height: 1024,
        fx: 1900.0,
        fy: 1900.0,
        // Off-centre principal point (an offset-lens projector): the seed pattern's marker
        // band, projector column 480, falls mid-face (nose tip ≈ column 470) rather than on
        // the head's left edge as with a centred one (nose ≈ 595).
        cx: 511.0,
        cy: 518.0,
        skew: 0.0,
        distortion: Distortion {
            k1: -0.04,
            k2: 0.01,
            p1: 0.0,
            p2: 0.0,
            k3: 0.0,
        },
    };
    let projector_centre = Point3::new(200.0, 0.0, 0.0);
    let target = Point3::new(0.0, 0.0, 600.0);
    Calibration {
        camera,
        projector,
        projector_from_camera: looking_at(&projector_centre, &target, 0.5_f64.to_radians()),
    }
}

/// `device_from_camera` for a device at `centre` (camera frame) whose optical axis points at
/// `target`, with its y axis as close to the camera's y (down) as possible, then rolled by
/// `roll` radians about its optical axis.
pub fn looking_at(centre: &Point3<f64>, target: &Point3<f64>, roll: f64) -> RigidTransform {
    let z = (target - centre).normalize();
    // x = y_cam × z, normalised; y = z × x (right-handed, y down when z is forward).
    let x = Vector3::y().cross(&z).normalize();
    let y = z.cross(&x);
    let aligned = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]));
    let rotation = Rotation3::from_axis_angle(&Vector3::z_axis(), roll) * aligned;
    RigidTransform {
        rotation,
        translation_mm: -(rotation * centre.coords),
    }
}

/// How the camera turns irradiance into numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSettings {
    /// Subsamples per pixel side: each camera pixel is integrated over an `n × n` grid of rays
    /// (odd `n` puts one on the pixel centre). Used by [`crate::SimRig::trace`].
    pub supersampling: u32,
    /// Gaussian PSF σ in camera pixels (0: none).
    pub psf_sigma_px: f64,
    /// Response gamma γ: normalised output = irradiance^(1/γ) (1: linear sensor).
    pub response_gamma: f64,
    /// Gaussian read noise σ in output DN (digital numbers of the chosen bit depth).
    pub noise_dn: f64,
    /// Output bit depth.
    pub bit_depth: BitDepth,
    /// Ambient irradiance as a fraction of full scale (what a surface of albedo 1 receives
    /// from the room).
    pub ambient: f64,
}

impl Default for CameraSettings {
    /// The test conditions: 8-bit, σ = 2 DN, linear response, PSF σ = 0.6 px, ambient
    /// 0.12 of full scale, 3 × 3 subsamples.
    fn default() -> Self {
        Self {
            supersampling: 3,
            psf_sigma_px: 0.6,
            response_gamma: 1.0,
            noise_dn: 2.0,
            bit_depth: BitDepth::Eight,
            ambient: 0.12,
        }
    }
}

/// How the projector turns slide values into light.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectorSettings {
    /// Irradiance of full white at [`FALLOFF_REFERENCE_MM`] and normal incidence, as a fraction
    /// of the camera's full scale per unit albedo.
    pub gain: f64,
    /// Projector gamma: emitted = black + (1 − black) · slide^gamma (1: linear).
    pub gamma: f64,
    /// Light emitted for slide value 0, as a fraction of full white (projector black is not
    /// black). Nothing is emitted outside the slide.
    pub black_level: f64,
}

impl Default for ProjectorSettings {
    /// Linear, perfectly black, gain 1.15: the brightest skin of the default face under full
    /// white is ≈220 DN at 8 bits, below saturation.
    fn default() -> Self {
        Self {
            gain: 1.15,
            gamma: 1.0,
            black_level: 0.0,
        }
    }
}

/// A simulated camera–projector rig.
#[derive(Debug, Clone, PartialEq)]
pub struct SimRig {
    /// The rig's true geometry (the simulator's calibration is exact by definition).
    pub calibration: Calibration,
    /// Camera settings.
    pub camera: CameraSettings,
    /// Projector settings.
    pub projector: ProjectorSettings,
}

impl Default for SimRig {
    fn default() -> Self {
        Self::default_booth()
    }
}

impl SimRig {
    /// The default booth ([`default_booth`]) with default settings.
    pub fn default_booth() -> Self {
        Self {
            calibration: default_booth(),
            camera: CameraSettings::default(),
            projector: ProjectorSettings::default(),
        }
    }

    /// The projector's centre in the camera frame (mm).
    pub fn projector_centre_in_camera(&self) -> Point3<f64> {
        self.calibration
            .projector_from_camera
            .inverse()
            .origin_in_target()
    }
}

impl CameraSettings {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &'static str, reason: String| Err(SimError::Invalid { field, reason });
        if !(1..=16).contains(&self.supersampling) {
            return bad(
                "supersampling",
                format!("{} outside 1..=16", self.supersampling),
            );
        }
        if !(self.psf_sigma_px.is_finite() && (0.0..=20.0).contains(&self.psf_sigma_px)) {
            return bad(
                "psf_sigma_px",
                format!("{} outside 0..=20", self.psf_sigma_px),
            );
        }
        if !(self.response_gamma.is_finite() && (0.1..=10.0).contains(&self.response_gamma)) {
            return bad("response_gamma", format!("{}", self.response_gamma));
        }
        if !(self.noise_dn.is_finite() && self.noise_dn >= 0.0) {
            return bad("noise_dn", format!("{}", self.noise_dn));
        }
        if !(self.ambient.is_finite() && self.ambient >= 0.0) {
            return bad("ambient", format!("{}", self.ambient));
        }
        Ok(())
    }
}

impl ProjectorSettings {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &'static str, reason: String| Err(SimError::Invalid { field, reason });
        if !(self.gain.is_finite() && self.gain >= 0.0) {
            return bad("gain", format!("{}", self.gain));
        }
        if !(self.gamma.is_finite() && (0.1..=10.0).contains(&self.gamma)) {
            return bad("gamma", format!("{}", self.gamma));
        }
        if !(self.black_level.is_finite() && (0.0..1.0).contains(&self.black_level)) {
            return bad("black_level", format!("{}", self.black_level));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_booth_converges_600_mm_ahead_with_200_mm_baseline() {
        let rig = SimRig::default_booth();
        let c = rig.projector_centre_in_camera();
        assert!((c - Point3::new(200.0, 0.0, 0.0)).norm() < 1e-9, "{c}");
        let target = Point3::new(0.0, 0.0, 600.0);
        let cal = &rig.calibration;
        let in_projector = cal.projector_from_camera.apply(&target);
        let px = cal.projector.project(&in_projector).expect("in front");
        // The projector's principal ray passes through the target (distortion is zero there).
        assert!((px.x - cal.projector.cx).abs() < 1e-9 && (px.y - cal.projector.cy).abs() < 1e-9);
        let cam_px = cal.camera.project(&target).expect("in front");
        assert!((cam_px.x - cal.camera.cx).abs() < 1e-9);
        let det = cal.projector_from_camera.rotation.matrix().determinant();
        assert!((det - 1.0).abs() < 1e-12);
    }
}
