//! Camera + projector calibration from board views lit by phase-shift slides along both
//! projector axes: detect the board (in the white frame, or in the fringe modulation),
//! decode projector coordinates, give every corner its projector coordinate (robust local
//! quadratic fit, see `projector`), calibrate camera and projector separately, then refine
//! camera, projector and `projector_from_camera` jointly (stereo bundle adjustment over both
//! devices' reprojection errors).

use crate::board::BoardSpec;
use crate::coverage::{CoverageView, coverage_map};
use crate::detect::{DetectOptions, detect_in_raster};
use crate::device::{
    RejectionPolicy, ViewObservations, calibrate_device, reprojection_residuals, rms, view_errors,
};
use crate::geometry::{mean_transform, pose_from_params, pose_to_params};
use crate::lens::{LensConstraints, LensParameterisation};
use crate::lm::{BlockModel, reciprocal_condition, solve, standard_deviations};
use crate::projector::{ProjectorMaps, fit_corner};
use crate::raster::Raster;
use crate::report::{CalibrateError, DeviceReport, ParameterEstimate, RejectReason, RejectedView};
use image::RgbImage;
use nalgebra::{Point2, Point3};
use rayon::prelude::*;
use rig_calibration::{Calibration, Intrinsics, RigidTransform};
use rig_fringe::{Axis, Codec, DecodeOptions, GrayF32, PatternDescription};
use serde::{Deserialize, Serialize};

/// Options of a camera + projector calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigOptions {
    /// Camera lens constraints.
    pub camera: LensConstraints,
    /// Projector lens constraints.
    pub projector: LensConstraints,
    /// Detector options.
    pub detect: DetectOptions,
    /// Fewest views (≥ 3).
    pub min_views: usize,
    /// Obliquity limit, degrees.
    pub max_obliquity_deg: f64,
    /// Outlier factor over the median view RMS.
    pub outlier_factor: f64,
    /// Outlier floor, px.
    pub outlier_floor_px: f64,
    /// Iteration cap of each solve.
    pub max_iterations: usize,
    /// Decoder modulation threshold (fringe amplitude, normalised grey levels).
    pub min_modulation: f32,
    /// Radius of the local fit around each corner in camera px; `None`: 0.4 squares
    /// (5..=25 px).
    pub corner_fit_radius_px: Option<f64>,
    /// Which decoded pixels of the corner window take part in the local fit.
    #[serde(default)]
    pub corner_fit_pixels: CornerFitPixels,
    /// A view is used for the projector only if at least this fraction of its corners got
    /// projector coordinates.
    pub min_projector_corner_fraction: f64,
    /// What the final joint refinement moves.
    pub joint_refinement: JointRefinement,
}

/// Which decoded pixels around a corner give its projector coordinate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CornerFitPixels {
    /// Decoded pixels with at least half the window's 90th-percentile modulation: the bright
    /// squares (the dark squares' phase is noisier and, next to an edge, pulled towards the
    /// bright side by the camera's blur).
    #[default]
    WellModulated,
    /// Every decoded pixel in the window, dark squares included (SLStudio's selection: all
    /// pixels above its modulation threshold).
    AllDecoded,
}

/// What the final joint (stereo) refinement estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JointRefinement {
    /// Camera and projector lenses, `projector_from_camera` and all board poses together
    /// (stereo bundle adjustment over both devices' reprojection errors).
    #[default]
    Full,
    /// Lenses kept from the separate calibrations; only `projector_from_camera` and the board
    /// poses move (OpenCV `stereoCalibrate` with `CALIB_FIX_INTRINSIC`, as SLStudio does).
    TransformOnly,
}

impl Default for RigOptions {
    fn default() -> Self {
        Self {
            camera: LensConstraints::default(),
            projector: LensConstraints::default(),
            detect: DetectOptions::default(),
            min_views: 3,
            max_obliquity_deg: 70.0,
            outlier_factor: 3.0,
            outlier_floor_px: 1.0,
            max_iterations: 100,
            min_modulation: 0.01,
            corner_fit_radius_px: None,
            corner_fit_pixels: CornerFitPixels::WellModulated,
            min_projector_corner_fraction: 0.75,
            joint_refinement: JointRefinement::Full,
        }
    }
}

