//! A central-projection grid: triangles binned by where they appear as seen from one fixed
//! centre (the camera's or the projector's), for rays that all start at (or end at) that
//! centre.
//!
//! Every ray through the centre maps to one point of the device's normalised plane
//! (`x/z, y/z`); a triangle wholly in front of the centre projects to the triangle of its
//! projected vertices, so only triangles whose (padded) projected bounding box contains that
//! point can be hit. One cell lookup then a handful of exact `f64` Möller–Trumbore tests
//! replace a BVH walk; results are identical to testing every triangle.

use crate::bvh::{PackedTriangle, TriangleHit, intersect};
use nalgebra::{Point3, Vector3};
use rig_calibration::RigidTransform;

/// Vertices closer to the centre than this (mm, along its axis) make the grid unusable (the
/// projection of a triangle reaching behind the centre is not a triangle); callers fall back
/// to the BVH.
const MIN_DEPTH_MM: f64 = 1.0;
/// Padding of each projected bounding box (normalised units, ≈ 1e-6 px): keeps binning
/// conservative against rounding.
const PAD: f64 = 1e-9;
/// Largest grid side (cells).
const MAX_CELLS_PER_SIDE: usize = 4096;

/// Triangles binned by their projection as seen from a centre.
#[derive(Debug, Clone)]
pub(crate) struct CentralGrid {
    /// Maps the triangles' frame to the device frame (centre at the origin, looking along +z).
    device_from_frame: RigidTransform,
    min: [f64; 2],
    inv_cell: f64,
    nx: usize,
    ny: usize,
    /// `items[cell_start[c]..cell_start[c + 1]]` are the triangles overlapping cell `c`,
    /// nearest first (by `min_depth`).
    cell_start: Vec<u32>,
    items: Vec<u32>,
    /// Per triangle: the smallest device-frame z of its vertices (mm), a lower bound of the
    /// depth of any point on it.
    min_depth: Vec<f64>,
}

/// Slack on depth bounds (mm) against rounding between frames.
const DEPTH_SLACK_MM: f64 = 1e-6;

