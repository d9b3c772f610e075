//! Re-admission after unwrapping: masked pixels whose own wrapped phase agrees with the
//! unwrapped phase of their neighbourhood.
//!
//! The masks before unwrapping (fit error, local frequency, phase steps, predicted phase σ)
//! must be strict, because a pixel let in there can carry the unwrapping across an occlusion
//! and put a whole region periods off. After unwrapping the question is a different one: does
//! this pixel's measured phase continue the surface around it? A least-squares plane
//! `Φ = α + βx + γy` through the unwrapped pixels of a `(2r+1)²` window predicts `Φ̂`; the
//! pixel is admitted with `Φ = Φ̂ + wrap(φ − Φ̂)` (its own measurement, the plane only chooses
//! the period) when the neighbourhood is a plane (residual RMS within a limit), the pixel's
//! phase lies within a tolerance of it, and enough neighbours support it. Rings are added in
//! passes, each deciding from the previous pass's state (order-independent). Admitted pixels
//! support the planes of later rings only: they never carry the flood-fill unwrapping, so
//! nothing beyond `passes × radius` px of the unwrapped region is reached through them, and
//! every ring is held to the same plane test.

use super::gabor::wrap;
use rayon::prelude::*;

/// Parameters of [`readmit_consistent_pixels`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Readmission {
    /// Half-size of the neighbourhood window (px).
    pub radius: usize,
    /// Fewest unwrapped neighbours the plane is fitted to.
    pub min_neighbours: usize,
    /// Largest residual RMS of the neighbourhood's plane (rad).
    pub max_plane_rms: f32,
    /// Largest |wrap(φ − Φ̂)| (rad).
    pub tolerance: f32,
    /// Passes (rings outward from the unwrapped region).
    pub passes: usize,
}

