//! Triangulation: depth per camera pixel from the decoded projector column (or row), points and
//! normals. This is the reconstruction's hot path.
//!
//! The camera ray through a pixel (camera distortion removed, precomputed once per calibration)
//! meets the projector's *column surface*: the set of projector rays whose distorted projection
//! lands on column `x'`. Without projector distortion that surface is a plane through the
//! projector centre and the depth has a closed form (DESIGN.md §2 step 7, with skew):
//!
//! With `d = (a, b, 1)` the undistorted camera ray, `q = R d`, `X_p = z q + t`, and the projector
//! pixel `x' = f'_x X_p/Z_p + s' Y_p/Z_p + c'_x`, the column plane is `m · X_p = 0` with
//! `m = (f'_x, s', c'_x − x')`, so `z = −(m · t) / (m · q)`, i.e.
//! `z = (f'_x t_x + s' t_y + c'_x t_z − x' t_z) / ((x' − c'_x) q_z − f'_x q_x − s' q_y)`.
//! Rows use `m = (0, f'_y, c'_y − y')`.
//!
//! With projector distortion the surface is curved. The camera ray projects onto one line of the
//! projector's normalized plane (its epipolar line); along it, a secant iteration finds the
//! undistorted column `w` whose point distorts onto `x'` (to 1e-6 px in maps, 1e-9 px in
//! [`Triangulator::depth_at`]), starting from the previous pixel's solution; the depth is then
//! the closed form for `w`. Intersections behind either device, at a grazing angle (camera ray
//! within 1° of the column plane by default), or beyond the projector lens's valid field (1.25 ×
//! the corners' radius) are rejected (NaN).

use nalgebra::{Matrix3, Point2, Vector2, Vector3};
use rayon::prelude::*;
use thiserror::Error;

use crate::Calibration;
use crate::model::Intrinsics;
use crate::validate::CalibrationError;

/// Default smallest angle between a camera ray and the projector's column (row) plane, in rad
/// (1°). Below it the intersection is too ill-conditioned to trust.
pub const DEFAULT_MIN_INTERSECTION_ANGLE_RAD: f64 = std::f64::consts::PI / 180.0;

/// Secant iterations allowed when refining against projector distortion.
const MAX_REFINE_ITERATIONS: u32 = 16;

/// Residual (px) at which [`Triangulator::depth_at`] stops refining: far below any measurement.
const EXACT_RESIDUAL_PX: f64 = 1e-9;

/// Residual (px) at which depth maps stop refining: below the f32 input's own rounding
/// (half an ulp is 3e-5 px at column 1000), so depth maps lose nothing to it.
const MAP_RESIDUAL_PX: f64 = 1e-6;

/// How far beyond the projector image's corners (as a factor on the undistorted normalized
/// radius) a solution may lie before the lens model is no longer trusted.
const PROJECTOR_FIELD_MARGIN: f64 = 1.25;

/// Why triangulation could not run.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TriangulationError {
    /// The calibration does not pass [`Calibration::validate`].
    #[error("invalid calibration: {0}")]
    InvalidCalibration(#[from] CalibrationError),
    /// The input map does not have one value per camera pixel.
    #[error("input has {actual} values, the camera image has {expected} pixels ({width}×{height})")]
    LengthMismatch {
        /// `width · height` of the camera.
        expected: usize,
        /// Length of the input.
        actual: usize,
        /// Camera width (px).
        width: u32,
        /// Camera height (px).
        height: u32,
    },
    /// The requested minimum intersection angle is outside `(0, π/2)` rad.
    #[error("minimum intersection angle must lie in (0, π/2) rad, got {0}")]
    BadAngle(f64),
}

/// A projector image coordinate as a linear function of distorted normalized projector
/// coordinates: `coordinate = c0 · x_d + c1 · y_d + offset`.
#[derive(Debug, Clone, Copy)]
struct ProjectorAxis {
    c0: f64,
    c1: f64,
    offset: f64,
}

impl ProjectorAxis {
    fn column(projector: &Intrinsics) -> Self {
        Self {
            c0: projector.fx,
            c1: projector.skew,
            offset: projector.cx,
        }
    }

    fn row(projector: &Intrinsics) -> Self {
        Self {
            c0: 0.0,
            c1: projector.fy,
            offset: projector.cy,
        }
    }
}

/// Depth from projector coordinates for one calibration: the camera's undistorted rays per pixel
/// are computed once in [`Triangulator::new`], then every depth map costs a few flops per pixel.
#[derive(Debug, Clone)]
pub struct Triangulator {
    width: u32,
    height: u32,
    /// Undistorted normalized camera coordinates `(a, b)` per pixel, row-major; NaN where the
    /// camera's undistortion does not converge.
    rays: Vec<[f64; 2]>,
    camera: Intrinsics,
    projector: Intrinsics,
    projector_from_camera_rotation: Matrix3<f64>,
    projector_from_camera_translation_mm: Vector3<f64>,
    column_axis: ProjectorAxis,
    row_axis: ProjectorAxis,
    /// Largest squared undistorted normalized radius trusted in the projector (∞ without
    /// distortion: a pinhole is valid everywhere).
    projector_field_radius2: f64,
    min_sin_angle2: f64,
    /// Per-pixel column → undistorted-column fits ([`Triangulator::with_column_table`]).
    column_table: Option<ColumnTable>,
}

impl Triangulator {
    /// Validates the calibration and precomputes the camera's undistorted ray for every pixel.
    pub fn new(calibration: &Calibration) -> Result<Self, TriangulationError> {
        calibration.validate()?;
        let camera = calibration.camera;
        let projector = calibration.projector;
        let (width, height) = (camera.width, camera.height);
        let row_len = width as usize;
        let mut rays = vec![[f64::NAN; 2]; row_len * height as usize];
        rays.par_chunks_mut(row_len)
            .enumerate()
            .for_each(|(y, row)| {
                for (x, ray) in row.iter_mut().enumerate() {
                    let px = Point2::new(x as f64, y as f64);
                    if let Some(n) = camera.normalized_from_pixel(px) {
                        *ray = [n.x, n.y];
                    }
                }
            });
        let projector_field_radius2 = if projector.distortion.is_none() {
            f64::INFINITY
        } else {
            let w = f64::from(projector.width) - 0.5;
            let h = f64::from(projector.height) - 0.5;
            let mut r2 = 0.0_f64;
            for (x, y) in [(-0.5, -0.5), (w, -0.5), (-0.5, h), (w, h)] {
                // Validation has checked that undistortion converges at these corners.
                if let Some(n) = projector.normalized_from_pixel(Point2::new(x, y)) {
                    r2 = r2.max(n.norm_squared());
                }
            }
            r2 * PROJECTOR_FIELD_MARGIN * PROJECTOR_FIELD_MARGIN
        };
        let min_sin = DEFAULT_MIN_INTERSECTION_ANGLE_RAD.sin();
        Ok(Self {
            width,
            height,
            rays,
            camera,
            projector,
            projector_from_camera_rotation: *calibration.projector_from_camera.rotation.matrix(),
            projector_from_camera_translation_mm: calibration.projector_from_camera.translation_mm,
            column_axis: ProjectorAxis::column(&projector),
            row_axis: ProjectorAxis::row(&projector),
            projector_field_radius2,
            min_sin_angle2: min_sin * min_sin,
            column_table: None,
        })
    }

    /// The same triangulator with another minimum angle (rad) between a camera ray and the
    /// projector plane it meets; intersections at a smaller angle give NaN.
    pub fn with_min_intersection_angle(
        mut self,
        angle_rad: f64,
    ) -> Result<Self, TriangulationError> {
        if !(angle_rad > 0.0 && angle_rad < std::f64::consts::FRAC_PI_2) {
            return Err(TriangulationError::BadAngle(angle_rad));
        }
        let s = angle_rad.sin();
        self.min_sin_angle2 = s * s;
        Ok(self)
    }

