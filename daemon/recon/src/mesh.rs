//! The textured triangle mesh built from the per-pixel point grid (DESIGN.md §2 step 9).
//!
//! Every camera pixel with a 3D point becomes a vertex. Each 2×2 cell of pixels whose four
//! corners all have points gives two triangles, split along the diagonal with the smaller
//! depth difference; a triangle whose depth range exceeds
//! [`MeshOptions::max_relative_depth_jump`] × its nearest depth spans a depth jump (an
//! occlusion edge, the silhouette against a far background) and is dropped.
//!
//! Geometry is in the camera frame (DESIGN.md §7): millimetres, x right, y down, z forward.
//! Triangles are wound so that their geometric normal points towards the camera (−z), i.e.
//! counter-clockwise as seen from the camera; vertex normals are oriented the same way.
//! Texture coordinates are the camera pixel centres normalised to `[0, 1]` with the origin at
//! the top-left corner of the texture image (glTF's convention; OBJ flips v on export).

use rayon::prelude::*;
use rig_calibration::normal_at;
use rig_fringe::GrayF32;

/// Knobs of mesh building.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshOptions {
    /// A triangle is dropped when `(z_max − z_min) > max_relative_depth_jump × z_min` over its
    /// three vertices (dimensionless; 0.02 = 12 mm between neighbouring pixels at 600 mm).
    pub max_relative_depth_jump: f32,
}

impl Default for MeshOptions {
    fn default() -> Self {
        Self {
            max_relative_depth_jump: 0.02,
        }
    }
}

/// An indexed triangle mesh with per-vertex normals, texture coordinates and colours.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions in the camera frame, mm.
    pub positions_mm: Vec<[f32; 3]>,
    /// Unit vertex normals in the camera frame, facing the camera.
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates `((x + 0.5) / width, (y + 0.5) / height)` of the vertex's camera
    /// pixel, origin top-left.
    pub texcoords: Vec<[f32; 2]>,
    /// Vertex colour (sRGB 8-bit) from the texture frame.
    pub colors: Vec<[u8; 3]>,
    /// Camera pixel `(x, y)` each vertex comes from.
    pub pixels: Vec<[u32; 2]>,
    /// Triangles as vertex indices, counter-clockwise seen from the camera.
    pub triangles: Vec<[u32; 3]>,
    /// Size of the camera image (and texture) the mesh was built from, px.
    pub image_size: [u32; 2],
}

/// Figures about one mesh build.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MeshReport {
    /// Vertices (camera pixels with a point).
    pub vertices: usize,
    /// Triangles kept.
    pub triangles: usize,
    /// Triangles dropped because they spanned a depth jump.
    pub triangles_dropped: usize,
}

/// Why a mesh cannot be built from the given grids.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MeshError {
    /// A grid does not have `width × height` entries, or the texture has another size.
    #[error("{what} has {got} entries; the {width}x{height} grid needs {expected}")]
    GridSize {
        /// Which input.
        what: &'static str,
        /// Grid width.
        width: u32,
        /// Grid height.
        height: u32,
        /// Entries expected.
        expected: usize,
        /// Entries given.
        got: usize,
    },
    /// More vertices than a `u32` index can address.
    #[error("grid of {0} pixels is too large for 32-bit vertex indices")]
    TooLarge(usize),
}

fn is_point(p: &[f32; 3]) -> bool {
    p.iter().all(|c| c.is_finite()) && p[2] > 0.0
}

fn normalised(v: [f32; 3]) -> Option<[f32; 3]> {
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    (len.is_finite() && len > 0.0).then(|| [v[0] / len, v[1] / len, v[2] / len])
}

/// Builds the mesh from the point grid (`width × height`, row-major, NaN = no point), the
/// normal grid (same layout) and the texture frame (same size).
///
/// Normals that point away from the camera are flipped; a missing normal is replaced by the
/// direction towards the camera.
pub fn build_mesh(
    width: u32,
    height: u32,
    points_mm: &[[f32; 3]],
    normals: &[[f32; 3]],
    texture: &GrayF32,
    options: &MeshOptions,
) -> Result<(Mesh, MeshReport), MeshError> {
    let n = width as usize * height as usize;
    if normals.len() != n {
        return Err(MeshError::GridSize {
            what: "normal grid",
            width,
            height,
            expected: n,
            got: normals.len(),
        });
    }
    build_mesh_with(
        width,
        height,
        points_mm,
        &|i, _, _| normals[i],
        texture,
        options,
    )
}

