//! Cross-check of the marker band's seed clusters against each other.
//!
//! Each seed cluster ([`super::marker::band_seeds`]) claims the absolute phase of its pixels on
//! its own. A spurious cluster (a patch whose fringe residual mimics the marker grating, as on
//! the nose of the simulated face with a raw γ 2.2 camera response, 3 periods from the band)
//! claims a phase whole periods off, and every pixel unwrapped from it inherits the error. True
//! clusters agree with each other: unwrapping from one cluster's seeds reaches a neighbouring
//! true cluster's seeds with the phase those claim, up to noise.
//!
//! So each pair of clusters whose bounding boxes lie within [`NEIGHBOUR_PERIODS`] fringe periods
//! of each other is compared: a breadth-first flood from the first cluster's seeds over the
//! valid pixels of the pair's window gives the second cluster's seeds an unwrapped phase, and
//! the whole number of periods between it and what they claim is voted on. The pair *agrees*
//! when at least [`VOTE_SHARE`] of the reached seeds (and [`MIN_REACHED_SEEDS`]) are 0 periods
//! off, *disagrees* when that share is off by the same non-zero number of periods, and says
//! nothing otherwise (too few reached seeds, or no majority: a flood that slipped on the way).
//! Clusters are then dropped one at a time, the one whose disagreements outnumber its agreements
//! the most first (the smaller on a tie), counting only the votes among the clusters still
//! kept, until none has more disagreements than agreements. A true cluster on a surface of its
//! own (the neck below the chin) may disagree with one across the occlusion, as the flood
//! between them can slip there; it keeps its place through the clusters that agree with it on
//! its own surface; of two clusters that only disagree with each other the larger stays.

use super::filter::Plane;
use super::marker::BandSeeds;
use super::unwrap;
use std::f32::consts::TAU;

/// Clusters whose bounding boxes are at most this many camera fringe periods apart are
/// compared.
pub const NEIGHBOUR_PERIODS: f64 = 4.0;

/// Share of the reached seeds that must agree on one whole-period offset for a vote.
pub const VOTE_SHARE: f64 = 0.6;

/// Fewest reached seeds for a pair to vote.
pub const MIN_REACHED_SEEDS: usize = 20;

/// Bounding box `[x0, x1, y0, y1]` (inclusive) of a set of pixel indices.
type Bounds = [usize; 4];

/// How a pair of clusters compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairVote {
    /// The second cluster's seeds are reached with the phase they claim.
    Agree,
    /// They are reached a whole number of periods (this one) off.
    Disagree(i32),
    /// Too few seeds reached, or no majority.
    Unknown,
}

/// Which clusters to keep (`true`), indexed by cluster: see the module docs. `phase` is the
/// wrapped phase and `valid` its mask (the same the unwrapping uses), `seeds` and
/// `cluster_of_seed` as [`super::marker::BandSeeds`] gives them, `period_px` the camera fringe
/// period.
pub fn consistent_clusters(
    phase: &Plane,
    valid: &[bool],
    seeds: &[(u32, f32)],
    cluster_of_seed: &[u32],
    clusters: usize,
    period_px: f64,
) -> Vec<bool> {
    let w = phase.width;
    // Each cluster's bounding box and seed count.
    let mut bounds: Vec<Option<Bounds>> = vec![None; clusters];
    let mut sizes = vec![0usize; clusters];
    for (&(i, _), &k) in seeds.iter().zip(cluster_of_seed) {
        let (x, y) = (i as usize % w, i as usize / w);
        let (Some(b), Some(n)) = (bounds.get_mut(k as usize), sizes.get_mut(k as usize)) else {
            continue;
        };
        *n += 1;
        *b = Some(match *b {
            None => [x, x, y, y],
            Some([x0, x1, y0, y1]) => [x0.min(x), x1.max(x), y0.min(y), y1.max(y)],
        });
    }
    let reach = (NEIGHBOUR_PERIODS * period_px).ceil() as usize;
    // (a, b, agrees): the pairs that voted.
    let mut votes: Vec<(usize, usize, bool)> = Vec::new();
    for a in 0..clusters {
        for b in a + 1..clusters {
            let (Some(ba), Some(bb)) = (bounds[a], bounds[b]) else {
                continue;
            };
            if gap(ba, bb) > reach {
                continue;
            }
            // One vote per pair, from the larger cluster's flood (more seeds to start from).
            let (from, to) = if sizes[a] >= sizes[b] { (a, b) } else { (b, a) };
            let window = union_grown(ba, bb, reach, w, phase.height);
            match pair_vote(phase, valid, seeds, cluster_of_seed, (from, to), window) {
                PairVote::Agree => votes.push((a, b, true)),
                PairVote::Disagree(_) => votes.push((a, b, false)),
                PairVote::Unknown => {}
            }
        }
    }
    // Drop the cluster with the most disagreements beyond its agreements (the smaller on a
    // tie), recount without it, until no cluster has more disagreements than agreements.
    let mut keep = vec![true; clusters];
    loop {
        let mut score = vec![0i64; clusters];
        for &(a, b, agrees) in &votes {
            if keep[a] && keep[b] {
                let d = if agrees { -1 } else { 1 };
                score[a] += d;
                score[b] += d;
            }
        }
        let worst = (0..clusters)
            .filter(|&k| keep[k] && score[k] > 0)
            .max_by(|&a, &b| score[a].cmp(&score[b]).then(sizes[b].cmp(&sizes[a])));
        match worst {
            Some(k) => keep[k] = false,
            None => return keep,
        }
    }
}

