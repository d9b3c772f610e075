//! Camera-only calibration from plain photos of a checkerboard: detection in every image,
//! then the single-device solver, with a report and a coverage map.

use crate::board::BoardSpec;
use crate::coverage::{CoverageView, coverage_map};
use crate::detect::{DetectOptions, detect_in_raster};
use crate::device::{RejectionPolicy, ViewObservations, calibrate_device};
use crate::lens::LensConstraints;
use crate::raster::Raster;
use crate::report::{CalibrateError, DeviceReport, RejectReason, RejectedView};
use image::{GrayImage, RgbImage};
use nalgebra::Point2;
use rayon::prelude::*;
use rig_calibration::{Intrinsics, RigidTransform};
use rig_fringe::GrayF32;
use serde::{Deserialize, Serialize};

/// Options of a camera calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraOptions {
    /// Which lens parameters are estimated.
    pub lens: LensConstraints,
    /// Detector options.
    pub detect: DetectOptions,
    /// Fewest views to calibrate from (≥ 3).
    pub min_views: usize,
    /// Views whose board is tilted more than this from the line of sight are rejected, degrees.
    pub max_obliquity_deg: f64,
    /// A view is an outlier when its RMS error exceeds this many times the median view RMS …
    pub outlier_factor: f64,
    /// … and also exceeds this, px.
    pub outlier_floor_px: f64,
    /// Iteration cap of each Levenberg–Marquardt solve.
    pub max_iterations: usize,
}

impl Default for CameraOptions {
    fn default() -> Self {
        Self {
            lens: LensConstraints::default(),
            detect: DetectOptions::default(),
            min_views: 3,
            max_obliquity_deg: 70.0,
            outlier_factor: 3.0,
            outlier_floor_px: 1.0,
            max_iterations: 100,
        }
    }
}

impl CameraOptions {
    pub(crate) fn policy(&self) -> Result<RejectionPolicy, CalibrateError> {
        if self.min_views < 3 {
            return Err(CalibrateError::InvalidInput(format!(
                "min_views {} must be at least 3",
                self.min_views
            )));
        }
        if !(self.max_obliquity_deg > 0.0
            && self.outlier_factor > 1.0
            && self.outlier_floor_px >= 0.0)
        {
            return Err(CalibrateError::InvalidInput(
                "rejection limits must be positive (outlier_factor > 1)".into(),
            ));
        }
        Ok(RejectionPolicy {
            min_views: self.min_views,
            max_obliquity_deg: self.max_obliquity_deg,
            outlier_factor: self.outlier_factor,
            outlier_floor_px: self.outlier_floor_px,
            max_iterations: self.max_iterations.max(1),
        })
    }
}

/// The serialisable report of a camera calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraReport {
    /// The board used.
    pub board: BoardSpec,
    /// Views given.
    pub views_given: usize,
    /// Views used in the final solve.
    pub views_used: usize,
    /// Errors, parameters, coverage.
    pub camera: DeviceReport,
    /// Views left out, with reasons.
    pub rejected: Vec<RejectedView>,
}

/// A calibrated camera.
#[derive(Debug, Clone)]
pub struct CameraCalibration {
    /// The lens.
    pub intrinsics: Intrinsics,
    /// camera_from_board per input view (`None` for rejected views).
    pub camera_from_board: Vec<Option<RigidTransform>>,
    /// Detected corners per input view, row-major (`None` where not detected).
    pub corners_px: Vec<Option<Vec<Point2<f64>>>>,
    /// The report.
    pub report: CameraReport,
    /// Coverage map (image down-scaled to ≤ 480 px on its long side).
    pub coverage: RgbImage,
}

/// Calibrates a camera from 8-bit photos of the board.
pub fn calibrate_camera(
    images: &[GrayImage],
    board: &BoardSpec,
    options: &CameraOptions,
) -> Result<CameraCalibration, CalibrateError> {
    let rasters: Vec<Raster> = images.iter().map(Raster::from_gray_u8).collect();
    calibrate_camera_rasters(&rasters, board, options)
}

/// Calibrates a camera from normalised `f32` photos of the board.
pub fn calibrate_camera_f32(
    images: &[GrayF32],
    board: &BoardSpec,
    options: &CameraOptions,
) -> Result<CameraCalibration, CalibrateError> {
    let rasters: Vec<Raster> = images.iter().map(Raster::from_gray_f32).collect();
    calibrate_camera_rasters(&rasters, board, options)
}

