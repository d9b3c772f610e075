//! Scenes the simulated rig can look at: a plane (any pose), a sphere, the ICT face, and a
//! checkerboard plane for calibration views. Each scene is one object; everything else is
//! empty space (no light comes back from a ray that misses).
//!
//! Ray casting happens in the camera frame (mm). Intersections are exact in `f64`: analytic for
//! plane, board and sphere; Möller–Trumbore over the BVH for the face mesh.

use crate::SimError;
use crate::bvh::TriangleHit;
use crate::face::FaceMesh;
use crate::grid::CentralGrid;
use nalgebra::{Point3, Rotation3, Vector3};
use rig_calibration::RigidTransform;

/// Reflectance of a plain surface (fraction of the light it sends back, `0..=1`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Albedo {
    /// The same everywhere.
    Uniform(f64),
    /// A checker of `square_mm` squares in the object's own frame (plane: its x–y axes;
    /// sphere: 3-D cells around its centre), alternating `dark` and `light`: albedo edges on
    /// a known surface.
    Checker {
        /// Square size (mm).
        square_mm: f64,
        /// Albedo of the dark squares.
        dark: f64,
        /// Albedo of the light squares.
        light: f64,
    },
}

impl Albedo {
    fn at(&self, local: &Point3<f64>, dims: usize) -> f64 {
        match *self {
            Albedo::Uniform(a) => a,
            Albedo::Checker {
                square_mm,
                dark,
                light,
            } => {
                let cells: i64 = (0..dims)
                    .map(|k| (local[k] / square_mm).floor() as i64)
                    .sum();
                if cells.rem_euclid(2) == 0 {
                    dark
                } else {
                    light
                }
            }
        }
    }

    fn validate(&self) -> Result<(), SimError> {
        let ok = |a: f64| a.is_finite() && (0.0..=1.0).contains(&a);
        let valid = match *self {
            Albedo::Uniform(a) => ok(a),
            Albedo::Checker {
                square_mm,
                dark,
                light,
            } => ok(dark) && ok(light) && square_mm.is_finite() && square_mm > 0.0,
        };
        if valid {
            Ok(())
        } else {
            Err(invalid("albedo", format!("{self:?} outside 0..=1")))
        }
    }
}

/// The face's albedo model: skin with smooth variation, darker eyebrows, lips and a few moles
/// (sharp albedo edges, a known weak spot of fringe decoders), evaluated in the mesh frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceAlbedo {
    /// Mean skin albedo.
    pub skin: f64,
    /// Relative amplitude of the smooth skin variation (0.08 = ±8 %).
    pub variation: f64,
    /// Eyebrow albedo (set it equal to `skin` to hide them).
    pub eyebrows: f64,
    /// Lip albedo.
    pub lips: f64,
    /// Albedo of the small dark moles (set to `skin` to hide them).
    pub moles: f64,
    /// Albedo of the mesh's inner side, seen through the eye and mouth openings (the
    /// simulator has no eyeballs or mouth interior; these pixels are not ground truth).
    pub cavity: f64,
}

impl Default for FaceAlbedo {
    fn default() -> Self {
        Self {
            skin: 0.62,
            variation: 0.08,
            eyebrows: 0.16,
            lips: 0.40,
            moles: 0.22,
            cavity: 0.03,
        }
    }
}

/// Moles: centre (x, y) in the mesh frame (mm) and radius (mm), on the front of the face.
const MOLES_MM: [(f64, f64, f64); 4] = [
    (-38.0, -8.0, 1.6),
    (31.0, 12.0, 1.2),
    (9.0, 72.0, 1.4),
    (-14.0, -58.0, 1.5),
];

