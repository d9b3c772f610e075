//! Ray casting the scene once from the camera into a [`GeometryBuffer`] (what every later
//! capture needs: per subsample the projector coordinates and the light it returns per unit of
//! projector light) and the exact [`GroundTruth`].
//!
//! # Ground-truth definition
//! Decoders estimate, per camera pixel, the projector coordinate seen by that pixel and
//! triangulate it through the **pixel-centre ray** (`Intrinsics::ray` at the integer pixel
//! coordinates). The ground truth is therefore taken on that same ray: `depth_mm` is the camera
//! z of the first surface hit by the centre ray, `projector_x/y` the projector pixel (with the
//! projector's distortion) of that very point. Triangulating `projector_x` through the pixel
//! centre with the calibration gives `depth_mm` back exactly, so a decoder is judged on its
//! own error only. The sensor itself integrates over the pixel (subsamples, PSF); on a smooth
//! surface the integrated fringe phase equals the centre's to first order (symmetric
//! footprint), and the subsample mean `depth_mean_mm` is provided to show the difference (a few
//! 1e-5 mm on planes, more on strongly curved or steep patches).
//!
//! A pixel is *seen* (`camera_sees_surface`) when all its subsamples hit the outer side of one
//! continuous piece of surface (same analytic object; for the mesh, within the tangent-plane
//! tolerances of [`crate::scene::MESH_TANGENT_TOLERANCE_MM`]); pixels with only some
//! subsamples on the surface, or straddling a self-occlusion step, are `edge` pixels. Depth and
//! projector coordinates are NaN where the pixel is not seen.

use crate::capture::LitSample;
use crate::rig::{CameraSettings, FALLOFF_REFERENCE_MM, ProjectorSettings, SimRig};
use crate::scene::{Prepared, Scene, SurfaceHit};
use crate::{Board, SimError};
use nalgebra::{Matrix2, Point2, Point3, Vector2, Vector3};
use rayon::prelude::*;
use rig_calibration::{Calibration, Intrinsics};

/// Exact per-pixel ground truth of a traced scene. Row-major, `width × height`.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Camera image width (px).
    pub width: u32,
    /// Camera image height (px).
    pub height: u32,
    /// Camera z (mm) of the pixel-centre ray's hit; NaN where `camera_sees_surface` is false.
    pub depth_mm: Vec<f64>,
    /// Mean camera z (mm) of the subsamples' hits (what an ideal sensor integrates); NaN where
    /// `camera_sees_surface` is false.
    pub depth_mean_mm: Vec<f64>,
    /// Projector column (px, OpenCV convention, projector distortion applied) of the centre
    /// ray's hit: the decoders' target. NaN where `camera_sees_surface` is false. May lie
    /// outside the projector image (then `projector_lights` is false).
    pub projector_x: Vec<f64>,
    /// Projector row (px) of the centre ray's hit; NaN where `camera_sees_surface` is false.
    pub projector_y: Vec<f64>,
    /// Camera-frame point (mm) of the centre ray's hit whenever it hits the outer side of the
    /// surface (edge pixels included); NaN otherwise.
    pub point_mm: Vec<[f64; 3]>,
    /// All subsamples hit the outer side of one continuous surface.
    pub camera_sees_surface: Vec<bool>,
    /// All subsamples hit the outer side of a surface lit by the projector: facing it, not
    /// shadowed, inside the projector image.
    pub projector_lights: Vec<bool>,
    /// `camera_sees_surface && projector_lights`: where accuracy is measured.
    pub both_see: Vec<bool>,
    /// Some subsamples hit the outer surface but the pixel is not seen (silhouette, occlusion
    /// step, eye or mouth opening).
    pub edge: Vec<bool>,
    /// Board scenes: the inner corners' exact camera pixels (camera distortion applied), row
    /// by row as [`Board::corners_in_board`]; NaN for a corner behind the camera.
    pub board_corners_px: Option<Vec<[f64; 2]>>,
    /// Board scenes: the inner corners' exact projector pixels, same order.
    pub board_corners_projector_px: Option<Vec<[f64; 2]>>,
}

impl GroundTruth {
    /// Row-major index of pixel `(x, y)`.
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    /// Number of pixels in `both_see`.
    pub fn both_see_count(&self) -> usize {
        self.both_see.iter().filter(|&&b| b).count()
    }

