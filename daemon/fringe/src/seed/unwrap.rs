//! Stage 6: spatial phase unwrapping by flood fill, `Φ = Φ_nb + wrap(φ − Φ_nb)`, never across a
//! branch cut.
//!
//! [`unwrap_from_seeds`] starts from many seeds of known absolute phase (the marker band's
//! pixels, the decoder's path); the single-seed forms start from the centre. Two orders:
//! - [`unwrap_centre_flood`]: breadth-first from the valid pixel nearest the image centre,
//!   the centre column first (a ring-buffer queue of `u32` indices);
//! - [`unwrap_quality_guided`]: the frontier pixel of highest quality first (a radix-bucket
//!   priority queue over 256 quality levels, LIFO within a level).
//!
//! Only the connected region of the seed is unwrapped; pixels on cuts are unwrapped afterwards
//! from an unwrapped neighbour (they do not propagate). Pixels that cannot be reached stay
//! NaN: their phase is not known relative to the seed.

use super::filter::Plane;
use super::gabor::wrap;
use rayon::prelude::*;
use std::collections::VecDeque;

/// An unwrapped phase map.
#[derive(Debug, Clone)]
pub struct Unwrapped {
    /// Unwrapped phase relative to the seed's wrapped phase (rad), NaN where not reached.
    pub phase: Plane,
    /// The seed pixel (x, y).
    pub seed: (u32, u32),
    /// Number of pixels unwrapped.
    pub count: usize,
}

/// The seed: the traversable pixel nearest the image centre, searching the centre column
/// first, then columns alternately left and right of it.
pub fn seed_pixel(traversable: &[bool], w: usize, h: usize) -> Option<(usize, usize)> {
    let (cx, cy) = (w / 2, h / 2);
    for dx in 0..w {
        for x in [cx.checked_sub(dx), (dx > 0).then_some(cx + dx)]
            .into_iter()
            .flatten()
        {
            if x >= w {
                continue;
            }
            for dy in 0..h {
                for y in [cy.checked_sub(dy), (dy > 0).then_some(cy + dy)]
                    .into_iter()
                    .flatten()
                {
                    if y < h && traversable[y * w + x] {
                        return Some((x, y));
                    }
                }
            }
        }
    }
    None
}

/// `valid && !cut` per pixel.
fn traversable(valid: &[bool], cut: &[bool]) -> Vec<bool> {
    valid.par_iter().zip(cut).map(|(&v, &c)| v && !c).collect()
}

/// 4-neighbours of pixel `i`.
#[inline]
fn neighbours(i: u32, w: u32, h: u32) -> impl Iterator<Item = u32> {
    let (x, y) = (i % w, i / w);
    [
        (x > 0).then(|| i - 1),
        (x + 1 < w).then(|| i + 1),
        (y > 0).then(|| i - w),
        (y + 1 < h).then(|| i + w),
    ]
    .into_iter()
    .flatten()
}

/// Unwraps the cut pixels that touch the unwrapped region, each from its best neighbour.
fn unwrap_cut_pixels(
    wrapped: &Plane,
    valid: &[bool],
    cut: &[bool],
    quality: Option<&Plane>,
    phase: &mut Plane,
) -> usize {
    let (w, h) = (wrapped.width as u32, wrapped.height as u32);
    let current: &Plane = phase;
    let added: Vec<(usize, f32)> = (0..(w * h))
        .into_par_iter()
        .filter_map(|i| {
            let iu = i as usize;
            if !(cut[iu] && valid[iu]) || current.data[iu].is_finite() {
                return None;
            }
            let best = neighbours(i, w, h)
                .filter(|&j| !cut[j as usize] && current.data[j as usize].is_finite())
                .max_by(|&a, &b| {
                    let q = |k: u32| quality.map_or(0.0, |q| q.data[k as usize]);
                    q(a).total_cmp(&q(b))
                })?;
            let nb = current.data[best as usize];
            Some((iu, nb + wrap(wrapped.data[iu] - nb)))
        })
        .collect();
    for &(i, v) in &added {
        phase.data[i] = v;
    }
    added.len()
}

/// Breadth-first unwrapping from the centre, the centre column first.
pub fn unwrap_centre_flood(wrapped: &Plane, valid: &[bool], cut: &[bool]) -> Option<Unwrapped> {
    let (w, h) = (wrapped.width, wrapped.height);
    let trav = traversable(valid, cut);
    let (sx, sy) = seed_pixel(&trav, w, h)?;
    // The centre column first: walk up and down from the seed; those pixels seed the flood.
    let s = sy * w + sx;
    let mut seeds = vec![(s as u32, wrapped.data[s])];
    for dir in [-1i64, 1] {
        let mut prev = wrapped.data[s];
        let mut y = sy as i64 + dir;
        while y >= 0 && y < h as i64 {
            let i = y as usize * w + sx;
            if !trav[i] {
                break;
            }
            prev += wrap(wrapped.data[i] - prev);
            seeds.push((i as u32, prev));
            y += dir;
        }
    }
    let mut u = unwrap_from_seeds(wrapped, valid, cut, &seeds, None);
    u.seed = (sx as u32, sy as u32);
    Some(u)
}