impl FaceAlbedo {
    /// Albedo at a point of the mesh (mesh frame, mm).
    pub fn at(&self, p: &Point3<f64>) -> f64 {
        // Smooth variation: three slow and two faster plane waves (periods 35–70 mm and
        // 9–12 mm), mean zero, within ±1.
        let slow = ((p.x * 0.11 + p.y * 0.05).sin()
            + (p.y * 0.13 - p.z * 0.04 + 1.3).sin()
            + (p.x * -0.07 + p.z * 0.09 + 2.1).sin())
            / 3.0;
        let fast = ((p.x * 0.61 + p.y * 0.33 + 0.4).sin() + (p.y * 0.52 - p.x * 0.29).sin()) / 2.0;
        let skin = self.skin * (1.0 + self.variation * (0.7 * slow + 0.3 * fast));
        // Features only on the front of the face (not the back of the head at the same x, y).
        if p.z < 60.0 {
            return skin;
        }
        let ax = p.x.abs();
        if (14.0..=56.0).contains(&ax) {
            let along = (ax - 14.0) / 42.0;
            let centre_y = 51.0 + 7.0 * (std::f64::consts::PI * along).sin();
            let half_thickness = 4.5 - 2.5 * along;
            if (p.y - centre_y).abs() < half_thickness {
                return self.eyebrows;
            }
        }
        if p.z > 90.0 {
            let (ex, ey) = (p.x / 25.0, (p.y + 34.0) / 11.0);
            if ex * ex + ey * ey < 1.0 {
                return self.lips;
            }
        }
        for (mx, my, r) in MOLES_MM {
            if (p.x - mx).powi(2) + (p.y - my).powi(2) < r * r {
                return self.moles;
            }
        }
        skin
    }
}

/// A checkerboard target: `inner_cols × inner_rows` inner corners, squares of `square_mm`,
/// a white margin around the squares.
///
/// Board frame (OpenCV's object points): the first inner corner at the origin, x along a row
/// of corners, y down the columns, the board plane z = 0. Corner `(i, j)` is at
/// `(i · square_mm, j · square_mm, 0)`; the square touching the origin at `(−, −)` is black.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Inner corners along x.
    pub inner_cols: u32,
    /// Inner corners along y.
    pub inner_rows: u32,
    /// Square size (mm).
    pub square_mm: f64,
    /// White margin around the outer squares (mm).
    pub margin_mm: f64,
    /// Albedo of the black squares.
    pub black: f64,
    /// Albedo of the white squares and the margin.
    pub white: f64,
    /// Pose: board frame → camera frame.
    pub camera_from_board: RigidTransform,
}

impl Board {
    /// The inner corners in the board frame, row by row (`j` outer, `i` inner), mm.
    pub fn corners_in_board(&self) -> Vec<Point3<f64>> {
        (0..self.inner_rows)
            .flat_map(|j| {
                (0..self.inner_cols).map(move |i| {
                    Point3::new(
                        f64::from(i) * self.square_mm,
                        f64::from(j) * self.square_mm,
                        0.0,
                    )
                })
            })
            .collect()
    }

    /// The board's extent in its frame: `([x_min, y_min], [x_max, y_max])`, margin included.
    pub fn extent(&self) -> ([f64; 2], [f64; 2]) {
        let s = self.square_mm;
        let m = self.margin_mm;
        (
            [-s - m, -s - m],
            [
                f64::from(self.inner_cols) * s + m,
                f64::from(self.inner_rows) * s + m,
            ],
        )
    }

    fn albedo_at(&self, x: f64, y: f64) -> f64 {
        let s = self.square_mm;
        let (a, b) = ((x / s).floor(), (y / s).floor());
        let squares_x = -1.0..f64::from(self.inner_cols);
        let squares_y = -1.0..f64::from(self.inner_rows);
        if !squares_x.contains(&a) || !squares_y.contains(&b) {
            return self.white;
        }
        if ((a + b) as i64).rem_euclid(2) == 0 {
            self.black
        } else {
            self.white
        }
    }
}

