//! Calibration of one device (a camera, or a projector seen as an inverse camera) from
//! board-point ↔ image-point correspondences: homographies → closed-form intrinsics → poses
//! → Levenberg–Marquardt over intrinsics, distortion and poses, with rejection of oblique and
//! outlier views and standard deviations of the lens parameters.

use crate::geometry::{
    board_normal, focal_with_known_centre, homography, obliquity_deg, pose_from_homography,
    pose_from_params, pose_to_params, zhang_intrinsics,
};
use crate::lens::{LensConstraints, LensParameterisation};
use crate::lm::{BlockModel, LmSolution, reciprocal_condition, solve, standard_deviations};
use crate::report::{CalibrateError, ParameterEstimate, RejectReason, RejectedView, ViewError};
use nalgebra::{Point2, Point3};
use rig_calibration::{Distortion, Intrinsics, RigidTransform};

/// Correspondences of one view: board points (mm, z = 0) and where the device sees them.
#[derive(Debug, Clone)]
pub(crate) struct ViewObservations {
    /// Index of the view in the caller's input.
    pub view: usize,
    pub board_points: Vec<Point3<f64>>,
    pub image_points: Vec<Point2<f64>>,
}

/// Rejection policy.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RejectionPolicy {
    pub min_views: usize,
    pub max_obliquity_deg: f64,
    pub outlier_factor: f64,
    pub outlier_floor_px: f64,
    pub max_iterations: usize,
}

/// A calibrated device.
#[derive(Debug, Clone)]
pub(crate) struct DeviceFit {
    pub lens: Intrinsics,
    /// device_from_board per accepted view, in `views` order.
    pub poses: Vec<RigidTransform>,
    /// Accepted observations.
    pub views: Vec<ViewObservations>,
    pub view_errors: Vec<ViewError>,
    pub rms_px: f64,
    pub parameters: Vec<ParameterEstimate>,
    pub rejected: Vec<RejectedView>,
    pub reciprocal_condition: f64,
    pub iterations: usize,
}

/// Reprojection residuals (px) of board points under a lens and pose; points behind the
/// device give a large constant residual so the solver moves away.
pub(crate) fn reprojection_residuals(
    lens: &Intrinsics,
    device_from_board: &RigidTransform,
    board: &[Point3<f64>],
    image: &[Point2<f64>],
    out: &mut [f64],
) {
    for (k, (b, obs)) in board.iter().zip(image).enumerate() {
        let p = device_from_board.apply(b);
        match lens.project(&p) {
            Some(px) if px.x.is_finite() && px.y.is_finite() => {
                out[2 * k] = px.x - obs.x;
                out[2 * k + 1] = px.y - obs.y;
            }
            _ => {
                out[2 * k] = 1e4;
                out[2 * k + 1] = 1e4;
            }
        }
    }
}

struct SingleDevice<'a> {
    param: LensParameterisation,
    views: &'a [ViewObservations],
}

impl BlockModel for SingleDevice<'_> {
    fn shared_len(&self) -> usize {
        self.param.len()
    }
    fn view_count(&self) -> usize {
        self.views.len()
    }
    fn view_len(&self) -> usize {
        6
    }
    fn residual_len(&self, view: usize) -> usize {
        2 * self.views[view].board_points.len()
    }
    fn residuals(&self, shared: &[f64], view_params: &[f64], view: usize, out: &mut [f64]) {
        let lens = self.param.lens_from(shared);
        let pose = pose_from_params(view_params);
        let v = &self.views[view];
        reprojection_residuals(&lens, &pose, &v.board_points, &v.image_points, out);
    }
}

