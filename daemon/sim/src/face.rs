//! The embedded face: the skin of the ICT FaceKit neutral head (MIT, see
//! `assets/ict-face/SOURCE.md`), parsed with `tobj` from the OBJ text compiled into the
//! binary, triangulated, converted from centimetres to millimetres, with smooth vertex
//! normals and a BVH, built once per process.
//!
//! Mesh frame (millimetres): x to the model's left (image right when it faces the camera), y
//! up, z out of the face; the nose tip is the vertex with the largest z.

use crate::SimError;
use crate::bvh::{Bvh, PackedTriangle};
use nalgebra::{Point3, Vector3};
use std::io::BufReader;
use std::sync::OnceLock;

/// The trimmed OBJ (skin only, vertex positions and polygons, centimetres).
const SKIN_OBJ: &str = include_str!("../assets/ict-face/skin.obj");
/// Millimetres per OBJ unit.
const MM_PER_CM: f64 = 10.0;

/// A triangle mesh with smooth normals and a BVH, in its own frame (mm).
#[derive(Debug, Clone)]
pub struct FaceMesh {
    /// Vertex positions, mm.
    pub positions: Vec<Point3<f64>>,
    /// Unit vertex normals (area-weighted mean of the adjacent faces' normals, outward).
    pub normals: Vec<Vector3<f64>>,
    /// Triangles as vertex-index triples, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Unit geometric normal of each triangle (outward).
    pub triangle_normals: Vec<Vector3<f64>>,
    /// The vertex nearest the camera when the face looks at it (largest mesh z).
    pub nose_tip: Point3<f64>,
    pub(crate) bvh: Bvh,
    /// The triangles' vertices, in `triangles` order (for building projection grids).
    pub(crate) corners: Vec<[Point3<f64>; 3]>,
    /// The triangles packed for intersection tests, in `triangles` order.
    pub(crate) packed: Vec<PackedTriangle>,
}

impl FaceMesh {
    /// The embedded ICT face skin, parsed and indexed on first use.
    pub fn embedded() -> Result<&'static FaceMesh, SimError> {
        static MESH: OnceLock<Result<FaceMesh, SimError>> = OnceLock::new();
        MESH.get_or_init(|| FaceMesh::from_obj(SKIN_OBJ))
            .as_ref()
            .map_err(Clone::clone)
    }

    /// Parses an OBJ (positions in centimetres; polygons are triangulated) into a mesh in mm.
    pub fn from_obj(text: &str) -> Result<FaceMesh, SimError> {
        let options = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ignore_points: true,
            ignore_lines: true,
        };
        let mut reader = BufReader::new(text.as_bytes());
        let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| {
            Err(tobj::LoadError::OpenFileFailed)
        })
        .map_err(|e| SimError::Mesh(e.to_string()))?;
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for model in &models {
            let base = u32::try_from(positions.len())
                .map_err(|_| SimError::Mesh("too many vertices".into()))?;
            let mesh = &model.mesh;
            positions.extend(mesh.positions.chunks_exact(3).map(|p| {
                Point3::new(
                    f64::from(p[0]) * MM_PER_CM,
                    f64::from(p[1]) * MM_PER_CM,
                    f64::from(p[2]) * MM_PER_CM,
                )
            }));
            triangles.extend(
                mesh.indices
                    .chunks_exact(3)
                    .map(|t| [base + t[0], base + t[1], base + t[2]]),
            );
        }
        if triangles.is_empty() {
            return Err(SimError::Mesh("no triangles".into()));
        }
        if triangles
            .iter()
            .flatten()
            .any(|&i| i as usize >= positions.len())
        {
            return Err(SimError::Mesh("vertex index out of range".into()));
        }
        let mut normals = vec![Vector3::zeros(); positions.len()];
        let mut triangle_normals = Vec::with_capacity(triangles.len());
        let mut corners = Vec::with_capacity(triangles.len());
        for t in &triangles {
            let [a, b, c] = t.map(|i| positions[i as usize]);
            let area_normal = (b - a).cross(&(c - a));
            for &i in t {
                normals[i as usize] += area_normal;
            }
            triangle_normals.push(area_normal.try_normalize(0.0).unwrap_or(Vector3::z()));
            corners.push([a, b, c]);
        }
        for n in &mut normals {
            *n = n.try_normalize(0.0).unwrap_or(Vector3::z());
        }
        let nose_tip = positions
            .iter()
            .copied()
            .max_by(|a, b| a.z.total_cmp(&b.z))
            .unwrap_or_else(Point3::origin);
        let bvh = Bvh::build(&corners);
        let packed = corners.iter().map(PackedTriangle::new).collect();
        Ok(FaceMesh {
            positions,
            normals,
            triangles,
            triangle_normals,
            nose_tip,
            bvh,
            corners,
            packed,
        })
    }

    /// Smooth (interpolated, renormalised) normal at barycentric `(u, v)` of a triangle.
    pub fn smooth_normal(&self, triangle: u32, u: f64, v: f64) -> Vector3<f64> {
        let [a, b, c] = self.triangles[triangle as usize].map(|i| self.normals[i as usize]);
        let n = a * (1.0 - u - v) + b * u + c * v;
        n.try_normalize(0.0)
            .unwrap_or(self.triangle_normals[triangle as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_mesh_is_the_skin_in_mm_with_outward_winding() {
        let mesh = FaceMesh::embedded().expect("embedded mesh parses");
        assert_eq!(mesh.positions.len(), 11_248);
        // 9230 + 1914 polygons, mostly quads: more triangles than polygons, fewer than 2x.
        assert!(mesh.triangles.len() > 11_144 && mesh.triangles.len() <= 2 * 11_144);
        // Nose tip at z = 13.0882 cm.
        assert!(
            (mesh.nose_tip.z - 130.882).abs() < 1e-3,
            "{}",
            mesh.nose_tip
        );
        // Head width 24.8 cm.
        let (lo, hi) = mesh
            .positions
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p.x), h.max(p.x))
            });
        assert!((hi - lo - 248.3).abs() < 0.5, "width {} mm", hi - lo);
        // Outward winding: the normal at the nose tip points out of the face (+z).
        let tip = mesh
            .positions
            .iter()
            .position(|p| *p == mesh.nose_tip)
            .expect("tip is a vertex");
        assert!(mesh.normals[tip].z > 0.9, "{}", mesh.normals[tip]);
    }
}