/// [`build_mesh`] with each vertex's normal computed from the point grid where the vertex is
/// made ([`normal_at`]: the normal [`rig_calibration::normals_from_points`] gives that pixel),
/// instead of from a normal grid: the same mesh, without a second full-size grid (12 bytes a
/// camera pixel, 27 MB at 1688×1352) or a pass over the pixels that have no point.
pub fn build_mesh_with_point_normals(
    width: u32,
    height: u32,
    points_mm: &[[f32; 3]],
    texture: &GrayF32,
    options: &MeshOptions,
) -> Result<(Mesh, MeshReport), MeshError> {
    let (w, h) = (width as usize, height as usize);
    let normal_of = |_, x, y| normal_at(points_mm, w, h, x, y).unwrap_or([f32::NAN; 3]);
    build_mesh_with(width, height, points_mm, &normal_of, texture, options)
}

/// [`build_mesh`] with the (possibly unnormalised or NaN) normal of pixel `i` at `(x, y)`
/// given by `normal_of(i, x, y)`.
fn build_mesh_with(
    width: u32,
    height: u32,
    points_mm: &[[f32; 3]],
    normal_of: &(dyn Fn(usize, usize, usize) -> [f32; 3] + Sync),
    texture: &GrayF32,
    options: &MeshOptions,
) -> Result<(Mesh, MeshReport), MeshError> {
    let n = width as usize * height as usize;
    let check = |what: &'static str, got: usize| {
        if got == n {
            Ok(())
        } else {
            Err(MeshError::GridSize {
                what,
                width,
                height,
                expected: n,
                got,
            })
        }
    };
    check("point grid", points_mm.len())?;
    check("texture", texture.as_raw().len())?;
    if texture.dimensions() != (width, height) {
        return Err(MeshError::GridSize {
            what: "texture",
            width,
            height,
            expected: n,
            got: texture.as_raw().len(),
        });
    }
    if n >= u32::MAX as usize {
        return Err(MeshError::TooLarge(n));
    }

    let w = width as usize;
    let h = height as usize;
    if n == 0 {
        return Ok((
            Mesh {
                image_size: [width, height],
                ..Mesh::default()
            },
            MeshReport::default(),
        ));
    }
    // Vertex numbering, row by row: each row's first vertex index, from the rows' point
    // counts (rows are independent, so every pass below runs over rows in parallel and
    // yields exactly the serial, raster-order result).
    let row_counts: Vec<usize> = points_mm
        .par_chunks(w)
        .map(|row| row.iter().filter(|p| is_point(p)).count())
        .collect();
    let mut row_first = Vec::with_capacity(h + 1);
    let mut vertex_count = 0usize;
    for count in &row_counts {
        row_first.push(vertex_count);
        vertex_count += count;
    }
    row_first.push(vertex_count);

    let mut mesh = Mesh {
        positions_mm: vec![[0.0; 3]; vertex_count],
        normals: vec![[0.0; 3]; vertex_count],
        texcoords: vec![[0.0; 2]; vertex_count],
        colors: vec![[0; 3]; vertex_count],
        pixels: vec![[0; 2]; vertex_count],
        triangles: Vec::new(),
        image_size: [width, height],
    };
    // Every entry is written by the row pass below (u32::MAX = no vertex), in parallel: the
    // zeroed allocation is not filled serially first.
    let mut vertex_of = vec![0u32; n];
    {
        let rows = VertexRows {
            positions: split_rows(&mut mesh.positions_mm, &row_first),
            normals: split_rows(&mut mesh.normals, &row_first),
            texcoords: split_rows(&mut mesh.texcoords, &row_first),
            colors: split_rows(&mut mesh.colors, &row_first),
            pixels: split_rows(&mut mesh.pixels, &row_first),
        };
        let (w_f, h_f) = (width as f32, height as f32);
        let grey = texture.as_raw();
        vertex_of
            .par_chunks_mut(w)
            .zip(rows.into_par_iter())
            .enumerate()
            .for_each(|(y, (vertex_row, out))| {
                let start = y * w;
                let mut k = 0usize;
                for (x, vertex) in vertex_row.iter_mut().enumerate() {
                    let i = start + x;
                    let p = &points_mm[i];
                    if !is_point(p) {
                        *vertex = u32::MAX;
                        continue;
                    }
                    // Fewer than u32::MAX pixels (checked above): the index fits.
                    *vertex = (row_first[y] + k) as u32;
                    out.positions[k] = *p;
                    out.normals[k] = match normalised(normal_of(i, x, y)) {
                        Some(nv) if nv[0] * p[0] + nv[1] * p[1] + nv[2] * p[2] > 0.0 => {
                            [-nv[0], -nv[1], -nv[2]]
                        }
                        Some(nv) => nv,
                        // Towards the camera.
                        None => normalised([-p[0], -p[1], -p[2]]).unwrap_or([0.0, 0.0, -1.0]),
                    };
                    out.texcoords[k] = [(x as f32 + 0.5) / w_f, (y as f32 + 0.5) / h_f];
                    let level = grey[i];
                    let byte = if level.is_finite() {
                        (level.clamp(0.0, 1.0) * 255.0).round() as u8
                    } else {
                        0
                    };
                    out.colors[k] = [byte; 3];
                    out.pixels[k] = [x as u32, y as u32];
                    k += 1;
                }
            });
    }

    let jump = options.max_relative_depth_jump;
    let positions = &mesh.positions_mm;
    let z_of = |v: u32| positions[v as usize][2];
    let vertex_of = &vertex_of;
    // Per band of rows: its triangles in raster order and the count dropped.
    let bands: Vec<(Vec<[u32; 3]>, usize)> = (0..h.saturating_sub(1))
        .into_par_iter()
        .step_by(TRIANGLE_BAND_ROWS)
        .map(|first| {
            let mut triangles = Vec::new();
            let mut dropped = 0usize;
            for y in first..(first + TRIANGLE_BAND_ROWS).min(h - 1) {
                for x in 0..w.saturating_sub(1) {
                    let i = y * w + x;
                    let (a, b, c, d) = (
                        vertex_of[i],
                        vertex_of[i + 1],
                        vertex_of[i + w],
                        vertex_of[i + w + 1],
                    );
                    if a == u32::MAX || b == u32::MAX || c == u32::MAX || d == u32::MAX {
                        continue;
                    }
                    // a b
                    // c d   split along the diagonal with the smaller depth difference.
                    let pair = if (z_of(a) - z_of(d)).abs() <= (z_of(b) - z_of(c)).abs() {
                        [[a, c, d], [a, d, b]]
                    } else {
                        [[a, c, b], [b, c, d]]
                    };
                    for tri in pair {
                        let zs = tri.map(z_of);
                        let z_min = zs[0].min(zs[1]).min(zs[2]);
                        let z_max = zs[0].max(zs[1]).max(zs[2]);
                        if z_max - z_min > jump * z_min {
                            dropped += 1;
                        } else {
                            triangles.push(tri);
                        }
                    }
                }
            }
            (triangles, dropped)
        })
        .collect();
    let mut triangles = Vec::with_capacity(bands.iter().map(|(t, _)| t.len()).sum());
    let mut report = MeshReport {
        vertices: vertex_count,
        ..MeshReport::default()
    };
    for (band, dropped) in bands {
        triangles.extend_from_slice(&band);
        report.triangles_dropped += dropped;
    }
    mesh.triangles = triangles;
    report.triangles = mesh.triangles.len();
    Ok((mesh, report))
}