impl RigOptions {
    /// SLStudio's procedure (its `CalibratorLocHom`, which wrote the published example
    /// calibration): camera fx = fy, principal point at the centre, k1 only; projector
    /// fx = fy, k1 only; lenses from the separate calibrations, then only
    /// `projector_from_camera` refined jointly ([`JointRefinement::TransformOnly`], OpenCV
    /// `stereoCalibrate` with `CALIB_FIX_INTRINSIC`). Its corner measurement too, as far as
    /// it is not patented: camera corners refined over ±5 px (`cornerSubPix` with a 5×5
    /// half-window), projector coordinates from every pixel within 10 px of the corner whose
    /// shading `3 × amplitude` exceeds 10 grey levels. (SLStudio fits a local homography to
    /// them; the fit here stays the robust local quadratic.)
    pub fn slstudio() -> Self {
        Self {
            camera: LensConstraints::slstudio_camera(),
            projector: LensConstraints::slstudio_projector(),
            detect: DetectOptions {
                refine_half_window_px: Some(5),
                ..DetectOptions::default()
            },
            min_modulation: 10.0 / (3.0 * 255.0),
            corner_fit_radius_px: Some(10.0),
            corner_fit_pixels: CornerFitPixels::AllDecoded,
            joint_refinement: JointRefinement::TransformOnly,
            ..Self::default()
        }
    }

    fn policy(&self) -> Result<RejectionPolicy, CalibrateError> {
        crate::camera::CameraOptions {
            lens: self.camera,
            detect: self.detect.clone(),
            min_views: self.min_views,
            max_obliquity_deg: self.max_obliquity_deg,
            outlier_factor: self.outlier_factor,
            outlier_floor_px: self.outlier_floor_px,
            max_iterations: self.max_iterations,
        }
        .policy()
    }
}

/// One view already decoded: the image to find the board in and the projector coordinate
/// maps (camera-sized; NaN where not decoded).
#[derive(Debug, Clone)]
pub struct DecodedView {
    /// Image showing the board (white frame, or fringe modulation).
    pub board_image: GrayF32,
    /// Projector column per camera pixel.
    pub projector_x: GrayF32,
    /// Projector row per camera pixel.
    pub projector_y: GrayF32,
    /// Fringe modulation per camera pixel (any scale; used relatively).
    pub modulation: GrayF32,
    /// 1 where the decoder trusts the coordinates.
    pub mask: GrayF32,
}

/// The serialisable report of a rig calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RigReport {
    /// The board used.
    pub board: BoardSpec,
    /// Views given.
    pub views_given: usize,
    /// Views in the joint refinement.
    pub views_used: usize,
    /// Camera errors and lens parameters (after the joint refinement).
    pub camera: DeviceReport,
    /// Projector errors and lens parameters (after the joint refinement).
    pub projector: DeviceReport,
    /// RMS over both devices' corner errors of the joint refinement, px.
    pub stereo_rms_px: f64,
    /// `projector_from_camera`: rotation vector `rx ry rz` (degrees) and `tx ty tz` (mm) with
    /// standard deviations.
    pub projector_from_camera: Vec<ParameterEstimate>,
    /// Distance between the camera and projector centres, mm.
    pub baseline_mm: f64,
    /// Rotation angle between camera and projector, degrees.
    pub rotation_deg: f64,
    /// Camera RMS of the camera-only calibration before the joint refinement, px.
    pub camera_only_rms_px: f64,
    /// The camera lens from the camera-only calibration.
    pub camera_only: Intrinsics,
    /// The projector lens from the projector-only calibration.
    pub projector_only: Intrinsics,
    /// Projector RMS of the projector-only calibration before the joint refinement, px.
    pub projector_only_rms_px: f64,
    /// Median robust residual of the local corner fits, projector px (phase noise).
    pub corner_fit_residual_px: f64,
    /// How corner projector coordinates were obtained.
    pub corner_method: String,
    /// Views left out, with reasons.
    pub rejected: Vec<RejectedView>,
}