    /// Precomputes the per-pixel column table (a no-op without projector distortion, where the
    /// closed form is already exact): afterwards [`Triangulator::depth_from_columns`] evaluates
    /// a degree-8 Chebyshev series per pixel instead of searching along the epipolar line.
    /// Every pixel's fit is checked against the exact lens model at 4 × 8 + 1 points spread
    /// along its epipolar line and dropped (the exact solver serves that pixel) unless
    /// depth agrees within [`COLUMN_TABLE_TOLERANCE_MM`] wherever the map gives a depth (in
    /// front of both devices, not grazing at the minimum intersection angle in force when the
    /// table is built; set [`Triangulator::with_min_intersection_angle`] first). Costs 9 exact solves and 33 lens evaluations per
    /// pixel once, and 36 bytes per pixel: worth it when many depth maps are made with one
    /// calibration (the daemon), not for a single one.
    pub fn with_column_table(mut self) -> (Self, ColumnTableReport) {
        if !self.projector_field_radius2.is_finite() {
            self.column_table = None;
            let report = ColumnTableReport {
                tabulated_px: 0,
                exact_px: 0,
                max_verified_error_mm: 0.0,
            };
            return (self, report);
        }
        let lo = -0.5;
        let hi = f64::from(self.projector.width) - 0.5;
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        let axis = self.column_axis;
        let row_len = self.width as usize;
        let mut fits = vec![[f32::NAN; TABLE_COEFFICIENTS]; self.rays.len()];
        let this = &self;
        let rows: Vec<(usize, usize, f64)> = fits
            .par_chunks_mut(row_len)
            .zip(self.rays.par_chunks(row_len))
            .map(|(fit_row, ray_row)| {
                let (mut tabulated, mut exact, mut worst) = (0usize, 0usize, 0.0f64);
                for (fit, &[a, b]) in fit_row.iter_mut().zip(ray_row) {
                    if !(a.is_finite() && b.is_finite()) {
                        continue;
                    }
                    match this.fit_pixel(Vector3::new(a, b, 1.0), axis, mid, half) {
                        Some((coefficients, error_mm)) => {
                            *fit = coefficients;
                            tabulated += 1;
                            worst = worst.max(error_mm);
                        }
                        None => exact += 1,
                    }
                }
                (tabulated, exact, worst)
            })
            .collect();
        let report = rows.iter().fold(
            ColumnTableReport {
                tabulated_px: 0,
                exact_px: 0,
                max_verified_error_mm: 0.0,
            },
            |r, &(t, e, w)| ColumnTableReport {
                tabulated_px: r.tabulated_px + t,
                exact_px: r.exact_px + e,
                max_verified_error_mm: r.max_verified_error_mm.max(w),
            },
        );
        self.column_table = Some(ColumnTable { fits, mid, half });
        (self, report)
    }

    /// Whether depth maps from columns use the precomputed table.
    pub fn has_column_table(&self) -> bool {
        self.column_table.is_some()
    }

    /// Fits one pixel's `w(u) − u` at the Chebyshev–Lobatto nodes and verifies it; the
    /// coefficients and the largest depth error (mm) at the check points, or `None` when a
    /// node has no solution (the ray's epipolar line leaves the lens's valid field) or the
    /// check fails.
    fn fit_pixel(
        &self,
        ray: Vector3<f64>,
        axis: ProjectorAxis,
        mid: f64,
        half: f64,
    ) -> Option<([f32; TABLE_COEFFICIENTS], f64)> {
        let q = self.projector_from_camera_rotation * ray;
        let line = self.epipolar_line(q, axis)?;
        let d = TABLE_DEGREE as f64;
        let solve = |u: f64, hint: &mut RefineHint| -> Option<f64> {
            let solved = self
                .secant(&line, u, axis, EXACT_RESIDUAL_PX, *hint)
                .or_else(|| self.secant(&line, u, axis, EXACT_RESIDUAL_PX, RefineHint::START))?;
            *hint = solved;
            Some(solved.offset_px)
        };
        // Nodes t_k = cos(π k / d), k = 0..=d: both ends included, so the whole segment of the
        // epipolar line between them lies in the (convex) valid field.
        let mut hint = RefineHint::START;
        let mut values = [0.0f64; TABLE_COEFFICIENTS];
        for (k, v) in values.iter_mut().enumerate() {
            let t = (std::f64::consts::PI * k as f64 / d).cos();
            *v = solve(mid + half * t, &mut hint)?;
        }
        // Discrete Chebyshev transform (DCT-I); the end terms are halved in the sum and the
        // first and last coefficients halved once more, so the series is a plain Σ c_j T_j.
        let mut fit = [0.0f32; TABLE_COEFFICIENTS];
        for (j, c) in fit.iter_mut().enumerate() {
            let mut sum = 0.0;
            for (k, v) in values.iter().enumerate() {
                let weight = if k == 0 || k == TABLE_DEGREE {
                    0.5
                } else {
                    1.0
                };
                sum += weight * v * (std::f64::consts::PI * (j * k) as f64 / d).cos();
            }
            let scale = if j == 0 || j == TABLE_DEGREE {
                1.0 / d
            } else {
                2.0 / d
            };
            *c = (sum * scale) as f32;
        }
        // Check between the nodes, in depth where the map gives one. The check runs forwards
        // (no solving): points w along the epipolar line between the end nodes' solutions
        // are distorted to their column u, and the table must give back w at u.
        let table = ColumnTable {
            fits: Vec::new(),
            mid,
            half,
        };
        let t_vec = self.projector_from_camera_translation_mm;
        let depth_for = |w: f64| {
            let m_z = axis.offset - w;
            -(axis.c0 * t_vec.x + axis.c1 * t_vec.y + m_z * t_vec.z)
                / (axis.c0 * q.x + axis.c1 * q.y + m_z * q.z)
        };
        let (w_lo, w_hi) = (mid - half + values[TABLE_DEGREE], mid + half + values[0]);
        let checks = 4 * TABLE_DEGREE;
        let mut worst_mm = 0.0f64;
        for k in 0..=checks {
            let w = w_lo + (w_hi - w_lo) * (k as f64 + 0.5) / (checks + 1) as f64;
            let u = self.distorted_coordinate(&line, w, axis)?;
            let Some(table_w) = table.undistorted_column(&fit, u) else {
                continue;
            };
            let z_exact = depth_for(w);
            let in_front = z_exact > 0.0 && z_exact * q.z + t_vec.z > 0.0;
            // Where the map would return a depth: the grazing test on the measured column's
            // plane, as in `intersect`.
            let m = Vector3::new(axis.c0, axis.c1, axis.offset - u);
            let den = m.dot(&q);
            let grazing_ok = den * den >= self.min_sin_angle2 * m.norm_squared() * q.norm_squared();
            if in_front && grazing_ok && z_exact.is_finite() {
                let error = (depth_for(table_w) - z_exact).abs();
                if error.is_nan() || error > COLUMN_TABLE_TOLERANCE_MM {
                    return None;
                }
                worst_mm = worst_mm.max(error);
            } else if (table_w - w).is_nan() || (table_w - w).abs() > TABLE_TOLERANCE_PX {
                return None;
            }
        }
        Some((fit, worst_mm))
    }