/// Keeps the seeds of the clusters `keep` marks (indexed by cluster; a cluster beyond it is
/// kept), renumbering the kept clusters in order; the dropped seeds join the rejected
/// candidates.
pub fn retain_clusters(band: &mut BandSeeds, keep: &[bool]) {
    if keep.iter().all(|&k| k) {
        return;
    }
    let kept = |k: u32| keep.get(k as usize).copied().unwrap_or(true);
    // New number of each cluster: the count of kept clusters before it.
    let renumbered: Vec<u32> = (0..band.clusters as u32)
        .scan(0u32, |next, k| {
            let n = *next;
            *next += u32::from(kept(k));
            Some(n)
        })
        .collect();
    let (mut seeds, mut cluster_of_seed) = (Vec::new(), Vec::new());
    for (&seed, &k) in band.seeds.iter().zip(&band.cluster_of_seed) {
        if kept(k) {
            seeds.push(seed);
            cluster_of_seed.push(renumbered.get(k as usize).copied().unwrap_or(k));
        } else {
            band.rejected.push(seed.0);
        }
    }
    band.clusters = (0..band.clusters as u32).filter(|&k| kept(k)).count();
    band.seeds = seeds;
    band.cluster_of_seed = cluster_of_seed;
}

/// The gap (px, the larger of the x and y gaps) between two bounding boxes; 0 when they
/// overlap.
fn gap(a: Bounds, b: Bounds) -> usize {
    let dx = b[0].saturating_sub(a[1]).max(a[0].saturating_sub(b[1]));
    let dy = b[2].saturating_sub(a[3]).max(a[2].saturating_sub(b[3]));
    dx.max(dy)
}

/// The union of two bounding boxes grown by `margin`, clipped to the image.
fn union_grown(a: Bounds, b: Bounds, margin: usize, w: usize, h: usize) -> Bounds {
    [
        a[0].min(b[0]).saturating_sub(margin),
        (a[1].max(b[1]) + margin).min(w - 1),
        a[2].min(b[2]).saturating_sub(margin),
        (a[3].max(b[3]) + margin).min(h - 1),
    ]
}

