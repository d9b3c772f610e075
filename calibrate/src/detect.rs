//! Checkerboard detection without OpenCV: finds the inner-corner grid of a given board in a
//! grey image, orders it row-major from a defined corner, and refines every corner to
//! sub-pixel precision.
//!
//! Method:
//! 1. **Saddle response** at a few scales: on the image smoothed with σ, the Hessian of an
//!    X-junction has a negative determinant, so `S = Lxy² − Lxx·Lyy` is positive at board
//!    corners, zero along straight edges and negative on blobs. Local maxima of `S` are
//!    candidates.
//! 2. **Ring test**: a circle around a true corner crosses exactly four dark/bright sectors;
//!    candidates with any other number of transitions are dropped.
//! 3. **Grid growing** from strong seeds: the nearest neighbour and a roughly perpendicular
//!    one give the two lattice steps; the grid grows breadth-first by predicting each
//!    neighbour from the local lattice (linear extrapolation) and accepting the candidate
//!    nearest to the prediction within 30 % of a step. A grid is accepted only if it is a full
//!    `cols × rows` rectangle whose rows and columns are smooth (no kinks).
//! 4. **Ordering**: among the lattice symmetries that keep the board's handedness (the board is
//!    seen from its printed side), the square colour decides when the board is not symmetric
//!    under a half turn (`cols + rows` odd: corner 0 is the one whose diagonal outer square is
//!    dark); otherwise (and for square boards) corner 0 is chosen so that the column axis
//!    points most nearly along image +x.
//! 5. **Sub-pixel refinement** by gradient orthogonality (the image gradient at every point
//!    near a corner is perpendicular to the vector from the corner to that point), iterated
//!    with a Gaussian-weighted window of about a quarter square.
//! 6. **Blur measure**: the median width of the board's edges (contrast / peak gradient, ≈ 2.5 σ
//!    of a Gaussian blur); views whose edges are wider than a fraction of a square are
//!    reported as too blurred.

use crate::board::BoardSpec;
use crate::raster::Raster;
use image::GrayImage;
use nalgebra::{Matrix2, Point2, Vector2};
use rig_fringe::GrayF32;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, VecDeque};

/// Knobs of the detector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectOptions {
    /// A view is rejected as too blurred when the median edge width exceeds this fraction of
    /// the median square side (both in image px).
    pub max_edge_width_fraction: f64,
    /// Half-size of the sub-pixel refinement window in px; `None` picks about a quarter of a
    /// square (3..=12 px).
    pub refine_half_window_px: Option<u32>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            max_edge_width_fraction: 0.25,
            refine_half_window_px: None,
        }
    }
}

/// A detected board: every inner corner, row-major from corner 0 (see module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoardDetection {
    /// Corner `(col, row)` at index `row * cols + col`, image px (sub-pixel).
    pub corners_px: Vec<Point2<f64>>,
    /// Median distance between neighbouring corners, px.
    pub square_px: f64,
    /// Median edge width (contrast / peak gradient), px: ≈ 2.5 σ of the blur.
    pub edge_width_px: f64,
    /// Mean shift applied by the sub-pixel refinement, px (diagnostic).
    pub mean_refinement_shift_px: f64,
}

/// Why no board was detected in an image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum DetectFailure {
    /// The image cannot be searched (too small, no contrast, not finite).
    #[error("image unusable: {detail}")]
    InvalidImage {
        /// What is wrong.
        detail: String,
    },
    /// No complete grid of the requested size was found.
    #[error("board not found: {detail}")]
    NotFound {
        /// The best partial result, e.g. "largest grid 12x9, expected 13x9".
        detail: String,
    },
    /// The board was found but its edges are too soft for precise corners.
    #[error("board too blurred: edge width {edge_width_px:.1} px > {limit_px:.1} px")]
    TooBlurred {
        /// Median edge width, px.
        edge_width_px: f64,
        /// The limit (fraction × square side), px.
        limit_px: f64,
    },
}

/// Detects the board in an 8-bit image.
pub fn detect_board_u8(
    image: &GrayImage,
    board: &BoardSpec,
    options: &DetectOptions,
) -> Result<BoardDetection, DetectFailure> {
    detect_in_raster(&Raster::from_gray_u8(image), board, options)
}