/// What the rig looks at.
#[derive(Debug, Clone, PartialEq)]
pub enum Scene {
    /// A rectangle of `size_mm` (x, y extents centred on its origin) in the z = 0 plane of its
    /// own frame.
    Plane {
        /// Plane frame → camera frame.
        camera_from_plane: RigidTransform,
        /// Full width and height (mm).
        size_mm: [f64; 2],
        /// Reflectance.
        albedo: Albedo,
    },
    /// A sphere.
    Sphere {
        /// Centre in the camera frame (mm).
        center_mm: Point3<f64>,
        /// Radius (mm).
        radius_mm: f64,
        /// Reflectance.
        albedo: Albedo,
    },
    /// The embedded ICT face skin ([`FaceMesh`]).
    Face {
        /// Mesh frame (mm, y up, z out of the face) → camera frame.
        camera_from_mesh: RigidTransform,
        /// Albedo model.
        albedo: FaceAlbedo,
    },
    /// A checkerboard calibration target.
    Board(Board),
}

/// The rotation that turns the face (mesh y up, z out of the face) towards a camera at the
/// origin looking along +z with y down: 180° about x.
fn facing_camera() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

impl Scene {
    /// A fronto-parallel plane 600 mm in front of the camera, 600 × 500 mm, albedo 0.6.
    pub fn default_plane() -> Scene {
        Scene::plane_at(600.0, Rotation3::identity())
    }

    /// A 600 × 500 mm plane of albedo 0.6 whose centre is `distance_mm` along the optical
    /// axis, turned by `rotation` (plane frame → camera frame).
    pub fn plane_at(distance_mm: f64, rotation: Rotation3<f64>) -> Scene {
        Scene::Plane {
            camera_from_plane: RigidTransform {
                rotation,
                translation_mm: Vector3::new(0.0, 0.0, distance_mm),
            },
            size_mm: [600.0, 500.0],
            albedo: Albedo::Uniform(0.6),
        }
    }

    /// A sphere of radius 80 mm centred 600 mm in front of the camera, albedo 0.6.
    pub fn default_sphere() -> Scene {
        Scene::Sphere {
            center_mm: Point3::new(0.0, 0.0, 600.0),
            radius_mm: 80.0,
            albedo: Albedo::Uniform(0.6),
        }
    }

    /// The ICT face looking at the camera, nose tip on the optical axis 560 mm away (the
    /// cheeks are then about 600 mm away), default albedo.
    pub fn default_face() -> Result<Scene, SimError> {
        let mesh = FaceMesh::embedded()?;
        let rotation = facing_camera();
        let nose_tip_in_camera = Vector3::new(0.0, 0.0, 560.0);
        Ok(Scene::Face {
            camera_from_mesh: RigidTransform {
                rotation,
                translation_mm: nose_tip_in_camera - rotation * mesh.nose_tip.coords,
            },
            albedo: FaceAlbedo::default(),
        })
    }

    /// A checkerboard with `inner_cols × inner_rows` inner corners of `square_mm`, a margin of
    /// one square, black 0.04 / white 0.7 (white stays below saturation with the default
    /// projector gain at the usual distances), at `camera_from_board`.
    pub fn board(
        inner_cols: u32,
        inner_rows: u32,
        square_mm: f64,
        camera_from_board: RigidTransform,
    ) -> Scene {
        Scene::Board(Board {
            inner_cols,
            inner_rows,
            square_mm,
            margin_mm: square_mm,
            black: 0.04,
            white: 0.7,
            camera_from_board,
        })
    }

    /// A board pose: the board's centre `distance_mm` along the optical axis, tilted by
    /// `rotation` about its centre (identity: fronto-parallel, x right, y down).
    pub fn board_pose(
        inner_cols: u32,
        inner_rows: u32,
        square_mm: f64,
        distance_mm: f64,
        rotation: Rotation3<f64>,
    ) -> RigidTransform {
        let centre_in_board = Vector3::new(
            f64::from(inner_cols.saturating_sub(1)) * square_mm / 2.0,
            f64::from(inner_rows.saturating_sub(1)) * square_mm / 2.0,
            0.0,
        );
        RigidTransform {
            rotation,
            translation_mm: Vector3::new(0.0, 0.0, distance_mm) - rotation * centre_in_board,
        }
    }