/// A calibrated camera–projector pair.
#[derive(Debug, Clone)]
pub struct RigCalibration {
    /// Camera, projector and `projector_from_camera`.
    pub calibration: Calibration,
    /// camera_from_board per input view (`None` if not in the joint refinement).
    pub camera_from_board: Vec<Option<RigidTransform>>,
    /// Camera corners per input view (row-major), `None` where not detected.
    pub corners_px: Vec<Option<Vec<Point2<f64>>>>,
    /// Projector coordinates per corner per view (`None` per corner where not decoded).
    pub corners_in_projector: Vec<Option<Vec<Option<Point2<f64>>>>>,
    /// The report.
    pub report: RigReport,
    /// Coverage of the camera image (≤ 480 px on the long side).
    pub camera_coverage: RgbImage,
    /// Coverage of the projector image (≤ 480 px on the long side).
    pub projector_coverage: RgbImage,
}

/// The modulation `(2/N)|Σ I_k e^{iφ_k}|` of the first `steps` frames starting at `first`.
fn modulation_image(frames: &[GrayF32], first: usize, steps: usize) -> GrayF32 {
    let (w, h) = frames[first].dimensions();
    let mut out = GrayF32::new(w, h);
    for (i, o) in out.iter_mut().enumerate() {
        let (mut s, mut c) = (0.0f32, 0.0f32);
        for k in 0..steps {
            let a = std::f32::consts::TAU * k as f32 / steps as f32;
            let v = frames[first + k].as_raw()[i];
            let v = if v.is_finite() { v } else { 0.0 };
            s += v * a.sin();
            c += v * a.cos();
        }
        *o = 2.0 / steps as f32 * (s * s + c * c).sqrt();
    }
    out
}

/// Calibrates camera and projector from captured views: `views[i]` holds the frames of view
/// `i` in the pattern's capture order (`pattern.frame_count()` frames, the white frame first
/// when the pattern has one). The board is detected in the white frame, or else in the
/// modulation of the first frequency of the first axis (SLStudio's "shading").
pub fn calibrate_rig(
    pattern: &PatternDescription,
    views: &[Vec<GrayF32>],
    board: &BoardSpec,
    options: &RigOptions,
) -> Result<RigCalibration, CalibrateError> {
    let decoded = decode_views(pattern, views, options)?;
    let projector = (pattern.projector.width, pattern.projector.height);
    calibrate_rig_views(decoded, projector, board, options)
}

/// Board corners measured in camera and projector as [`calibrate_rig`] measures them, without
/// calibrating: what [`crate::check_rig_calibration`] checks a given calibration against.
#[derive(Debug, Clone, PartialEq)]
pub struct RigCorners {
    /// Camera corners per input view (row-major), `None` where the view was rejected.
    pub corners_px: Vec<Option<Vec<Point2<f64>>>>,
    /// Projector coordinates per corner per view (`None` per corner where not decoded).
    pub corners_in_projector: Vec<Option<Vec<Option<Point2<f64>>>>>,
    /// Views left out, with reasons.
    pub rejected: Vec<RejectedView>,
}

/// Detects the board and fits each corner's projector coordinates in every view (the first
/// half of [`calibrate_rig`], with the same options).
pub fn measure_rig_corners(
    pattern: &PatternDescription,
    views: &[Vec<GrayF32>],
    board: &BoardSpec,
    options: &RigOptions,
) -> Result<RigCorners, CalibrateError> {
    let decoded = decode_views(pattern, views, options)?;
    let (_, per_view) = measure_views(decoded, board, options)?;
    let mut corners = RigCorners {
        corners_px: Vec::new(),
        corners_in_projector: Vec::new(),
        rejected: Vec::new(),
    };
    for (view, measured) in per_view.into_iter().enumerate() {
        match measured {
            Ok(v) => {
                corners.corners_px.push(Some(v.corners));
                corners.corners_in_projector.push(Some(v.in_projector));
            }
            Err(reason) => {
                corners.rejected.push(RejectedView { view, reason });
                corners.corners_px.push(None);
                corners.corners_in_projector.push(None);
            }
        }
    }
    Ok(corners)
}