    /// Camera image size `(width, height)` in pixels.
    pub fn camera_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The camera's undistorted ray direction `(a, b, 1)` at pixel `(x, y)`; `None` outside the
    /// image or where undistortion does not converge.
    pub fn camera_ray(&self, x: u32, y: u32) -> Option<Vector3<f64>> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let [a, b] = self.rays[y as usize * self.width as usize + x as usize];
        (a.is_finite() && b.is_finite()).then(|| Vector3::new(a, b, 1.0))
    }

    /// z (mm) per camera pixel (row-major) from the projector column per camera pixel; NaN in →
    /// NaN out; NaN where no valid intersection in front of both devices.
    pub fn depth_from_columns(&self, projector_x: &[f32]) -> Result<Vec<f32>, TriangulationError> {
        self.depth_map(projector_x, self.column_axis)
    }

    /// z (mm) per camera pixel (row-major) from the projector row per camera pixel; NaN in → NaN
    /// out; NaN where no valid intersection in front of both devices.
    pub fn depth_from_rows(&self, projector_y: &[f32]) -> Result<Vec<f32>, TriangulationError> {
        self.depth_map(projector_y, self.row_axis)
    }

    /// Depth at one camera pixel position (sub-pixel allowed) given the projector column — used by
    /// tests and real-data comparisons. The ray is computed exactly (in f64) for this position.
    pub fn depth_at(&self, px_in_camera: Point2<f64>, projector_x: f64) -> Option<f64> {
        let ray = self.camera.ray(px_in_camera)?;
        let mut hint = RefineHint::START;
        self.intersect(
            ray,
            projector_x,
            self.column_axis,
            EXACT_RESIDUAL_PX,
            &mut hint,
        )
    }

    /// Like [`Triangulator::depth_at`], for a projector row.
    pub fn depth_at_row(&self, px_in_camera: Point2<f64>, projector_y: f64) -> Option<f64> {
        let ray = self.camera.ray(px_in_camera)?;
        let mut hint = RefineHint::START;
        self.intersect(
            ray,
            projector_y,
            self.row_axis,
            EXACT_RESIDUAL_PX,
            &mut hint,
        )
    }

    /// The 3-D point (camera frame, mm) at camera pixel `(x, y)` with depth `z_mm`; NaN outside the
    /// image, where the ray is undefined or `z_mm` is NaN.
    pub fn point(&self, x: u32, y: u32, z_mm: f32) -> [f32; 3] {
        match self.camera_ray(x, y) {
            Some(ray) => {
                let z = f64::from(z_mm);
                [(ray.x * z) as f32, (ray.y * z) as f32, z_mm]
            }
            None => [f32::NAN; 3],
        }
    }

    /// 3-D points (camera frame, mm) for a depth map, row-major; NaN where no depth. Entries past
    /// the camera's pixel count (a too-long input) are NaN.
    pub fn points(&self, depth_mm: &[f32]) -> Vec<[f32; 3]> {
        // Each point written once, in parallel (no NaN prefill of the 12-byte grid first).
        let rays = &self.rays;
        (0..depth_mm.len())
            .into_par_iter()
            .with_min_len(4096)
            .map(|i| match rays.get(i) {
                Some(&[a, b]) if depth_mm[i].is_finite() && a.is_finite() && b.is_finite() => {
                    let z_mm = depth_mm[i];
                    let z = f64::from(z_mm);
                    [(a * z) as f32, (b * z) as f32, z_mm]
                }
                _ => [f32::NAN; 3],
            })
            .collect()
    }

    fn depth_map(
        &self,
        coordinates: &[f32],
        axis: ProjectorAxis,
    ) -> Result<Vec<f32>, TriangulationError> {
        let expected = self.rays.len();
        if coordinates.len() != expected {
            return Err(TriangulationError::LengthMismatch {
                expected,
                actual: coordinates.len(),
                width: self.width,
                height: self.height,
            });
        }
        let mut depth = vec![f32::NAN; expected];
        let row_len = self.width as usize;
        let axis_is_columns = axis.c0 != 0.0;
        depth
            .par_chunks_mut(row_len)
            .zip(coordinates.par_chunks(row_len))
            .zip(self.rays.par_chunks(row_len))
            .enumerate()
            .for_each(|(y, ((depth_row, coordinate_row), ray_row))| {
                let pixels = depth_row.iter_mut().zip(coordinate_row).zip(ray_row);
                if let (Some(table), true) = (&self.column_table, axis_is_columns) {
                    let plane = PinholePlanes::new(self, axis);
                    let start = y * row_len;
                    let fits = &table.fits[start..start + ray_row.len()];
                    // Table pass: NaN where there is no fit or the column is outside the table
                    // (and where the depth is invalid); undecoded pixels (NaN) are skipped, so
                    // a partly covered image costs what it covers.
                    for (((z_out, &coordinate), &[a, b]), fit) in pixels.zip(fits) {
                        if coordinate.is_nan() {
                            continue;
                        }
                        let u = f64::from(coordinate);
                        let w = table.undistorted_column_or_nan(fit, u);
                        *z_out = plane.depth_distorted(a, b, u, w) as f32;
                    }
                    // The exact solver for the pixels the table does not cover.
                    let mut hint = RefineHint::START;
                    for (((z_out, &coordinate), &[a, b]), fit) in depth_row
                        .iter_mut()
                        .zip(coordinate_row)
                        .zip(ray_row)
                        .zip(fits)
                    {
                        let u = f64::from(coordinate);
                        if coordinate.is_finite() && !table.covers(fit, u) {
                            let ray = Vector3::new(a, b, 1.0);
                            if let Some(z) =
                                self.intersect(ray, u, axis, MAP_RESIDUAL_PX, &mut hint)
                            {
                                *z_out = z as f32;
                            }
                        }
                    }
                } else if self.projector_field_radius2.is_finite() {
                    let mut hint = RefineHint::START;
                    for ((z_out, &coordinate), &[a, b]) in pixels {
                        if coordinate.is_finite() {
                            let ray = Vector3::new(a, b, 1.0);
                            if let Some(z) = self.intersect(
                                ray,
                                f64::from(coordinate),
                                axis,
                                MAP_RESIDUAL_PX,
                                &mut hint,
                            ) {
                                *z_out = z as f32;
                            }
                        }
                    }
                } else {
                    let plane = PinholePlanes::new(self, axis);
                    for ((z_out, &coordinate), &[a, b]) in pixels {
                        *z_out = plane.depth(a, b, f64::from(coordinate)) as f32;
                    }
                }
            });
        Ok(depth)
    }

    /// Depth along the camera ray `ray = (a, b, 1)` where it meets projector coordinate
    /// `coordinate` on `axis`.
    #[inline]
    fn intersect(
        &self,
        ray: Vector3<f64>,
        coordinate: f64,
        axis: ProjectorAxis,
        tolerance_px: f64,
        hint: &mut RefineHint,
    ) -> Option<f64> {
        let q = self.projector_from_camera_rotation * ray;
        let t = self.projector_from_camera_translation_mm;
        // Normal of the plane through the projector centre holding undistorted coordinate
        // `coordinate`: c0·X + c1·Y + (offset − coordinate)·Z = 0.
        let m = Vector3::new(axis.c0, axis.c1, axis.offset - coordinate);
        let den = m.dot(&q);
        // sin²(angle between ray and plane) = (m·q)² / (|m|² |q|²); NaN fails the test.
        let grazing_ok = den * den >= self.min_sin_angle2 * m.norm_squared() * q.norm_squared();
        if !grazing_ok {
            return None;
        }
        let z = if self.projector_field_radius2.is_finite() {
            self.refine_distorted(q, coordinate, axis, tolerance_px, hint)?
        } else {
            -m.dot(&t) / den
        };
        let z_in_projector = z * q.z + t.z;
        (z > 0.0 && z_in_projector > 0.0).then_some(z)
    }

    /// Refines the depth against projector distortion: finds the undistorted (pinhole) projector
    /// coordinate `w` whose plane the camera ray meets at a point whose *distorted* projection is
    /// `coordinate`, by the secant method on `g(w) = distorted(n(w)) − coordinate`.
    ///
    /// All points of the camera ray project onto one line of the projector's normalized plane,
    /// the epipolar line `l = t × q`; the undistorted coordinate `w` is another line,
    /// `c0 n_x + c1 n_y = w − offset`. Their intersection `n(w)` is affine in `w`, so an
    /// evaluation of `g` costs one distortion and no division; the depth is computed once at
    /// the end.
    ///
    /// `g` is the identity plus the lens's small, smooth distortion. The start is
    /// `w = coordinate + hint.offset_px` with slope `1 / hint.inverse_slope`; along a row of a depth map the
    /// hint is the previous pixel's solution, which usually leaves 2 evaluations. A failure from
    /// a neighbour's hint is retried from the plain start.
    #[inline]
    fn refine_distorted(
        &self,
        q: Vector3<f64>,
        coordinate: f64,
        axis: ProjectorAxis,
        tolerance_px: f64,
        hint: &mut RefineHint,
    ) -> Option<f64> {
        let t = self.projector_from_camera_translation_mm;
        let line = self.epipolar_line(q, axis)?;
        let w = match self.secant(&line, coordinate, axis, tolerance_px, *hint) {
            Some(solved) => {
                *hint = solved;
                coordinate + solved.offset_px
            }
            None if *hint != RefineHint::START => {
                let solved =
                    self.secant(&line, coordinate, axis, tolerance_px, RefineHint::START)?;
                *hint = solved;
                coordinate + solved.offset_px
            }
            None => return None,
        };
        // Depth on the plane of undistorted coordinate w (the closed form).
        let m_z = axis.offset - w;
        let z = -(axis.c0 * t.x + axis.c1 * t.y + m_z * t.z)
            / (axis.c0 * q.x + axis.c1 * q.y + m_z * q.z);
        z.is_finite().then_some(z)
    }

    /// The epipolar line of the camera ray direction `q` (projector frame) in the projector's
    /// normalized plane, parametrised by the undistorted coordinate `w` on `axis`.
    #[inline]
    fn epipolar_line(&self, q: Vector3<f64>, axis: ProjectorAxis) -> Option<EpipolarLine> {
        let t = self.projector_from_camera_translation_mm;
        let epipolar = t.cross(&q);
        let det = axis.c0 * epipolar.y - axis.c1 * epipolar.x;
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let inv_det = 1.0 / det;
        // n(w) = base + w · per_w, from Cramer's rule with s = w − offset.
        let per_w = Vector2::new(epipolar.y * inv_det, -epipolar.x * inv_det);
        let base = Vector2::new(
            (axis.c1 * epipolar.z) * inv_det,
            (-axis.c0 * epipolar.z) * inv_det,
        ) - per_w * axis.offset;
        Some(EpipolarLine { base, per_w })
    }

    /// The distorted projector coordinate on `axis` of the point of `line` with undistorted
    /// coordinate `w`; `None` outside the lens's valid field.
    #[inline(always)]
    fn distorted_coordinate(
        &self,
        line: &EpipolarLine,
        w: f64,
        axis: ProjectorAxis,
    ) -> Option<f64> {
        let n = line.base + line.per_w * w;
        if n.norm_squared() > self.projector_field_radius2 {
            return None;
        }
        let d = self.projector.distortion.distort(n);
        Some(axis.c0 * d.x + axis.c1 * d.y + axis.offset)
    }

    /// Secant iteration on `w` along `line`; returns the converged start for the next pixel
    /// (its `offset_px` is the solution `w − coordinate`).
    #[inline(always)]
    fn secant(
        &self,
        line: &EpipolarLine,
        coordinate: f64,
        axis: ProjectorAxis,
        tolerance_px: f64,
        start: RefineHint,
    ) -> Option<RefineHint> {
        let residual = |w: f64| -> Option<f64> {
            Some(self.distorted_coordinate(line, w, axis)? - coordinate)
        };
        let mut w_previous = coordinate + start.offset_px;
        let mut g_previous = residual(w_previous)?;
        if g_previous.abs() < tolerance_px {
            return Some(start);
        }
        // dw/dg, so each secant step costs one division.
        let mut inverse_slope = start.inverse_slope;
        let mut w = w_previous - g_previous * inverse_slope;
        for _ in 0..MAX_REFINE_ITERATIONS {
            let g = residual(w)?;
            if g.abs() < tolerance_px {
                return Some(RefineHint {
                    offset_px: w - coordinate,
                    inverse_slope,
                });
            }
            inverse_slope = (w - w_previous) / (g - g_previous);
            if inverse_slope == 0.0 || !inverse_slope.is_finite() {
                return None;
            }
            (w_previous, g_previous) = (w, g);
            w -= g * inverse_slope;
        }
        None
    }
}