    /// Checks parameters and resolves the mesh; the result is what rays are cast against.
    /// `projector_from_camera` places the projector, whose centre shadow rays end at.
    pub(crate) fn prepare(
        &self,
        projector_from_camera: &RigidTransform,
    ) -> Result<Prepared<'_>, SimError> {
        match self {
            Scene::Plane {
                camera_from_plane,
                size_mm,
                albedo,
            } => {
                albedo.validate()?;
                if !size_mm.iter().all(|s| s.is_finite() && *s > 0.0) {
                    return Err(invalid("plane size", format!("{size_mm:?}")));
                }
                Ok(Prepared::Plane(PlanarTarget::new(
                    camera_from_plane,
                    [-size_mm[0] / 2.0, -size_mm[1] / 2.0],
                    [size_mm[0] / 2.0, size_mm[1] / 2.0],
                    PlanarAlbedo::Plain(*albedo),
                )))
            }
            Scene::Sphere {
                center_mm,
                radius_mm,
                albedo,
            } => {
                albedo.validate()?;
                if !(radius_mm.is_finite() && *radius_mm > 0.0) {
                    return Err(invalid("sphere radius", format!("{radius_mm}")));
                }
                if center_mm.coords.norm() <= *radius_mm {
                    return Err(invalid("sphere", "the camera is inside the sphere".into()));
                }
                Ok(Prepared::Sphere {
                    center: *center_mm,
                    radius: *radius_mm,
                    albedo: *albedo,
                })
            }
            Scene::Face {
                camera_from_mesh,
                albedo,
            } => {
                for (name, a) in [
                    ("skin", albedo.skin),
                    ("eyebrows", albedo.eyebrows),
                    ("lips", albedo.lips),
                    ("moles", albedo.moles),
                    ("cavity", albedo.cavity),
                ] {
                    if !(a.is_finite() && (0.0..=1.0).contains(&a)) {
                        return Err(invalid("face albedo", format!("{name} = {a}")));
                    }
                }
                if !(albedo.variation.is_finite() && (0.0..0.5).contains(&albedo.variation)) {
                    return Err(invalid("face albedo", "variation outside 0..0.5".into()));
                }
                let mesh = FaceMesh::embedded()?;
                let projector_from_mesh = projector_from_camera.compose(camera_from_mesh);
                Ok(Prepared::Face {
                    mesh,
                    camera_from_mesh: *camera_from_mesh,
                    mesh_from_camera: camera_from_mesh.inverse(),
                    albedo: *albedo,
                    camera_grid: CentralGrid::build(&mesh.corners, camera_from_mesh).map(Box::new),
                    projector_grid: CentralGrid::build(&mesh.corners, &projector_from_mesh)
                        .map(Box::new),
                })
            }
            Scene::Board(board) => {
                Albedo::Uniform(board.black).validate()?;
                Albedo::Uniform(board.white).validate()?;
                if board.inner_cols < 2 || board.inner_rows < 2 {
                    return Err(invalid("board", "at least 2 × 2 inner corners".into()));
                }
                let square_ok = board.square_mm.is_finite() && board.square_mm > 0.0;
                let margin_ok = board.margin_mm.is_finite() && board.margin_mm >= 0.0;
                if !(square_ok && margin_ok) {
                    return Err(invalid(
                        "board",
                        "square and margin must be positive".into(),
                    ));
                }
                let (min, max) = board.extent();
                Ok(Prepared::Plane(PlanarTarget::new(
                    &board.camera_from_board,
                    min,
                    max,
                    PlanarAlbedo::Board(*board),
                )))
            }
        }
    }
}

fn invalid(field: &'static str, reason: String) -> SimError {
    SimError::Invalid { field, reason }
}