/// Unwraps from many seeds at once, each given with its (absolute) phase: every reached pixel
/// takes `Φ = Φ_nb + wrap(φ − Φ_nb)` from the neighbour it was reached from. With `quality`
/// the frontier pixel of highest quality goes first (fronts from different seeds then meet
/// along low-quality lines such as occlusion edges); without, breadth-first (each pixel from
/// its nearest seed). Seeds that are not traversable are ignored.
pub fn unwrap_from_seeds(
    wrapped: &Plane,
    valid: &[bool],
    cut: &[bool],
    seeds: &[(u32, f32)],
    quality: Option<&Plane>,
) -> Unwrapped {
    let (w, h) = (wrapped.width, wrapped.height);
    let trav = traversable(valid, cut);
    let mut phase = Plane {
        width: w,
        height: h,
        data: super::filter::filled_vec(w * h, f32::NAN),
    };
    let mut count = 0usize;
    // Only traversable pixels are entered, so the flood never leaves their bounding box: it
    // runs on the box alone (the same pixels reached from the same seeds in the same order).
    if let Some(b) = super::filter::bounding_box(w, h, |i| trav[i]) {
        count += flood_in_box(wrapped, &trav, seeds, quality, b, &mut phase);
    }
    let wu = w as u32;
    count += unwrap_cut_pixels(wrapped, valid, cut, quality, &mut phase);
    let seed = seeds
        .first()
        .map_or((0, 0), |&(i, _)| (i % wu.max(1), i / wu.max(1)));
    Unwrapped { phase, seed, count }
}

/// The flood of [`unwrap_from_seeds`] over the box `b` of a `w`-column image (every
/// traversable pixel is inside it), writing the reached pixels' phase into `phase`; returns
/// how many it reached.
///
/// The flood visits pixels in quality order, far from row order: everything it reads or
/// writes of a pixel is packed into one cell (one cache line per neighbour tested). The cells
/// form the box with a one-cell border that is not traversable, so a pixel's four neighbours
/// are `i ∓ 1` and `i ∓ pw` without a division or a bounds test per pixel (the border cells
/// are skipped exactly as the missing neighbours were).
fn flood_in_box(
    wrapped: &Plane,
    trav: &[bool],
    seeds: &[(u32, f32)],
    quality: Option<&Plane>,
    b: super::filter::Rect,
    phase: &mut Plane,
) -> usize {
    let w = wrapped.width;
    let scale = quality.map(|q| level_scale(q, trav));
    let (pw, ph) = (b.width + 2, b.height + 2);
    let border = FloodCell {
        wrapped: f32::NAN,
        phase: f32::NAN,
        level: NOT_TRAVERSABLE,
    };
    let mut cells: Vec<FloodCell> = super::filter::filled_vec(pw * ph, border);
    cells[pw..(b.height + 1) * pw]
        .par_chunks_mut(pw)
        .enumerate()
        .for_each(|(k, row)| {
            let start = (b.y0 + k) * w + b.x0;
            for (c, i) in row[1..=b.width].iter_mut().zip(start..) {
                let level = match (quality, scale) {
                    (Some(q), Some(scale)) => quality_level(q.data[i], scale),
                    _ => 0,
                };
                *c = FloodCell {
                    wrapped: wrapped.data[i],
                    phase: f32::NAN,
                    level: if trav[i] { level } else { NOT_TRAVERSABLE },
                };
            }
        });
    let mut count = 0usize;
    let mut frontier = match scale {
        Some(_) => Frontier::Buckets {
            buckets: vec![Vec::new(); LEVELS],
            top: 0,
        },
        None => Frontier::Fifo(VecDeque::with_capacity(b.width * b.height / 4)),
    };
    for &(i, p) in seeds {
        let (x, y) = (i as usize % w.max(1), i as usize / w.max(1));
        // A seed outside the box is not traversable.
        if !(b.x0..b.x0 + b.width).contains(&x) || !(b.y0..b.y0 + b.height).contains(&y) {
            continue;
        }
        let k = (y - b.y0 + 1) * pw + x - b.x0 + 1;
        let c = &mut cells[k];
        if c.level != NOT_TRAVERSABLE && !c.phase.is_finite() && p.is_finite() {
            c.phase = p;
            count += 1;
            frontier.push(k as u32, c.level);
        }
    }
    let pwu = pw as u32;
    while let Some(i) = frontier.pop() {
        let nb = cells[i as usize].phase;
        // Left, right, up, down: the order of `neighbours`.
        for j in [i - 1, i + 1, i - pwu, i + pwu] {
            let c = &mut cells[j as usize];
            if c.level != NOT_TRAVERSABLE && !c.phase.is_finite() {
                c.phase = nb + wrap(c.wrapped - nb);
                count += 1;
                frontier.push(j, c.level);
            }
        }
    }
    phase.data[b.y0 * w..(b.y0 + b.height) * w]
        .par_chunks_mut(w)
        .zip(cells[pw..(b.height + 1) * pw].par_chunks(pw))
        .for_each(|(out, row)| {
            for (o, c) in out[b.x0..b.x0 + b.width].iter_mut().zip(&row[1..=b.width]) {
                *o = c.phase;
            }
        });
    count
}