/// Decodes every view's projector columns and rows and picks its board image.
fn decode_views(
    pattern: &PatternDescription,
    views: &[Vec<GrayF32>],
    options: &RigOptions,
) -> Result<Vec<Result<DecodedView, RejectReason>>, CalibrateError> {
    pattern
        .validate()
        .map_err(|e| CalibrateError::Pattern(e.to_string()))?;
    let Codec::PhaseShift(ps) = &pattern.codec else {
        return Err(CalibrateError::Pattern(format!(
            "codec {} does not code both projector axes; use phase-shift",
            pattern.codec.name()
        )));
    };
    let has = |axis| ps.axes.iter().any(|a| a.axis == axis);
    if !(has(Axis::Columns) && has(Axis::Rows)) {
        return Err(CalibrateError::Pattern(
            "the phase-shift pattern must code both columns and rows".into(),
        ));
    }
    if views.is_empty() {
        return Err(CalibrateError::InvalidInput("no views given".into()));
    }
    let first_axis_frame = ps.axis_first_frames().first().copied().unwrap_or(0);
    let steps0 = ps.axes[0].steps as usize;
    // No coarse-level smoothing: it makes the level-consistency test agree with noisy fine
    // phases, which at this low modulation threshold (dark board squares) then reach the
    // corner fits (on the real SLStudio set one pose went to 1.85 px projector RMS).
    // Nor the phase-shift decoder's spatial checks and fine-level plane fit (tuned on faces).
    let decode_opts = DecodeOptions {
        min_modulation: options.min_modulation,
        smooth_coarse_levels: false,
        mask_discontinuities: false,
        smooth_fine_level: false,
        ..DecodeOptions::default()
    };
    let decoded: Vec<Result<DecodedView, RejectReason>> = views
        .par_iter()
        .map(|frames| {
            let d = rig_fringe::decode(pattern, frames, &decode_opts, &mut ()).map_err(|e| {
                RejectReason::ProjectorNotDecoded {
                    detail: e.to_string(),
                }
            })?;
            let (Some(px), Some(py)) = (d.projector_x, d.projector_y) else {
                return Err(RejectReason::ProjectorNotDecoded {
                    detail: "decoder returned no projector coordinates".into(),
                });
            };
            let board_image = if ps.white_frame {
                frames[0].clone()
            } else {
                modulation_image(frames, first_axis_frame, steps0)
            };
            Ok(DecodedView {
                board_image,
                projector_x: px,
                projector_y: py,
                modulation: d.modulation,
                mask: d.mask,
            })
        })
        .collect();
    Ok(decoded)
}

/// Calibrates from views decoded elsewhere (any codec that gives both projector axes).
/// `projector_size` is (width, height) in projector px.
pub fn calibrate_rig_decoded(
    views: &[DecodedView],
    projector_size: (u32, u32),
    board: &BoardSpec,
    options: &RigOptions,
) -> Result<RigCalibration, CalibrateError> {
    calibrate_rig_views(
        views.iter().cloned().map(Ok).collect(),
        projector_size,
        board,
        options,
    )
}

struct ViewData {
    corners: Vec<Point2<f64>>,
    in_projector: Vec<Option<Point2<f64>>>,
    fit_residuals: Vec<f64>,
    square_px: f64,
}

/// Each view's camera size and measured corners (or why it was rejected).
type MeasuredViews = ((u32, u32), Vec<Result<ViewData, RejectReason>>);