/// Closed-form start: intrinsics (no distortion) and poses.
pub(crate) fn initial_lens(
    views: &[ViewObservations],
    width: u32,
    height: u32,
    constraints: &LensConstraints,
) -> Result<(Intrinsics, Vec<RigidTransform>), CalibrateError> {
    let mut hs = Vec::with_capacity(views.len());
    for v in views {
        let plane: Vec<Point2<f64>> = v
            .board_points
            .iter()
            .map(|p| Point2::new(p.x, p.y))
            .collect();
        let h = homography(&plane, &v.image_points).ok_or_else(|| {
            CalibrateError::Degenerate(format!("view {}: no homography from its corners", v.view))
        })?;
        hs.push(h);
    }
    let (w, h) = (f64::from(width), f64::from(height));
    let same = constraints.fixed_aspect_ratio.is_some();
    let centre = ((w - 1.0) / 2.0, (h - 1.0) / 2.0);
    // Closed forms in decreasing generality; narrow fields of view with noisy corners can
    // make the general ones fail, and a single common focal length is the most robust start
    // (the solver frees the aspect ratio and principal point afterwards if allowed).
    let known_centre = |cx: f64, cy: f64| {
        focal_with_known_centre(&hs, cx, cy, same)
            .or_else(|| focal_with_known_centre(&hs, cx, cy, true))
            .map(|(fx, fy)| (fx, fy, cx, cy))
    };
    let lin = match constraints.fixed_centre(width, height) {
        Some((cx, cy)) => known_centre(cx, cy),
        None => zhang_intrinsics(&hs, w, h)
            .filter(|z| {
                // Accept Zhang only if its principal point is plausible (within the image
                // plus a quarter of it on each side).
                z.cx > -0.25 * w
                    && z.cx < 1.25 * w
                    && z.cy > -0.25 * h
                    && z.cy < 1.25 * h
                    && z.fx > 0.0
                    && z.fy > 0.0
                    && (z.fx / z.fy - 1.0).abs() < 0.2
            })
            .map(|z| (z.fx, z.fy, z.cx, z.cy))
            .or_else(|| known_centre(centre.0, centre.1)),
    };
    let Some((mut fx, mut fy, cx, cy)) = lin else {
        return Err(CalibrateError::Degenerate(
            "the focal length cannot be found from these views: boards parallel to each other \
             (or to the image) give no perspective; tilt the board differently in each view"
                .into(),
        ));
    };
    if let Some(r) = constraints.fixed_aspect_ratio {
        let f = 0.5 * (fx + fy / r);
        fx = f;
        fy = r * f;
    }
    let lens = Intrinsics {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        skew: 0.0,
        distortion: Distortion::NONE,
    };
    let k = lens.camera_matrix();
    let mut poses = Vec::with_capacity(views.len());
    for (v, hm) in views.iter().zip(&hs) {
        let pose = pose_from_homography(hm, &k).ok_or_else(|| {
            CalibrateError::Degenerate(format!("view {}: no pose from its homography", v.view))
        })?;
        poses.push(pose);
    }
    Ok((lens, poses))
}

/// Largest angle between any two board normals, degrees.
pub(crate) fn normal_spread_deg(poses: &[RigidTransform]) -> f64 {
    let mut max: f64 = 0.0;
    for (i, a) in poses.iter().enumerate() {
        for b in &poses[i + 1..] {
            let c = board_normal(a).dot(&board_normal(b)).clamp(-1.0, 1.0);
            max = max.max(c.acos().to_degrees());
        }
    }
    max
}

/// Per-view errors from residuals (2 per point, views in order).
pub(crate) fn view_errors(
    views: &[ViewObservations],
    poses: &[RigidTransform],
    residuals: &[f64],
) -> Vec<ViewError> {
    let mut off = 0;
    let mut out = Vec::with_capacity(views.len());
    for (v, pose) in views.iter().zip(poses) {
        let n = v.board_points.len();
        let r = &residuals[off..off + 2 * n];
        off += 2 * n;
        let mut ss = 0.0;
        let mut max: f64 = 0.0;
        for k in 0..n {
            let e2 = r[2 * k].powi(2) + r[2 * k + 1].powi(2);
            ss += e2;
            max = max.max(e2.sqrt());
        }
        let centre = board_centre(&v.board_points);
        out.push(ViewError {
            view: v.view,
            rms_px: (ss / n.max(1) as f64).sqrt(),
            max_px: max,
            corners: n,
            obliquity_deg: obliquity_deg(pose, &centre),
            distance_mm: pose.apply(&centre).coords.norm(),
        });
    }
    out
}

pub(crate) fn board_centre(points: &[Point3<f64>]) -> Point3<f64> {
    let n = points.len().max(1) as f64;
    Point3::from(
        points
            .iter()
            .fold(nalgebra::Vector3::zeros(), |a, p| a + p.coords)
            / n,
    )
}

pub(crate) fn rms(residuals: &[f64]) -> f64 {
    let n = residuals.len() / 2;
    (residuals.iter().map(|x| x * x).sum::<f64>() / n.max(1) as f64).sqrt()
}

/// The view (index into `errors`) to reject as an outlier, with its limit, if any.
pub(crate) fn worst_outlier(
    errors: &[ViewError],
    policy: &RejectionPolicy,
) -> Option<(usize, f64)> {
    let mut rmss: Vec<f64> = errors.iter().map(|e| e.rms_px).collect();
    let med = crate::detect::median(&mut rmss);
    let limit = (policy.outlier_factor * med).max(policy.outlier_floor_px);
    let (i, worst) = errors
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.rms_px.total_cmp(&b.1.rms_px))?;
    (worst.rms_px > limit).then_some((i, limit))
}

