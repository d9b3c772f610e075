//! Stage 2: the fringe period in the camera image, from the mean power spectrum of the rows.
//!
//! Each row (a subset when the image is tall) has its mean removed, is Hann-windowed and
//! zero-padded to a power of two at least twice its length, and Fourier transformed (rustfft);
//! the power spectra are averaged. The peak is located in the whitened spectrum `k²·P(k)` (an
//! object's silhouette puts a box spectrum into P, strongest at the longest periods), taken as
//! P's own highest bin within ±15 % of that frequency, and refined by a parabola through the
//! logarithms of the three bins around it (exact for a Gaussian peak, close for the Hann
//! window's).
//!
//! On a face the camera period varies across the image; this global value only seeds the Gabor
//! filters, whose phase refinement follows the local frequency.

use super::filter::Plane;
use crate::DecodeError;
use rustfft::{FftPlanner, num_complex::Complex32};

/// Shortest fringe period searched for, in camera pixels.
pub const MIN_PERIOD_PX: f64 = 2.5;
/// The spectral peak must exceed the median power of the searched band by this factor.
const MIN_PEAK_TO_MEDIAN: f32 = 8.0;
/// P's peak is taken within this relative distance of the whitened spectrum's peak
/// frequency.
const PEAK_WINDOW: f64 = 0.15;
/// At most this many rows are transformed (evenly spaced).
const MAX_ROWS: usize = 256;

