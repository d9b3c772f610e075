//! Closed-form geometry that starts the iterative solvers: normalised-DLT homographies,
//! intrinsics from homographies (Zhang's closed form, and the known-principal-point form
//! for constrained models), board poses from homographies, rotation averaging, and the
//! rotation-vector parameterisation.

use nalgebra::{DMatrix, Matrix3, Point2, Point3, Rotation3, UnitQuaternion, Vector3};
use rig_calibration::RigidTransform;

/// Homography `H` with `px ~ H · (X, Y, 1)` from plane points (board x, y in mm) to image px,
/// by the normalised direct linear transform. `None` when fewer than 4 points or degenerate.
pub(crate) fn homography(plane: &[Point2<f64>], image: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = plane.len();
    if n < 4 || image.len() != n {
        return None;
    }
    let tp = normaliser(plane)?;
    let ti = normaliser(image)?;
    let mut a = DMatrix::<f64>::zeros(2 * n, 9);
    for k in 0..n {
        let p = tp * Vector3::new(plane[k].x, plane[k].y, 1.0);
        let q = ti * Vector3::new(image[k].x, image[k].y, 1.0);
        let (x, y) = (p.x / p.z, p.y / p.z);
        let (u, v) = (q.x / q.z, q.y / q.z);
        let r0 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
        let r1 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
        for c in 0..9 {
            a[(2 * k, c)] = r0[c];
            a[(2 * k + 1, c)] = r1[c];
        }
    }
    let h = smallest_right_singular_vector(&a)?;
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let h = ti.try_inverse()? * hn * tp;
    let s = h[(2, 2)];
    if !s.is_finite() || s.abs() < 1e-15 {
        return None;
    }
    let h = h / s;
    h.iter().all(|v| v.is_finite()).then_some(h)
}