/// A ray hit on the scene, in the camera frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SurfaceHit {
    /// Hit point (camera frame, mm).
    pub point: Point3<f64>,
    /// Unit geometric normal, on the side the ray came from.
    pub geometric_normal: Vector3<f64>,
    /// Unit shading normal (smooth for the mesh), on the side the ray came from.
    pub shading_normal: Vector3<f64>,
    /// Albedo at the hit.
    pub albedo: f64,
    /// False when the ray hit the inner side of the face mesh (through an eye or mouth
    /// opening): rendered, but not a measurable surface.
    pub outer_side: bool,
}

#[derive(Debug, Clone, Copy)]
pub(crate) enum PlanarAlbedo {
    Plain(Albedo),
    Board(Board),
}

/// A rectangle in the z = 0 plane of its own frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PlanarTarget {
    origin: Point3<f64>,
    axis_x: Vector3<f64>,
    axis_y: Vector3<f64>,
    normal: Vector3<f64>,
    min: [f64; 2],
    max: [f64; 2],
    albedo: PlanarAlbedo,
}

impl PlanarTarget {
    fn new(pose: &RigidTransform, min: [f64; 2], max: [f64; 2], albedo: PlanarAlbedo) -> Self {
        let m = pose.rotation.matrix();
        Self {
            origin: Point3::from(pose.translation_mm),
            axis_x: m.column(0).into_owned(),
            axis_y: m.column(1).into_owned(),
            normal: m.column(2).into_owned(),
            min,
            max,
            albedo,
        }
    }
}

/// A scene ready for ray casting.
#[derive(Debug, Clone)]
pub(crate) enum Prepared<'a> {
    Plane(PlanarTarget),
    Sphere {
        center: Point3<f64>,
        radius: f64,
        albedo: Albedo,
    },
    Face {
        mesh: &'a FaceMesh,
        camera_from_mesh: RigidTransform,
        mesh_from_camera: RigidTransform,
        albedo: FaceAlbedo,
        /// Triangles binned as seen from the camera centre (`None`: some vertex is not in
        /// front of the camera; the BVH is used).
        camera_grid: Option<Box<CentralGrid>>,
        /// Triangles binned as seen from the projector centre, for shadow rays.
        projector_grid: Option<Box<CentralGrid>>,
    },
}