/// Re-admits `candidate` pixels not yet in `absolute` (NaN = not unwrapped) whose wrapped
/// `phase` agrees with the plane of their unwrapped neighbours (module docs); neighbours
/// admitted by an earlier pass count from the next pass on, never the same pass's. Returns
/// how many pixels were admitted.
///
/// Work: the first pass evaluates the candidates whose window holds enough unwrapped pixels
/// (a box count); every later pass only those within the window of a pixel the previous
/// pass admitted (no other pixel's window changed). A pixel's window moments are summed once,
/// when it is first evaluated, and then kept up to date as pixels in its window are
/// admitted: a later evaluation is a 3×3 solve, not a window's sum (on the simulated face,
/// 296,520 evaluations over 40 passes for 15,095 admissions).
pub fn readmit_consistent_pixels(
    absolute: &mut [f32],
    phase: &[f32],
    candidate: &[bool],
    width: usize,
    params: Readmission,
) -> usize {
    let n = absolute.len();
    if width == 0 || n == 0 {
        return 0;
    }
    let height = n / width;
    let r = params.radius;
    let open =
        |absolute: &[f32], i: usize| candidate[i] && absolute[i].is_nan() && phase[i].is_finite();
    // Every pixel the passes can evaluate is open now (a pass only closes pixels), so all
    // their windows lie in the open pixels' bounding box widened by the radius: the per-pixel
    // state is kept for that crop alone (crop index `k`, image index `i`).
    let Some(open_box) = super::filter::bounding_box(width, height, |i| open(absolute, i)) else {
        return 0;
    };
    let crop = open_box.grown(r, width, height);
    let (cw, ch) = (crop.width, crop.height);
    let crop_index = |x: usize, y: usize| (y - crop.y0) * cw + (x - crop.x0);
    // Unwrapped pixels per window: a separable box count over the crop (the windows of open
    // pixels are inside it, clipped where it meets the image's border as before).
    let mut unwrapped = vec![0u16; cw * ch];
    unwrapped
        .par_chunks_mut(cw)
        .enumerate()
        .for_each(|(cy, row)| {
            let start = (crop.y0 + cy) * width + crop.x0;
            for (u, p) in row.iter_mut().zip(&absolute[start..start + cw]) {
                *u = u16::from(p.is_finite());
            }
        });
    let count = box_count(&unwrapped, cw, ch, r);
    let initial: &[f32] = absolute;
    let mut pending: Vec<(usize, usize)> = (0..ch)
        .into_par_iter()
        .flat_map_iter(|cy| {
            let (start, count) = ((crop.y0 + cy) * width + crop.x0, &count);
            (0..cw).filter_map(move |cx| {
                let (i, k) = (start + cx, cy * cw + cx);
                (open(initial, i) && usize::from(count[k]) >= params.min_neighbours)
                    .then_some((i, k))
            })
        })
        .collect();
    let mut stamp = vec![0u32; cw * ch];
    // The kept window moments: `slot[k]` indexes `moments` (NO_SLOT: none yet).
    let mut slot = vec![NO_SLOT; cw * ch];
    let mut moments: Vec<WindowMoments> = Vec::new();
    let mut admitted = 0;
    for pass in 0..params.passes {
        // The pending pixels' moments not kept yet are summed (from the previous pass's
        // state) and kept; then every pending pixel is decided from its kept moments.
        let current: &[f32] = absolute;
        let fresh: Vec<(usize, WindowMoments)> = pending
            .par_iter()
            .with_min_len(MIN_WINDOW_SUMS_PER_TASK)
            .filter(|&&(_, k)| slot[k] == NO_SLOT)
            .filter_map(|&(i, k)| {
                WindowMoments::sum(current, width, height, i, r).map(|wm| (k, wm))
            })
            .collect();
        for (k, wm) in fresh {
            slot[k] = moments.len() as u32;
            moments.push(wm);
        }
        let (kept, slot_of) = (&moments, &slot);
        let updates: Vec<(usize, usize, f32)> = pending
            .par_iter()
            .with_min_len(MIN_DECISIONS_PER_TASK)
            .filter_map(|&(i, k)| {
                let wm = kept.get(slot_of[k] as usize)?;
                wm.admission(phase[i], params).map(|p| (i, k, p))
            })
            .collect();
        if updates.is_empty() {
            break;
        }
        admitted += updates.len();
        for &(i, k, p) in &updates {
            absolute[i] = p;
            slot[k] = NO_SLOT;
        }
        // The admitted pixels enter the kept moments of the windows around them, and those
        // windows' open pixels are the next pass's.
        let mark = pass as u32 + 1;
        pending.clear();
        for &(i, _, p) in &updates {
            let (x, y) = (i % width, i / width);
            for yy in y.saturating_sub(r)..=(y + r).min(height - 1) {
                for xx in x.saturating_sub(r)..=(x + r).min(width - 1) {
                    let j = yy * width + xx;
                    if !open(absolute, j) {
                        continue;
                    }
                    let k = crop_index(xx, yy);
                    if let Some(wm) = moments.get_mut(slot[k] as usize) {
                        wm.add(x as f64 - xx as f64, y as f64 - yy as f64, f64::from(p));
                    }
                    if stamp[k] != mark {
                        stamp[k] = mark;
                        pending.push((j, k));
                    }
                }
            }
        }
    }
    admitted
}

/// Fewest window sums (81 pixels each at radius 4, ~0.1 µs) and fewest decisions from kept
/// moments (a 3×3 solve, ~30 ns) per parallel task: most passes have a few hundred to a few
/// thousand pending pixels, for which a fork-join costs more than it saves. At 512 sums and
/// 4,096 decisions (session 10) the two-core pool was still slower than one thread (seed
/// bench: 7.1 ms wall, 10.1 ms CPU against 6.4 ms wall, 7.5 ms CPU with every pass serial;
/// the face's decode in `seed_accuracy_table` 108.6 / 99.1 ms against 94.5 / 98.6 ms,
/// interleaved), so only passes of several tens of thousands of pixels are split.
const MIN_WINDOW_SUMS_PER_TASK: usize = 16_384;
/// See [`MIN_WINDOW_SUMS_PER_TASK`].
const MIN_DECISIONS_PER_TASK: usize = 65_536;

/// [`readmit_consistent_pixels`]' `slot` of a pixel without kept moments (as an index it is
/// past the end of `moments`, so a lookup through it finds nothing).
const NO_SLOT: u32 = u32::MAX;

/// The moments of a window's unwrapped pixels, in coordinates relative to the window's centre
/// and phases relative to the first unwrapped pixel found (relative values keep the f64 sums
/// exact enough): `Σ1 Σdx Σdy Σdx² Σdxdy Σdy²` and `ΣΦ ΣΦdx ΣΦdy ΣΦ²`.
#[derive(Debug, Clone, Copy)]
struct WindowMoments {
    reference: f64,
    m: [f64; 6],
    v: [f64; 4],
}