/// The camera ray's epipolar line in the projector's normalized plane, parametrised by the
/// undistorted projector coordinate `w`: `n(w) = base + w · per_w`.
struct EpipolarLine {
    base: Vector2<f64>,
    per_w: Vector2<f64>,
}

/// Where the secant refinement starts: `w = coordinate + offset_px`, first step with
/// `inverse_slope` (dw/dg).
#[derive(Debug, Clone, Copy, PartialEq)]
struct RefineHint {
    offset_px: f64,
    inverse_slope: f64,
}

impl RefineHint {
    /// The plain start: the pinhole plane of the coordinate itself, slope 1.
    const START: RefineHint = RefineHint {
        offset_px: 0.0,
        inverse_slope: 1.0,
    };
}

/// The closed-form intersection of [`Triangulator::intersect`] without projector distortion,
/// with its per-axis constants hoisted out of the pixel loop: the hot path of depth maps.
struct PinholePlanes {
    /// Columns of `R`: `q = R (a, b, 1) = a r0 + b r1 + r2`.
    r0: Vector3<f64>,
    r1: Vector3<f64>,
    r2: Vector3<f64>,
    t: Vector3<f64>,
    axis: ProjectorAxis,
    /// `c0² + c1²` of the plane normal `m = (c0, c1, offset − coordinate)`.
    c_norm2: f64,
    /// `c0 t_x + c1 t_y + offset t_z`.
    c_dot_t: f64,
    min_sin_angle2: f64,
}

impl PinholePlanes {
    fn new(triangulator: &Triangulator, axis: ProjectorAxis) -> Self {
        let r = &triangulator.projector_from_camera_rotation;
        let t = triangulator.projector_from_camera_translation_mm;
        Self {
            r0: r.column(0).into_owned(),
            r1: r.column(1).into_owned(),
            r2: r.column(2).into_owned(),
            t,
            axis,
            c_norm2: axis.c0 * axis.c0 + axis.c1 * axis.c1,
            c_dot_t: axis.c0 * t.x + axis.c1 * t.y + axis.offset * t.z,
            min_sin_angle2: triangulator.min_sin_angle2,
        }
    }

    /// Depth (mm) along ray `(a, b, 1)` to the plane of `coordinate`; NaN when invalid. Same
    /// tests as [`Triangulator::intersect`].
    #[inline(always)]
    fn depth(&self, a: f64, b: f64, coordinate: f64) -> f64 {
        let q = self.r0 * a + self.r1 * b + self.r2;
        let m_z = self.axis.offset - coordinate;
        let den = self.axis.c0 * q.x + self.axis.c1 * q.y + m_z * q.z;
        let num = coordinate * self.t.z - self.c_dot_t;
        let m_norm2 = self.c_norm2 + m_z * m_z;
        let ray_norm2 = a * a + b * b + 1.0;
        let z = num / den;
        let z_in_projector = z * q.z + self.t.z;
        let valid = den * den >= self.min_sin_angle2 * m_norm2 * ray_norm2
            && z > 0.0
            && z_in_projector > 0.0;
        if valid { z } else { f64::NAN }
    }
}