/// Floods from cluster `pair.0`'s seeds over the valid pixels of `window` and votes on the
/// whole-period offset of cluster `pair.1`'s seeds.
pub fn pair_vote(
    phase: &Plane,
    valid: &[bool],
    seeds: &[(u32, f32)],
    cluster_of_seed: &[u32],
    pair: (usize, usize),
    window: Bounds,
) -> PairVote {
    let w = phase.width;
    let [x0, x1, y0, y1] = window;
    let (bw, bh) = (x1 + 1 - x0, y1 + 1 - y0);
    let mut crop = Plane::filled(bw, bh, f32::NAN);
    let mut crop_valid = vec![false; bw * bh];
    for y in 0..bh {
        let row = (y0 + y) * w + x0;
        crop.data[y * bw..(y + 1) * bw].copy_from_slice(&phase.data[row..row + bw]);
        crop_valid[y * bw..(y + 1) * bw].copy_from_slice(&valid[row..row + bw]);
    }
    let to_crop = |i: u32| -> Option<u32> {
        let (x, y) = (i as usize % w, i as usize / w);
        ((x0..=x1).contains(&x) && (y0..=y1).contains(&y)).then(|| ((y - y0) * bw + x - x0) as u32)
    };
    let from_seeds: Vec<(u32, f32)> = seeds
        .iter()
        .zip(cluster_of_seed)
        .filter(|&(_, &k)| k as usize == pair.0)
        .filter_map(|(&(i, p), _)| to_crop(i).map(|c| (c, p)))
        .collect();
    let no_cuts = vec![false; bw * bh];
    let flood = unwrap::unwrap_from_seeds(&crop, &crop_valid, &no_cuts, &from_seeds, None);
    let mut offsets: Vec<i32> = seeds
        .iter()
        .zip(cluster_of_seed)
        .filter(|&(_, &k)| k as usize == pair.1)
        .filter_map(|(&(i, claimed), _)| {
            let reached = flood.phase.data[to_crop(i)? as usize];
            reached
                .is_finite()
                .then(|| ((claimed - reached) / TAU).round() as i32)
        })
        .collect();
    if offsets.len() < MIN_REACHED_SEEDS {
        return PairVote::Unknown;
    }
    offsets.sort_unstable();
    // The most frequent offset and its share.
    let (mut best, mut best_count, mut run) = (offsets[0], 0usize, 0usize);
    for (k, &o) in offsets.iter().enumerate() {
        run = if k > 0 && offsets[k - 1] == o {
            run + 1
        } else {
            1
        };
        if run > best_count {
            (best, best_count) = (o, run);
        }
    }
    if (best_count as f64) < VOTE_SHARE * offsets.len() as f64 {
        PairVote::Unknown
    } else if best == 0 {
        PairVote::Agree
    } else {
        PairVote::Disagree(best)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear phase ramp `ω x` (wrapped) over a `w × h` image, all valid.
    fn ramp(w: usize, h: usize, omega: f32) -> (Plane, Vec<bool>) {
        let mut p = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                p.data[y * w + x] = super::super::gabor::wrap(omega * x as f32);
            }
        }
        (p, vec![true; w * h])
    }

    /// Seeds of a vertical strip of columns `x0..x0 + 4`, rows `y0..y1`, claiming the ramp's
    /// absolute phase plus `periods` whole periods.
    fn strip(
        w: usize,
        omega: f32,
        x0: usize,
        rows: std::ops::Range<usize>,
        periods: i32,
    ) -> Vec<(u32, f32)> {
        rows.flat_map(|y| {
            (x0..x0 + 4).map(move |x| ((y * w + x) as u32, omega * x as f32 + TAU * periods as f32))
        })
        .collect()
    }

    #[test]
    fn a_cluster_whole_periods_off_its_neighbours_is_dropped() {
        let (w, h, omega) = (200, 120, TAU / 20.0);
        let (phase, valid) = ramp(w, h, omega);
        // Three true strips and one claiming 3 periods more, all within reach of each other.
        let mut seeds = Vec::new();
        let mut cluster_of_seed = Vec::new();
        for (k, (x0, rows, off)) in [
            (20, 0..40, 0),
            (60, 40..80, 0),
            (100, 80..120, 0),
            (140, 30..70, 3),
        ]
        .into_iter()
        .enumerate()
        {
            let s = strip(w, omega, x0, rows, off);
            cluster_of_seed.extend(std::iter::repeat_n(k as u32, s.len()));
            seeds.extend(s);
        }
        let keep = consistent_clusters(&phase, &valid, &seeds, &cluster_of_seed, 4, 20.0);
        assert_eq!(keep, vec![true, true, true, false]);
    }

    #[test]
    fn true_clusters_on_separate_surfaces_are_kept() {
        let (w, h, omega) = (200, 120, TAU / 20.0);
        let (phase, mut valid) = ramp(w, h, omega);
        // A masked column band separates the image into two surfaces: no flood crosses, so no
        // pair votes and every cluster stays.
        for y in 0..h {
            for x in 95..105 {
                valid[y * w + x] = false;
            }
        }
        let mut seeds = strip(w, omega, 40, 0..60, 0);
        let mut cluster_of_seed = vec![0u32; seeds.len()];
        let other = strip(w, omega, 120, 0..60, 1);
        cluster_of_seed.extend(std::iter::repeat_n(1u32, other.len()));
        seeds.extend(other);
        let keep = consistent_clusters(&phase, &valid, &seeds, &cluster_of_seed, 2, 20.0);
        assert_eq!(keep, vec![true, true]);
    }

    #[test]
    fn retained_clusters_are_renumbered_and_dropped_seeds_rejected() {
        let mut band = BandSeeds {
            seeds: vec![(1, 0.0), (2, 0.0), (3, 0.0), (4, 0.0)],
            cluster_of_seed: vec![0, 1, 1, 2],
            clusters: 3,
            rejected: vec![9],
            contrast: 0.8,
        };
        retain_clusters(&mut band, &[true, false, true]);
        assert_eq!(band.seeds, vec![(1, 0.0), (4, 0.0)]);
        assert_eq!(band.cluster_of_seed, vec![0, 1]);
        assert_eq!(band.clusters, 2);
        assert_eq!(band.rejected, vec![9, 2, 3]);
    }

    #[test]
    fn a_pair_vote_reports_the_offset() {
        let (w, h, omega) = (120, 60, TAU / 20.0);
        let (phase, valid) = ramp(w, h, omega);
        let mut seeds = strip(w, omega, 10, 0..60, 0);
        let mut cluster_of_seed = vec![0u32; seeds.len()];
        let other = strip(w, omega, 80, 0..60, -2);
        cluster_of_seed.extend(std::iter::repeat_n(1u32, other.len()));
        seeds.extend(other);
        let window = [0, w - 1, 0, h - 1];
        let vote = pair_vote(&phase, &valid, &seeds, &cluster_of_seed, (0, 1), window);
        assert_eq!(vote, PairVote::Disagree(-2));
        let vote = pair_vote(&phase, &valid, &seeds, &cluster_of_seed, (1, 0), window);
        assert_eq!(vote, PairVote::Disagree(2));
    }
}