/// Rows of camera pixels per parallel work item of the triangle pass.
const TRIANGLE_BAND_ROWS: usize = 8;

/// `data` cut into consecutive pieces `offsets[k]..offsets[k + 1]` (one per image row).
fn split_rows<'a, T>(mut data: &'a mut [T], offsets: &[usize]) -> Vec<&'a mut [T]> {
    let mut pieces = Vec::with_capacity(offsets.len().saturating_sub(1));
    for pair in offsets.windows(2) {
        let (piece, rest) = std::mem::take(&mut data).split_at_mut(pair[1] - pair[0]);
        pieces.push(piece);
        data = rest;
    }
    pieces
}

/// Each row's slices of the vertex attributes.
struct VertexRows<'a> {
    positions: Vec<&'a mut [[f32; 3]]>,
    normals: Vec<&'a mut [[f32; 3]]>,
    texcoords: Vec<&'a mut [[f32; 2]]>,
    colors: Vec<&'a mut [[u8; 3]]>,
    pixels: Vec<&'a mut [[u32; 2]]>,
}

/// One row's slices of the vertex attributes.
struct VertexRow<'a> {
    positions: &'a mut [[f32; 3]],
    normals: &'a mut [[f32; 3]],
    texcoords: &'a mut [[f32; 2]],
    colors: &'a mut [[u8; 3]],
    pixels: &'a mut [[u32; 2]],
}