impl PinholePlanes {
    /// Depth (mm) along ray `(a, b, 1)` for the distorted coordinate `coordinate` whose
    /// undistorted coordinate on this ray is `w`; NaN when invalid. Same tests, in the same
    /// order, as [`Triangulator::intersect`] with projector distortion (the field test is the
    /// table's domain).
    #[inline(always)]
    fn depth_distorted(&self, a: f64, b: f64, coordinate: f64, w: f64) -> f64 {
        let q = self.r0 * a + self.r1 * b + self.r2;
        let ray_norm2 = a * a + b * b + 1.0;
        // Grazing test on the plane of the measured (distorted) coordinate.
        let m_z = self.axis.offset - coordinate;
        let den = self.axis.c0 * q.x + self.axis.c1 * q.y + m_z * q.z;
        let grazing_ok = den * den >= self.min_sin_angle2 * (self.c_norm2 + m_z * m_z) * ray_norm2;
        // Depth on the plane of the undistorted coordinate.
        let m_z = self.axis.offset - w;
        let den = self.axis.c0 * q.x + self.axis.c1 * q.y + m_z * q.z;
        let z = (w * self.t.z - self.c_dot_t) / den;
        let z_in_projector = z * q.z + self.t.z;
        if grazing_ok && z > 0.0 && z_in_projector > 0.0 {
            z
        } else {
            f64::NAN
        }
    }
}

/// Degree of the per-pixel Chebyshev fit of `w(u) − u` (undistorted minus distorted projector
/// column along one camera ray's epipolar line).
const TABLE_DEGREE: usize = 8;

/// Coefficients per pixel.
const TABLE_COEFFICIENTS: usize = TABLE_DEGREE + 1;

/// What the column table is verified to, against the exact solver, per pixel: depth within
/// this (mm) at every verification point with a valid depth.
pub const COLUMN_TABLE_TOLERANCE_MM: f64 = 1e-3;

/// Verification is in depth, but pixels whose rays see no valid depth at a check point are
/// held to this undistorted-column error (px) there instead.
const TABLE_TOLERANCE_PX: f64 = 1e-4;

/// The per-pixel column table: for each camera pixel, the undistorted projector column `w` as
/// a Chebyshev series in the distorted column `u` over the projector image's columns, so a
/// depth map with a distorted projector costs one series evaluation and the pinhole closed
/// form per pixel instead of a secant search. Built and verified once per calibration.
#[derive(Debug, Clone)]
struct ColumnTable {
    /// Chebyshev coefficients of `w(u) − u` in `t = (u − mid) / half`; NaN first coefficient:
    /// no fit for this pixel (the exact solver is used).
    fits: Vec<[f32; TABLE_COEFFICIENTS]>,
    mid: f64,
    half: f64,
}

/// Figures about a column table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColumnTableReport {
    /// Pixels with a verified fit.
    pub tabulated_px: usize,
    /// Pixels with a finite camera ray but no verified fit (the exact solver serves them).
    pub exact_px: usize,
    /// Largest depth difference (mm) from the exact solver at the verification points.
    pub max_verified_error_mm: f64,
}

impl ColumnTable {
    /// The undistorted column for distorted column `u` from a pixel's fit; `None` without a
    /// fit or outside the tabulated columns.
    #[inline(always)]
    fn undistorted_column(&self, fit: &[f32; TABLE_COEFFICIENTS], u: f64) -> Option<f64> {
        self.covers(fit, u)
            .then(|| u + clenshaw(fit, (u - self.mid) / self.half))
    }

    /// Whether the fit exists and `u` lies in the tabulated columns.
    #[inline(always)]
    fn covers(&self, fit: &[f32; TABLE_COEFFICIENTS], u: f64) -> bool {
        !fit[0].is_nan() && (u - self.mid).abs() <= self.half
    }

    /// [`ColumnTable::undistorted_column`] without branches: NaN where it gives `None`.
    #[inline(always)]
    fn undistorted_column_or_nan(&self, fit: &[f32; TABLE_COEFFICIENTS], u: f64) -> f64 {
        let w = u + clenshaw(fit, (u - self.mid) / self.half);
        if (u - self.mid).abs() <= self.half {
            w
        } else {
            f64::NAN
        }
    }
}

/// `Σ c_j T_j(t)` by Clenshaw's recurrence.
#[inline(always)]
fn clenshaw(c: &[f32; TABLE_COEFFICIENTS], t: f64) -> f64 {
    let (mut b1, mut b2) = (0.0f64, 0.0f64);
    for &cj in c[1..].iter().rev() {
        (b1, b2) = (2.0 * t * b1 - b2 + f64::from(cj), b1);
    }
    t * b1 - b2 + f64::from(c[0])
}

/// Unit normals (camera frame) facing the camera, one per point of an organized `width × height`
/// point grid; NaN where undefined (the point or both neighbours along an axis missing): the
/// grid of [`normal_at`].
pub fn normals_from_points(width: u32, height: u32, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let (w, h) = (width as usize, height as usize);
    let mut normals = vec![[f32::NAN; 3]; points.len()];
    if w == 0 || points.len() < w * h {
        return normals;
    }
    let points = &points[..w * h];
    normals[..w * h]
        .par_chunks_mut(w)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, normal) in row.iter_mut().enumerate() {
                if let Some(n) = normal_at(points, w, h, x, y) {
                    *normal = n;
                }
            }
        });
    normals
}

/// The unit normal (camera frame) facing the camera at pixel `(x, y)` of an organized
/// `width × height` point grid (row-major, NaN coordinates = no point); `None` where undefined
/// (no point there, both neighbours along an axis missing, or a degenerate cross product, and
/// outside the grid).
///
/// Tangents are central differences; where the two one-sided differences along an axis differ by
/// more than a factor of 2 in length (a depth jump) the shorter one is used, so normals at the
/// edge of a surface are not bent towards the background. f32 throughout (the points are f32):
/// the differences of neighbouring points lose nothing in f32.
#[inline]
pub fn normal_at(
    points: &[[f32; 3]],
    width: usize,
    height: usize,
    x: usize,
    y: usize,
) -> Option<[f32; 3]> {
    if x >= width || y >= height || points.len() < width * height {
        return None;
    }
    let i = y * width + x;
    let finite = |p: &[f32; 3]| p[0].is_finite() && p[1].is_finite() && p[2].is_finite();
    let pick = |j: Option<usize>| j.map(|j| points[j]).filter(finite);
    let centre = points[i];
    if !finite(&centre) {
        return None;
    }
    let previous_x = pick((x > 0).then(|| i - 1));
    let next_x = pick((x + 1 < width).then_some(i + 1));
    let previous_y = pick((y > 0).then(|| i - width));
    let next_y = pick((y + 1 < height).then_some(i + width));
    let tx = tangent(previous_x, centre, next_x)?;
    let ty = tangent(previous_y, centre, next_y)?;
    let n = cross(tx, ty);
    let length2 = dot(n, n);
    if length2.is_nan() || length2 <= 0.0 {
        return None;
    }
    // Face the camera: the normal points against the viewing ray.
    let sign = if dot(n, centre) > 0.0 { -1.0 } else { 1.0 };
    let scale = sign / length2.sqrt();
    Some([n[0] * scale, n[1] * scale, n[2] * scale])
}