/// The dominant fringe period along rows of `difference`, in camera pixels.
///
/// NaN samples count as the row mean. Fails with [`DecodeError::NoFringeSignal`] when the image
/// is constant, all-NaN, or its spectrum has no clear peak.
pub fn fringe_period_from_row_spectrum(difference: &Plane) -> Result<f64, DecodeError> {
    let (w, h) = (difference.width, difference.height);
    if w < 8 || h == 0 {
        return Err(DecodeError::NoFringeSignal(
            "image too small for a spectrum".into(),
        ));
    }
    let n = (2 * w).next_power_of_two();
    let fft = FftPlanner::<f32>::new().plan_fft_forward(n);
    let step = h.div_ceil(MAX_ROWS).max(1);
    let rows: Vec<usize> = (0..h).step_by(step).collect();
    let hann: Vec<f32> = (0..w)
        .map(|i| {
            let t = (i as f64 + 0.5) / w as f64;
            (0.5 - 0.5 * (std::f64::consts::TAU * t).cos()) as f32
        })
        .collect();
    let half = n / 2;
    // The rows' power spectra summed in a fixed order: two halves, each in row order, then
    // added (a fold over the pool's work-stealing splits summed in an order that varied from
    // run to run on two threads, and so did the fringe period's last bits and every output).
    let accumulate = |rows: &[usize]| {
        let mut acc = vec![0.0f32; half];
        let mut buf = vec![Complex32::new(0.0, 0.0); n];
        let mut used = 0usize;
        for &y in rows {
            let row = &difference.data[y * w..(y + 1) * w];
            let (sum, count) = row
                .iter()
                .filter(|v| v.is_finite())
                .fold((0.0f64, 0usize), |(s, c), &v| (s + f64::from(v), c + 1));
            if count < w / 2 {
                continue;
            }
            let mean = (sum / count as f64) as f32;
            for (i, b) in buf.iter_mut().enumerate() {
                *b = if i < w && row[i].is_finite() {
                    Complex32::new((row[i] - mean) * hann[i], 0.0)
                } else {
                    Complex32::new(0.0, 0.0)
                };
            }
            fft.process(&mut buf);
            for (a, b) in acc.iter_mut().zip(&buf) {
                *a += b.norm_sqr();
            }
            used += 1;
        }
        (acc, used)
    };
    let (first, second) = rows.split_at(rows.len() / 2);
    let ((mut spectrum, used_first), (rest, used_second)) =
        rayon::join(|| accumulate(first), || accumulate(second));
    for (a, b) in spectrum.iter_mut().zip(&rest) {
        *a += b;
    }
    let used = used_first + used_second;
    if used == 0 {
        return Err(DecodeError::NoFringeSignal(
            "no row has enough finite samples".into(),
        ));
    }
    // Search periods from MIN_PERIOD_PX up to a quarter of the width.
    let k_min = ((4 * n) / w).max(2);
    let k_max = ((n as f64 / MIN_PERIOD_PX).floor() as usize).min(half - 2);
    if k_min + 2 >= k_max {
        return Err(DecodeError::NoFringeSignal(
            "image too narrow for a spectrum".into(),
        ));
    }
    // The peak is searched in the whitened spectrum k²·P(k) (the first difference's): an
    // object's silhouette in ΔI (a pedestal per row, which a non-linear camera response
    // raises: ΔI then has a positive mean over the object) has the spectrum of a box, whose
    // power falls as 1/k² and peaks at the longest periods; the fringe's peak stands out of
    // the whitened spectrum all the same. The period is then P's own peak within
    // ±PEAK_WINDOW of that frequency, refined, so a spectrum whose peak was already the
    // fringe's gives the same period to the last bit.
    let mut band: Vec<f32> = (k_min..=k_max)
        .map(|k| (k * k) as f32 * spectrum[k])
        .collect();
    let (peak_offset, &peak) = band
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .ok_or_else(|| DecodeError::NoFringeSignal("empty spectrum".into()))?;
    let median = super::difference::median(&mut band).unwrap_or(0.0);
    if !(peak.is_finite() && peak > 0.0 && peak > MIN_PEAK_TO_MEDIAN * median) {
        return Err(DecodeError::NoFringeSignal(format!(
            "no spectral peak (peak {peak:.3e}, median {median:.3e})"
        )));
    }
    // P's own peak near the whitened one (the whitening tilts a broad peak, such as a face's
    // range of periods, towards the short periods).
    let k_whitened = k_min + peak_offset;
    let near = ((k_whitened as f64 * (1.0 - PEAK_WINDOW)).floor() as usize).max(k_min)
        ..=((k_whitened as f64 * (1.0 + PEAK_WINDOW)).ceil() as usize).min(k_max);
    let k = near
        .max_by(|&a, &b| spectrum[a].total_cmp(&spectrum[b]))
        .unwrap_or(k_whitened);
    let (pm, p0, pp) = (spectrum[k - 1], spectrum[k], spectrum[k + 1]);
    let offset = if pm > 0.0 && pp > 0.0 {
        let (lm, l0, lp) = (f64::from(pm).ln(), f64::from(p0).ln(), f64::from(pp).ln());
        let denom = lm - 2.0 * l0 + lp;
        if denom < 0.0 {
            (0.5 * (lm - lp) / denom).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    } else {
        0.0
    };
    Ok(n as f64 / (k as f64 + offset))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sinusoid(w: usize, h: usize, period: f64, phase: f64) -> Plane {
        let mut p = Plane::filled(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                p.data[y * w + x] = (0.3
                    + 0.2
                        * (std::f64::consts::TAU * x as f64 / period + phase + 0.01 * y as f64)
                            .cos()) as f32;
            }
        }
        p
    }

    #[test]
    fn period_of_known_sinusoid_within_five_hundredths_px() {
        for &period in &[6.3, 11.0, 17.3, 20.0, 27.9] {
            let p = sinusoid(640, 64, period, 0.4);
            let found = fringe_period_from_row_spectrum(&p).unwrap();
            assert!(
                (found - period).abs() < 0.05,
                "period {period} px found as {found} px (tolerance 0.05 px)"
            );
        }
    }

    /// A fringe riding on a pedestal (the object's silhouette in ΔI, as a non-linear camera
    /// response raises it) is found, not the pedestal: 8 times the fringe's amplitude, the
    /// pedestal's power at the longest periods searched is about 10 times the fringe's peak
    /// (the unwhitened search found 334 px). The box's spectrum still tilts the peak's
    /// refinement: 0.08 px off at the strongest pedestal, harmless for a period that only seeds
    /// the Gabor filters.
    #[test]
    fn period_of_a_fringe_on_a_pedestal_within_a_tenth_px() {
        let (w, h, period) = (1280, 64, 22.6);
        for (level, amplitude) in [(0.4, 0.05), (0.3, 0.1), (0.1, 0.1)] {
            let mut p = Plane::filled(w, h, 0.0);
            for y in 0..h {
                for x in 300..800 {
                    let fringe = (std::f64::consts::TAU * x as f64 / period).cos();
                    p.data[y * w + x] = (level + amplitude * fringe) as f32;
                }
            }
            let found = fringe_period_from_row_spectrum(&p).unwrap();
            assert!(
                (found - period).abs() < 0.1,
                "pedestal {level}, fringe amplitude {amplitude}: period {period} px found as \
                 {found} px (tolerance 0.1 px)"
            );
        }
    }

    /// The period is the same to the last bit whatever the thread pool (the spectra are
    /// summed in a fixed order): the decoder's outputs must not depend on work stealing.
    #[test]
    fn period_is_bit_identical_on_any_thread_pool() {
        // Row-dependent noise so the rows' spectra differ and their summation order shows.
        let mut p = sinusoid(640, 512, 17.3, 0.4);
        for (i, v) in p.data.iter_mut().enumerate() {
            *v += ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f32 / 2e8;
        }
        let mut periods = Vec::new();
        for threads in [1, 2, 3, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            for _ in 0..5 {
                periods.push(pool.install(|| fringe_period_from_row_spectrum(&p).unwrap()));
            }
        }
        assert!(
            periods.iter().all(|q| q.to_bits() == periods[0].to_bits()),
            "periods {periods:?}"
        );
    }

    #[test]
    fn constant_and_nan_images_have_no_fringe_signal() {
        let c = Plane::filled(64, 64, 0.4);
        assert!(matches!(
            fringe_period_from_row_spectrum(&c),
            Err(DecodeError::NoFringeSignal(_))
        ));
        let n = Plane::filled(64, 64, f32::NAN);
        assert!(matches!(
            fringe_period_from_row_spectrum(&n),
            Err(DecodeError::NoFringeSignal(_))
        ));
    }
}