    /// `both_see` eroded by `radius` pixels: the pixels whose whole `(2r+1)²` neighbourhood is
    /// in `both_see`. The camera PSF mixes light across a few pixels, so pixels next to a
    /// shadow, silhouette or occlusion edge carry a (physical) bias no decoder can remove;
    /// accuracy figures that should reflect the decoder alone can be taken over this mask.
    pub fn both_see_interior(&self, radius: u32) -> Vec<bool> {
        let (w, h) = (self.width as usize, self.height as usize);
        let r = radius as usize;
        // Horizontal then vertical run test: separable erosion.
        let mut rows = vec![false; w * h];
        for y in 0..h {
            let line = &self.both_see[y * w..(y + 1) * w];
            let mut run = 0usize;
            let mut run_end = vec![0usize; w];
            for x in (0..w).rev() {
                run = if line[x] { run + 1 } else { 0 };
                run_end[x] = run;
            }
            for x in r..w.saturating_sub(r) {
                rows[y * w + x] = run_end[x - r] > 2 * r;
            }
        }
        let mut out = vec![false; w * h];
        for x in 0..w {
            let mut run = 0usize;
            let mut run_end = vec![0usize; h];
            for y in (0..h).rev() {
                run = if rows[y * w + x] { run + 1 } else { 0 };
                run_end[y] = run;
            }
            for y in r..h.saturating_sub(r) {
                out[y * w + x] = run_end[y - r] > 2 * r;
            }
        }
        out
    }

    /// `depth_mm` as `f32` (NaN = none), e.g. for a float TIFF.
    pub fn depth_f32(&self) -> Vec<f32> {
        self.depth_mm.iter().map(|&z| z as f32).collect()
    }
}

/// A scene ray-cast once from the camera: everything a capture under any slide needs.
#[derive(Debug, Clone)]
pub struct GeometryBuffer {
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) camera: CameraSettings,
    pub(crate) projector: ProjectorSettings,
    /// Per pixel: mean albedo over the subsamples (0 for misses), for ambient light.
    pub(crate) ambient_albedo: Vec<f32>,
    /// `lit[lit_offsets[i]..lit_offsets[i + 1]]` are pixel `i`'s lit subsamples.
    pub(crate) lit_offsets: Vec<u32>,
    pub(crate) lit: Vec<LitSample>,
    pub(crate) truth: GroundTruth,
}

impl GeometryBuffer {
    /// The exact ground truth.
    pub fn ground_truth(&self) -> &GroundTruth {
        &self.truth
    }

    /// Camera image width (px).
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Camera image height (px).
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The camera settings [`GeometryBuffer::capture`] uses.
    pub fn camera_settings(&self) -> &CameraSettings {
        &self.camera
    }

    /// The projector settings [`GeometryBuffer::capture`] uses.
    pub fn projector_settings(&self) -> &ProjectorSettings {
        &self.projector
    }

    /// Number of lit subsamples stored (for diagnostics and memory estimates: 12 bytes each).
    pub fn lit_subsample_count(&self) -> usize {
        self.lit.len()
    }
}

/// Relative offset along a shadow ray that keeps it off its own surface: 1e-5 mm.
const SHADOW_OFFSET_MM: f64 = 1e-5;

/// What one subsample saw.
struct Subsample {
    hit: Option<SurfaceHit>,
    /// Lit by the projector: `Some((projector pixel, light returned per unit projector light,
    /// before gain))`.
    lit: Option<([f64; 2], f64)>,
}

struct Geometry<'a> {
    scene: Prepared<'a>,
    calibration: &'a Calibration,
    projector_centre: Point3<f64>,
}

