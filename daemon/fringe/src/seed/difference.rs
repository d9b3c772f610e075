//! Stage 1: the difference image `ΔI = structure − texture` and the albedo reference used to
//! normalise it.
//!
//! With the texture slide black, `ΔI = ρ·P·(0.5 + 0.5 cos Φ)`: the projector's light alone,
//! scaled by albedo ρ and shading. With it white, `ΔI = ρ·P·(0.5 cos Φ − 0.5)`: the cosine keeps
//! its sign and amplitude, only the DC term flips, so the phase is read the same way.
//!
//! Albedo edges bias a windowed phase estimate because the window sees the fringe's amplitude
//! and mean jump. Dividing ΔI by a per-pixel albedo reference removes the jump: with the white
//! texture slide the texture frame is `ambient + ρ·P`, proportional to albedo; with the black
//! one it is the ambient light's image, proportional to albedo only when there is ambient light
//! worth the name (see [`albedo_reference`]).

use super::filter::{LowPass, Plane};
use crate::TextureSlide;
use rayon::prelude::*;

/// Blocks of [`lit_spans`]: columns × rows.
pub const LIT_BLOCK: (usize, usize) = (32, 16);

/// The fraction of the modulation threshold that a block's mean |ΔI| must reach to count as
/// lit in [`lit_spans`].
pub const LIT_MEAN_FRACTION: f32 = 0.125;

/// Per row of the difference image, the columns the projector may light: from the first to
/// the last [`LIT_BLOCK`] of the row's block row whose mean ΔI, in magnitude, is at least
/// [`LIT_MEAN_FRACTION`] of `min_modulation` (empty for a block row with none).
///
/// Why the mean: the projected light is never negative, so wherever a fringe of amplitude `b`
/// is seen, ΔI's local mean is at least `b` in magnitude (the black texture slide: ΔI ≥ 0;
/// the white one: ΔI ≤ 0), whatever the fringe's phase, and a fringe below the modulation
/// threshold is not decoded. A block straddling a silhouette keeps at least its lit part's
/// share of that mean, hence the margin of [`LIT_MEAN_FRACTION`]; a block of background sees
/// only the difference of two noise samples, whose mean over the block's 512 pixels is far
/// below the fraction (measured on the booth's scenes at σ 0–5 DN, 8-bit: no background block
/// lit; one that were would cost time, never pixels). Ambient light that changes between the
/// two frames lights every block, and the Gabor then runs over the whole image.
pub fn lit_spans(diff: &Plane, min_modulation: f32) -> Vec<std::ops::Range<usize>> {
    let (w, h) = (diff.width, diff.height);
    let (bw, bh) = LIT_BLOCK;
    let threshold = LIT_MEAN_FRACTION * min_modulation.max(0.0);
    if w == 0 {
        return vec![0..0; h];
    }
    let block_cols = w.div_ceil(bw);
    diff.data
        .par_chunks(bh * w)
        .flat_map_iter(|band| {
            let rows = band.len() / w;
            let mut sums = vec![(0.0f32, 0u32); block_cols];
            for row in band.chunks_exact(w) {
                for (sum, part) in sums.iter_mut().zip(row.chunks(bw)) {
                    for &v in part {
                        if v.is_finite() {
                            sum.0 += v;
                            sum.1 += 1;
                        }
                    }
                }
            }
            let lit =
                |(sum, count): &(f32, u32)| *count > 0 && sum.abs() >= threshold * *count as f32;
            let first = sums.iter().position(lit);
            let last = sums.iter().rposition(lit);
            let span = match (first, last) {
                (Some(a), Some(b)) => a * bw..((b + 1) * bw).min(w),
                _ => 0..0,
            };
            std::iter::repeat_n(span, rows)
        })
        .collect()
}

/// `structure − texture`, NaN where either is NaN.
pub fn difference_image(texture: &Plane, structure: &Plane) -> Plane {
    difference_of_samples(texture, &structure.data)
}

/// [`difference_image`] with the structure frame's samples borrowed (row-major, the texture
/// plane's size), so the decoder need not copy the frame into a plane first. Serial: on the
/// default pool a parallel pass measured slower (3.8 instead of 1.0 ms CPU: two threads
/// faulting in one fresh buffer).
pub fn difference_of_samples(texture: &Plane, structure: &[f32]) -> Plane {
    let data = structure
        .iter()
        .zip(&texture.data)
        .map(|(&s, &t)| s - t)
        .collect();
    Plane {
        width: texture.width,
        height: texture.height,
        data,
    }
}

