//! The lens model shared by camera and projector: pinhole with skew and Brown–Conrady
//! distortion (k1 k2 p1 p2 k3, OpenCV's order and meaning), and rigid transforms.
//!
//! Pixel coordinates follow OpenCV: (0, 0) is the centre of the top-left pixel.
//! `normalized` coordinates are `(X/Z, Y/Z)` of a point in the device frame, before
//! distortion; `distorted` normalized coordinates are after it.

use nalgebra::{Matrix3, Point2, Point3, Rotation3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Brown–Conrady distortion coefficients, OpenCV order `[k1, k2, p1, p2, k3]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "[f64; 5]", into = "[f64; 5]")]
pub struct Distortion {
    /// Radial r² coefficient.
    pub k1: f64,
    /// Radial r⁴ coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Radial r⁶ coefficient.
    pub k3: f64,
}

impl From<[f64; 5]> for Distortion {
    fn from(c: [f64; 5]) -> Self {
        Self {
            k1: c[0],
            k2: c[1],
            p1: c[2],
            p2: c[3],
            k3: c[4],
        }
    }
}

impl From<Distortion> for [f64; 5] {
    fn from(d: Distortion) -> Self {
        [d.k1, d.k2, d.p1, d.p2, d.k3]
    }
}

impl Distortion {
    /// No distortion.
    pub const NONE: Distortion = Distortion {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };

    /// True when every coefficient is zero.
    pub fn is_none(&self) -> bool {
        *self == Self::NONE
    }

    /// Applies distortion to undistorted normalized coordinates.
    pub fn distort(&self, normalized: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (normalized.x, normalized.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        Vector2::new(xd, yd)
    }

    /// Inverts [`Distortion::distort`] by Newton iteration on the 2×2 Jacobian.
    ///
    /// Converges to ~1e-12 in a few steps for any lens a calibration would accept; returns
    /// `None` when it does not converge (a point far outside the lens's valid field).
    pub fn undistort(&self, distorted: Vector2<f64>) -> Option<Vector2<f64>> {
        if self.is_none() {
            return Some(distorted);
        }
        let mut p = distorted;
        for _ in 0..30 {
            let f = self.distort(p) - distorted;
            if f.norm() < 1e-13 {
                return Some(p);
            }
            let jac = self.jacobian(p);
            let step = jac.try_inverse()? * f;
            p -= step;
            if !p.x.is_finite() || !p.y.is_finite() {
                return None;
            }
        }
        let residual = (self.distort(p) - distorted).norm();
        (residual < 1e-9).then_some(p)
    }

    /// ∂distort/∂(x, y) at undistorted normalized coordinates.
    pub fn jacobian(&self, normalized: Vector2<f64>) -> nalgebra::Matrix2<f64> {
        let (x, y) = (normalized.x, normalized.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d(radial)/d(r2)
        let d_radial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let dxd_dx = radial + x * d_radial * 2.0 * x + 2.0 * self.p1 * y + self.p2 * 6.0 * x;
        let dxd_dy = x * d_radial * 2.0 * y + 2.0 * self.p1 * x + self.p2 * 2.0 * y;
        let dyd_dx = y * d_radial * 2.0 * x + self.p1 * 2.0 * x + 2.0 * self.p2 * y;
        let dyd_dy = radial + y * d_radial * 2.0 * y + self.p1 * 6.0 * y + 2.0 * self.p2 * x;
        nalgebra::Matrix2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy)
    }
}

/// Intrinsics of a camera or projector: image size, focal lengths (px), principal point (px),
/// skew, lens distortion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, in pixels.
    pub fx: f64,
    /// Focal length along y, in pixels.
    pub fy: f64,
    /// Principal point x, in pixels (OpenCV convention).
    pub cx: f64,
    /// Principal point y, in pixels.
    pub cy: f64,
    /// Skew: the camera-matrix entry `K[0][1]`, in pixels (0 for square pixels).
    #[serde(default)]
    pub skew: f64,
    /// Lens distortion `[k1, k2, p1, p2, k3]`.
    #[serde(default)]
    pub distortion: Distortion,
}

impl Intrinsics {
    /// The 3×3 camera matrix K.
    pub fn camera_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        )
    }

    /// Distorted normalized coordinates → pixel.
    pub fn pixel_from_distorted(&self, distorted: Vector2<f64>) -> Point2<f64> {
        Point2::new(
            self.fx * distorted.x + self.skew * distorted.y + self.cx,
            self.fy * distorted.y + self.cy,
        )
    }

    /// Pixel → distorted normalized coordinates (inverse of K).
    pub fn distorted_from_pixel(&self, px: Point2<f64>) -> Vector2<f64> {
        let y = (px.y - self.cy) / self.fy;
        let x = (px.x - self.cx - self.skew * y) / self.fx;
        Vector2::new(x, y)
    }

    /// Undistorted normalized coordinates → pixel (applies distortion).
    pub fn pixel_from_normalized(&self, normalized: Vector2<f64>) -> Point2<f64> {
        self.pixel_from_distorted(self.distortion.distort(normalized))
    }

    /// Pixel → undistorted normalized coordinates; `None` if undistortion does not converge.
    pub fn normalized_from_pixel(&self, px: Point2<f64>) -> Option<Vector2<f64>> {
        self.distortion.undistort(self.distorted_from_pixel(px))
    }

    /// Projects a point in this device's frame (mm) to a pixel; `None` behind the device.
    pub fn project(&self, point: &Point3<f64>) -> Option<Point2<f64>> {
        if point.z <= 0.0 {
            return None;
        }
        Some(self.pixel_from_normalized(Vector2::new(point.x / point.z, point.y / point.z)))
    }

    /// Direction (z = 1, not unit length) of the ray through a pixel, in this device's frame.
    pub fn ray(&self, px: Point2<f64>) -> Option<Vector3<f64>> {
        self.normalized_from_pixel(px)
            .map(|n| Vector3::new(n.x, n.y, 1.0))
    }

    /// True if the pixel lies inside the image (pixel centres 0..width-1, with half a pixel
    /// of border).
    pub fn contains(&self, px: Point2<f64>) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < f64::from(self.width) - 0.5
            && px.y < f64::from(self.height) - 0.5
    }

    /// The same device binned by `k` (each side divided by `k`, same field of view): binned
    /// pixel `i` covers the full pixels `k·i ..= k·i + k − 1`. With pixel centres at integer
    /// coordinates, a full-resolution coordinate `u` is `(u + 0.5) / k − 0.5` in the binned
    /// image, so focal lengths and skew are divided by `k` and the principal point becomes
    /// `(c + 0.5) / k − 0.5`; distortion acts on normalised coordinates and is unchanged. Every
    /// point then projects, in the binned model, to its full-resolution projection mapped
    /// through that formula.
    ///
    /// The size is rounded down when `k` does not divide it: the last `width mod k` columns
    /// (`height mod k` rows), which no binned pixel covers, are dropped; the geometry of the
    /// binned pixels stays exact. Callers that need the whole image check divisibility.
    /// `k = 1` returns the model unchanged.
    pub fn binned(&self, k: u32) -> Result<Intrinsics, BinningError> {
        if k == 0 {
            return Err(BinningError::Zero);
        }
        if k > self.width || k > self.height {
            return Err(BinningError::LargerThanImage {
                binning: k,
                width: self.width,
                height: self.height,
            });
        }
        if k == 1 {
            // Exactly the same model ((c + 0.5) − 0.5 may differ from c in the last bit).
            return Ok(*self);
        }
        let f = f64::from(k);
        Ok(Intrinsics {
            width: self.width / k,
            height: self.height / k,
            fx: self.fx / f,
            fy: self.fy / f,
            cx: (self.cx + 0.5) / f - 0.5,
            cy: (self.cy + 0.5) / f - 0.5,
            skew: self.skew / f,
            distortion: self.distortion,
        })
    }
}

/// Why [`Intrinsics::binned`] cannot bin a device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BinningError {
    /// A binning factor of zero.
    #[error("binning by 0: the factor must be at least 1")]
    Zero,
    /// The factor exceeds a side of the image (the binned image would be empty).
    #[error("binning by {binning} leaves nothing of a {width}x{height} image")]
    LargerThanImage {
        /// The factor asked for.
        binning: u32,
        /// Image width (px).
        width: u32,
        /// Image height (px).
        height: u32,
    },
}

/// A rigid transform `X_to = rotation · X_from + translation_mm`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RigidTransform {
    /// Proper rotation, row-major in JSON.
    #[serde(with = "rotation_rows")]
    pub rotation: Rotation3<f64>,
    /// Translation in millimetres.
    #[serde(with = "vector_array")]
    pub translation_mm: Vector3<f64>,
}

impl RigidTransform {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            rotation: Rotation3::identity(),
            translation_mm: Vector3::zeros(),
        }
    }

    /// Applies the transform to a point.
    pub fn apply(&self, point: &Point3<f64>) -> Point3<f64> {
        self.rotation * point + self.translation_mm
    }

    /// Rotates a direction (no translation).
    pub fn apply_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self {
            rotation,
            translation_mm: -(rotation * self.translation_mm),
        }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &RigidTransform) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation_mm: self.rotation * other.translation_mm + self.translation_mm,
        }
    }

    /// Position of the `from` frame's origin expressed in the `to` frame.
    pub fn origin_in_target(&self) -> Point3<f64> {
        Point3::from(self.translation_mm)
    }
}

mod rotation_rows {
    use nalgebra::{Matrix3, Rotation3};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(r: &Rotation3<f64>, s: S) -> Result<S::Ok, S::Error> {
        let m = r.matrix();
        let rows: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]));
        rows.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Rotation3<f64>, D::Error> {
        let rows = <[[f64; 3]; 3]>::deserialize(d)?;
        let m = Matrix3::from_fn(|i, j| rows[i][j]);
        // Validation (orthonormality, det = +1) happens when a calibration file is checked;
        // here the matrix is taken as written.
        Ok(Rotation3::from_matrix_unchecked(m))
    }
}

mod vector_array {
    use nalgebra::Vector3;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &Vector3<f64>, s: S) -> Result<S::Ok, S::Error> {
        [v.x, v.y, v.z].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vector3<f64>, D::Error> {
        let a = <[f64; 3]>::deserialize(d)?;
        Ok(Vector3::new(a[0], a[1], a[2]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lens() -> Intrinsics {
        Intrinsics {
            width: 1280,
            height: 1024,
            fx: 1500.0,
            fy: 1490.0,
            cx: 640.3,
            cy: 511.7,
            skew: 0.5,
            distortion: Distortion {
                k1: -0.12,
                k2: 0.08,
                p1: 0.001,
                p2: -0.0007,
                k3: -0.01,
            },
        }
    }

    #[test]
    fn undistort_inverts_distort_across_the_image_to_1e_9_px() {
        let cam = lens();
        for v in (0..1024).step_by(64) {
            for u in (0..1280).step_by(64) {
                let px = Point2::new(f64::from(u), f64::from(v));
                let n = cam.normalized_from_pixel(px).expect("converges");
                let back = cam.pixel_from_normalized(n);
                assert!((back - px).norm() < 1e-9, "{px} -> {back}");
            }
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = lens().distortion;
        let p = Vector2::new(0.31, -0.22);
        let j = d.jacobian(p);
        let h = 1e-7;
        let dx =
            (d.distort(p + Vector2::new(h, 0.0)) - d.distort(p - Vector2::new(h, 0.0))) / (2.0 * h);
        let dy =
            (d.distort(p + Vector2::new(0.0, h)) - d.distort(p - Vector2::new(0.0, h))) / (2.0 * h);
        assert!((j.column(0) - dx).norm() < 1e-6);
        assert!((j.column(1) - dy).norm() < 1e-6);
    }

    #[test]
    fn project_then_ray_recovers_direction() {
        let cam = lens();
        let p = Point3::new(-80.0, 45.0, 600.0);
        let px = cam.project(&p).expect("in front");
        let ray = cam.ray(px).expect("converges");
        let scaled = ray * p.z;
        assert!((scaled - p.coords).norm() < 1e-7);
        assert!(cam.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    /// Full-resolution pixel coordinate → binned one, with pixel centres at integer
    /// coordinates (binned pixel `i` covers full pixels `k·i ..= k·i + k − 1`).
    fn to_binned(u: f64, k: u32) -> f64 {
        (u + 0.5) / f64::from(k) - 0.5
    }

    #[test]
    fn a_binned_model_projects_where_the_full_one_does_to_1e_9_px() {
        let cam = lens();
        for k in [1, 2, 3, 4, 8] {
            let binned = cam.binned(k).expect("k fits the image");
            assert_eq!(
                (binned.width, binned.height),
                (1280 / k, 1024 / k),
                "binning {k}"
            );
            for z in [300.0, 600.0, 1500.0] {
                for y in (-200..=200).step_by(50) {
                    for x in (-250..=250).step_by(50) {
                        let p = Point3::new(f64::from(x), f64::from(y), z);
                        let full = cam.project(&p).expect("in front");
                        let got = binned.project(&p).expect("in front");
                        let want = Point2::new(to_binned(full.x, k), to_binned(full.y, k));
                        assert!(
                            (got - want).norm() < 1e-9,
                            "k {k}, {p}: binned {got}, full {full} -> {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn a_binned_pixel_centre_sees_the_centre_of_its_full_pixels() {
        // Binned pixel (0, 0) of a 2-binning covers full pixels 0..=1: its ray is the one
        // through full coordinate (0.5, 0.5); the image corner (-0.5, -0.5) stays the corner.
        let cam = lens();
        let binned = cam.binned(2).expect("k fits the image");
        let centre = binned.ray(Point2::new(0.0, 0.0)).expect("converges");
        let full = cam.ray(Point2::new(0.5, 0.5)).expect("converges");
        assert!((centre - full).norm() * cam.fx < 1e-9, "{centre} vs {full}");
        let corner = binned.ray(Point2::new(-0.5, -0.5)).expect("converges");
        let full_corner = cam.ray(Point2::new(-0.5, -0.5)).expect("converges");
        assert!((corner - full_corner).norm() * cam.fx < 1e-9);
        // The far corner, 1280×1024 full pixels = 640×512 binned ones.
        let far = binned.ray(Point2::new(639.5, 511.5)).expect("converges");
        let full_far = cam.ray(Point2::new(1279.5, 1023.5)).expect("converges");
        assert!((far - full_far).norm() * cam.fx < 1e-9);
    }

    #[test]
    fn binning_refuses_zero_and_factors_beyond_the_image_and_drops_uncovered_columns() {
        let cam = lens();
        assert_eq!(cam.binned(0), Err(BinningError::Zero));
        assert_eq!(
            cam.binned(1025),
            Err(BinningError::LargerThanImage {
                binning: 1025,
                width: 1280,
                height: 1024
            })
        );
        assert_eq!(cam.binned(1), Ok(cam));
        // 1280 / 3 = 426 r 2: the last two full columns (1278, 1279) are not covered; the
        // last binned column still sees full columns 1275..=1277, centred on 1276.
        let third = cam.binned(3).expect("k fits the image");
        assert_eq!((third.width, third.height), (426, 341));
        let last = third.ray(Point2::new(425.0, 340.0)).expect("converges");
        let full = cam.ray(Point2::new(1276.0, 1021.0)).expect("converges");
        assert!((last - full).norm() * cam.fx < 1e-9, "{last} vs {full}");
    }

    #[test]
    fn rigid_inverse_and_compose() {
        let t = RigidTransform {
            rotation: Rotation3::from_euler_angles(0.1, -0.3, 0.05),
            translation_mm: Vector3::new(-200.0, 5.0, 30.0),
        };
        let p = Point3::new(1.0, 2.0, 600.0);
        let back = t.inverse().apply(&t.apply(&p));
        assert!((back - p).norm() < 1e-9);
        let id = t.compose(&t.inverse());
        assert!((id.apply(&p) - p).norm() < 1e-9);
    }
}