impl Geometry<'_> {
    fn camera_ray(&self, px: Point2<f64>) -> Option<Vector3<f64>> {
        self.calibration.camera.ray(px)
    }

    /// Undistorted normalised coordinates of pixel `px`, like [`Intrinsics::normalized_from_pixel`]
    /// (same Newton iteration and stopping rule, |residual| < 1e-13), warm-started from
    /// `guess` (a nearby pixel's answer), which is updated.
    fn undistort_near(
        &self,
        px: Point2<f64>,
        guess: &mut Option<Vector2<f64>>,
    ) -> Option<Vector2<f64>> {
        let lens = &self.calibration.camera;
        let distorted = lens.distorted_from_pixel(px);
        let distortion = &lens.distortion;
        if distortion.is_none() {
            return Some(distorted);
        }
        let mut p = guess.unwrap_or(distorted);
        let mut converged = false;
        for _ in 0..30 {
            let f = distortion.distort(p) - distorted;
            if f.norm() < 1e-13 {
                converged = true;
                break;
            }
            let Some(inverse) = distortion.jacobian(p).try_inverse() else {
                break;
            };
            p -= inverse * f;
            if !(p.x.is_finite() && p.y.is_finite()) {
                break;
            }
        }
        let normalized = if converged {
            p
        } else {
            // Far from the guess or outside the lens's valid field: the model's own answer.
            lens.normalized_from_pixel(px)?
        };
        *guess = Some(normalized);
        Some(normalized)
    }

    /// `∂(undistorted normalised)/∂(pixel)` at undistorted normalised coordinates `n`: maps a
    /// small pixel offset inside a pixel to the offset of its ray (first order; the second-
    /// order term over a third of a pixel is ~1e-5 px for the booth's lenses).
    fn pixel_to_normalized_jacobian(&self, n: &Vector2<f64>) -> Option<Matrix2<f64>> {
        let lens = &self.calibration.camera;
        // pixel = K_2x2 · distort(n) + c, so ∂n/∂pixel = (K_2x2 · J_distort)⁻¹.
        let k = Matrix2::new(lens.fx, lens.skew, 0.0, lens.fy);
        (k * lens.distortion.jacobian(*n)).try_inverse()
    }

    fn sample_ray(&self, direction: Vector3<f64>) -> Subsample {
        let hit = self.scene.intersect_from_camera(&direction);
        let lit = hit.as_ref().and_then(|h| self.light(h));
        Subsample { hit, lit }
    }

    fn projector_px(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        let in_projector = self.calibration.projector_from_camera.apply(p);
        self.calibration.projector.project(&in_projector)
    }

    fn light(&self, hit: &SurfaceHit) -> Option<([f64; 2], f64)> {
        let to_projector = self.projector_centre - hit.point;
        let distance = to_projector.norm();
        let l = to_projector / distance;
        let cos_shading = hit.shading_normal.dot(&l);
        if hit.geometric_normal.dot(&l) <= 0.0 || cos_shading <= 0.0 {
            return None;
        }
        let pp = self.projector_px(&hit.point)?;
        if !self.calibration.projector.contains(pp) {
            return None;
        }
        let t_min = SHADOW_OFFSET_MM / distance;
        if self
            .scene
            .occluded_towards_projector(&hit.point, &to_projector, t_min, 1.0 - t_min)
        {
            return None;
        }
        let falloff = (FALLOFF_REFERENCE_MM / distance).powi(2);
        Some(([pp.x, pp.y], hit.albedo * cos_shading * falloff))
    }
}

/// One traced row.
#[derive(Default)]
struct RowTrace {
    ambient_albedo: Vec<f32>,
    lit_counts: Vec<u32>,
    lit: Vec<LitSample>,
    depth_mm: Vec<f64>,
    depth_mean_mm: Vec<f64>,
    projector_x: Vec<f64>,
    projector_y: Vec<f64>,
    point_mm: Vec<[f64; 3]>,
    sees: Vec<bool>,
    lights: Vec<bool>,
    edge: Vec<bool>,
}

