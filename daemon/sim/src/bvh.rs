//! A compact bounding-volume hierarchy over triangles for exact (f64) ray casting.
//!
//! Built once with binned SAH (surface-area heuristic) splits; nodes are stored depth-first in a
//! flat array (left child directly after its parent), leaves hold up to [`MAX_LEAF`] triangles.
//! Triangle tests are Möller–Trumbore in `f64` with inclusive edges, so a ray through a shared
//! edge hits one of the two triangles (no cracks).

use nalgebra::{Point3, Vector3};

/// Largest number of triangles in a leaf.
pub const MAX_LEAF: usize = 4;
const BINS: usize = 12;
/// Traversal stack size; the tree is never deeper.
const STACK_DEPTH: usize = 128;
/// From this depth on, nodes split at the median (halving), so depth stays below
/// `MEDIAN_DEPTH + log2(triangles) < STACK_DEPTH` for any `u32` triangle count.
const MEDIAN_DEPTH: usize = 90;

/// One triangle, stored as a vertex and two edge vectors for Möller–Trumbore.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PackedTriangle {
    v0: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
}

impl PackedTriangle {
    /// Packs a triangle given by its vertices.
    pub(crate) fn new(t: &[Point3<f64>; 3]) -> Self {
        Self {
            v0: t[0].coords,
            e1: t[1] - t[0],
            e2: t[2] - t[0],
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f64; 3],
    max: [f64; 3],
    /// Leaf: index of the first triangle in `order`. Interior: index of the right child.
    first_or_right: u32,
    /// Leaf: number of triangles (> 0). Interior: 0.
    count: u32,
}

/// A ray hit on a triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangleHit {
    /// Ray parameter: the hit point is `origin + t · direction`.
    pub t: f64,
    /// Index of the triangle in the list the BVH was built from.
    pub triangle: u32,
    /// Barycentric coordinate of the second vertex.
    pub u: f64,
    /// Barycentric coordinate of the third vertex.
    pub v: f64,
}

/// A BVH over a triangle list.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    /// Triangles in leaf order.
    triangles: Vec<PackedTriangle>,
    /// `order[i]` is the caller's index of `triangles[i]`.
    order: Vec<u32>,
}

#[derive(Clone, Copy)]
struct Aabb {
    min: [f64; 3],
    max: [f64; 3],
}

impl Aabb {
    const EMPTY: Aabb = Aabb {
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };

    fn grow_point(&mut self, p: &[f64; 3]) {
        for (k, &v) in p.iter().enumerate() {
            self.min[k] = self.min[k].min(v);
            self.max[k] = self.max[k].max(v);
        }
    }

    fn grow(&mut self, b: &Aabb) {
        self.grow_point(&b.min);
        self.grow_point(&b.max);
    }

    fn half_area(&self) -> f64 {
        let d = [
            self.max[0] - self.min[0],
            self.max[1] - self.min[1],
            self.max[2] - self.min[2],
        ];
        if d[0] < 0.0 {
            return 0.0;
        }
        d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
    }
}

struct BuildItem {
    bounds: Aabb,
    centroid: [f64; 3],
    index: u32,
}

impl Bvh {
    /// Builds the hierarchy over triangles given as vertex triples.
    pub fn build(triangles: &[[Point3<f64>; 3]]) -> Self {
        let mut items: Vec<BuildItem> = triangles
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let mut bounds = Aabb::EMPTY;
                for p in t {
                    bounds.grow_point(&[p.x, p.y, p.z]);
                }
                let c = (t[0].coords + t[1].coords + t[2].coords) / 3.0;
                BuildItem {
                    bounds,
                    centroid: [c.x, c.y, c.z],
                    // Meshes here have far fewer than 2^32 triangles.
                    index: i as u32,
                }
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * triangles.len() / MAX_LEAF + 1);
        if !items.is_empty() {
            build_node(&mut items, 0, 0, &mut nodes);
        }
        let order: Vec<u32> = items.iter().map(|it| it.index).collect();
        let packed = order
            .iter()
            .map(|&i| PackedTriangle::new(&triangles[i as usize]))
            .collect();
        Self {
            nodes,
            triangles: packed,
            order,
        }
    }

    /// Number of nodes (for diagnostics).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// The nearest hit with `t_min < t < t_max`, if any.
    pub fn closest_hit(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> Option<TriangleHit> {
        let mut best: Option<TriangleHit> = None;
        let mut limit = t_max;
        self.traverse(origin, direction, t_min, &mut limit, |slot, t, u, v| {
            best = Some(TriangleHit {
                t,
                triangle: slot,
                u,
                v,
            });
            false
        });
        best.map(|h| TriangleHit {
            triangle: self.order[h.triangle as usize],
            ..h
        })
    }

    /// True if any triangle is hit with `t_min < t < t_max`.
    pub fn any_hit(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        t_max: f64,
    ) -> bool {
        let mut found = false;
        let mut limit = t_max;
        self.traverse(origin, direction, t_min, &mut limit, |_, _, _, _| {
            found = true;
            true
        });
        found
    }

    /// Walks the nodes front to back; `on_hit(slot, t, u, v)` is called for every hit closer
    /// than the current limit (which then shrinks to `t`) and stops the walk by returning true.
    fn traverse(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        t_min: f64,
        limit: &mut f64,
        mut on_hit: impl FnMut(u32, f64, f64, f64) -> bool,
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let o = [origin.x, origin.y, origin.z];
        let inv = [1.0 / direction.x, 1.0 / direction.y, 1.0 / direction.z];
        let mut stack = [0u32; STACK_DEPTH];
        let mut top = 0usize;
        let mut current = 0u32;
        loop {
            let node = &self.nodes[current as usize];
            if node.count > 0 {
                let first = node.first_or_right as usize;
                for slot in first..first + node.count as usize {
                    if let Some((t, u, v)) =
                        intersect(&self.triangles[slot], origin, direction, t_min, *limit)
                    {
                        *limit = t;
                        // `slot` < number of triangles < 2^32.
                        if on_hit(slot as u32, t, u, v) {
                            return;
                        }
                    }
                }
            } else {
                let left = current + 1;
                let right = node.first_or_right;
                let t_left = slab(&self.nodes[left as usize], &o, &inv, t_min, *limit);
                let t_right = slab(&self.nodes[right as usize], &o, &inv, t_min, *limit);
                match (t_left, t_right) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (left, right) } else { (right, left) };
                        // Pushes never exceed the tree depth, which `build_node` keeps below
                        // `STACK_DEPTH` (median splits from `MEDIAN_DEPTH` on).
                        stack[top] = far;
                        top += 1;
                        current = near;
                        continue;
                    }
                    (Some(_), None) => {
                        current = left;
                        continue;
                    }
                    (None, Some(_)) => {
                        current = right;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            if top == 0 {
                return;
            }
            top -= 1;
            current = stack[top];
        }
    }
}