impl WindowMoments {
    /// Sums the window of pixel `i` (radius `r`, clipped at the borders); `None` when it holds
    /// no unwrapped pixel.
    fn sum(absolute: &[f32], width: usize, height: usize, i: usize, r: usize) -> Option<Self> {
        let (x, y) = (i % width, i / width);
        let mut out: Option<Self> = None;
        for yy in y.saturating_sub(r)..=(y + r).min(height - 1) {
            for xx in x.saturating_sub(r)..=(x + r).min(width - 1) {
                let p = absolute[yy * width + xx];
                if !p.is_finite() {
                    continue;
                }
                let wm = out.get_or_insert(Self {
                    reference: f64::from(p),
                    m: [0.0; 6],
                    v: [0.0; 4],
                });
                wm.add(xx as f64 - x as f64, yy as f64 - y as f64, f64::from(p));
            }
        }
        out
    }

    /// Adds an unwrapped pixel at `(fx, fy)` from the centre with phase `p`.
    #[inline]
    fn add(&mut self, fx: f64, fy: f64, p: f64) {
        let fp = p - self.reference;
        self.m[0] += 1.0;
        self.m[1] += fx;
        self.m[2] += fy;
        self.m[3] += fx * fx;
        self.m[4] += fx * fy;
        self.m[5] += fy * fy;
        self.v[0] += fp;
        self.v[1] += fp * fx;
        self.v[2] += fp * fy;
        self.v[3] += fp * fp;
    }

    /// The admission test of the centre pixel, of wrapped phase `phase`, against the window's
    /// least-squares plane: its absolute phase when admitted.
    fn admission(&self, phase: f32, params: Readmission) -> Option<f32> {
        let (m, v) = (&self.m, &self.v);
        if (m[0] as usize) < params.min_neighbours {
            return None;
        }
        let [a, b, c, d, e, f] = *m;
        // Symmetric [[a, b, c], [b, d, e], [c, e, f]]: Cramer's rule.
        let co00 = d * f - e * e;
        let co01 = c * e - b * f;
        let co02 = b * e - c * d;
        let det = a * co00 + b * co01 + c * co02;
        if det.abs() < 1e-9 * a * a * a {
            return None;
        }
        let co11 = a * f - c * c;
        let co12 = b * c - a * e;
        let co22 = a * d - b * b;
        let alpha = (co00 * v[0] + co01 * v[1] + co02 * v[2]) / det;
        let beta = (co01 * v[0] + co11 * v[1] + co12 * v[2]) / det;
        let gamma = (co02 * v[0] + co12 * v[1] + co22 * v[2]) / det;
        // Σ residual² = ΣΦ² − θ·(Xᵀ Φ) at the least-squares solution.
        let rss = (v[3] - (alpha * v[0] + beta * v[1] + gamma * v[2])).max(0.0);
        if (rss / a).sqrt() > f64::from(params.max_plane_rms) {
            return None;
        }
        let predicted = (self.reference + alpha) as f32;
        let dphi = wrap(phase - wrap(predicted));
        (dphi.abs() <= params.tolerance).then_some(predicted + dphi)
    }
}