impl Prepared<'_> {
    /// The first surface along `origin + t · direction`, `t > t_min`.
    pub fn intersect(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
    ) -> Option<SurfaceHit> {
        match self {
            Prepared::Plane(p) => {
                let denom = p.normal.dot(direction);
                if denom == 0.0 {
                    return None;
                }
                let t = p.normal.dot(&(p.origin - origin)) / denom;
                if t.is_nan() || t <= t_min {
                    return None;
                }
                let point = origin + direction * t;
                let local = point - p.origin;
                let (x, y) = (local.dot(&p.axis_x), local.dot(&p.axis_y));
                if x < p.min[0] || x > p.max[0] || y < p.min[1] || y > p.max[1] {
                    return None;
                }
                let n = if denom > 0.0 { -p.normal } else { p.normal };
                let albedo = match &p.albedo {
                    PlanarAlbedo::Plain(a) => a.at(&Point3::new(x, y, 0.0), 2),
                    PlanarAlbedo::Board(b) => b.albedo_at(x, y),
                };
                Some(SurfaceHit {
                    point,
                    geometric_normal: n,
                    shading_normal: n,
                    albedo,
                    outer_side: true,
                })
            }
            Prepared::Sphere {
                center,
                radius,
                albedo,
            } => {
                // |o + t d − c|² = r²: a t² + 2 b t + c = 0, nearest root above t_min.
                let oc = origin - center;
                let a = direction.norm_squared();
                let b = oc.dot(direction);
                let c = oc.norm_squared() - radius * radius;
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                // Numerically stable pair of roots.
                let q = if b > 0.0 { -(b + sq) } else { -b + sq };
                let (r1, r2) = (q / a, c / q);
                let (near, far) = if r1 <= r2 { (r1, r2) } else { (r2, r1) };
                let t = if near > t_min {
                    near
                } else if far > t_min {
                    far
                } else {
                    return None;
                };
                let point = origin + direction * t;
                let outward = (point - center) / *radius;
                let outer = outward.dot(direction) < 0.0;
                let n = if outer { outward } else { -outward };
                Some(SurfaceHit {
                    point,
                    geometric_normal: n,
                    shading_normal: n,
                    albedo: albedo.at(&Point3::from(point - center), 3),
                    outer_side: outer,
                })
            }
            Prepared::Face {
                mesh,
                mesh_from_camera,
                ..
            } => {
                let o = mesh_from_camera.apply(origin);
                let d = mesh_from_camera.apply_vector(direction);
                let hit = mesh.bvh.closest_hit(&o, &d, t_min, f64::INFINITY)?;
                Some(self.face_hit(origin, direction, &o, &d, &hit))
            }
        }
    }

    /// The first surface along a ray from the camera centre (the origin) with `direction`
    /// (camera frame); the same result as [`Prepared::intersect`] from the origin, faster for
    /// the mesh.
    pub fn intersect_from_camera(&self, direction: &Vector3<f64>) -> Option<SurfaceHit> {
        match self {
            Prepared::Face {
                mesh,
                mesh_from_camera,
                camera_grid: Some(grid),
                ..
            } => {
                let origin = Point3::origin();
                let o = mesh_from_camera.apply(&origin);
                let d = mesh_from_camera.apply_vector(direction);
                // The camera frame is the grid's device frame; the direction is a point of
                // the ray there.
                let hit = grid.closest_hit(&mesh.packed, direction, &o, &d, 0.0, f64::INFINITY)?;
                Some(self.face_hit(&origin, direction, &o, &d, &hit))
            }
            _ => self.intersect(&Point3::origin(), direction, 0.0),
        }
    }

    /// Completes a mesh hit: point, normals on the side the ray came from, albedo.
    fn face_hit(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        o_mesh: &Point3<f64>,
        d_mesh: &Vector3<f64>,
        hit: &TriangleHit,
    ) -> SurfaceHit {
        let Prepared::Face {
            mesh,
            camera_from_mesh,
            albedo,
            ..
        } = self
        else {
            unreachable!("face_hit is only called for the face")
        };
        let local = o_mesh + d_mesh * hit.t;
        let geometric = mesh.triangle_normals[hit.triangle as usize];
        let smooth = mesh.smooth_normal(hit.triangle, hit.u, hit.v);
        let outer = geometric.dot(d_mesh) < 0.0;
        let side = if outer { 1.0 } else { -1.0 };
        SurfaceHit {
            point: origin + direction * hit.t,
            geometric_normal: camera_from_mesh.apply_vector(&geometric) * side,
            shading_normal: camera_from_mesh.apply_vector(&smooth) * side,
            albedo: if outer {
                albedo.at(&local)
            } else {
                albedo.cavity
            },
            outer_side: outer,
        }
    }

    /// True if something blocks the segment from `point` (camera frame) to the projector
    /// centre, `point + t · to_projector` for `t_min < t < t_max` (`to_projector` reaches the
    /// centre at t = 1). Same result as [`Prepared::occluded`], faster for the mesh.
    pub fn occluded_towards_projector(
        &self,
        point: &Point3<f64>,
        to_projector: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> bool {
        match self {
            Prepared::Face {
                mesh,
                mesh_from_camera,
                projector_grid: Some(grid),
                ..
            } => {
                let o = mesh_from_camera.apply(point);
                let d = mesh_from_camera.apply_vector(to_projector);
                grid.any_hit(&mesh.packed, &grid.to_device(&o), &o, &d, t_min, t_max)
            }
            _ => self.occluded(point, to_projector, t_min, t_max),
        }
    }

    /// True if something blocks the segment `origin + t · direction`, `t_min < t < t_max`.
    /// Planes and spheres are convex or flat, so they never shadow themselves beyond what the
    /// facing test already says; only the mesh needs the cast.
    pub fn occluded(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> bool {
        match self {
            Prepared::Plane(_) | Prepared::Sphere { .. } => false,
            Prepared::Face {
                mesh,
                mesh_from_camera,
                ..
            } => {
                let o = mesh_from_camera.apply(origin);
                let d = mesh_from_camera.apply_vector(direction);
                mesh.bvh.any_hit(&o, &d, t_min, t_max)
            }
        }
    }

    /// True when two hits belong to one continuous piece of surface as far as a pixel is
    /// concerned: the same analytic object, or for the mesh, `other` lies within
    /// [`MESH_TANGENT_TOLERANCE_MM`] of the tangent plane of `centre` and within
    /// [`MESH_FOOTPRINT_LIMIT_MM`] of it (a self-occlusion step is millimetres).
    pub fn same_surface(&self, centre: &SurfaceHit, other: &SurfaceHit) -> bool {
        if !(centre.outer_side && other.outer_side) {
            return false;
        }
        match self {
            Prepared::Plane(_) | Prepared::Sphere { .. } => true,
            Prepared::Face { .. } => {
                let d = other.point - centre.point;
                d.norm() <= MESH_FOOTPRINT_LIMIT_MM
                    && centre.geometric_normal.dot(&d).abs() <= MESH_TANGENT_TOLERANCE_MM
            }
        }
    }
}

/// Mesh continuity test: largest distance of a subsample's hit from the centre hit's tangent
/// plane (mm). Curvature within a pixel footprint (≈0.3 mm) of the face is far below it.
pub const MESH_TANGENT_TOLERANCE_MM: f64 = 0.15;
/// Mesh continuity test: largest distance between a subsample's hit and the centre hit (mm).
pub const MESH_FOOTPRINT_LIMIT_MM: f64 = 3.0;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::default_booth;

    #[test]
    fn projection_grids_give_the_bvh_results_on_the_face() {
        let calibration = default_booth();
        let scene = Scene::default_face().expect("face");
        let prepared = scene
            .prepare(&calibration.projector_from_camera)
            .expect("prepare");
        assert!(matches!(
            &prepared,
            Prepared::Face {
                camera_grid: Some(_),
                projector_grid: Some(_),
                ..
            }
        ));
        let projector_centre = calibration
            .projector_from_camera
            .inverse()
            .origin_in_target();
        let (mut hits, mut shadowed) = (0, 0);
        for j in 0..200 {
            for i in 0..200 {
                let d = Vector3::new(
                    -0.16 + 0.0016 * f64::from(i),
                    -0.14 + 0.0014 * f64::from(j),
                    1.0,
                );
                let fast = prepared.intersect_from_camera(&d);
                let slow = prepared.intersect(&Point3::origin(), &d, 0.0);
                match (fast, slow) {
                    (Some(a), Some(b)) => {
                        assert!(
                            (a.point - b.point).norm() < 1e-9,
                            "{} vs {}",
                            a.point,
                            b.point
                        );
                        hits += 1;
                        let to_projector = projector_centre - a.point;
                        let t_min = 1e-8;
                        let fast = prepared.occluded_towards_projector(
                            &a.point,
                            &to_projector,
                            t_min,
                            1.0 - t_min,
                        );
                        let slow = prepared.occluded(&a.point, &to_projector, t_min, 1.0 - t_min);
                        assert_eq!(fast, slow, "shadow of {}", a.point);
                        shadowed += usize::from(fast);
                    }
                    (None, None) => {}
                    other => panic!("grid and BVH disagree for {d}: {other:?}"),
                }
            }
        }
        assert!(
            hits > 10_000 && shadowed > 100,
            "{hits} hits, {shadowed} shadowed"
        );
    }
}