/// Detects the board in each decoded view and fits its corners' projector coordinates.
fn measure_views(
    decoded: Vec<Result<DecodedView, RejectReason>>,
    board: &BoardSpec,
    options: &RigOptions,
) -> Result<MeasuredViews, CalibrateError> {
    board.validate()?;
    let policy = options.policy()?;
    if decoded.is_empty() {
        return Err(CalibrateError::InvalidInput("no views given".into()));
    }
    let size = decoded
        .iter()
        .find_map(|d| d.as_ref().ok().map(|v| v.board_image.dimensions()));
    let Some((cw, ch)) = size else {
        let rejected = decoded
            .into_iter()
            .enumerate()
            .filter_map(|(view, d)| d.err().map(|reason| RejectedView { view, reason }))
            .collect();
        return Err(CalibrateError::TooFewViews {
            usable: 0,
            needed: policy.min_views,
            rejected,
        });
    };
    let per_view: Vec<Result<ViewData, RejectReason>> = decoded
        .into_par_iter()
        .map(|d| {
            let v = d?;
            let dims = [
                v.board_image.dimensions(),
                v.projector_x.dimensions(),
                v.projector_y.dimensions(),
                v.modulation.dimensions(),
                v.mask.dimensions(),
            ];
            if dims.iter().any(|&d| d != (cw, ch)) {
                return Err(RejectReason::InvalidInput {
                    detail: format!("images of the view differ in size from {cw}x{ch}"),
                });
            }
            let det = detect_in_raster(
                &Raster::from_gray_f32(&v.board_image),
                board,
                &options.detect,
            )?;
            let maps = ProjectorMaps {
                width: cw as usize,
                height: ch as usize,
                up: v.projector_x.as_raw(),
                vp: v.projector_y.as_raw(),
                modulation: v.modulation.as_raw(),
                mask: v.mask.as_raw(),
            };
            let radius = options
                .corner_fit_radius_px
                .unwrap_or_else(|| (0.4 * det.square_px).clamp(5.0, 25.0));
            let fits: Vec<_> = det
                .corners_px
                .iter()
                .map(|c| fit_corner(&maps, *c, radius, options.corner_fit_pixels))
                .collect();
            Ok(ViewData {
                in_projector: fits.iter().map(|f| f.map(|f| f.px_in_projector)).collect(),
                fit_residuals: fits.iter().flatten().map(|f| f.residual_px).collect(),
                corners: det.corners_px,
                square_px: det.square_px,
            })
        })
        .collect();
    Ok(((cw, ch), per_view))
}