impl CentralGrid {
    /// Bins `triangles` (in their own frame) as seen from the device at `device_from_frame`.
    /// `None` if a vertex is not clearly in front of the device.
    pub fn build(
        triangles: &[[Point3<f64>; 3]],
        device_from_frame: &RigidTransform,
    ) -> Option<Self> {
        let mut boxes = Vec::with_capacity(triangles.len());
        let mut min_depth = Vec::with_capacity(triangles.len());
        for t in triangles {
            let mut lo = [f64::INFINITY; 2];
            let mut hi = [f64::NEG_INFINITY; 2];
            let mut nearest = f64::INFINITY;
            for p in t {
                let q = device_from_frame.apply(p);
                nearest = nearest.min(q.z);
                if q.z.is_nan() || q.z < MIN_DEPTH_MM {
                    return None;
                }
                let n = [q.x / q.z, q.y / q.z];
                for k in 0..2 {
                    lo[k] = lo[k].min(n[k] - PAD);
                    hi[k] = hi[k].max(n[k] + PAD);
                }
            }
            boxes.push((lo, hi));
            min_depth.push(nearest);
        }
        if boxes.is_empty() {
            return None;
        }
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        let mut extents: Vec<f64> = Vec::with_capacity(boxes.len());
        for (lo, hi) in &boxes {
            for k in 0..2 {
                min[k] = min[k].min(lo[k]);
                max[k] = max[k].max(hi[k]);
            }
            extents.push((hi[0] - lo[0]).max(hi[1] - lo[1]));
        }
        extents.sort_by(f64::total_cmp);
        let span = (max[0] - min[0]).max(max[1] - min[1]);
        // Cells a third of a typical triangle: each triangle touches ~16 cells, a cell holds
        // few more triangles than the depth complexity.
        let cell = (extents[extents.len() / 2] / 3.0)
            .max(span / MAX_CELLS_PER_SIDE as f64)
            .max(1e-12);
        let nx = (((max[0] - min[0]) / cell).ceil() as usize).clamp(1, MAX_CELLS_PER_SIDE);
        let ny = (((max[1] - min[1]) / cell).ceil() as usize).clamp(1, MAX_CELLS_PER_SIDE);
        let inv_cell = 1.0 / cell;
        let cell_range = |lo: &[f64; 2], hi: &[f64; 2]| {
            let x0 = (((lo[0] - min[0]) * inv_cell) as usize).min(nx - 1);
            let x1 = (((hi[0] - min[0]) * inv_cell) as usize).min(nx - 1);
            let y0 = (((lo[1] - min[1]) * inv_cell) as usize).min(ny - 1);
            let y1 = (((hi[1] - min[1]) * inv_cell) as usize).min(ny - 1);
            (x0, x1, y0, y1)
        };
        let mut counts = vec![0u32; nx * ny + 1];
        for (lo, hi) in &boxes {
            let (x0, x1, y0, y1) = cell_range(lo, hi);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    counts[y * nx + x] += 1;
                }
            }
        }
        let mut cell_start = Vec::with_capacity(nx * ny + 1);
        let mut acc = 0u32;
        for c in &counts {
            cell_start.push(acc);
            acc += c;
        }
        let mut fill: Vec<u32> = cell_start.clone();
        let mut items = vec![0u32; acc as usize];
        for (i, (lo, hi)) in boxes.iter().enumerate() {
            let (x0, x1, y0, y1) = cell_range(lo, hi);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let c = y * nx + x;
                    // Triangle counts of the meshes here are far below 2^32.
                    items[fill[c] as usize] = i as u32;
                    fill[c] += 1;
                }
            }
        }
        for c in 0..nx * ny {
            let cell_items = &mut items[cell_start[c] as usize..cell_start[c + 1] as usize];
            cell_items.sort_by(|&a, &b| min_depth[a as usize].total_cmp(&min_depth[b as usize]));
        }
        Some(Self {
            device_from_frame: *device_from_frame,
            min,
            inv_cell,
            nx,
            ny,
            cell_start,
            items,
            min_depth,
        })
    }

    /// Triangles that may be hit by the ray from the centre through `point_in_device`
    /// (device frame, z > 0).
    fn candidates(&self, point_in_device: &Vector3<f64>) -> &[u32] {
        if point_in_device.z.is_nan() || point_in_device.z <= 0.0 {
            return &[];
        }
        let u = (point_in_device.x / point_in_device.z - self.min[0]) * self.inv_cell;
        let v = (point_in_device.y / point_in_device.z - self.min[1]) * self.inv_cell;
        if !(u >= 0.0 && v >= 0.0) {
            return &[];
        }
        let (x, y) = (u as usize, v as usize);
        if x >= self.nx || y >= self.ny {
            return &[];
        }
        let c = y * self.nx + x;
        &self.items[self.cell_start[c] as usize..self.cell_start[c + 1] as usize]
    }

    /// Nearest hit of `origin + t · direction` (triangles' frame) with `t_min < t < t_max`,
    /// for a ray that starts at the centre with a device-frame direction `direction_in_device`
    /// of z = 1 (so `t` is the device depth of the point, which bounds the search).
    pub fn closest_hit(
        &self,
        triangles: &[PackedTriangle],
        direction_in_device: &Vector3<f64>,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> Option<TriangleHit> {
        let mut best: Option<TriangleHit> = None;
        let mut limit = t_max;
        for &i in self.candidates(direction_in_device) {
            if self.min_depth[i as usize] > limit + DEPTH_SLACK_MM {
                // Sorted nearest first: nothing further in this cell can be closer.
                break;
            }
            if let Some((t, u, v)) =
                intersect(&triangles[i as usize], origin, direction, t_min, limit)
            {
                limit = t;
                best = Some(TriangleHit {
                    t,
                    triangle: i,
                    u,
                    v,
                });
            }
        }
        best
    }

    /// True if a triangle is hit with `t_min < t < t_max` on a segment from a point towards
    /// the centre; `point_in_device` is the segment's far end (the point, device frame): no
    /// triangle wholly deeper than it can be in the way.
    pub fn any_hit(
        &self,
        triangles: &[PackedTriangle],
        point_in_device: &Vector3<f64>,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> bool {
        let deepest = point_in_device.z + DEPTH_SLACK_MM;
        for &i in self.candidates(point_in_device) {
            if self.min_depth[i as usize] > deepest {
                return false;
            }
            if intersect(&triangles[i as usize], origin, direction, t_min, t_max).is_some() {
                return true;
            }
        }
        false
    }

    /// The device-frame coordinates of a point given in the triangles' frame.
    pub fn to_device(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.device_from_frame.apply(p).coords
    }
}
