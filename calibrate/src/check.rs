//! How well a given camera–projector calibration (from a file, another tool, or an earlier
//! run) explains board observations: with every lens parameter and `projector_from_camera`
//! held fixed, only the board poses are fitted, and the reprojection RMS of the camera alone,
//! the projector alone and both together (one pose per view seen by both devices) is
//! reported; then `projector_from_camera` alone is refitted with the lenses still fixed (as
//! after a projector was bumped), to say how far the views would move it. These are the figures OpenCV-based tools print as `cam_error`, `proj_error` and
//! `stereo_error`, so a published calibration can be checked against the views it claims to
//! come from.

use crate::board::BoardSpec;
use crate::device::{ViewObservations, reprojection_residuals, rms};
use crate::geometry::{homography, pose_from_homography, pose_from_params, pose_to_params};
use crate::lm::{BlockModel, solve};
use crate::report::CalibrateError;
use nalgebra::{Point2, Point3};
use rig_calibration::{Calibration, Intrinsics, RigidTransform};
use serde::{Deserialize, Serialize};

/// Reprojection errors of a fixed calibration over a set of board views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationCheck {
    /// Views with camera corners (camera-only fit).
    pub camera_views: usize,
    /// Views with projector corners (projector-only and stereo fits).
    pub projector_views: usize,
    /// Camera RMS with one free board pose per view, px.
    pub camera_rms_px: f64,
    /// Projector RMS with one free board pose per view (in the projector frame), px.
    pub projector_rms_px: f64,
    /// RMS over both devices' corners with one board pose per view shared by both through the
    /// fixed `projector_from_camera`, px.
    pub stereo_rms_px: f64,
    /// `projector_from_camera` refitted to the views with the lenses fixed (`None` without
    /// projector corners).
    pub refitted_projector_from_camera: Option<RigidTransform>,
    /// Stereo RMS with the refitted transform, px.
    pub refitted_stereo_rms_px: f64,
    /// Distance between the given and the refitted translation, mm.
    pub refit_translation_change_mm: f64,
    /// Angle between the given and the refitted rotation, degrees.
    pub refit_rotation_change_deg: f64,
}

/// Board poses (and optionally one device's placement) fitted with the lenses fixed.
struct FixedDevices<'a> {
    /// Lens and device_from_reference per device (the reference is the board pose's frame).
    devices: Vec<(Intrinsics, RigidTransform)>,
    /// The device whose device_from_reference is estimated (the shared parameters).
    free_device: Option<usize>,
    /// `views[v][d]`: observations of device `d` in view `v`.
    views: &'a [Vec<ViewObservations>],
}

impl BlockModel for FixedDevices<'_> {
    fn shared_len(&self) -> usize {
        if self.free_device.is_some() { 6 } else { 0 }
    }
    fn view_count(&self) -> usize {
        self.views.len()
    }
    fn view_len(&self) -> usize {
        6
    }
    fn residual_len(&self, view: usize) -> usize {
        self.views[view]
            .iter()
            .map(|o| 2 * o.board_points.len())
            .sum()
    }
    fn residuals(&self, shared: &[f64], view_params: &[f64], view: usize, out: &mut [f64]) {
        let reference_from_board = pose_from_params(view_params);
        let mut off = 0;
        for (d, ((lens, fixed), obs)) in self.devices.iter().zip(&self.views[view]).enumerate() {
            let n = 2 * obs.board_points.len();
            let free = (self.free_device == Some(d)).then(|| pose_from_params(shared));
            let device_from_reference = free.as_ref().unwrap_or(fixed);
            reprojection_residuals(
                lens,
                &device_from_reference.compose(&reference_from_board),
                &obs.board_points,
                &obs.image_points,
                &mut out[off..off + n],
            );
            off += n;
        }
    }
}

/// A first board pose in the reference frame from the first device's observations (plane
/// homography, distortion ignored).
fn initial_pose(
    lens: &Intrinsics,
    reference_from_device: &RigidTransform,
    obs: &ViewObservations,
) -> Result<RigidTransform, CalibrateError> {
    let plane: Vec<Point2<f64>> = obs
        .board_points
        .iter()
        .map(|p| Point2::new(p.x, p.y))
        .collect();
    homography(&plane, &obs.image_points)
        .and_then(|h| pose_from_homography(&h, &lens.camera_matrix()))
        .map(|device_from_board| reference_from_device.compose(&device_from_board))
        .ok_or_else(|| {
            CalibrateError::Degenerate(format!("view {}: no board pose from its corners", obs.view))
        })
}