fn calibrate_rig_views(
    decoded: Vec<Result<DecodedView, RejectReason>>,
    (pw, ph): (u32, u32),
    board: &BoardSpec,
    options: &RigOptions,
) -> Result<RigCalibration, CalibrateError> {
    let policy = options.policy()?;
    let ((cw, ch), per_view) = measure_views(decoded, board, options)?;
    let mut rejected = Vec::new();
    let board_points = board.corners_in_board();
    let mut cam_views = Vec::new();
    let mut proj_obs: Vec<Option<ViewObservations>> = Vec::new();
    let mut corners_px = Vec::new();
    let mut corners_in_projector = Vec::new();
    let mut all_fit_residuals = Vec::new();
    for (view, r) in per_view.into_iter().enumerate() {
        match r {
            Err(reason) => {
                rejected.push(RejectedView { view, reason });
                corners_px.push(None);
                corners_in_projector.push(None);
                proj_obs.push(None);
            }
            Ok(vd) => {
                cam_views.push(ViewObservations {
                    view,
                    board_points: board_points.clone(),
                    image_points: vd.corners.clone(),
                });
                let n_ok = vd.in_projector.iter().flatten().count();
                let frac = n_ok as f64 / board_points.len() as f64;
                let _ = vd.square_px;
                if frac >= options.min_projector_corner_fraction {
                    let (b, p): (Vec<Point3<f64>>, Vec<Point2<f64>>) = board_points
                        .iter()
                        .zip(&vd.in_projector)
                        .filter_map(|(b, p)| p.map(|p| (*b, p)))
                        .unzip();
                    proj_obs.push(Some(ViewObservations {
                        view,
                        board_points: b,
                        image_points: p,
                    }));
                } else {
                    rejected.push(RejectedView {
                        view,
                        reason: RejectReason::ProjectorNotDecoded {
                            detail: format!(
                                "only {n_ok} of {} corners have projector coordinates",
                                board_points.len()
                            ),
                        },
                    });
                    proj_obs.push(None);
                }
                all_fit_residuals.extend(vd.fit_residuals);
                corners_px.push(Some(vd.corners));
                corners_in_projector.push(Some(vd.in_projector));
            }
        }
    }
    // 1. Camera alone.
    let cam_fit = calibrate_device(
        cam_views,
        cw,
        ch,
        &options.camera,
        &policy,
        "camera",
        Vec::new(),
    )
    .map_err(|e| with_rejected(e, &rejected))?;
    rejected.extend(cam_fit.rejected.iter().cloned());
    // 2. Projector alone, over the views the camera kept.
    let proj_views: Vec<ViewObservations> = cam_fit
        .views
        .iter()
        .filter_map(|v| proj_obs[v.view].clone())
        .collect();
    let proj_fit = calibrate_device(
        proj_views,
        pw,
        ph,
        &options.projector,
        &policy,
        "projector",
        Vec::new(),
    )
    .map_err(|e| with_rejected(e, &rejected))?;
    rejected.extend(proj_fit.rejected.iter().cloned());
    // 3. Initial projector_from_camera: mean over views of projector_from_board ∘ board_from_camera.
    let mut stereo_views = Vec::new();
    let mut relative = Vec::new();
    let mut init_poses = Vec::new();
    for (pv, ppose) in proj_fit.views.iter().zip(&proj_fit.poses) {
        let Some(ci) = cam_fit.views.iter().position(|c| c.view == pv.view) else {
            continue;
        };
        let cpose = cam_fit.poses[ci];
        relative.push(ppose.compose(&cpose.inverse()));
        init_poses.push(cpose);
        stereo_views.push(StereoView {
            camera: cam_fit.views[ci].clone(),
            projector: pv.clone(),
        });
    }
    let Some(pfc0) = mean_transform(&relative) else {
        return Err(CalibrateError::TooFewViews {
            usable: 0,
            needed: policy.min_views,
            rejected,
        });
    };
    // 4. Joint refinement.
    let cam_param = LensParameterisation::new(options.camera, cam_fit.lens);
    let proj_param = LensParameterisation::new(options.projector, proj_fit.lens);
    let lenses_free = options.joint_refinement == JointRefinement::Full;
    let model = Stereo {
        cam: cam_param,
        proj: proj_param,
        lenses_free,
        views: &stereo_views,
    };
    let mut init = Vec::new();
    if lenses_free {
        init.extend(cam_param.params_of(&cam_fit.lens));
        init.extend(proj_param.params_of(&proj_fit.lens));
    }
    init.extend_from_slice(&pose_to_params(&pfc0));
    for p in &init_poses {
        init.extend_from_slice(&pose_to_params(p));
    }
    let sol = solve(&model, init, options.max_iterations.max(1));
    let (nc, np) = if lenses_free {
        (cam_param.len(), proj_param.len())
    } else {
        (0, 0)
    };
    let ns = nc + np + 6;
    let (camera, projector) = if lenses_free {
        (
            cam_param.lens_from(&sol.params[..nc]),
            proj_param.lens_from(&sol.params[nc..nc + np]),
        )
    } else {
        (cam_fit.lens, proj_fit.lens)
    };
    let pfc = pose_from_params(&sol.params[nc + np..ns]);
    let poses: Vec<RigidTransform> = (0..stereo_views.len())
        .map(|v| pose_from_params(&sol.params[ns + 6 * v..ns + 6 * v + 6]))
        .collect();
    let rcond = reciprocal_condition(&sol);
    if rcond.is_nan() || rcond <= 1e-16 {
        return Err(CalibrateError::Degenerate(format!(
            "the joint refinement is under-determined (reciprocal condition {rcond:.1e})"
        )));
    }
    let sd = standard_deviations(&sol, ns);
    // Split residuals per device.
    let mut cam_res = Vec::new();
    let mut proj_res = Vec::new();
    let mut off = 0;
    for v in &stereo_views {
        let nc2 = 2 * v.camera.board_points.len();
        let np2 = 2 * v.projector.board_points.len();
        cam_res.extend_from_slice(&sol.residuals[off..off + nc2]);
        proj_res.extend_from_slice(&sol.residuals[off + nc2..off + nc2 + np2]);
        off += nc2 + np2;
    }
    let cam_views: Vec<ViewObservations> = stereo_views.iter().map(|v| v.camera.clone()).collect();
    let proj_views: Vec<ViewObservations> =
        stereo_views.iter().map(|v| v.projector.clone()).collect();
    let proj_poses: Vec<RigidTransform> = poses.iter().map(|p| pfc.compose(p)).collect();
    let cam_errors = view_errors(&cam_views, &poses, &cam_res);
    let proj_errors = view_errors(&proj_views, &proj_poses, &proj_res);
    let estimates = |names: Vec<&'static str>, values: &[f64], sds: &[Option<f64>]| {
        names
            .iter()
            .zip(values)
            .zip(sds)
            .map(|((n, v), s)| ParameterEstimate {
                name: (*n).to_owned(),
                value: *v,
                std_dev: *s,
            })
            .collect::<Vec<_>>()
    };
    let (cam_params, proj_params) = if lenses_free {
        (
            estimates(cam_param.names(), &sol.params[..nc], &sd[..nc]),
            estimates(
                proj_param.names(),
                &sol.params[nc..nc + np],
                &sd[nc..nc + np],
            ),
        )
    } else {
        (cam_fit.parameters.clone(), proj_fit.parameters.clone())
    };
    let deg = 180.0 / std::f64::consts::PI;
    let tf_names = ["rx", "ry", "rz", "tx", "ty", "tz"];
    let tf_params: Vec<ParameterEstimate> = (0..6)
        .map(|i| {
            let scale = if i < 3 { deg } else { 1.0 };
            ParameterEstimate {
                name: tf_names[i].to_owned(),
                value: sol.params[nc + np + i] * scale,
                std_dev: sd[nc + np + i].map(|s| s * scale),
            }
        })
        .collect();
    let cov = |w: u32, h: u32, views: &[ViewObservations], grid: bool| {
        let g = grid.then_some((board.cols as usize, board.rows as usize));
        let cv: Vec<CoverageView<'_>> = views
            .iter()
            .map(|v| CoverageView {
                points: &v.image_points,
                grid: g,
            })
            .collect();
        coverage_map(w, h, &cv)
    };
    let (camera_coverage, cam_summary) = cov(cw, ch, &cam_views, true);
    let full_proj: Vec<bool> = proj_views
        .iter()
        .map(|v| v.image_points.len() == board_points.len())
        .collect();
    let (projector_coverage, proj_summary) = if full_proj.iter().all(|&b| b) {
        cov(pw, ph, &proj_views, true)
    } else {
        cov(pw, ph, &proj_views, false)
    };
    let mut camera_from_board = vec![None; corners_px.len()];
    for (v, p) in stereo_views.iter().zip(&poses) {
        camera_from_board[v.camera.view] = Some(*p);
    }
    let projector_centre_in_camera = pfc.inverse().translation_mm;
    rejected.sort_by_key(|r| r.view);
    let report = RigReport {
        board: *board,
        views_given: corners_px.len(),
        views_used: stereo_views.len(),
        camera: DeviceReport {
            width: cw,
            height: ch,
            rms_px: rms(&cam_res),
            views: cam_errors,
            parameters: cam_params,
            reciprocal_condition: rcond,
            iterations: sol.iterations,
            coverage: cam_summary,
        },
        projector: DeviceReport {
            width: pw,
            height: ph,
            rms_px: rms(&proj_res),
            views: proj_errors,
            parameters: proj_params,
            reciprocal_condition: rcond,
            iterations: sol.iterations,
            coverage: proj_summary,
        },
        stereo_rms_px: rms(&sol.residuals),
        projector_from_camera: tf_params,
        baseline_mm: projector_centre_in_camera.norm(),
        rotation_deg: pfc.rotation.angle() * deg,
        camera_only_rms_px: cam_fit.rms_px,
        camera_only: cam_fit.lens,
        projector_only: proj_fit.lens,
        projector_only_rms_px: proj_fit.rms_px,
        corner_fit_residual_px: crate::detect::median(&mut all_fit_residuals),
        corner_method: format!(
            "robust (Huber-IRLS) local quadratic polynomial fit of decoded projector column and \
             row over {} within the corner window",
            match options.corner_fit_pixels {
                CornerFitPixels::WellModulated => "well-modulated pixels",
                CornerFitPixels::AllDecoded => "all decoded pixels",
            }
        ),
        rejected,
    };
    Ok(RigCalibration {
        calibration: Calibration {
            camera,
            projector,
            projector_from_camera: pfc,
        },
        camera_from_board,
        corners_px,
        corners_in_projector,
        report,
        camera_coverage,
        projector_coverage,
    })
}