impl SimRig {
    /// Ray-casts `scene` from the camera: `camera.supersampling²` rays per pixel (plus the
    /// pixel-centre ray for even counts), each lit-tested against the projector (facing,
    /// inside its image, not shadowed). Runs on the rayon pool.
    pub fn trace(&self, scene: &Scene) -> Result<GeometryBuffer, SimError> {
        self.camera.validate()?;
        self.projector.validate()?;
        let prepared = scene.prepare(&self.calibration.projector_from_camera)?;
        let geometry = Geometry {
            scene: prepared,
            calibration: &self.calibration,
            projector_centre: self.projector_centre_in_camera(),
        };
        let (w, h) = (
            self.calibration.camera.width,
            self.calibration.camera.height,
        );
        let n = self.camera.supersampling;
        let rows: Vec<RowTrace> = (0..h)
            .into_par_iter()
            .map(|y| trace_row(&geometry, y, w, n))
            .collect();

        let pixels = w as usize * h as usize;
        let mut ambient_albedo = Vec::with_capacity(pixels);
        let mut lit_offsets = Vec::with_capacity(pixels + 1);
        let total_lit: usize = rows.iter().map(|r| r.lit.len()).sum();
        let mut lit = Vec::with_capacity(total_lit);
        let mut truth = GroundTruth {
            width: w,
            height: h,
            depth_mm: Vec::with_capacity(pixels),
            depth_mean_mm: Vec::with_capacity(pixels),
            projector_x: Vec::with_capacity(pixels),
            projector_y: Vec::with_capacity(pixels),
            point_mm: Vec::with_capacity(pixels),
            camera_sees_surface: Vec::with_capacity(pixels),
            projector_lights: Vec::with_capacity(pixels),
            both_see: Vec::with_capacity(pixels),
            edge: Vec::with_capacity(pixels),
            board_corners_px: None,
            board_corners_projector_px: None,
        };
        let mut offset = 0u32;
        for row in rows {
            ambient_albedo.extend(row.ambient_albedo);
            for c in row.lit_counts {
                lit_offsets.push(offset);
                offset += c;
            }
            lit.extend(row.lit);
            truth.depth_mm.extend(row.depth_mm);
            truth.depth_mean_mm.extend(row.depth_mean_mm);
            truth.projector_x.extend(row.projector_x);
            truth.projector_y.extend(row.projector_y);
            truth.point_mm.extend(row.point_mm);
            truth
                .both_see
                .extend(row.sees.iter().zip(&row.lights).map(|(s, l)| *s && *l));
            truth.camera_sees_surface.extend(row.sees);
            truth.projector_lights.extend(row.lights);
            truth.edge.extend(row.edge);
        }
        lit_offsets.push(offset);
        if let Scene::Board(board) = scene {
            let (cam, proj) = board_corners(board, &self.calibration);
            truth.board_corners_px = Some(cam);
            truth.board_corners_projector_px = Some(proj);
        }
        Ok(GeometryBuffer {
            width: w,
            height: h,
            camera: self.camera,
            projector: self.projector,
            ambient_albedo,
            lit_offsets,
            lit,
            truth,
        })
    }
}

fn board_corners(board: &Board, calibration: &Calibration) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let project = |lens: &Intrinsics, p: &Point3<f64>| {
        lens.project(p).map_or([f64::NAN; 2], |px| [px.x, px.y])
    };
    board
        .corners_in_board()
        .iter()
        .map(|c| {
            let in_camera = board.camera_from_board.apply(c);
            let in_projector = calibration.projector_from_camera.apply(&in_camera);
            (
                project(&calibration.camera, &in_camera),
                project(&calibration.projector, &in_projector),
            )
        })
        .unzip()
}

