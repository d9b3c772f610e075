//! The blended-fringe test of the phase-shift decoder: masks pixels whose finest fringe lost
//! much more of its contrast than the rest of the surface's, relative to the next coarser
//! frequency.
//!
//! A camera pixel integrates the light of everything its point-spread function reaches. Where
//! the projector coordinate changes fast across that footprint — a surface at a grazing angle
//! beside a silhouette, an occlusion step — the fine fringe's phasors of the different points
//! partly cancel, while the coarser fringe, whose phase hardly changes over the same footprint,
//! keeps its contrast. The blend of sinusoids of one frequency is again a sinusoid, so the
//! N-step fit and the level-consistency test accept the pixel, but its phase is the blend's:
//! weighted towards whatever side the footprint covers more (the lit surface, not the dark
//! beyond the silhouette), 1–2 projector px off on the simulated face's jaw and cheek
//! silhouettes. The ratio `B_finest / B_next coarser` measures that loss directly. On the rest
//! of the surface it is set by the optics (the camera and projector blur attenuate the fine
//! fringe more: 0.94 median on the simulated booth) and noise, so each capture's own median is
//! the reference: a pixel is masked when its ratio is below [`MIN_CONTRAST_RATIO_OF_MEDIAN`]
//! of the median over the decoded pixels (the smallest ratio over the coded axes).

use super::{AxisPlan, Level};
use rayon::prelude::*;

/// A decoded pixel is masked when its finest-to-next-coarser modulation ratio is below this
/// fraction of the capture's median ratio. Measured on the simulated face at σ 2 DN through
/// the daemon (`web/tests/e2e.rs`): the boundary pixels beyond 1.5 mm all have a ratio ≤ 0.43
/// (median 0.94), while 99.9 % of the interior lies above 0.60; at 0.6 × median the face's
/// two pixels beyond 2 mm go and the coverage drops by about 0.2 % of both-see.
pub(super) const MIN_CONTRAST_RATIO_OF_MEDIAN: f32 = 0.6;

/// Modulation (fringe amplitude) of `level` at sample `i` of the frames.
fn modulation(level: &Level, frames: &[&[f32]], i: usize) -> f32 {
    let (mut s, mut c) = (0.0f32, 0.0f32);
    for (k, (&sin, &cos)) in level.sin.iter().zip(&level.cos).enumerate() {
        let v = frames[level.first_frame + k][i];
        s += v * sin;
        c += v * cos;
    }
    (2.0 / level.sin.len() as f32) * (s * s + c * c).sqrt()
}

/// The smallest `B_finest / B_next coarser` over the axes with at least two levels at sample
/// `i`; `None` when no axis has two levels or a modulation is not positive.
fn contrast_ratio(axes: &[AxisPlan], frames: &[&[f32]], i: usize) -> Option<f32> {
    let mut worst: Option<f32> = None;
    for axis in axes {
        let [.., coarser, finest] = axis.levels.as_slice() else {
            continue;
        };
        let fine = modulation(finest, frames, i);
        let coarse = modulation(coarser, frames, i);
        if !(coarse > 0.0 && fine.is_finite()) {
            return None;
        }
        let ratio = fine / coarse;
        worst = Some(worst.map_or(ratio, |w| w.min(ratio)));
    }
    worst
}

/// Bins of the ratio histogram over `[0, RATIO_HISTOGRAM_TOP)`: the median is read to
/// 1/1024, far finer than the test needs (ratios of masked pixels sit ≥ 0.1 below the limit).
const RATIO_BINS: usize = 4096;
/// Ratios at or above this (4: a finest fringe four times the coarser's contrast, only noise
/// does that) fall in the last bin.
const RATIO_HISTOGRAM_TOP: f32 = 4.0;

/// The median of the finite `ratios` (non-negative), to the histogram's bin width; `None`
/// when there is none.
fn median_ratio(ratios: &[f32]) -> Option<f32> {
    let scale = RATIO_BINS as f32 / RATIO_HISTOGRAM_TOP;
    let histogram = ratios
        .par_chunks(1 << 14)
        .map(|chunk| {
            let mut bins = vec![0u32; RATIO_BINS];
            for &r in chunk.iter().filter(|r| r.is_finite()) {
                // `as` saturates: negative → 0, beyond the top → clamped to the last bin.
                bins[((r * scale) as usize).min(RATIO_BINS - 1)] += 1;
            }
            bins
        })
        .reduce(
            || vec![0u32; RATIO_BINS],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(a, b)| *a += b);
                a
            },
        );
    let count: u64 = histogram.iter().map(|&c| u64::from(c)).sum();
    let mut below = 0u64;
    for (bin, &c) in histogram.iter().enumerate() {
        below += u64::from(c);
        if c > 0 && 2 * below > count {
            return Some((bin as f32 + 0.5) / scale);
        }
    }
    None
}

/// Masks (sets to 0) the decoded pixels of `mask` whose fringes are blended, and sets their
/// entries of every plane of `coords` to NaN; returns how many.
pub(super) fn mask_blended_fringes(
    axes: &[AxisPlan],
    frames: &[&[f32]],
    mask: &mut [f32],
    coords: &mut [Vec<f32>],
) -> usize {
    let ratios: Vec<f32> = mask
        .par_iter()
        .enumerate()
        .map(|(i, &m)| {
            if m > 0.0 {
                contrast_ratio(axes, frames, i).unwrap_or(f32::NAN)
            } else {
                f32::NAN
            }
        })
        .collect();
    let Some(median) = median_ratio(&ratios) else {
        return 0;
    };
    let limit = MIN_CONTRAST_RATIO_OF_MEDIAN * median;
    let mut masked = 0;
    for (i, (m, &r)) in mask.iter_mut().zip(&ratios).enumerate() {
        if r < limit {
            *m = 0.0;
            masked += 1;
            for plane in coords.iter_mut() {
                if let Some(c) = plane.get_mut(i) {
                    *c = f32::NAN;
                }
            }
        }
    }
    masked
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_the_histogram_is_within_a_bin() {
        let ratios: Vec<f32> = (0..10_001)
            .map(|i| {
                if i % 10 == 0 {
                    f32::NAN
                } else {
                    0.5 + i as f32 * 1e-4
                }
            })
            .collect();
        let mut finite: Vec<f32> = ratios.iter().copied().filter(|r| r.is_finite()).collect();
        finite.sort_by(f32::total_cmp);
        let exact = finite[finite.len() / 2];
        let median = median_ratio(&ratios).unwrap();
        assert!((median - exact).abs() <= RATIO_HISTOGRAM_TOP / RATIO_BINS as f32);
        assert_eq!(median_ratio(&[f32::NAN; 4]), None);
        assert!(median_ratio(&[7.0, 9.0, 8.0]).unwrap() < RATIO_HISTOGRAM_TOP);
    }
}