#[inline(always)]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline(always)]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Tangent along one grid axis from the neighbours before and after `centre`.
#[inline(always)]
fn tangent(
    previous: Option<[f32; 3]>,
    centre: [f32; 3],
    next: Option<[f32; 3]>,
) -> Option<[f32; 3]> {
    match (previous, next) {
        (Some(p), Some(n)) => {
            let backward = sub(centre, p);
            let forward = sub(n, centre);
            // Compare squared lengths: |longer| ≤ 2 |shorter| ⇔ |longer|² ≤ 4 |shorter|².
            let (lb, lf) = (dot(backward, backward), dot(forward, forward));
            if lb.max(lf) <= 4.0 * lb.min(lf) {
                let d = sub(n, p);
                Some([0.5 * d[0], 0.5 * d[1], 0.5 * d[2]])
            } else if lb < lf {
                Some(backward)
            } else {
                Some(forward)
            }
        }
        (Some(p), None) => Some(sub(centre, p)),
        (None, Some(n)) => Some(sub(n, centre)),
        (None, None) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Distortion, RigidTransform};
    use nalgebra::{Point3, Rotation3};

    const CAMERA_DISTORTION: Distortion = Distortion {
        k1: -0.12,
        k2: 0.08,
        p1: 0.001,
        p2: -0.0007,
        k3: -0.01,
    };
    const PROJECTOR_DISTORTION: Distortion = Distortion {
        k1: -0.04,
        k2: 0.02,
        p1: 0.0004,
        p2: -0.0006,
        k3: 0.0,
    };

    /// A small camera (so tests run fast) with skew on both devices and an off-centre projector
    /// principal point, like a real projector's.
    fn calibration(camera: Distortion, projector: Distortion) -> Calibration {
        Calibration {
            camera: Intrinsics {
                width: 160,
                height: 128,
                fx: 190.0,
                fy: 188.0,
                cx: 80.3,
                cy: 63.1,
                skew: 0.4,
                distortion: camera,
            },
            projector: Intrinsics {
                width: 228,
                height: 143,
                fx: 250.0,
                fy: 251.0,
                cx: 110.2,
                cy: 120.6,
                skew: -0.3,
                distortion: projector,
            },
            projector_from_camera: RigidTransform {
                // A diagonal baseline, so that both projector columns and rows triangulate.
                rotation: Rotation3::from_euler_angles(-0.18, 0.19, 0.02),
                translation_mm: Vector3::new(-120.0, -110.0, 45.0),
            },
        }
    }

    /// Exact camera-frame surface point of a scene along the camera ray through `px` (f64 ray).
    trait Scene {
        fn hit(&self, ray: Vector3<f64>) -> Option<f64>;
    }

    struct Plane {
        normal: Vector3<f64>,
        through: Point3<f64>,
    }

    impl Scene for Plane {
        fn hit(&self, ray: Vector3<f64>) -> Option<f64> {
            let z = self.normal.dot(&self.through.coords) / self.normal.dot(&ray);
            (z > 0.0).then_some(z)
        }
    }

    struct Sphere {
        centre: Point3<f64>,
        radius_mm: f64,
    }

    impl Scene for Sphere {
        fn hit(&self, ray: Vector3<f64>) -> Option<f64> {
            // |s d − c|² = r², s along d = (a, b, 1), so s is z.
            let a = ray.norm_squared();
            let b = -2.0 * ray.dot(&self.centre.coords);
            let c = self.centre.coords.norm_squared() - self.radius_mm * self.radius_mm;
            let disc = b * b - 4.0 * a * c;
            (disc >= 0.0).then(|| (-b - disc.sqrt()) / (2.0 * a))
        }
    }

    fn tilted_plane() -> Plane {
        Plane {
            normal: Vector3::new(0.15, -0.1, -1.0).normalize(),
            through: Point3::new(10.0, -5.0, 620.0),
        }
    }

    /// For each camera pixel: the exact depth and projector (column, row) of the scene point, or
    /// NaN where the scene misses the pixel or the point is outside the projector image.
    fn ground_truth(
        calibration: &Calibration,
        scene: &dyn Scene,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let cam = &calibration.camera;
        let n = (cam.width * cam.height) as usize;
        let (mut depth, mut columns, mut rows) =
            (vec![f64::NAN; n], vec![f64::NAN; n], vec![f64::NAN; n]);
        for y in 0..cam.height {
            for x in 0..cam.width {
                let i = (y * cam.width + x) as usize;
                let ray = cam
                    .ray(Point2::new(f64::from(x), f64::from(y)))
                    .expect("camera ray");
                let Some(z) = scene.hit(ray) else { continue };
                let in_projector = calibration
                    .projector_from_camera
                    .apply(&Point3::from(ray * z));
                let Some(px) = calibration.projector.project(&in_projector) else {
                    continue;
                };
                if calibration.projector.contains(px) {
                    depth[i] = z;
                    columns[i] = px.x;
                    rows[i] = px.y;
                }
            }
        }
        (depth, columns, rows)
    }

    /// Largest |depth error| (mm) of `depth_at` / `depth_at_row` against ground truth, and the
    /// number of pixels compared.
    fn max_error_exact(
        calibration: &Calibration,
        scene: &dyn Scene,
        rows_axis: bool,
    ) -> (f64, usize) {
        let tri = Triangulator::new(calibration).expect("valid");
        let (depth, columns, rows) = ground_truth(calibration, scene);
        let (mut worst, mut count) = (0.0_f64, 0);
        for (i, &z_true) in depth.iter().enumerate() {
            if z_true.is_nan() {
                continue;
            }
            let px = Point2::new((i % 160) as f64, (i / 160) as f64);
            let z = if rows_axis {
                tri.depth_at_row(px, rows[i])
            } else {
                tri.depth_at(px, columns[i])
            }
            .unwrap_or_else(|| panic!("no depth at {px}"));
            worst = worst.max((z - z_true).abs());
            count += 1;
        }
        (worst, count)
    }

    #[test]
    fn pinhole_plane_and_sphere_depth_exact_to_1e_6_mm() {
        let cal = calibration(Distortion::NONE, Distortion::NONE);
        let sphere = Sphere {
            centre: Point3::new(-20.0, 10.0, 650.0),
            radius_mm: 150.0,
        };
        for scene in [&tilted_plane() as &dyn Scene, &sphere] {
            let (worst, count) = max_error_exact(&cal, scene, false);
            assert!(count > 4_000, "only {count} pixels compared");
            eprintln!("pinhole: max |dz| = {worst:.2e} mm over {count} pixels");
            assert!(worst <= 1e-6, "max |dz| = {worst} mm");
        }
    }

    #[test]
    fn distorted_camera_and_projector_depth_within_1e_6_mm() {
        let cal = calibration(CAMERA_DISTORTION, PROJECTOR_DISTORTION);
        let sphere = Sphere {
            centre: Point3::new(-20.0, 10.0, 650.0),
            radius_mm: 150.0,
        };
        for scene in [&tilted_plane() as &dyn Scene, &sphere] {
            for rows_axis in [false, true] {
                let (worst, count) = max_error_exact(&cal, scene, rows_axis);
                assert!(count > 4_000, "only {count} pixels compared");
                eprintln!("distorted, rows {rows_axis}: max |dz| = {worst:.2e} mm over {count} px");
                // The brief asks for 1e-4 mm; the refinement reaches ~2e-8 mm, so hold it to 1e-6.
                assert!(worst <= 1e-6, "rows {rows_axis}: max |dz| = {worst} mm");
            }
        }
    }

    #[test]
    fn ignoring_projector_distortion_would_be_wrong_by_more_than_0_1_mm() {
        // Guards the refinement test above against a distortion too weak to matter.
        let distorted = calibration(CAMERA_DISTORTION, PROJECTOR_DISTORTION);
        let pinhole = calibration(CAMERA_DISTORTION, Distortion::NONE);
        let tri = Triangulator::new(&pinhole).expect("valid");
        let (depth, columns, _) = ground_truth(&distorted, &tilted_plane());
        let worst = depth
            .iter()
            .zip(&columns)
            .enumerate()
            .filter(|(_, (z, _))| z.is_finite())
            .filter_map(|(i, (z, c))| {
                let px = Point2::new((i % 160) as f64, (i / 160) as f64);
                tri.depth_at(px, *c).map(|d| (d - z).abs())
            })
            .fold(0.0, f64::max);
        assert!(
            worst > 0.1,
            "max |dz| without projector distortion = {worst} mm"
        );
    }

    #[test]
    fn closed_form_matches_design_formula_without_skew() {
        let mut cal = calibration(Distortion::NONE, Distortion::NONE);
        cal.projector.skew = 0.0;
        cal.camera.skew = 0.0;
        let tri = Triangulator::new(&cal).expect("valid");
        let (r, t) = (
            cal.projector_from_camera.rotation.matrix(),
            cal.projector_from_camera.translation_mm,
        );
        let (p, c) = (&cal.projector, &cal.camera);
        for (x, y, xp) in [
            (10.0, 20.0, 50.0),
            (80.0, 64.0, 120.5),
            (150.0, 120.0, 200.0),
        ] {
            let a = (x - c.cx) / c.fx;
            let b = (y - c.cy) / c.fy;
            let design = (p.fx * t.x + t.z * p.cx - t.z * xp)
                / ((xp - p.cx) * (r[(2, 0)] * a + r[(2, 1)] * b + r[(2, 2)])
                    - p.fx * (r[(0, 0)] * a + r[(0, 1)] * b + r[(0, 2)]));
            let z = tri.depth_at(Point2::new(x, y), xp).expect("depth");
            assert!(
                (z - design).abs() < 1e-9 * design.abs(),
                "{z} vs {design} mm"
            );
        }
    }

    #[test]
    fn depth_maps_match_ground_truth_within_f32_rounding() {
        // The f32 maps are bounded by rounding the input coordinate to f32 (half an ulp, in px,
        // times ∂z/∂coordinate in mm/px: large on this low-resolution test rig) plus rounding z
        // to f32 (half an ulp in mm); allow twice that sum plus 1e-6 mm.
        let cal = calibration(CAMERA_DISTORTION, PROJECTOR_DISTORTION);
        let tri = Triangulator::new(&cal).expect("valid");
        let (depth, columns, rows) = ground_truth(&cal, &tilted_plane());
        let half_ulp = |v: f64| f64::from((v as f32).abs()) * f64::from(f32::EPSILON) * 0.5;
        for (exact, from_rows) in [(&columns, false), (&rows, true)] {
            let coords: Vec<f32> = exact.iter().map(|&c| c as f32).collect();
            let map = if from_rows {
                tri.depth_from_rows(&coords)
            } else {
                tri.depth_from_columns(&coords)
            }
            .expect("lengths match");
            let (mut compared, mut worst) = (0, 0.0_f64);
            for (i, (z, z_true)) in map.iter().zip(&depth).enumerate() {
                if z_true.is_nan() {
                    assert!(z.is_nan());
                    continue;
                }
                let px = Point2::new((i % 160) as f64, (i / 160) as f64);
                let at = |c: f64| {
                    if from_rows {
                        tri.depth_at_row(px, c)
                    } else {
                        tri.depth_at(px, c)
                    }
                    .expect("depth")
                };
                let dz_per_px = (at(exact[i] + 1e-3) - at(exact[i] - 1e-3)).abs() / 2e-3;
                let bound = 2.0 * (dz_per_px * half_ulp(exact[i]) + half_ulp(*z_true)) + 1e-6;
                let error = (f64::from(*z) - z_true).abs();
                assert!(error <= bound, "{z} vs {z_true} mm, bound {bound} mm");
                worst = worst.max(error);
                compared += 1;
            }
            assert!(compared > 10_000);
            eprintln!("rows {from_rows}: max |dz| = {worst:.2e} mm over {compared} pixels");
        }
    }

    /// A booth-like rig at half the booth's camera resolution: 640×512 camera (f 750 px), a
    /// 1280×800 projector (f 1800 px, principal point near the bottom edge as on real
    /// projectors), 180 mm baseline converging at ~600 mm.
    fn booth_like(projector_distortion: Distortion) -> Calibration {
        Calibration {
            camera: Intrinsics {
                width: 640,
                height: 512,
                fx: 750.0,
                fy: 750.0,
                cx: 319.5,
                cy: 255.5,
                skew: 0.0,
                distortion: CAMERA_DISTORTION,
            },
            projector: Intrinsics {
                width: 1280,
                height: 800,
                fx: 1800.0,
                fy: 1800.0,
                cx: 640.0,
                cy: 780.0,
                skew: 0.0,
                distortion: projector_distortion,
            },
            projector_from_camera: RigidTransform {
                rotation: Rotation3::from_euler_angles(0.02, 0.25, 0.01),
                translation_mm: Vector3::new(-180.0, 5.0, 30.0),
            },
        }
    }

    #[test]
    fn column_table_agrees_with_the_exact_solver_within_1e_3_mm() {
        // Every pixel × 33 columns across the projector, plus a tilted plane's and a sphere's
        // true columns: the table's depth against the exact solver's (both f32 maps; their own
        // f32 rounding of z, ≤ 3e-5 mm at 600 mm, is inside the tolerance). Depths compared up
        // to 5 m.
        // (distortion, smallest tabulated fraction: the rest is served by the exact solver).
        for (projector_distortion, min_tabulated) in [
            (PROJECTOR_DISTORTION, 0.99),
            // Three times the real SLStudio projector's k1 (−0.031), with tangential terms.
            (
                Distortion {
                    k1: -0.1,
                    k2: 0.03,
                    p1: 0.001,
                    p2: -0.0015,
                    k3: 0.0,
                },
                0.8,
            ),
        ] {
            let cal = booth_like(projector_distortion);
            let exact = Triangulator::new(&cal).expect("valid");
            let (table, report) = exact.clone().with_column_table();
            assert!(table.has_column_table());
            let pixels = (cal.camera.width * cal.camera.height) as usize;
            assert_eq!(report.tabulated_px + report.exact_px, pixels);
            assert!(report.max_verified_error_mm <= COLUMN_TABLE_TOLERANCE_MM);
            let mut inputs: Vec<Vec<f32>> = (0..=32u8)
                .map(|k| vec![-0.5 + f32::from(k) * 1280.0 / 32.0; pixels])
                .collect();
            let ground_truth_columns = |scene: &dyn Scene| -> Vec<f32> {
                (0..pixels)
                    .map(|i| {
                        let px = Point2::new((i % 640) as f64, (i / 640) as f64);
                        let ray = cal.camera.ray(px).expect("ray");
                        scene
                            .hit(ray)
                            .and_then(|z| {
                                let p = cal.projector_from_camera.apply(&Point3::from(ray * z));
                                cal.projector.project(&p)
                            })
                            .map_or(f32::NAN, |p| p.x as f32)
                    })
                    .collect()
            };
            inputs.push(ground_truth_columns(&tilted_plane()));
            inputs.push(ground_truth_columns(&Sphere {
                centre: Point3::new(-20.0, 10.0, 600.0),
                radius_mm: 150.0,
            }));
            let (mut worst, mut compared) = (0.0f64, 0usize);
            for columns in &inputs {
                let a = exact.depth_from_columns(columns).expect("length");
                let b = table.depth_from_columns(columns).expect("length");
                for (&za, &zb) in a.iter().zip(&b) {
                    if za.is_finite() && za < 5000.0 {
                        worst = worst.max(f64::from((za - zb).abs()));
                        compared += 1;
                    } else {
                        assert!(za.is_nan() == zb.is_nan() || za >= 5000.0, "{za} vs {zb}");
                    }
                }
            }
            eprintln!(
                "column table: {} of {pixels} px tabulated, max |Δz| {worst:.2e} mm over \
                 {compared} depths (verified at build: {:.2e} mm)",
                report.tabulated_px, report.max_verified_error_mm
            );
            assert!(
                report.tabulated_px as f64 >= min_tabulated * pixels as f64,
                "only {} of {pixels} pixels tabulated",
                report.tabulated_px
            );
            assert!(compared > 1_000_000);
            assert!(worst <= COLUMN_TABLE_TOLERANCE_MM, "max |Δz| {worst} mm");
        }
        // Without projector distortion there is nothing to tabulate.
        let pinhole = Triangulator::new(&booth_like(Distortion::NONE))
            .expect("valid")
            .with_column_table()
            .0;
        assert!(!pinhole.has_column_table());
    }

    #[test]
    fn nan_in_nan_out_and_length_mismatch_is_an_error() {
        let cal = calibration(CAMERA_DISTORTION, PROJECTOR_DISTORTION);
        let tri = Triangulator::new(&cal).expect("valid");
        let (depth, columns, _) = ground_truth(&cal, &tilted_plane());
        let mut input: Vec<f32> = columns.iter().map(|&c| c as f32).collect();
        let centre = 64 * 160 + 80;
        assert!(depth[centre].is_finite());
        input[centre] = f32::NAN;
        input[centre + 1] = f32::INFINITY;
        let map = tri.depth_from_columns(&input).expect("lengths match");
        assert!(map[centre].is_nan());
        assert!(map[centre + 1].is_nan());
        assert!(map[centre + 2].is_finite());
        assert_eq!(
            tri.depth_from_columns(&input[1..]),
            Err(TriangulationError::LengthMismatch {
                expected: 160 * 128,
                actual: 160 * 128 - 1,
                width: 160,
                height: 128
            })
        );
        assert!(matches!(
            tri.depth_from_rows(&[]),
            Err(TriangulationError::LengthMismatch { actual: 0, .. })
        ));
        let points = tri.points(&map);
        assert!(points[centre].iter().all(|v| v.is_nan()));
        assert!(points[centre + 2].iter().all(|v| v.is_finite()));
    }

    #[test]
    fn rejects_intersections_behind_a_device() {
        // Sweep the column for a few camera pixels: where the closed-form intersection lies
        // behind the camera or the projector there must be no depth, elsewhere the closed form.
        let cal = calibration(Distortion::NONE, Distortion::NONE);
        let tri = Triangulator::new(&cal).expect("valid");
        let t = cal.projector_from_camera.translation_mm;
        let r = cal.projector_from_camera.rotation;
        let (mut rejected, mut accepted) = (0, 0);
        for px in [
            Point2::new(3.0, 5.0),
            Point2::new(80.0, 64.0),
            Point2::new(150.0, 120.0),
        ] {
            let q = r * cal.camera.ray(px).expect("ray");
            for k in -400..400 {
                let column = f64::from(k) * 10.0 + 0.25;
                let m = Vector3::new(
                    cal.projector.fx,
                    cal.projector.skew,
                    cal.projector.cx - column,
                );
                let z = -m.dot(&t) / m.dot(&q);
                let z_in_projector = z * q.z + t.z;
                let sin_angle = m.dot(&q).abs() / (m.norm() * q.norm());
                match tri.depth_at(px, column) {
                    Some(d) => {
                        assert!(z > 0.0 && z_in_projector > 0.0, "accepted z = {z} mm");
                        assert!((d - z).abs() < 1e-9 * z);
                        accepted += 1;
                    }
                    None => {
                        assert!(
                            z <= 0.0 || z_in_projector <= 0.0 || sin_angle < 0.0175,
                            "rejected z = {z} mm, z' = {z_in_projector} mm"
                        );
                        rejected += 1;
                    }
                }
            }
        }
        assert!(
            rejected > 100 && accepted > 100,
            "{rejected} rejected, {accepted} accepted"
        );
    }

    #[test]
    fn rows_with_a_horizontal_baseline_are_grazing_and_rejected() {
        // With a purely horizontal baseline every camera ray lies inside a projector row plane:
        // rows cannot triangulate, columns can.
        let mut cal = calibration(Distortion::NONE, Distortion::NONE);
        cal.projector_from_camera = RigidTransform {
            rotation: Rotation3::identity(),
            translation_mm: Vector3::new(-150.0, 0.0, 0.0),
        };
        let tri = Triangulator::new(&cal).expect("valid");
        let (_, columns, rows) = ground_truth(&cal, &tilted_plane());
        let rows: Vec<f32> = rows.iter().map(|&v| v as f32).collect();
        let columns: Vec<f32> = columns.iter().map(|&v| v as f32).collect();
        let from_rows = tri.depth_from_rows(&rows).expect("lengths match");
        assert!(from_rows.iter().all(|z| z.is_nan()));
        let from_columns = tri.depth_from_columns(&columns).expect("lengths match");
        assert!(from_columns.iter().filter(|z| z.is_finite()).count() > 5_000);
        assert!(matches!(
            tri.clone().with_min_intersection_angle(0.0),
            Err(TriangulationError::BadAngle(_))
        ));
    }

    #[test]
    fn invalid_calibration_is_refused() {
        let mut cal = calibration(Distortion::NONE, Distortion::NONE);
        cal.projector_from_camera.translation_mm = Vector3::zeros();
        assert!(matches!(
            Triangulator::new(&cal),
            Err(TriangulationError::InvalidCalibration(
                CalibrationError::ZeroBaseline { .. }
            ))
        ));
    }

    fn angle_deg(a: [f32; 3], b: Vector3<f64>) -> f64 {
        let a = Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
        (a.dot(&b) / (a.norm() * b.norm()))
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    }

    #[test]
    fn plane_normals_within_0_01_degrees_and_facing_the_camera() {
        let cal = calibration(CAMERA_DISTORTION, PROJECTOR_DISTORTION);
        let tri = Triangulator::new(&cal).expect("valid");
        let plane = tilted_plane();
        let (depth, _, _) = ground_truth(&cal, &plane);
        let depth: Vec<f32> = depth.iter().map(|&z| z as f32).collect();
        let points = tri.points(&depth);
        let normals = normals_from_points(160, 128, &points);
        // The plane's normal (0.15, −0.1, −1) has negative z: it faces the camera.
        let mut compared = 0;
        for (n, z) in normals.iter().zip(&depth) {
            if z.is_nan() {
                assert!(n[0].is_nan());
                continue;
            }
            if n[0].is_nan() {
                continue; // isolated point with no neighbour along an axis
            }
            let unit =
                (f64::from(n[0]).powi(2) + f64::from(n[1]).powi(2) + f64::from(n[2]).powi(2))
                    .sqrt();
            assert!((unit - 1.0).abs() < 1e-6);
            assert!(
                angle_deg(*n, plane.normal) < 0.01,
                "{n:?}: {}°",
                angle_deg(*n, plane.normal)
            );
            compared += 1;
        }
        assert!(compared > 10_000);
    }

    #[test]
    fn normals_at_a_depth_jump_follow_the_near_surface() {
        // Left half a plane at 500 mm, right half one at 800 mm, both tilted differently.
        let cal = calibration(Distortion::NONE, Distortion::NONE);
        let tri = Triangulator::new(&cal).expect("valid");
        let near = Plane {
            normal: Vector3::new(0.2, 0.0, -1.0).normalize(),
            through: Point3::new(0.0, 0.0, 500.0),
        };
        let far = Plane {
            normal: Vector3::new(-0.3, 0.1, -1.0).normalize(),
            through: Point3::new(0.0, 0.0, 800.0),
        };
        let mut depth = vec![f32::NAN; 160 * 128];
        for y in 0..128 {
            for x in 0..160 {
                let ray = tri.camera_ray(x, y).expect("ray");
                let plane = if x < 80 { &near } else { &far };
                depth[(y * 160 + x) as usize] = plane.hit(ray).expect("hit") as f32;
            }
        }
        let normals = normals_from_points(160, 128, &tri.points(&depth));
        for y in 1..127 {
            let left = normals[y * 160 + 79];
            let right = normals[y * 160 + 80];
            assert!(angle_deg(left, near.normal) < 0.01, "near side {left:?}");
            assert!(angle_deg(right, far.normal) < 0.01, "far side {right:?}");
        }
        // Corners have one-sided neighbours only and still get a normal.
        assert!(normals[0][0].is_finite());
    }

    #[test]
    fn point_is_depth_times_ray_and_nan_outside() {
        let cal = calibration(CAMERA_DISTORTION, Distortion::NONE);
        let tri = Triangulator::new(&cal).expect("valid");
        let p = tri.point(17, 99, 640.0);
        let exact = cal.camera.ray(Point2::new(17.0, 99.0)).expect("ray") * 640.0;
        for k in 0..3 {
            assert!(
                (f64::from(p[k]) - exact[k]).abs() < 1e-4,
                "{p:?} vs {exact} mm"
            );
        }
        assert!(tri.point(160, 0, 640.0)[0].is_nan());
        assert!(tri.point(0, 0, f32::NAN)[0].is_nan());
        assert_eq!(tri.camera_size(), (160, 128));
    }
}