/// Similarity that moves the centroid to 0 and the mean distance to √2.
fn normaliser(pts: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = pts.len() as f64;
    let c = pts
        .iter()
        .fold(Vector3::zeros(), |a, p| a + Vector3::new(p.x, p.y, 0.0))
        / n;
    let d = pts
        .iter()
        .map(|p| ((p.x - c.x).powi(2) + (p.y - c.y).powi(2)).sqrt())
        .sum::<f64>()
        / n;
    if d.is_nan() || d <= 1e-12 {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / d;
    Some(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// Unit vector minimising |A x| (last right singular vector), via the eigen-decomposition of
/// AᵀA (small, symmetric).
pub(crate) fn smallest_right_singular_vector(a: &DMatrix<f64>) -> Option<Vec<f64>> {
    let ata = a.transpose() * a;
    let eig = nalgebra::SymmetricEigen::try_new(ata, 1e-14, 10_000)?;
    let (imin, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    Some(eig.eigenvectors.column(imin).iter().copied().collect())
}

/// Intrinsics found by a closed form: `K` entries.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LinearIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Zhang's closed form with zero skew imposed. Coordinates are normalised by `scale` (about
/// the image size) for conditioning. Needs ≥ 3 views in general position.
pub(crate) fn zhang_intrinsics(
    homographies: &[Matrix3<f64>],
    width: f64,
    height: f64,
) -> Option<LinearIntrinsics> {
    if homographies.len() < 3 {
        return None;
    }
    let s = 2.0 / (width + height);
    let t = Matrix3::new(
        s,
        0.0,
        -0.5 * width * s,
        0.0,
        s,
        -0.5 * height * s,
        0.0,
        0.0,
        1.0,
    );
    let mut rows: Vec<[f64; 6]> = Vec::new();
    let v = |h: &Matrix3<f64>, i: usize, j: usize| -> [f64; 6] {
        let hi = h.column(i);
        let hj = h.column(j);
        [
            hi[0] * hj[0],
            hi[0] * hj[1] + hi[1] * hj[0],
            hi[1] * hj[1],
            hi[2] * hj[0] + hi[0] * hj[2],
            hi[2] * hj[1] + hi[1] * hj[2],
            hi[2] * hj[2],
        ]
    };
    for h in homographies {
        let hn = t * h;
        let hn = hn / hn.norm();
        let v12 = v(&hn, 0, 1);
        let v11 = v(&hn, 0, 0);
        let v22 = v(&hn, 1, 1);
        rows.push(v12);
        rows.push(std::array::from_fn(|k| v11[k] - v22[k]));
    }
    // Zero skew: B12 = 0, weighted strongly.
    rows.push([0.0, 1e3, 0.0, 0.0, 0.0, 0.0]);
    let mut a = DMatrix::<f64>::zeros(rows.len(), 6);
    for (r, row) in rows.iter().enumerate() {
        for c in 0..6 {
            a[(r, c)] = row[c];
        }
    }
    let b = smallest_right_singular_vector(&a)?;
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    let den = b11 * b22 - b12 * b12;
    if den.abs() < 1e-300 || b11.abs() < 1e-300 {
        return None;
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    let alpha2 = lambda / b11;
    let beta2 = lambda * b11 / den;
    if !(alpha2 > 0.0 && beta2 > 0.0) {
        return None;
    }
    let alpha = alpha2.sqrt();
    let beta = beta2.sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    // Undo the normalisation: K = T⁻¹ K'.
    let k = Matrix3::new(alpha, 0.0, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    let k = t.try_inverse()? * k;
    let out = LinearIntrinsics {
        fx: k[(0, 0)],
        fy: k[(1, 1)],
        cx: k[(0, 2)],
        cy: k[(1, 2)],
    };
    [out.fx, out.fy, out.cx, out.cy]
        .iter()
        .all(|v| v.is_finite())
        .then_some(out)
}

/// Focal lengths from homographies with the principal point known (as OpenCV initialises):
/// the two orthogonality constraints per view in the unknowns 1/fx², 1/fy² (or one unknown
/// when `same_focal`). Works from 1–2 views.
pub(crate) fn focal_with_known_centre(
    homographies: &[Matrix3<f64>],
    cx: f64,
    cy: f64,
    same_focal: bool,
) -> Option<(f64, f64)> {
    let t = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let mut ata = nalgebra::Matrix2::<f64>::zeros();
    let mut atb = nalgebra::Vector2::<f64>::zeros();
    for h in homographies {
        let hn = t * h;
        let (h1, h2) = (hn.column(0).into_owned(), hn.column(1).into_owned());
        // Normalise each column's scale so views weigh alike.
        let rows = [
            ([h1.x * h2.x, h1.y * h2.y], -h1.z * h2.z),
            (
                [h1.x * h1.x - h2.x * h2.x, h1.y * h1.y - h2.y * h2.y],
                -(h1.z * h1.z - h2.z * h2.z),
            ),
        ];
        for (a, b) in rows {
            let norm = (a[0] * a[0] + a[1] * a[1]).sqrt().max(1e-300);
            let a = nalgebra::Vector2::new(a[0], a[1]) / norm;
            let b = b / norm;
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    let (ia, ib) = if same_focal {
        let s = ata.sum();
        let r = atb.sum();
        if s.is_nan() || s.abs() <= 1e-300 {
            return None;
        }
        (r / s, r / s)
    } else {
        let x = ata.try_inverse()? * atb;
        (x.x, x.y)
    };
    if !(ia > 0.0 && ib > 0.0) {
        return None;
    }
    let out = (1.0 / ia.sqrt(), 1.0 / ib.sqrt());
    (out.0.is_finite() && out.1.is_finite()).then_some(out)
}

/// Board pose (device_from_board) from a homography and `K` (board z = 0 plane, mm).
pub(crate) fn pose_from_homography(h: &Matrix3<f64>, k: &Matrix3<f64>) -> Option<RigidTransform> {
    let m = k.try_inverse()? * h;
    let (c1, c2, c3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    let mut lambda = 2.0 / (c1.norm() + c2.norm());
    // The board must be in front of the device.
    if c3.z * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = c1 * lambda;
    let r2 = c2 * lambda;
    let r3 = r1.cross(&r2);
    let r = Matrix3::from_columns(&[r1, r2, r3]);
    let rotation = nearest_rotation(&r)?;
    Some(RigidTransform {
        rotation,
        translation_mm: c3 * lambda,
    })
}

/// The rotation nearest (Frobenius) to a 3×3 matrix.
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> Option<Rotation3<f64>> {
    let svd = m.svd(true, true);
    let u = svd.u?;
    let vt = svd.v_t?;
    let mut r = u * vt;
    if r.determinant() < 0.0 {
        let mut u2 = u;
        u2.column_mut(2).neg_mut();
        r = u2 * vt;
    }
    Some(Rotation3::from_matrix_unchecked(r))
}

/// Mean of rigid transforms: chordal rotation mean (quaternion eigen-average) and mean
/// translation.
pub(crate) fn mean_transform(ts: &[RigidTransform]) -> Option<RigidTransform> {
    if ts.is_empty() {
        return None;
    }
    let mut acc = nalgebra::Matrix4::<f64>::zeros();
    let mut t = Vector3::zeros();
    for x in ts {
        let q = UnitQuaternion::from_rotation_matrix(&x.rotation);
        let v = q.coords;
        acc += v * v.transpose();
        t += x.translation_mm;
    }
    let eig = nalgebra::SymmetricEigen::new(acc);
    let (imax, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))?;
    let v = eig.eigenvectors.column(imax).into_owned();
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(v));
    Some(RigidTransform {
        rotation: q.to_rotation_matrix(),
        translation_mm: t / ts.len() as f64,
    })
}

/// A rigid transform as 6 numbers: rotation vector (rad) then translation (mm).
pub(crate) fn pose_to_params(t: &RigidTransform) -> [f64; 6] {
    let r = t.rotation.scaled_axis();
    [
        r.x,
        r.y,
        r.z,
        t.translation_mm.x,
        t.translation_mm.y,
        t.translation_mm.z,
    ]
}

/// Inverse of [`pose_to_params`].
pub(crate) fn pose_from_params(p: &[f64]) -> RigidTransform {
    RigidTransform {
        rotation: Rotation3::new(Vector3::new(p[0], p[1], p[2])),
        translation_mm: Vector3::new(p[3], p[4], p[5]),
    }
}

/// The board's normal (board +z) in device coordinates.
pub(crate) fn board_normal(device_from_board: &RigidTransform) -> Vector3<f64> {
    device_from_board.rotation * Vector3::z()
}

/// Angle (deg) between the board normal and the line of sight to the board's centre.
pub(crate) fn obliquity_deg(device_from_board: &RigidTransform, centre: &Point3<f64>) -> f64 {
    let n = board_normal(device_from_board);
    let c = device_from_board.apply(centre).coords;
    let cosang = (n.dot(&c) / (c.norm() * n.norm())).abs();
    cosang.clamp(0.0, 1.0).acos().to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_recovers_a_projective_map_to_1e_9() {
        let h = Matrix3::new(1.2, 0.1, 300.0, -0.05, 1.1, 200.0, 1e-4, -2e-4, 1.0);
        let plane: Vec<Point2<f64>> = (0..5)
            .flat_map(|i| {
                (0..4).map(move |j| Point2::new(10.0 * f64::from(i), 10.0 * f64::from(j)))
            })
            .collect();
        let img: Vec<Point2<f64>> = plane
            .iter()
            .map(|p| {
                let q = h * Vector3::new(p.x, p.y, 1.0);
                Point2::new(q.x / q.z, q.y / q.z)
            })
            .collect();
        let e = homography(&plane, &img).unwrap();
        assert!((e - h).norm() < 1e-9 * h.norm(), "{e} vs {h}");
    }

    #[test]
    fn pose_params_round_trip() {
        let t = RigidTransform {
            rotation: Rotation3::from_euler_angles(0.3, -0.2, 2.5),
            translation_mm: Vector3::new(1.0, 2.0, 3.0),
        };
        let back = pose_from_params(&pose_to_params(&t));
        assert!((back.rotation.matrix() - t.rotation.matrix()).norm() < 1e-12);
    }
}