fn with_rejected(e: CalibrateError, upstream: &[RejectedView]) -> CalibrateError {
    match e {
        CalibrateError::TooFewViews {
            usable,
            needed,
            mut rejected,
        } => {
            rejected.extend(upstream.iter().cloned());
            rejected.sort_by_key(|r| r.view);
            CalibrateError::TooFewViews {
                usable,
                needed,
                rejected,
            }
        }
        other => other,
    }
}

#[derive(Debug, Clone)]
struct StereoView {
    camera: ViewObservations,
    projector: ViewObservations,
}

/// Shared: camera lens, projector lens, projector_from_camera; per view: camera_from_board.
struct Stereo<'a> {
    cam: LensParameterisation,
    proj: LensParameterisation,
    /// False: the lenses stay at `cam.base` / `proj.base` and only the transform moves.
    lenses_free: bool,
    views: &'a [StereoView],
}

impl BlockModel for Stereo<'_> {
    fn shared_len(&self) -> usize {
        if self.lenses_free {
            self.cam.len() + self.proj.len() + 6
        } else {
            6
        }
    }
    fn view_count(&self) -> usize {
        self.views.len()
    }
    fn view_len(&self) -> usize {
        6
    }
    fn residual_len(&self, view: usize) -> usize {
        let v = &self.views[view];
        2 * (v.camera.board_points.len() + v.projector.board_points.len())
    }
    fn residuals(&self, shared: &[f64], view_params: &[f64], view: usize, out: &mut [f64]) {
        let (cam, proj, nc, np) = if self.lenses_free {
            let (nc, np) = (self.cam.len(), self.proj.len());
            (
                self.cam.lens_from(&shared[..nc]),
                self.proj.lens_from(&shared[nc..nc + np]),
                nc,
                np,
            )
        } else {
            (self.cam.base, self.proj.base, 0, 0)
        };
        let pfc = pose_from_params(&shared[nc + np..nc + np + 6]);
        let cfb = pose_from_params(view_params);
        let pfb = pfc.compose(&cfb);
        let v = &self.views[view];
        let split = 2 * v.camera.board_points.len();
        let (a, b) = out.split_at_mut(split);
        reprojection_residuals(
            &cam,
            &cfb,
            &v.camera.board_points,
            &v.camera.image_points,
            a,
        );
        reprojection_residuals(
            &proj,
            &pfb,
            &v.projector.board_points,
            &v.projector.image_points,
            b,
        );
    }
}