/// `Σ values` over the `(2r+1)²` window of every pixel (clipped at the borders).
fn box_count(values: &[u16], width: usize, height: usize, r: usize) -> Vec<u16> {
    let mut rows = vec![0u16; values.len()];
    rows.par_chunks_mut(width)
        .zip(values.par_chunks(width))
        .for_each(|(out, row)| {
            let mut sum: u16 = row[..r.min(width)].iter().sum();
            for x in 0..width {
                if x + r < width {
                    sum += row[x + r];
                }
                if x > r {
                    sum -= row[x - r - 1];
                }
                out[x] = sum;
            }
        });
    let mut out = vec![0u16; values.len()];
    out.par_chunks_mut(width).enumerate().for_each(|(y, o)| {
        for yy in y.saturating_sub(r)..=(y + r).min(height - 1) {
            for (v, &c) in o.iter_mut().zip(&rows[yy * width..(yy + 1) * width]) {
                *v += c;
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const PARAMS: Readmission = Readmission {
        radius: 3,
        min_neighbours: 12,
        max_plane_rms: 0.1,
        tolerance: 0.3,
        passes: 3,
    };

    /// A phase ramp `Φ = 0.3x + 0.05y`, wrapped.
    fn ramp(w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
        let abs: Vec<f32> = (0..w * h)
            .map(|i| 0.3 * (i % w) as f32 + 0.05 * (i / w) as f32)
            .collect();
        let wrapped = abs.iter().map(|&p| wrap(p)).collect();
        (abs, wrapped)
    }

    #[test]
    fn consistent_pixels_are_readmitted_with_the_right_period() {
        let (w, h) = (30, 20);
        let (truth, wrapped) = ramp(w, h);
        // Unwrapped on the left half only; the right half is candidate.
        let mut absolute: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 15 { truth[i] } else { f32::NAN })
            .collect();
        let candidate = vec![true; w * h];
        let n = readmit_consistent_pixels(&mut absolute, &wrapped, &candidate, w, PARAMS);
        assert!(n >= h, "{n} admitted");
        for i in 0..w * h {
            if absolute[i].is_finite() {
                // Tolerance 1e-3 rad (f32 rounding of the plane and the wrap).
                assert!((absolute[i] - truth[i]).abs() < 1e-3, "pixel {i}");
            }
            // Column 15 is reached in the first pass; no pass reaches farther than the
            // window's radius.
            assert_eq!(i % w == 15, i % w == 15 && absolute[i].is_finite());
            assert!(i % w < 15 + 3 * PARAMS.radius || absolute[i].is_nan());
        }
    }

    /// An interior hole (its open pixels' box away from every border, so the per-pixel state
    /// is a crop of the image): each ring needs the unwrapped pixels around the hole, outside
    /// the open pixels' box, and the hole fills from its edge inwards with the right period.
    #[test]
    fn an_interior_hole_fills_from_its_edge() {
        let (w, h) = (40, 30);
        let (truth, wrapped) = ramp(w, h);
        let hole = |i: usize| (14..26).contains(&(i % w)) && (10..20).contains(&(i / w));
        let mut absolute: Vec<f32> = (0..w * h)
            .map(|i| if hole(i) { f32::NAN } else { truth[i] })
            .collect();
        let candidate = vec![true; w * h];
        let params = Readmission {
            passes: 10,
            ..PARAMS
        };
        let n = readmit_consistent_pixels(&mut absolute, &wrapped, &candidate, w, params);
        assert_eq!(n, 12 * 10, "{n} of the hole's 120 pixels admitted");
        for i in 0..w * h {
            // Tolerance 1e-3 rad (f32 rounding of the plane and the wrap).
            assert!(
                (absolute[i] - truth[i]).abs() < 1e-3,
                "pixel {i}: {}",
                absolute[i]
            );
        }
    }

    #[test]
    fn inconsistent_or_non_candidate_pixels_stay_masked() {
        let (w, h) = (30, 20);
        let (truth, mut wrapped) = ramp(w, h);
        let mut absolute: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 15 { truth[i] } else { f32::NAN })
            .collect();
        // Column 15 biased by 0.5 rad (beyond the tolerance); column 16 not a candidate.
        for y in 0..h {
            wrapped[y * w + 15] = wrap(wrapped[y * w + 15] + 0.5);
        }
        let candidate: Vec<bool> = (0..w * h).map(|i| i % w != 16).collect();
        let n = readmit_consistent_pixels(&mut absolute, &wrapped, &candidate, w, PARAMS);
        assert_eq!(n, 0);
        assert!((0..w * h).all(|i| (i % w < 15) == absolute[i].is_finite()));
    }

    #[test]
    fn a_neighbourhood_that_is_not_a_plane_admits_nothing() {
        let (w, h) = (30, 20);
        let (truth, wrapped) = ramp(w, h);
        // Unwrapped left half with a whole-period step at row 10 (an occlusion).
        let mut absolute: Vec<f32> = (0..w * h)
            .map(|i| {
                let step = if i / w >= 10 {
                    std::f32::consts::TAU
                } else {
                    0.0
                };
                if i % w < 15 {
                    truth[i] + step
                } else {
                    f32::NAN
                }
            })
            .collect();
        let candidate = vec![true; w * h];
        readmit_consistent_pixels(&mut absolute, &wrapped, &candidate, w, PARAMS);
        for y in 7..13 {
            assert!(
                absolute[y * w + 15].is_nan(),
                "row {y} admitted across the step"
            );
        }
    }
}