/// One pixel as the flood sees it: its wrapped phase, its unwrapped phase (NaN until
/// reached) and its bucket queue level ([`NOT_TRAVERSABLE`] for a pixel the flood may not
/// enter).
#[derive(Debug, Clone, Copy, Default)]
struct FloodCell {
    wrapped: f32,
    phase: f32,
    level: u32,
}

/// [`FloodCell::level`] of a pixel that is masked or on a cut.
const NOT_TRAVERSABLE: u32 = u32::MAX;

/// The factor that maps quality (any non-negative scale) to a bucket level: `LEVELS − 1` over
/// its maximum over traversable pixels (0 when that is not positive).
fn level_scale(quality: &Plane, trav: &[bool]) -> f32 {
    let qmax = quality
        .data
        .par_iter()
        .zip(trav)
        .filter(|(q, t)| **t && q.is_finite())
        .map(|(&q, _)| q)
        .reduce(|| 0.0f32, f32::max);
    if qmax > 0.0 {
        (LEVELS - 1) as f32 / qmax
    } else {
        0.0
    }
}

/// The bucket level of a pixel of quality `q` (0 for a non-finite quality).
#[inline]
fn quality_level(q: f32, scale: f32) -> u32 {
    if q.is_finite() {
        ((q * scale) as usize).min(LEVELS - 1) as u32
    } else {
        0
    }
}

/// The flood's frontier: a FIFO queue (breadth-first) or a radix-bucket priority queue over
/// [`LEVELS`] quality levels, LIFO within a level.
enum Frontier {
    Fifo(VecDeque<u32>),
    Buckets { buckets: Vec<Vec<u32>>, top: usize },
}

impl Frontier {
    /// Adds pixel `i` of bucket level `level` (ignored by the FIFO).
    fn push(&mut self, i: u32, level: u32) {
        match self {
            Self::Fifo(q) => q.push_back(i),
            Self::Buckets { buckets, top } => {
                let l = level as usize;
                buckets[l].push(i);
                *top = (*top).max(l);
            }
        }
    }

    fn pop(&mut self) -> Option<u32> {
        match self {
            Self::Fifo(q) => q.pop_front(),
            Self::Buckets { buckets, top } => {
                while *top > 0 && buckets[*top].is_empty() {
                    *top -= 1;
                }
                buckets[*top].pop()
            }
        }
    }
}

/// Number of quality levels of the bucket queue.
const LEVELS: usize = 256;

/// Quality-guided unwrapping: highest `quality` first (any non-negative scale; it is
/// normalised by its maximum over the valid pixels). The seed is the centre pixel as for the
/// flood, so both orders give the same 2π offset on the same region.
pub fn unwrap_quality_guided(
    wrapped: &Plane,
    quality: &Plane,
    valid: &[bool],
    cut: &[bool],
) -> Option<Unwrapped> {
    let (w, h) = (wrapped.width, wrapped.height);
    let trav = traversable(valid, cut);
    let (sx, sy) = seed_pixel(&trav, w, h)?;
    let s = sy * w + sx;
    Some(unwrap_from_seeds(
        wrapped,
        valid,
        cut,
        &[(s as u32, wrapped.data[s])],
        Some(quality),
    ))
}

#[cfg(test)]
mod tests {
    use super::super::residues::{branch_cuts, find_residues};
    use super::*;