impl<'a> VertexRows<'a> {
    /// The rows, in order, for a parallel pass.
    fn into_par_iter(self) -> impl IndexedParallelIterator<Item = VertexRow<'a>> {
        let rows: Vec<VertexRow<'a>> = self
            .positions
            .into_iter()
            .zip(self.normals)
            .zip(self.texcoords)
            .zip(self.colors)
            .zip(self.pixels)
            .map(
                |((((positions, normals), texcoords), colors), pixels)| VertexRow {
                    positions,
                    normals,
                    texcoords,
                    colors,
                    pixels,
                },
            )
            .collect();
        rows.into_par_iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fronto-parallel grid of points, 1 mm apart, at depth `z(x, y)`.
    fn grid(w: u32, h: u32, z: impl Fn(u32, u32) -> f32) -> Vec<[f32; 3]> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                [x as f32, y as f32, z(x, y)]
            })
            .collect()
    }

    fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    #[test]
    fn full_grid_has_two_triangles_per_cell_facing_the_camera() {
        let (w, h) = (6u32, 5u32);
        let points = grid(w, h, |_, _| 600.0);
        let normals = vec![[0.0, 0.0, 1.0]; (w * h) as usize]; // away: must be flipped
        let texture = GrayF32::from_pixel(w, h, image::Luma([0.5]));
        let (mesh, report) =
            build_mesh(w, h, &points, &normals, &texture, &MeshOptions::default()).unwrap();
        assert_eq!(report.vertices, 30);
        assert_eq!(report.triangles, 2 * 5 * 4);
        assert_eq!(report.triangles_dropped, 0);
        for t in &mesh.triangles {
            let p = t.map(|v| mesh.positions_mm[v as usize]);
            let e1 = [p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]];
            let e2 = [p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]];
            assert!(cross(e1, e2)[2] < 0.0, "triangle {t:?} faces away");
        }
        assert!(mesh.normals.iter().all(|n| *n == [0.0, 0.0, -1.0]));
        assert_eq!(mesh.colors[0], [128, 128, 128]);
        assert_eq!(mesh.texcoords[0], [0.5 / 6.0, 0.5 / 5.0]);
        assert_eq!(mesh.pixels[7], [1, 1]);
    }

    #[test]
    fn triangles_across_a_depth_step_are_dropped() {
        let (w, h) = (10u32, 4u32);
        // Step of 50 mm between columns 4 and 5 (8 % of 600 mm > 2 %).
        let points = grid(w, h, |x, _| if x < 5 { 600.0 } else { 650.0 });
        let normals = vec![[f32::NAN; 3]; (w * h) as usize];
        let texture = GrayF32::new(w, h);
        let (mesh, report) =
            build_mesh(w, h, &points, &normals, &texture, &MeshOptions::default()).unwrap();
        // 9 × 3 cells, the 3 cells of column 4 straddle the step.
        assert_eq!(report.triangles_dropped, 6);
        assert_eq!(report.triangles, 2 * 8 * 3);
        for t in &mesh.triangles {
            let zs = t.map(|v| mesh.positions_mm[v as usize][2]);
            assert!(zs.iter().all(|&z| z == zs[0]), "{zs:?} spans the step");
        }
        // A gentler step (5 mm = 0.8 %) is kept.
        let points = grid(w, h, |x, _| if x < 5 { 600.0 } else { 605.0 });
        let (_, report) =
            build_mesh(w, h, &points, &normals, &texture, &MeshOptions::default()).unwrap();
        assert_eq!(report.triangles_dropped, 0);
        assert_eq!(report.triangles, 2 * 9 * 3);
    }

    #[test]
    fn cells_with_a_missing_corner_give_no_triangles() {
        let (w, h) = (4u32, 4u32);
        let mut points = grid(w, h, |_, _| 500.0);
        points[5] = [f32::NAN; 3]; // pixel (1, 1): corner of 4 cells
        let normals = vec![[0.0, 0.0, -1.0]; 16];
        let texture = GrayF32::new(w, h);
        let (mesh, report) =
            build_mesh(w, h, &points, &normals, &texture, &MeshOptions::default()).unwrap();
        assert_eq!(report.vertices, 15);
        assert_eq!(report.triangles, 2 * (9 - 4));
        assert!(mesh.triangles.iter().flatten().all(|&v| (v as usize) < 15));
    }

    #[test]
    fn vertices_and_triangles_come_in_raster_order_over_many_row_bands() {
        // 41 × 37 pixels (several parallel bands of rows), points missing here and there and
        // a depth step, against what the rules say cell by cell.
        let (w, h) = (41u32, 37u32);
        let mut points = grid(w, h, |x, y| if x + y < 40 { 600.0 } else { 640.0 });
        for i in (0..points.len()).filter(|i| (i * 7919) % 13 == 0) {
            points[i] = [f32::NAN; 3];
        }
        let normals = vec![[0.0, 0.0, -1.0]; (w * h) as usize];
        let texture = GrayF32::new(w, h);
        let (mesh, report) =
            build_mesh(w, h, &points, &normals, &texture, &MeshOptions::default()).unwrap();
        let pixel_index = |p: [u32; 2]| (p[1] * w + p[0]) as usize;
        let indices: Vec<usize> = mesh.pixels.iter().map(|&p| pixel_index(p)).collect();
        let expected: Vec<usize> = (0..points.len())
            .filter(|&i| is_point(&points[i]))
            .collect();
        assert_eq!(indices, expected);
        for (k, &i) in indices.iter().enumerate() {
            assert_eq!(mesh.positions_mm[k], points[i]);
        }
        // Every cell with four points gives two triangles, kept or dropped, and the kept ones
        // follow the cells' raster order.
        let mut cells = 0;
        let mut last_cell = 0;
        for y in 0..h - 1 {
            for x in 0..w - 1 {
                let i = (y * w + x) as usize;
                let w = w as usize;
                if [i, i + 1, i + w, i + w + 1]
                    .iter()
                    .all(|&j| is_point(&points[j]))
                {
                    cells += 1;
                }
            }
        }
        assert_eq!(report.triangles + report.triangles_dropped, 2 * cells);
        assert!(report.triangles_dropped > 0 && report.triangles > 0);
        for t in &mesh.triangles {
            let cell = t
                .iter()
                .map(|&v| pixel_index(mesh.pixels[v as usize]))
                .min()
                .unwrap();
            assert!(cell >= last_cell);
            last_cell = cell;
        }
    }

    #[test]
    fn point_normals_give_the_mesh_of_the_normal_grid_bit_for_bit() {
        // A curved surface with holes and a depth step: every normal case (central, one-sided,
        // at a jump, missing) occurs.
        let (w, h) = (23u32, 17u32);
        let mut points: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let z = 600.0
                    + 0.05 * (x - 11.0).powi(2)
                    + 0.03 * (y - 8.0).powi(2)
                    + if x > 15.0 { 40.0 } else { 0.0 };
                [(x - 11.0) * z / 900.0, (y - 8.0) * z / 900.0, z]
            })
            .collect();
        for i in (0..points.len()).filter(|i| (i * 7919) % 11 == 0) {
            points[i] = [f32::NAN; 3];
        }
        let texture = GrayF32::from_fn(w, h, |x, y| image::Luma([(x * y) as f32 / 400.0]));
        let options = MeshOptions::default();
        let normals = rig_calibration::normals_from_points(w, h, &points);
        let (grid_mesh, grid_report) =
            build_mesh(w, h, &points, &normals, &texture, &options).unwrap();
        let (mesh, report) =
            build_mesh_with_point_normals(w, h, &points, &texture, &options).unwrap();
        assert_eq!(report, grid_report);
        assert!(report.vertices > 300 && report.triangles_dropped > 0);
        let bits =
            |m: &Mesh| -> Vec<u32> { m.normals.iter().flatten().map(|v| v.to_bits()).collect() };
        assert_eq!(bits(&mesh), bits(&grid_mesh));
        assert_eq!(mesh.positions_mm, grid_mesh.positions_mm);
        assert_eq!(mesh.triangles, grid_mesh.triangles);
        // The normals are real ones: unit length, facing the camera, not the fallback.
        for (nv, p) in mesh.normals.iter().zip(&mesh.positions_mm) {
            let len = (nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-5, "length {len}");
            assert!(nv[0] * p[0] + nv[1] * p[1] + nv[2] * p[2] < 0.0);
        }
        assert!(mesh.normals.iter().filter(|nv| nv[0] != 0.0).count() > 200);
    }

    #[test]
    fn mismatched_grids_are_an_error() {
        let texture = GrayF32::new(4, 4);
        let points = vec![[0.0, 0.0, 1.0]; 15];
        let normals = vec![[0.0, 0.0, -1.0]; 16];
        let err = build_mesh(4, 4, &points, &normals, &texture, &MeshOptions::default());
        assert!(matches!(err, Err(MeshError::GridSize { got: 15, .. })));
        let texture = GrayF32::new(8, 2);
        let points = vec![[0.0, 0.0, 1.0]; 16];
        let err = build_mesh(4, 4, &points, &normals, &texture, &MeshOptions::default());
        assert!(matches!(
            err,
            Err(MeshError::GridSize {
                what: "texture",
                ..
            })
        ));
    }
}