/// RMS of the fixed devices over the views, poses fitted; with `free_device`, also that
/// device's fitted device_from_reference (started from its given one).
fn fixed_rms(
    devices: Vec<(Intrinsics, RigidTransform)>,
    free_device: Option<usize>,
    views: &[Vec<ViewObservations>],
    max_iterations: usize,
) -> Result<(f64, Option<RigidTransform>), CalibrateError> {
    let (lens, device_from_reference) = devices[0];
    let reference_from_device = device_from_reference.inverse();
    let mut init = Vec::with_capacity(6 * (views.len() + 1));
    if let Some(d) = free_device {
        init.extend_from_slice(&pose_to_params(&devices[d].1));
    }
    for v in views {
        init.extend_from_slice(&pose_to_params(&initial_pose(
            &lens,
            &reference_from_device,
            &v[0],
        )?));
    }
    let model = FixedDevices {
        devices,
        free_device,
        views,
    };
    let sol = solve(&model, init, max_iterations.max(1));
    let fitted = free_device.map(|_| pose_from_params(&sol.params[..6]));
    Ok((rms(&sol.residuals), fitted))
}

/// Checks `calibration` against board corners: `corners_px[v]` the camera corners of view `v`
/// (row-major, `None`: board not found), `corners_in_projector[v]` their projector
/// coordinates (`None` per corner where not decoded), as [`crate::RigCalibration`] holds them.
/// Views with fewer than 4 corners for a device are left out for that device.
pub fn check_rig_calibration(
    calibration: &Calibration,
    board: &BoardSpec,
    corners_px: &[Option<Vec<Point2<f64>>>],
    corners_in_projector: &[Option<Vec<Option<Point2<f64>>>>],
    max_iterations: usize,
) -> Result<CalibrationCheck, CalibrateError> {
    board.validate()?;
    let board_points = board.corners_in_board();
    let finite = |p: &Point2<f64>| p.x.is_finite() && p.y.is_finite();
    let mut camera_only = Vec::new();
    let mut projector_only = Vec::new();
    let mut both = Vec::new();
    for (view, corners) in corners_px.iter().enumerate() {
        let Some(corners) = corners else { continue };
        if corners.len() != board_points.len() {
            return Err(CalibrateError::InvalidInput(format!(
                "view {view}: {} camera corners, the board has {}",
                corners.len(),
                board_points.len()
            )));
        }
        let (b, c): (Vec<Point3<f64>>, Vec<Point2<f64>>) = board_points
            .iter()
            .zip(corners)
            .filter(|(_, c)| finite(c))
            .map(|(b, c)| (*b, *c))
            .unzip();
        if b.len() < 4 {
            continue;
        }
        let cam = ViewObservations {
            view,
            board_points: b,
            image_points: c,
        };
        camera_only.push(vec![cam.clone()]);
        let in_projector = corners_in_projector.get(view).and_then(Option::as_ref);
        let Some(in_projector) = in_projector else {
            continue;
        };
        let (b, p): (Vec<Point3<f64>>, Vec<Point2<f64>>) = board_points
            .iter()
            .zip(in_projector)
            .filter_map(|(b, p)| p.filter(finite).map(|p| (*b, p)))
            .unzip();
        if b.len() < 4 {
            continue;
        }
        let proj = ViewObservations {
            view,
            board_points: b,
            image_points: p,
        };
        projector_only.push(vec![proj.clone()]);
        both.push(vec![cam, proj]);
    }
    if camera_only.is_empty() {
        return Err(CalibrateError::InvalidInput(
            "no view has camera corners".into(),
        ));
    }
    let identity = RigidTransform::identity();
    let camera = (calibration.camera, identity);
    let (camera_rms_px, _) = fixed_rms(vec![camera], None, &camera_only, max_iterations)?;
    let mut check = CalibrationCheck {
        camera_views: camera_only.len(),
        projector_views: projector_only.len(),
        camera_rms_px,
        projector_rms_px: f64::NAN,
        stereo_rms_px: f64::NAN,
        refitted_projector_from_camera: None,
        refitted_stereo_rms_px: f64::NAN,
        refit_translation_change_mm: f64::NAN,
        refit_rotation_change_deg: f64::NAN,
    };
    if both.is_empty() {
        return Ok(check);
    }
    let given = calibration.projector_from_camera;
    let pair = vec![camera, (calibration.projector, given)];
    (check.projector_rms_px, _) = fixed_rms(
        vec![(calibration.projector, identity)],
        None,
        &projector_only,
        max_iterations,
    )?;
    (check.stereo_rms_px, _) = fixed_rms(pair.clone(), None, &both, max_iterations)?;
    let (refitted_rms, refitted) = fixed_rms(pair, Some(1), &both, max_iterations)?;
    check.refitted_stereo_rms_px = refitted_rms;
    if let Some(r) = refitted {
        check.refit_translation_change_mm = (r.translation_mm - given.translation_mm).norm();
        check.refit_rotation_change_deg =
            (r.rotation.inverse() * given.rotation).angle().to_degrees();
        check.refitted_projector_from_camera = Some(r);
    }
    Ok(check)
}