    /// Largest |Φ_a − Φ_b − wrap(φ_a − φ_b)| over 4-neighbour pairs that are both unwrapped and
    /// not on a cut: 0 when unwrapping is consistent everywhere, ≈ 2π across a jump.
    fn worst_inconsistency(u: &Plane, wrapped: &Plane, cut: &[bool]) -> f32 {
        let (w, h) = (u.width, u.height);
        let mut worst = 0.0f32;
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                for j in [(x + 1 < w).then(|| i + 1), (y + 1 < h).then(|| i + w)]
                    .into_iter()
                    .flatten()
                {
                    if cut[i] || cut[j] || !u.data[i].is_finite() || !u.data[j].is_finite() {
                        continue;
                    }
                    let d = (u.data[j] - u.data[i]) - wrap(wrapped.data[j] - wrapped.data[i]);
                    worst = worst.max(d.abs());
                }
            }
        }
        worst
    }

    #[test]
    fn seeds_unwrap_an_island_away_from_the_origin_and_nothing_else() {
        // Traversable only inside columns 10..25 and rows 5..20 of a 40 × 30 image (the
        // flood's box), with a cut across part of the island; one seed outside the island
        // (ignored), one inside with a known absolute phase.
        let (w, h) = (40, 30);
        let truth = |i: usize| 0.5 * (i % w) as f32 - 0.2 * (i / w) as f32 + 30.0;
        let mut p = Plane::filled(w, h, 0.0);
        for (i, d) in p.data.iter_mut().enumerate() {
            *d = wrap(truth(i));
        }
        let inside = |i: usize| (10..25).contains(&(i % w)) && (5..20).contains(&(i / w));
        let valid: Vec<bool> = (0..w * h).map(inside).collect();
        let cut: Vec<bool> = (0..w * h).map(|i| i / w == 12 && i % w < 20).collect();
        let seed = 8 * w + 14;
        let seeds = [((2 * w + 2) as u32, 5.0), (seed as u32, truth(seed))];
        for quality in [None, Some(Plane::filled(w, h, 1.0))] {
            let u = unwrap_from_seeds(&p, &valid, &cut, &seeds, quality.as_ref());
            assert_eq!(u.count, valid.iter().filter(|&&v| v).count());
            for i in 0..w * h {
                if inside(i) {
                    // 1e-4 rad: f32 rounding of Φ_nb + wrap(φ − Φ_nb) near 30 rad.
                    assert!((u.phase.data[i] - truth(i)).abs() < 1e-4, "pixel {i}");
                } else {
                    assert!(u.phase.data[i].is_nan(), "pixel {i} outside the island");
                }
            }
        }
    }

    #[test]
    fn unwrapping_a_ramp_recovers_it_up_to_a_constant() {
        let (w, h) = (80, 40);
        let mut p = Plane::filled(w, h, 0.0);
        let truth: Vec<f32> = (0..w * h)
            .map(|i| 0.4 * (i % w) as f32 + 0.05 * (i / w) as f32)
            .collect();
        for (d, &t) in p.data.iter_mut().zip(&truth) {
            *d = wrap(t);
        }
        let valid = vec![true; w * h];
        let cut = vec![false; w * h];
        for u in [
            unwrap_centre_flood(&p, &valid, &cut).unwrap(),
            unwrap_quality_guided(&p, &Plane::filled(w, h, 1.0), &valid, &cut).unwrap(),
        ] {
            assert_eq!(u.count, w * h);
            let off = u.phase.data[0] - truth[0];
            for (a, &t) in u.phase.data.iter().zip(&truth) {
                assert!(
                    (a - t - off).abs() < 1e-3,
                    "unwrapped ramp off by {} rad",
                    a - t - off
                );
            }
            assert!(
                (off / std::f32::consts::TAU - (off / std::f32::consts::TAU).round()).abs() < 1e-4
            );
        }
    }

    #[test]
    fn unwrapping_does_not_cross_a_branch_cut() {
        let (w, h) = (64, 64);
        let p = super::super::residues::tests::vortex_pair(w, h);
        let valid = vec![true; w * h];
        let res = find_residues(&p, &valid);
        let cuts = branch_cuts(&res, &valid, w, h);
        let no_cut = vec![false; w * h];
        // Without the cut the vortex pair forces a 2π jump somewhere.
        let bad = unwrap_centre_flood(&p, &valid, &no_cut).unwrap();
        assert!(worst_inconsistency(&bad.phase, &p, &no_cut) > 6.0);
        for u in [
            unwrap_centre_flood(&p, &valid, &cuts.cut).unwrap(),
            unwrap_quality_guided(&p, &Plane::filled(w, h, 1.0), &valid, &cuts.cut).unwrap(),
        ] {
            let worst = worst_inconsistency(&u.phase, &p, &cuts.cut);
            assert!(
                worst < 1e-3,
                "unwrapping crossed the cut: jump of {worst} rad"
            );
            assert!(u.count >= w * h - 5, "only {} pixels unwrapped", u.count);
        }
    }

    #[test]
    fn fully_masked_input_has_no_seed() {
        let p = Plane::filled(8, 8, 0.0);
        assert!(unwrap_centre_flood(&p, &[false; 64], &[false; 64]).is_none());
        assert!(unwrap_quality_guided(&p, &p, &[false; 64], &[false; 64]).is_none());
    }
}