/// Median texture level, relative to the median |ΔI|, below which the black-slide texture frame
/// is considered too dark to serve as albedo reference (its noise would be amplified).
const MIN_AMBIENT_RATIO: f32 = 0.15;
/// Absolute floor of the median texture level for the same test (normalised grey).
const MIN_AMBIENT_LEVEL: f32 = 6.0 / 255.0;
/// Every how many pixels one enters the median levels of [`albedo_reference`] (odd, so the
/// sample does not follow the fringe period or the image's row length).
const STATISTICS_STRIDE: usize = 7;

/// The per-pixel reference ΔI is divided by before phase estimation, or `None` when the texture
/// frame does not measure albedo well enough (black texture slide and little ambient light).
///
/// `signal` marks pixels with fringe signal (where the statistics are taken). The texture frame
/// is low-passed by `smoothing` first (its noise would otherwise enter every pixel of ΔI/ρ; a
/// σ of about a pixel keeps albedo edges far sharper than the phase fit's window), and the
/// reference is clamped below at a quarter of its median so dark pixels do not blow up.
pub fn albedo_reference(
    texture: &Plane,
    difference: &Plane,
    signal: &[bool],
    slide: TextureSlide,
    smoothing: Option<LowPass>,
) -> Option<Plane> {
    let mut t: Vec<f32> = Vec::new();
    let mut d: Vec<f32> = Vec::new();
    // Medians of a sample (every STATISTICS_STRIDE-th pixel): two levels, not a census.
    for i in (0..signal.len()).step_by(STATISTICS_STRIDE) {
        let (tv, dv) = (texture.data[i], difference.data[i]);
        if signal[i] && tv.is_finite() && dv.is_finite() {
            t.push(tv);
            d.push(dv.abs());
        }
    }
    if t.len() < 16 {
        return None;
    }
    let t_med = median(&mut t)?;
    let d_med = median(&mut d)?;
    if slide == TextureSlide::Black
        && (t_med < MIN_AMBIENT_LEVEL || t_med < MIN_AMBIENT_RATIO * d_med)
    {
        return None;
    }
    let floor = 0.25 * t_med;
    // The smoothing is a normalised convolution over the signal pixels at or above the floor
    // (weight 1, 0 elsewhere); it runs over their bounding box widened by the filter's reach,
    // which equals filtering the whole image (the weights are 0 outside). Pixels the smoothing
    // does not reach keep their own value. One fused pass (the rows' box cascades combined
    // along y with the cascade's kernel in cache), written straight into the reference.
    let (w, h) = (texture.width, texture.height);
    let takes_part = |i: usize| signal[i] && texture.data[i] >= floor;
    let mut data: Vec<f32> = texture.data.clone();
    if let Some(lp) = smoothing
        && let Some(b) = super::filter::bounding_box(w, h, takes_part)
    {
        let reach = |ws: [usize; 3]| ws.iter().map(|b| b / 2).sum::<usize>();
        let crop = b.grown(reach(lp.x).max(reach(lp.y)), w, h);
        let kernel_y = super::filter::box_cascade_kernel(lp.y);
        super::filter::separable_filter(
            crop.width,
            crop.height,
            &kernel_y,
            &mut data[crop.y0 * w..(crop.y0 + crop.height) * w],
            w,
            |y, row: &mut [[f32; 2]], scratch: &mut Vec<[f32; 2]>| {
                let start = (crop.y0 + y) * w + crop.x0;
                for (r, i) in row.iter_mut().zip(start..) {
                    *r = if takes_part(i) {
                        [texture.data[i], 1.0]
                    } else {
                        [0.0, 0.0]
                    };
                }
                super::filter::box_cascade_row(row, scratch, lp.x);
            },
            |_, filtered, out| {
                for (t, &[v, wt]) in out[crop.x0..crop.x0 + crop.width].iter_mut().zip(filtered) {
                    if wt > 0.0 {
                        *t = v / wt;
                    }
                }
            },
        );
    }
    data.par_iter_mut().for_each(|v| {
        *v = if v.is_finite() {
            v.max(floor) / t_med
        } else {
            f32::NAN
        };
    });
    Some(Plane {
        width: texture.width,
        height: texture.height,
        data,
    })
}