/// Entry distance of a ray into a node's box, if it enters within `(t_min, t_max)`.
#[inline]
fn slab(node: &Node, o: &[f64; 3], inv: &[f64; 3], t_min: f64, t_max: f64) -> Option<f64> {
    let mut t0 = t_min;
    let mut t1 = t_max;
    for k in 0..3 {
        if inv[k].is_infinite() {
            // The ray runs parallel to this slab: inside it (boundary included) or never.
            if o[k] < node.min[k] || o[k] > node.max[k] {
                return None;
            }
            continue;
        }
        let a = (node.min[k] - o[k]) * inv[k];
        let b = (node.max[k] - o[k]) * inv[k];
        let (near, far) = if a <= b { (a, b) } else { (b, a) };
        t0 = t0.max(near);
        t1 = t1.min(far);
    }
    (t0 <= t1).then_some(t0)
}

/// Möller–Trumbore: `(t, u, v)` if the ray hits the triangle with `t_min < t < t_max`.
#[inline]
pub(crate) fn intersect(
    tri: &PackedTriangle,
    origin: &Point3<f64>,
    direction: &Vector3<f64>,
    t_min: f64,
    t_max: f64,
) -> Option<(f64, f64, f64)> {
    const EDGE_EPS: f64 = 1e-12;
    let p = direction.cross(&tri.e2);
    let det = tri.e1.dot(&p);
    if det.abs() < 1e-300 {
        return None;
    }
    let inv_det = 1.0 / det;
    let s = origin.coords - tri.v0;
    let u = s.dot(&p) * inv_det;
    if !(-EDGE_EPS..=1.0 + EDGE_EPS).contains(&u) {
        return None;
    }
    let q = s.cross(&tri.e1);
    let v = direction.dot(&q) * inv_det;
    if v < -EDGE_EPS || u + v > 1.0 + EDGE_EPS {
        return None;
    }
    let t = tri.e2.dot(&q) * inv_det;
    (t > t_min && t < t_max).then_some((t, u, v))
}

fn build_node(items: &mut [BuildItem], offset: usize, depth: usize, nodes: &mut Vec<Node>) -> u32 {
    let mut bounds = Aabb::EMPTY;
    let mut centroid_bounds = Aabb::EMPTY;
    for it in items.iter() {
        bounds.grow(&it.bounds);
        centroid_bounds.grow_point(&it.centroid);
    }
    // Node indices stay far below 2^32 for any mesh this crate loads.
    let index = nodes.len() as u32;
    nodes.push(Node {
        min: bounds.min,
        max: bounds.max,
        first_or_right: offset as u32,
        count: items.len() as u32,
    });
    if items.len() <= MAX_LEAF {
        return index;
    }
    let split = if depth >= MEDIAN_DEPTH {
        None
    } else {
        best_split(items, &centroid_bounds)
    };
    let mid = match split {
        Some((axis, split_at)) => partition(items, |it| it.centroid[axis] < split_at),
        None => 0,
    };
    let mid = if mid == 0 || mid == items.len() {
        // No usable SAH plane (all centroids in one bin, or too deep): median split along
        // the widest centroid axis.
        let axis = (0..3)
            .max_by(|&a, &b| {
                let ea = centroid_bounds.max[a] - centroid_bounds.min[a];
                let eb = centroid_bounds.max[b] - centroid_bounds.min[b];
                ea.total_cmp(&eb)
            })
            .unwrap_or(0);
        items.sort_by(|a, b| a.centroid[axis].total_cmp(&b.centroid[axis]));
        items.len() / 2
    } else {
        mid
    };
    let (left, right) = items.split_at_mut(mid);
    build_node(left, offset, depth + 1, nodes);
    let right_index = build_node(right, offset + mid, depth + 1, nodes);
    nodes[index as usize].first_or_right = right_index;
    nodes[index as usize].count = 0;
    index
}