/// Calibrates one device. `views` are the usable observations; `rejected` the views already
/// dropped upstream (detection), carried into the result.
pub(crate) fn calibrate_device(
    mut views: Vec<ViewObservations>,
    width: u32,
    height: u32,
    constraints: &LensConstraints,
    policy: &RejectionPolicy,
    device: &str,
    mut rejected: Vec<RejectedView>,
) -> Result<DeviceFit, CalibrateError> {
    constraints
        .validate()
        .map_err(CalibrateError::InvalidInput)?;
    let too_few = |usable: usize, rejected: &Vec<RejectedView>| CalibrateError::TooFewViews {
        usable,
        needed: policy.min_views,
        rejected: rejected.clone(),
    };
    views.retain(|v| {
        v.board_points.len() >= 4
            && v.image_points
                .iter()
                .all(|p| p.x.is_finite() && p.y.is_finite())
    });
    if views.len() < policy.min_views {
        return Err(too_few(views.len(), &rejected));
    }
    let (lens0, mut poses) = initial_lens(&views, width, height, constraints)?;
    // Oblique views (judged on the closed-form poses).
    let mut k = 0;
    while k < views.len() {
        let angle = obliquity_deg(&poses[k], &board_centre(&views[k].board_points));
        if angle > policy.max_obliquity_deg {
            rejected.push(RejectedView {
                view: views[k].view,
                reason: RejectReason::TooOblique {
                    angle_deg: angle,
                    limit_deg: policy.max_obliquity_deg,
                },
            });
            views.remove(k);
            poses.remove(k);
        } else {
            k += 1;
        }
    }
    if views.len() < policy.min_views {
        return Err(too_few(views.len(), &rejected));
    }
    let spread = normal_spread_deg(&poses);
    if spread < 3.0 {
        return Err(CalibrateError::Degenerate(format!(
            "all board orientations lie within {spread:.1}° of each other; tilt the board \
             differently (±20–40°) between views"
        )));
    }
    let param = LensParameterisation::new(*constraints, lens0);
    let mut init: Vec<f64> = param.params_of(&param.base);
    for p in &poses {
        init.extend_from_slice(&pose_to_params(p));
    }
    loop {
        let model = SingleDevice {
            param,
            views: &views,
        };
        let sol = solve(&model, init.clone(), policy.max_iterations);
        let ns = param.len();
        let lens = param.lens_from(&sol.params[..ns]);
        let poses: Vec<RigidTransform> = (0..views.len())
            .map(|v| pose_from_params(&sol.params[ns + 6 * v..ns + 6 * v + 6]))
            .collect();
        let errors = view_errors(&views, &poses, &sol.residuals);
        if views.len() > policy.min_views
            && let Some((worst, limit)) = worst_outlier(&errors, policy)
        {
            rejected.push(RejectedView {
                view: views[worst].view,
                reason: RejectReason::Outlier {
                    device: device.to_owned(),
                    rms_px: errors[worst].rms_px,
                    limit_px: limit,
                },
            });
            views.remove(worst);
            init = sol.params[..ns].to_vec();
            for (v, p) in poses.iter().enumerate() {
                if v != worst {
                    init.extend_from_slice(&pose_to_params(p));
                }
            }
            continue;
        }
        return finish_fit(&sol, &param, lens, poses, views, errors, rejected);
    }
}

fn finish_fit(
    sol: &LmSolution,
    param: &LensParameterisation,
    lens: Intrinsics,
    poses: Vec<RigidTransform>,
    views: Vec<ViewObservations>,
    view_errors: Vec<ViewError>,
    rejected: Vec<RejectedView>,
) -> Result<DeviceFit, CalibrateError> {
    let ns = param.len();
    let rcond = reciprocal_condition(sol);
    if rcond.is_nan() || rcond <= 1e-16 || !lens.fx.is_finite() || lens.fx <= 0.0 || lens.fy <= 0.0
    {
        return Err(CalibrateError::Degenerate(format!(
            "the views do not determine the lens (reciprocal condition {rcond:.1e}); use more \
             views with varied tilt"
        )));
    }
    let sd = standard_deviations(sol, ns);
    let parameters = param
        .names()
        .iter()
        .zip(&sol.params[..ns])
        .zip(sd)
        .map(|((n, v), s)| ParameterEstimate {
            name: (*n).to_owned(),
            value: *v,
            std_dev: s,
        })
        .collect();
    Ok(DeviceFit {
        lens,
        poses,
        views,
        view_errors,
        rms_px: crate::device::rms(&sol.residuals),
        parameters,
        rejected,
        reciprocal_condition: rcond,
        iterations: sol.iterations,
    })
}