fn calibrate_camera_rasters(
    rasters: &[Raster],
    board: &BoardSpec,
    options: &CameraOptions,
) -> Result<CameraCalibration, CalibrateError> {
    board.validate()?;
    let Some(first) = rasters.first() else {
        return Err(CalibrateError::InvalidInput("no images given".into()));
    };
    let (w, h) = (first.width, first.height);
    let mut rejected = Vec::new();
    let detections: Vec<Result<Vec<Point2<f64>>, RejectReason>> = rasters
        .par_iter()
        .map(|r| {
            if (r.width, r.height) != (w, h) {
                return Err(RejectReason::InvalidInput {
                    detail: format!(
                        "{}x{} differs from the first image's {w}x{h}",
                        r.width, r.height
                    ),
                });
            }
            detect_in_raster(r, board, &options.detect)
                .map(|d| d.corners_px)
                .map_err(RejectReason::from)
        })
        .collect();
    let mut corners = Vec::with_capacity(detections.len());
    for (view, d) in detections.into_iter().enumerate() {
        match d {
            Ok(c) => corners.push(Some(c)),
            Err(reason) => {
                rejected.push(RejectedView { view, reason });
                corners.push(None);
            }
        }
    }
    calibrate_camera_from_corners_inner(&corners, w as u32, h as u32, board, options, rejected)
}

/// Calibrates a camera from corners already found (row-major per view, `None` for views
/// without a board), e.g. from another detector.
pub fn calibrate_camera_from_corners(
    corners: &[Option<Vec<Point2<f64>>>],
    width: u32,
    height: u32,
    board: &BoardSpec,
    options: &CameraOptions,
) -> Result<CameraCalibration, CalibrateError> {
    board.validate()?;
    let rejected = corners
        .iter()
        .enumerate()
        .filter(|(_, c)| c.is_none())
        .map(|(view, _)| RejectedView {
            view,
            reason: RejectReason::BoardNotFound {
                detail: "no corners given".into(),
            },
        })
        .collect();
    calibrate_camera_from_corners_inner(corners, width, height, board, options, rejected)
}

fn calibrate_camera_from_corners_inner(
    corners: &[Option<Vec<Point2<f64>>>],
    width: u32,
    height: u32,
    board: &BoardSpec,
    options: &CameraOptions,
    mut rejected: Vec<RejectedView>,
) -> Result<CameraCalibration, CalibrateError> {
    let policy = options.policy()?;
    let board_points = board.corners_in_board();
    let mut views = Vec::new();
    for (view, c) in corners.iter().enumerate() {
        let Some(c) = c else { continue };
        if c.len() != board_points.len() || c.iter().any(|p| !(p.x.is_finite() && p.y.is_finite()))
        {
            rejected.push(RejectedView {
                view,
                reason: RejectReason::InvalidInput {
                    detail: format!(
                        "{} corners given (some not finite?), board has {}",
                        c.len(),
                        board_points.len()
                    ),
                },
            });
            continue;
        }
        views.push(ViewObservations {
            view,
            board_points: board_points.clone(),
            image_points: c.clone(),
        });
    }
    let fit = calibrate_device(
        views,
        width,
        height,
        &options.lens,
        &policy,
        "camera",
        rejected,
    )?;
    let mut camera_from_board = vec![None; corners.len()];
    for (v, p) in fit.views.iter().zip(&fit.poses) {
        camera_from_board[v.view] = Some(*p);
    }
    let grid = Some((board.cols as usize, board.rows as usize));
    let cov_views: Vec<CoverageView<'_>> = fit
        .views
        .iter()
        .map(|v| CoverageView {
            points: &v.image_points,
            grid,
        })
        .collect();
    let (coverage, summary) = coverage_map(width, height, &cov_views);
    let mut rejected = fit.rejected;
    rejected.sort_by_key(|r| r.view);
    let report = CameraReport {
        board: *board,
        views_given: corners.len(),
        views_used: fit.views.len(),
        camera: DeviceReport {
            width,
            height,
            rms_px: fit.rms_px,
            views: fit.view_errors,
            parameters: fit.parameters,
            reciprocal_condition: fit.reciprocal_condition,
            iterations: fit.iterations,
            coverage: summary,
        },
        rejected,
    };
    Ok(CameraCalibration {
        intrinsics: fit.lens,
        camera_from_board,
        corners_px: corners.to_vec(),
        report,
        coverage,
    })
}