/// Median of finite values (reorders the slice); `None` when empty.
pub fn median(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

/// `difference / reference` (or a copy of `difference` when there is no reference).
pub fn normalise_by_albedo(difference: &Plane, reference: Option<&Plane>) -> Plane {
    match reference {
        None => difference.clone(),
        Some(r) => Plane {
            width: difference.width,
            height: difference.height,
            data: difference
                .data
                .par_iter()
                .zip(&r.data)
                .map(|(&d, &r)| d / r)
                .collect(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn difference_is_structure_minus_texture_with_nan_propagated() {
        let t = Plane::from_vec(2, 1, vec![0.1, f32::NAN]).unwrap();
        let s = Plane::from_vec(2, 1, vec![0.5, 0.3]).unwrap();
        let d = difference_image(&t, &s);
        assert!((d.data[0] - 0.4).abs() < 1e-6);
        assert!(d.data[1].is_nan());
    }

    /// A lit rectangle (black texture slide: ΔI ≥ 0; white: ΔI ≤ 0) on a background of noise
    /// at σ 2 DN (8-bit) gives each row the lit blocks' columns, the background rows none.
    #[test]
    fn lit_spans_cover_the_lit_blocks_and_leave_noise_out() {
        let (w, h) = (320, 96);
        let (bw, bh) = LIT_BLOCK;
        // Columns 70..150, rows 20..60 lit with a fringe of mean 0.01 (a quarter of the
        // smallest decodable amplitude's block mean, 0.02, spread over a partial block).
        let noise = |x: usize, y: usize| {
            // Up to ±4 DN, of opposite signs in each pair of columns 2k, 2k + 1, so every
            // block's sum is zero (the blocks start on even columns).
            let k = ((x / 2) * 7 + y * 13) % 5;
            (k as f32 - 2.0) * (2.0 / 255.0) * if x.is_multiple_of(2) { 1.0 } else { -1.0 }
        };
        for sign in [1.0f32, -1.0] {
            let data = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    let fringe = if (70..150).contains(&x) && (20..60).contains(&y) {
                        sign * 0.01 * (1.0 + (x as f32 * 0.3).cos())
                    } else {
                        0.0
                    };
                    fringe + noise(x, y)
                })
                .collect();
            let diff = Plane::from_vec(w, h, data).unwrap();
            let spans = lit_spans(&diff, 0.02);
            assert_eq!(spans.len(), h);
            for (y, span) in spans.iter().enumerate() {
                let block_row = y / bh;
                if (20 / bh..=59 / bh).contains(&block_row) {
                    assert_eq!(*span, (70 / bw) * bw..(149 / bw + 1) * bw, "row {y}");
                } else {
                    assert!(span.is_empty(), "row {y}: {span:?}");
                }
            }
        }
        // A width that is not a multiple of the block: the last block is clipped.
        let diff = Plane::filled(50, 3, 0.5);
        assert_eq!(lit_spans(&diff, 0.02), vec![0..50; 3]);
        assert_eq!(lit_spans(&Plane::filled(0, 4, 0.0), 0.02), vec![0..0; 4]);
    }

    #[test]
    fn dark_black_texture_gives_no_reference_but_white_does() {
        let t = Plane::filled(32, 32, 1.0 / 255.0);
        let d = Plane::filled(32, 32, 0.3);
        let signal = vec![true; 32 * 32];
        assert!(albedo_reference(&t, &d, &signal, TextureSlide::Black, None).is_none());
        let bright = Plane::filled(32, 32, 0.5);
        let r = albedo_reference(&bright, &d, &signal, TextureSlide::White, None).unwrap();
        assert!(r.data.iter().all(|&v| (v - 1.0).abs() < 1e-6));
        // Smoothed: a constant frame stays 1 everywhere (the low-pass is normalised).
        let lp = Some(LowPass::gaussian(1.0, 1.0));
        let r = albedo_reference(&bright, &d, &signal, TextureSlide::White, lp).unwrap();
        assert!(r.data.iter().all(|&v| (v - 1.0).abs() < 1e-5));
    }

    /// The smoothed reference averages over the signal pixels only: next to a silhouette
    /// (dark background, no signal) it keeps the object's level, and an albedo step keeps its
    /// levels a few σ away from it.
    #[test]
    fn smoothed_reference_ignores_the_background_and_keeps_albedo_levels() {
        let (w, h) = (64, 16);
        // Background for x < 16, albedo 0.1 for 16 ≤ x < 40, 0.05 beyond (normalised grey).
        let level = |x: usize| match x {
            0..16 => 0.0,
            16..40 => 0.1,
            _ => 0.05,
        };
        let t = Plane {
            width: w,
            height: h,
            data: (0..w * h).map(|i| level(i % w)).collect(),
        };
        let d = Plane::filled(w, h, 0.2);
        let signal: Vec<bool> = (0..w * h).map(|i| i % w >= 16).collect();
        let lp = Some(LowPass::gaussian(2.5, 2.5));
        let r = albedo_reference(&t, &d, &signal, TextureSlide::Black, lp).unwrap();
        let median = r.at(30, 8); // the reference is relative to the median level
        assert!(
            (median - r.at(16, 8)).abs() < 1e-5,
            "edge {} vs {median}",
            r.at(16, 8)
        );
        // Levels 10 px (4σ) from the albedo step: within 0.5 % of the true ratio 2.
        let ratio = r.at(28, 8) / r.at(52, 8);
        assert!(
            (ratio - 2.0).abs() < 0.01,
            "albedo ratio {ratio}, expected 2"
        );
    }
}