/// Detects the board in a normalised `f32` image (any positive scale; NaNs count as 0).
pub fn detect_board(
    image: &GrayF32,
    board: &BoardSpec,
    options: &DetectOptions,
) -> Result<BoardDetection, DetectFailure> {
    detect_in_raster(&Raster::from_gray_f32(image), board, options)
}

/// A corner candidate.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    px: Point2<f64>,
    response: f32,
}

pub(crate) fn detect_in_raster(
    raster: &Raster,
    board: &BoardSpec,
    options: &DetectOptions,
) -> Result<BoardDetection, DetectFailure> {
    if let Err(e) = board.validate() {
        return Err(DetectFailure::InvalidImage {
            detail: e.to_string(),
        });
    }
    if raster.width < 32 || raster.height < 32 {
        return Err(DetectFailure::InvalidImage {
            detail: format!("{}x{} is smaller than 32x32", raster.width, raster.height),
        });
    }
    let lo = raster.percentile(0.01);
    let hi = raster.percentile(0.99);
    if (hi - lo).is_nan() || hi - lo <= 1e-3 {
        return Err(DetectFailure::InvalidImage {
            detail: "image has no contrast".into(),
        });
    }
    // Normalise to [0, 1] between the 1st and 99th percentile so thresholds are absolute.
    let scale = 1.0 / (hi - lo);
    let norm = Raster {
        width: raster.width,
        height: raster.height,
        data: raster.data.iter().map(|&v| (v - lo) * scale).collect(),
    };
    let fine = norm.gaussian(0.7);
    let mut best_partial = (0usize, String::from("no corner candidates"));
    for sigma in [2.0, 1.2, 3.5, 6.0] {
        let candidates = saddle_candidates(&norm, sigma);
        let ring_radius = (3.0 * sigma).max(4.0);
        let candidates: Vec<Candidate> = candidates
            .into_iter()
            .filter(|c| ring_test(&fine, c.px, ring_radius))
            .collect();
        if candidates.len() < board.corner_count() {
            if candidates.len() > best_partial.0 {
                best_partial = (
                    candidates.len(),
                    format!(
                        "{} corner-like points at the best scale, {} needed",
                        candidates.len(),
                        board.corner_count()
                    ),
                );
            }
            continue;
        }
        match find_grid(&candidates, board) {
            Ok(grid) => {
                let ordered = order_grid(&grid, board, &fine);
                return finish(&norm, &fine, ordered, board, options);
            }
            Err((found, detail)) => {
                if found > best_partial.0 {
                    best_partial = (found, detail);
                }
            }
        }
    }
    Err(DetectFailure::NotFound {
        detail: best_partial.1,
    })
}

/// Local maxima of the saddle response `Lxy² − Lxx·Lyy` at scale `sigma`.
fn saddle_candidates(image: &Raster, sigma: f64) -> Vec<Candidate> {
    let l = image.gaussian(sigma);
    let (w, h) = (l.width, l.height);
    let mut s = Raster::new(w, h);
    let mut max_s = 0.0f32;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let c = l.at(x, y);
            let lxx = l.at(x + 1, y) - 2.0 * c + l.at(x - 1, y);
            let lyy = l.at(x, y + 1) - 2.0 * c + l.at(x, y - 1);
            let lxy = 0.25
                * (l.at(x + 1, y + 1) - l.at(x + 1, y - 1) - l.at(x - 1, y + 1)
                    + l.at(x - 1, y - 1));
            let v = lxy * lxy - lxx * lyy;
            s.data[y * w + x] = v;
            max_s = max_s.max(v);
        }
    }
    if max_s <= 0.0 {
        return Vec::new();
    }
    let threshold = max_s * 2e-3;
    let radius = (1.5 * sigma).round().max(2.0) as isize;
    let margin = (radius + 1) as usize;
    let mut out = Vec::new();
    for y in margin..h.saturating_sub(margin) {
        for x in margin..w.saturating_sub(margin) {
            let v = s.data[y * w + x];
            if v < threshold {
                continue;
            }
            let mut is_max = true;
            'nms: for dy in -radius..=radius {
                for dx in -radius..=radius {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let o = s.at((x as isize + dx) as usize, (y as isize + dy) as usize);
                    // Ties broken by raster order so a plateau yields one maximum.
                    if o > v || (o == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'nms;
                    }
                }
            }
            if is_max {
                // Quadratic peak interpolation for a better starting point.
                let fx = |xx: usize, yy: usize| f64::from(s.at(xx, yy));
                let (c, l_, r_, u_, d_) = (
                    fx(x, y),
                    fx(x - 1, y),
                    fx(x + 1, y),
                    fx(x, y - 1),
                    fx(x, y + 1),
                );
                let denx = l_ - 2.0 * c + r_;
                let deny = u_ - 2.0 * c + d_;
                let ox = if denx < 0.0 {
                    (0.5 * (l_ - r_) / denx).clamp(-0.5, 0.5)
                } else {
                    0.0
                };
                let oy = if deny < 0.0 {
                    (0.5 * (u_ - d_) / deny).clamp(-0.5, 0.5)
                } else {
                    0.0
                };
                out.push(Candidate {
                    px: Point2::new(x as f64 + ox, y as f64 + oy),
                    response: v,
                });
            }
        }
    }
    out.sort_by(|a, b| b.response.total_cmp(&a.response));
    out.truncate(4000);
    out
}