fn trace_row(geometry: &Geometry<'_>, y: u32, width: u32, n: u32) -> RowTrace {
    let w = width as usize;
    let mut row = RowTrace {
        ambient_albedo: Vec::with_capacity(w),
        lit_counts: Vec::with_capacity(w),
        depth_mm: Vec::with_capacity(w),
        depth_mean_mm: Vec::with_capacity(w),
        projector_x: Vec::with_capacity(w),
        projector_y: Vec::with_capacity(w),
        point_mm: Vec::with_capacity(w),
        sees: Vec::with_capacity(w),
        lights: Vec::with_capacity(w),
        edge: Vec::with_capacity(w),
        ..RowTrace::default()
    };
    let count = (n * n) as usize;
    let weight = 1.0 / count as f64;
    let step = 1.0 / f64::from(n);
    let mut subsamples: Vec<Subsample> = Vec::with_capacity(count);
    // Subsample offsets from the pixel centre (px); for odd n the middle one is exactly 0.
    let offsets: Vec<Vector2<f64>> = (0..n)
        .flat_map(|j| {
            (0..n).map(move |i| {
                Vector2::new(
                    (f64::from(i) + 0.5) * step - 0.5,
                    (f64::from(j) + 0.5) * step - 0.5,
                )
            })
        })
        .collect();
    let mut guess: Option<Vector2<f64>> = None;
    for x in 0..width {
        subsamples.clear();
        // The pixel-centre ray is solved exactly (it carries the ground truth); the
        // subsamples' rays follow from the local Jacobian of the undistortion.
        let centre_px = Point2::new(f64::from(x), f64::from(y));
        let centre_normalized = geometry.undistort_near(centre_px, &mut guess);
        let jacobian = centre_normalized
            .as_ref()
            .and_then(|c| geometry.pixel_to_normalized_jacobian(c));
        let centre_ray = centre_normalized.map(|c| Vector3::new(c.x, c.y, 1.0));
        for offset in &offsets {
            let ray = match (centre_normalized, jacobian) {
                (Some(c), Some(j)) => {
                    let n = c + j * offset;
                    Some(Vector3::new(n.x, n.y, 1.0))
                }
                _ => geometry.camera_ray(centre_px + offset),
            };
            subsamples.push(match ray {
                Some(d) => geometry.sample_ray(d),
                None => Subsample {
                    hit: None,
                    lit: None,
                },
            });
        }
        let centre = if n % 2 == 1 {
            subsamples[count / 2].hit
        } else {
            centre_ray.and_then(|d| geometry.scene.intersect_from_camera(&d))
        }
        .filter(|c| c.outer_side);

        let mut ambient = 0.0;
        let mut lit_count = 0u32;
        let mut all_lit = true;
        let mut any_outer = false;
        let mut z_sum = 0.0;
        let mut all_same = centre.is_some();
        for s in &subsamples {
            match &s.hit {
                Some(h) => {
                    ambient += h.albedo * weight;
                    any_outer |= h.outer_side;
                    z_sum += h.point.z;
                    if let Some(c) = &centre {
                        all_same &= geometry.scene.same_surface(c, h);
                    }
                    all_lit &= h.outer_side && s.lit.is_some();
                }
                None => {
                    all_same = false;
                    all_lit = false;
                }
            }
            if let Some((pp, radiance)) = s.lit {
                lit_count += 1;
                row.lit.push(LitSample {
                    projector_px: [pp[0] as f32, pp[1] as f32],
                    weight: (radiance * weight) as f32,
                });
            }
        }
        row.ambient_albedo.push(ambient as f32);
        row.lit_counts.push(lit_count);
        row.sees.push(all_same);
        row.lights.push(all_lit);
        row.edge.push(any_outer && !all_same);
        row.point_mm
            .push(centre.map_or([f64::NAN; 3], |c| c.point.coords.into()));
        match centre.filter(|_| all_same) {
            Some(c) => {
                let pp = geometry
                    .projector_px(&c.point)
                    .map_or([f64::NAN; 2], |p| [p.x, p.y]);
                row.depth_mm.push(c.point.z);
                row.depth_mean_mm.push(z_sum / count as f64);
                row.projector_x.push(pp[0]);
                row.projector_y.push(pp[1]);
            }
            None => {
                row.depth_mm.push(f64::NAN);
                row.depth_mean_mm.push(f64::NAN);
                row.projector_x.push(f64::NAN);
                row.projector_y.push(f64::NAN);
            }
        }
    }
    row
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth_with(both_see: Vec<bool>, width: u32, height: u32) -> GroundTruth {
        let n = both_see.len();
        GroundTruth {
            width,
            height,
            depth_mm: vec![f64::NAN; n],
            depth_mean_mm: vec![f64::NAN; n],
            projector_x: vec![f64::NAN; n],
            projector_y: vec![f64::NAN; n],
            point_mm: vec![[f64::NAN; 3]; n],
            camera_sees_surface: both_see.clone(),
            projector_lights: both_see.clone(),
            both_see,
            edge: vec![false; n],
            board_corners_px: None,
            board_corners_projector_px: None,
        }
    }

    #[test]
    fn interior_is_the_brute_force_erosion() {
        let (w, h) = (23u32, 17u32);
        let both: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as i32, (i / w) as i32);
                (x - 11).pow(2) + (y - 8).pow(2) < 50 && !(x == 9 && y == 7)
            })
            .collect();
        let truth = truth_with(both.clone(), w, h);
        for r in 0..3i32 {
            let fast = truth.both_see_interior(r as u32);
            for y in 0..h as i32 {
                for x in 0..w as i32 {
                    let brute = (-r..=r).all(|dy| {
                        (-r..=r).all(|dx| {
                            let (u, v) = (x + dx, y + dy);
                            u >= 0
                                && v >= 0
                                && u < w as i32
                                && v < h as i32
                                && both[(v * w as i32 + u) as usize]
                        })
                    });
                    assert_eq!(fast[(y * w as i32 + x) as usize], brute, "r {r} ({x}, {y})");
                }
            }
        }
    }
}