/// The SAH-best split plane `(axis, coordinate)` over binned centroids, or `None` when every
/// centroid falls in one bin.
fn best_split(items: &[BuildItem], centroids: &Aabb) -> Option<(usize, f64)> {
    let mut best: Option<(f64, usize, f64)> = None;
    for axis in 0..3 {
        let lo = centroids.min[axis];
        let extent = centroids.max[axis] - lo;
        if extent <= 0.0 {
            continue;
        }
        let scale = BINS as f64 / extent;
        let mut bin_bounds = [Aabb::EMPTY; BINS];
        let mut bin_count = [0usize; BINS];
        for it in items {
            let b = (((it.centroid[axis] - lo) * scale) as usize).min(BINS - 1);
            bin_count[b] += 1;
            bin_bounds[b].grow(&it.bounds);
        }
        let mut right_area = [0.0; BINS];
        let mut right_count = [0usize; BINS];
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for b in (1..BINS).rev() {
            acc.grow(&bin_bounds[b]);
            n += bin_count[b];
            right_area[b] = acc.half_area();
            right_count[b] = n;
        }
        let mut acc = Aabb::EMPTY;
        let mut n = 0;
        for b in 0..BINS - 1 {
            acc.grow(&bin_bounds[b]);
            n += bin_count[b];
            let cost = acc.half_area() * n as f64 + right_area[b + 1] * right_count[b + 1] as f64;
            if n > 0 && right_count[b + 1] > 0 && best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, lo + (b + 1) as f64 / scale));
            }
        }
    }
    best.map(|(_, axis, at)| (axis, at))
}

fn partition(items: &mut [BuildItem], pred: impl Fn(&BuildItem) -> bool) -> usize {
    let mut i = 0;
    for j in 0..items.len() {
        if pred(&items[j]) {
            items.swap(i, j);
            i += 1;
        }
    }
    i
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize) -> Vec<[Point3<f64>; 3]> {
        let mut tris = Vec::new();
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (i as f64, j as f64);
                let z = |x: f64, y: f64| 0.1 * (x * 0.7).sin() + 0.05 * (y * 1.3).cos();
                let p = |x: f64, y: f64| Point3::new(x, y, 10.0 + z(x, y));
                tris.push([p(x, y), p(x + 1.0, y), p(x + 1.0, y + 1.0)]);
                tris.push([p(x, y), p(x + 1.0, y + 1.0), p(x, y + 1.0)]);
            }
        }
        tris
    }

    fn brute(tris: &[[Point3<f64>; 3]], o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, u32)> {
        let mut best: Option<(f64, u32)> = None;
        for (i, t) in tris.iter().enumerate() {
            let packed = PackedTriangle {
                v0: t[0].coords,
                e1: t[1] - t[0],
                e2: t[2] - t[0],
            };
            if let Some((tt, _, _)) = intersect(&packed, o, d, 0.0, f64::INFINITY)
                && best.is_none_or(|(b, _)| tt < b)
            {
                best = Some((tt, i as u32));
            }
        }
        best
    }

    #[test]
    fn closest_hit_agrees_with_brute_force_and_any_hit() {
        let tris = grid(20);
        let bvh = Bvh::build(&tris);
        assert!(bvh.node_count() > 10);
        let o = Point3::new(10.0, 10.0, -5.0);
        let mut hits = 0;
        for j in 0..41 {
            for i in 0..41 {
                let target =
                    Point3::new(-0.25 + i as f64 * 0.5123, -0.25 + j as f64 * 0.5071, 10.0);
                let d = target - o;
                let a = bvh.closest_hit(&o, &d, 0.0, f64::INFINITY);
                let b = brute(&tris, &o, &d);
                match (a, b) {
                    (Some(a), Some((t, _))) => {
                        hits += 1;
                        // Same distance (the triangle may differ on a shared edge).
                        assert!((a.t - t).abs() < 1e-12, "t {} vs {}", a.t, t);
                        assert!(bvh.any_hit(&o, &d, 0.0, f64::INFINITY));
                        assert!(!bvh.any_hit(&o, &d, 0.0, a.t * (1.0 - 1e-6)));
                    }
                    (None, None) => assert!(!bvh.any_hit(&o, &d, 0.0, f64::INFINITY)),
                    other => panic!("bvh and brute force disagree: {other:?}"),
                }
            }
        }
        assert!(hits > 1000, "{hits} hits");
    }
}