/// True when a circle of `radius` around `p` crosses exactly four alternating sectors of
/// reasonable size and contrast.
fn ring_test(image: &Raster, p: Point2<f64>, radius: f64) -> bool {
    const N: usize = 48;
    if !image.inside(p.x, p.y, radius + 1.0) {
        return false;
    }
    let mut v = [0.0f32; N];
    for (k, vk) in v.iter_mut().enumerate() {
        let a = std::f64::consts::TAU * k as f64 / N as f64;
        *vk = image.sample(p.x + radius * a.cos(), p.y + radius * a.sin());
    }
    let (mut lo, mut hi) = (f32::MAX, f32::MIN);
    for &x in &v {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if hi - lo < 0.08 {
        return false;
    }
    let mid = 0.5 * (lo + hi);
    let band = 0.1 * (hi - lo);
    // Hysteresis classification: start from a clearly classified sample.
    let Some(start) = (0..N).find(|&k| (v[k] - mid).abs() > band) else {
        return false;
    };
    let mut state = v[start] > mid;
    let mut transitions = Vec::new();
    for i in 1..=N {
        let k = (start + i) % N;
        let x = v[k];
        let new_state = if x > mid + band {
            true
        } else if x < mid - band {
            false
        } else {
            state
        };
        if new_state != state {
            transitions.push(start + i);
            state = new_state;
        }
    }
    if transitions.len() != 4 {
        return false;
    }
    // Each sector at least 4 samples (30°).
    (0..4).all(|i| {
        let a = transitions[i];
        let b = if i == 3 {
            transitions[0] + N
        } else {
            transitions[i + 1]
        };
        b - a >= 4
    })
}

/// An unordered lattice: grid index → candidate position.
type Lattice = HashMap<(i32, i32), Point2<f64>>;

/// Grows lattices from the strongest seeds until one is a full board.
fn find_grid(candidates: &[Candidate], board: &BoardSpec) -> Result<Lattice, (usize, String)> {
    let pts: Vec<Point2<f64>> = candidates.iter().map(|c| c.px).collect();
    let mut tried_in_grid = vec![false; pts.len()];
    let mut best = (0usize, String::from("no lattice could be grown"));
    let mut seeds_tried = 0;
    for seed in 0..pts.len() {
        if tried_in_grid[seed] {
            continue;
        }
        seeds_tried += 1;
        if seeds_tried > 30 {
            break;
        }
        let Some((lattice, members)) = grow_from(seed, &pts) else {
            continue;
        };
        for &m in &members {
            tried_in_grid[m] = true;
        }
        match check_lattice(&lattice, board) {
            Ok(l) => return Ok(l),
            Err(detail) => {
                if lattice.len() > best.0 {
                    best = (lattice.len(), detail);
                }
            }
        }
    }
    Err(best)
}

fn nearest_unused(
    pts: &[Point2<f64>],
    used: &[bool],
    target: Point2<f64>,
    tol: f64,
) -> Option<usize> {
    let mut best = None;
    let mut best_d = tol * tol;
    for (i, p) in pts.iter().enumerate() {
        if used[i] {
            continue;
        }
        let d = (p - target).norm_squared();
        if d < best_d {
            best_d = d;
            best = Some(i);
        }
    }
    best
}

/// Breadth-first lattice growth from one seed. Returns the lattice and the member indices.
fn grow_from(seed: usize, pts: &[Point2<f64>]) -> Option<(Lattice, Vec<usize>)> {
    let s = pts[seed];
    // Nearest neighbour gives the first step; the nearest roughly perpendicular one the second.
    let mut by_dist: Vec<(f64, usize)> = pts
        .iter()
        .enumerate()
        .filter(|&(i, _)| i != seed)
        .map(|(i, p)| ((p - s).norm(), i))
        .collect();
    by_dist.sort_by(|a, b| a.0.total_cmp(&b.0));
    let &(d1, n1) = by_dist.first()?;
    if d1 < 3.0 {
        return None;
    }
    let a = pts[n1] - s;
    let (_, n2) = by_dist.iter().copied().find(|&(d, i)| {
        let v = pts[i] - s;
        d < 2.0 * d1 && (v.dot(&a) / (d * d1)).abs() < 0.5
    })?;
    let b = pts[n2] - s;

    let mut used = vec![false; pts.len()];
    let mut lattice: Lattice = HashMap::new();
    let mut members = Vec::new();
    let mut insert = |ij: (i32, i32), idx: usize, lattice: &mut Lattice, used: &mut Vec<bool>| {
        lattice.insert(ij, pts[idx]);
        used[idx] = true;
        members.push(idx);
    };
    insert((0, 0), seed, &mut lattice, &mut used);
    insert((1, 0), n1, &mut lattice, &mut used);
    insert((0, 1), n2, &mut lattice, &mut used);
    let mut queue: VecDeque<(i32, i32)> = [(0, 0), (1, 0), (0, 1)].into_iter().collect();
    let dirs = [(1, 0), (-1, 0), (0, 1), (0, -1)];
    while let Some(c) = queue.pop_front() {
        let pc = lattice[&c];
        for d in dirs {
            let n = (c.0 + d.0, c.1 + d.1);
            if lattice.contains_key(&n) {
                continue;
            }
            let back = (c.0 - d.0, c.1 - d.1);
            let step = if let Some(pb) = lattice.get(&back) {
                pc - pb
            } else {
                // A parallel step on a neighbouring lattice line, else the seed's step.
                let perp = (d.1, d.0);
                let mut found = None;
                for sgn in [1, -1] {
                    let e = (c.0 + sgn * perp.0, c.1 + sgn * perp.1);
                    let ed = (e.0 + d.0, e.1 + d.1);
                    if let (Some(pe), Some(ped)) = (lattice.get(&e), lattice.get(&ed)) {
                        found = Some(ped - pe);
                        break;
                    }
                }
                found.unwrap_or_else(|| {
                    let base = if d.0 != 0 { a } else { b };
                    base * f64::from(d.0 + d.1)
                })
            };
            let pred = pc + step;
            if let Some(idx) = nearest_unused(pts, &used, pred, 0.3 * step.norm()) {
                insert(n, idx, &mut lattice, &mut used);
                queue.push_back(n);
            }
            if lattice.len() > 64 * 64 {
                return None;
            }
        }
    }
    Some((lattice, members))
}

/// Accepts a lattice that is a full `cols × rows` rectangle (either way round) with smooth
/// lines; returns it shifted to start at (0, 0).
fn check_lattice(lattice: &Lattice, board: &BoardSpec) -> Result<Lattice, String> {
    let (mut i0, mut i1, mut j0, mut j1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
    for &(i, j) in lattice.keys() {
        i0 = i0.min(i);
        i1 = i1.max(i);
        j0 = j0.min(j);
        j1 = j1.max(j);
    }
    let ni = i1 - i0 + 1;
    let nj = j1 - j0 + 1;
    let (c, r) = (board.cols as i32, board.rows as i32);
    let fits = |a: i32, b: i32| (a == c && b == r) || (a == r && b == c);
    let mut origin = None;
    if fits(ni, nj) && lattice.len() == (ni * nj) as usize {
        origin = Some((i0, j0, ni, nj));
    } else if ni >= c.min(r) && nj >= c.min(r) {
        // Larger than the board (clutter attached): look for a unique full sub-rectangle.
        let mut found = Vec::new();
        for (wi, wj) in [(c, r), (r, c)] {
            if wi > ni || wj > nj || (wi == wj && !found.is_empty()) {
                continue;
            }
            for si in i0..=i1 - wi + 1 {
                for sj in j0..=j1 - wj + 1 {
                    let full =
                        (si..si + wi).all(|i| (sj..sj + wj).all(|j| lattice.contains_key(&(i, j))));
                    if full {
                        found.push((si, sj, wi, wj));
                    }
                }
            }
        }
        if found.len() == 1 {
            origin = Some(found[0]);
        }
    }
    let Some((si, sj, wi, wj)) = origin else {
        return Err(format!(
            "largest corner grid spans {ni}x{nj} with {} corners, expected {}x{}",
            lattice.len(),
            board.cols,
            board.rows
        ));
    };
    let mut out = Lattice::new();
    for i in 0..wi {
        for j in 0..wj {
            out.insert((i, j), lattice[&(si + i, sj + j)]);
        }
    }
    // Smoothness: the second difference along each line must be small against the step.
    for i in 0..wi {
        for j in 0..wj {
            let p = out[&(i, j)];
            for (di, dj) in [(1, 0), (0, 1)] {
                if let (Some(a), Some(b)) = (out.get(&(i - di, j - dj)), out.get(&(i + di, j + dj)))
                {
                    let second = (a.coords + b.coords - 2.0 * p.coords).norm();
                    let step = 0.5 * (b - a).norm();
                    if second > 0.2 * step {
                        return Err(format!(
                            "corner grid {wi}x{wj} has a kink at ({i}, {j}); not a flat board"
                        ));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Mean intensity over a small disc.
fn disc_mean(image: &Raster, p: Point2<f64>, radius: f64) -> f32 {
    let mut acc = 0.0;
    let mut n = 0.0;
    let r = radius.max(1.0);
    let steps = 3;
    for iy in -steps..=steps {
        for ix in -steps..=steps {
            let dx = r * f64::from(ix) / f64::from(steps);
            let dy = r * f64::from(iy) / f64::from(steps);
            if dx * dx + dy * dy <= r * r {
                acc += image.sample(p.x + dx, p.y + dy);
                n += 1.0;
            }
        }
    }
    acc / n
}

/// Orders a full lattice row-major from corner 0 (see module docs).
fn order_grid(lattice: &Lattice, board: &BoardSpec, image: &Raster) -> Vec<Point2<f64>> {
    let (cols, rows) = (board.cols as i32, board.rows as i32);
    let ni = lattice.keys().map(|k| k.0).max().unwrap_or(0) + 1;
    let nj = lattice.keys().map(|k| k.1).max().unwrap_or(0) + 1;
    // The 8 lattice symmetries as maps (col, row) -> lattice index.
    let mut options: Vec<Vec<Point2<f64>>> = Vec::new();
    for swap in [false, true] {
        let (ci, cj) = if swap { (nj, ni) } else { (ni, nj) };
        if ci != cols || cj != rows {
            continue;
        }
        for flip_c in [false, true] {
            for flip_r in [false, true] {
                let mut pts = Vec::with_capacity(board.corner_count());
                for r in 0..rows {
                    for c in 0..cols {
                        let cc = if flip_c { cols - 1 - c } else { c };
                        let rr = if flip_r { rows - 1 - r } else { r };
                        let key = if swap { (rr, cc) } else { (cc, rr) };
                        pts.push(lattice[&key]);
                    }
                }
                options.push(pts);
            }
        }
    }
    let idx = |c: i32, r: i32| (r * cols + c) as usize;
    let axes = |pts: &[Point2<f64>]| {
        let u = pts[idx(cols - 1, 0)] - pts[idx(0, 0)]
            + (pts[idx(cols - 1, rows - 1)] - pts[idx(0, rows - 1)]);
        let v = pts[idx(0, rows - 1)] - pts[idx(0, 0)]
            + (pts[idx(cols - 1, rows - 1)] - pts[idx(cols - 1, 0)]);
        (u, v)
    };
    // Handedness: seen from the printed side, x (columns) × y (rows) points into the image.
    options.retain(|pts| {
        let (u, v) = axes(pts);
        u.x * v.y - u.y * v.x > 0.0
    });
    if !board.is_symmetric_under_half_turn() {
        // The cell between corners (0,0) and (1,1) must be dark (it has the colour of the
        // outer square diagonally outside corner 0).
        options.retain(|pts| {
            let cell = |c: i32, r: i32| {
                let centre = Point2::from(
                    (pts[idx(c, r)].coords
                        + pts[idx(c + 1, r)].coords
                        + pts[idx(c, r + 1)].coords
                        + pts[idx(c + 1, r + 1)].coords)
                        / 4.0,
                );
                let size = (pts[idx(c + 1, r + 1)] - pts[idx(c, r)]).norm();
                disc_mean(image, centre, 0.2 * size)
            };
            cell(0, 0) < cell(1, 0)
        });
    }
    options
        .into_iter()
        .max_by(|a, b| {
            let ua = axes(a).0;
            let ub = axes(b).0;
            (ua.x / ua.norm()).total_cmp(&(ub.x / ub.norm()))
        })
        .unwrap_or_default()
}

/// Refines, measures blur and packages the detection.
fn finish(
    norm: &Raster,
    fine: &Raster,
    ordered: Vec<Point2<f64>>,
    board: &BoardSpec,
    options: &DetectOptions,
) -> Result<BoardDetection, DetectFailure> {
    if ordered.len() != board.corner_count() {
        return Err(DetectFailure::NotFound {
            detail: "grid orientation could not be decided".into(),
        });
    }
    let (cols, rows) = (board.cols as usize, board.rows as usize);
    let spacing = |pts: &[Point2<f64>], c: usize, r: usize| {
        let mut d = Vec::new();
        if c + 1 < cols {
            d.push((pts[r * cols + c + 1] - pts[r * cols + c]).norm());
        }
        if c > 0 {
            d.push((pts[r * cols + c - 1] - pts[r * cols + c]).norm());
        }
        if r + 1 < rows {
            d.push((pts[(r + 1) * cols + c] - pts[r * cols + c]).norm());
        }
        if r > 0 {
            d.push((pts[(r - 1) * cols + c] - pts[r * cols + c]).norm());
        }
        d.into_iter().fold(f64::MAX, f64::min)
    };
    let gradient = Gradient::new(fine);
    let mut refined = ordered.clone();
    let mut shift_sum = 0.0;
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let local = spacing(&ordered, c, r);
            let hw = options
                .refine_half_window_px
                .map(f64::from)
                .unwrap_or_else(|| (0.25 * local).clamp(3.0, 12.0));
            let q = refine_corner(&gradient, ordered[i], hw);
            shift_sum += (q - ordered[i]).norm();
            refined[i] = q;
        }
    }
    let mut spacings: Vec<f64> = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            if c + 1 < cols {
                spacings.push((refined[r * cols + c + 1] - refined[r * cols + c]).norm());
            }
            if r + 1 < rows {
                spacings.push((refined[(r + 1) * cols + c] - refined[r * cols + c]).norm());
            }
        }
    }
    let square_px = median(&mut spacings);
    let edge_width_px = edge_width(norm, &refined, cols, rows);
    let limit_px = options.max_edge_width_fraction * square_px;
    if edge_width_px > limit_px {
        return Err(DetectFailure::TooBlurred {
            edge_width_px,
            limit_px,
        });
    }
    Ok(BoardDetection {
        corners_px: refined,
        square_px,
        edge_width_px,
        mean_refinement_shift_px: shift_sum / board.corner_count() as f64,
    })
}

/// Central-difference gradient images.
struct Gradient {
    gx: Raster,
    gy: Raster,
}

impl Gradient {
    fn new(image: &Raster) -> Self {
        let (w, h) = (image.width, image.height);
        let mut gx = Raster::new(w, h);
        let mut gy = Raster::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let (xi, yi) = (x as isize, y as isize);
                gx.data[y * w + x] =
                    0.5 * (image.at_clamped(xi + 1, yi) - image.at_clamped(xi - 1, yi));
                gy.data[y * w + x] =
                    0.5 * (image.at_clamped(xi, yi + 1) - image.at_clamped(xi, yi - 1));
            }
        }
        Self { gx, gy }
    }
}

/// Gradient-orthogonality sub-pixel refinement (iterated, Gaussian-weighted window).
fn refine_corner(g: &Gradient, start: Point2<f64>, half_window: f64) -> Point2<f64> {
    let hw = half_window.round().max(2.0) as i32;
    let sigma_w = 0.6 * f64::from(hw);
    let mut q = start;
    for _ in 0..25 {
        if !g.gx.inside(q.x, q.y, f64::from(hw) + 1.0) {
            return q;
        }
        let mut a = Matrix2::zeros();
        let mut bvec = Vector2::zeros();
        for dy in -hw..=hw {
            for dx in -hw..=hw {
                let (fx, fy) = (f64::from(dx), f64::from(dy));
                let wgt = (-(fx * fx + fy * fy) / (2.0 * sigma_w * sigma_w)).exp();
                let p = Vector2::new(q.x + fx, q.y + fy);
                let gx = f64::from(g.gx.sample(p.x, p.y));
                let gy = f64::from(g.gy.sample(p.x, p.y));
                let gg = Matrix2::new(gx * gx, gx * gy, gx * gy, gy * gy) * wgt;
                a += gg;
                bvec += gg * p;
            }
        }
        let det = a.determinant();
        if det.is_nan() || det.abs() <= 1e-12 {
            return q;
        }
        let Some(inv) = a.try_inverse() else {
            return q;
        };
        let next = inv * bvec;
        let next = Point2::from(next);
        let moved = (next - q).norm();
        // Refuse runaway steps (the window no longer holds a corner).
        if (next - start).norm() > f64::from(hw) {
            return start;
        }
        q = next;
        if moved < 1e-3 {
            break;
        }
    }
    q
}

/// Median width of the edges between neighbouring corners: contrast / peak gradient across
/// the edge at the midpoint of each pair of neighbours.
fn edge_width(image: &Raster, pts: &[Point2<f64>], cols: usize, rows: usize) -> f64 {
    let mut widths = Vec::new();
    for r in 0..rows {
        for c in 0..cols {
            let p = pts[r * cols + c];
            let mut nbrs = Vec::new();
            if c + 1 < cols {
                nbrs.push(pts[r * cols + c + 1]);
            }
            if r + 1 < rows {
                nbrs.push(pts[(r + 1) * cols + c]);
            }
            for q in nbrs {
                let d = q - p;
                let len = d.norm();
                if len < 4.0 {
                    continue;
                }
                let n = Vector2::new(-d.y, d.x) / len;
                let m = Point2::from((p.coords + q.coords) / 2.0);
                let half = 0.35 * len;
                let step = 0.25;
                let count = (2.0 * half / step) as usize;
                let prof: Vec<f64> = (0..=count)
                    .map(|k| {
                        let t = -half + k as f64 * step;
                        f64::from(image.sample(m.x + t * n.x, m.y + t * n.y))
                    })
                    .collect();
                if prof.len() < 8 {
                    continue;
                }
                let k = (prof.len() / 8).max(2);
                let a: f64 = prof[..k].iter().sum::<f64>() / k as f64;
                let b: f64 = prof[prof.len() - k..].iter().sum::<f64>() / k as f64;
                let contrast = (b - a).abs();
                let peak = prof
                    .windows(2)
                    .map(|w| ((w[1] - w[0]) / step).abs())
                    .fold(0.0, f64::max);
                if contrast > 0.05 && peak > 0.0 {
                    widths.push(contrast / peak);
                }
            }
        }
    }
    if widths.is_empty() {
        return f64::INFINITY;
    }
    median(&mut widths)
}

pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
