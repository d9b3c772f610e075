//! Flat `f32` image planes and the separable low-pass filters the seed decoder builds its Gabor
//! filters from.
//!
//! A Gabor response `Σ s(x) w(x − x₀) e^{−iω(x − x₀)}` equals `e^{iωx₀} · (w ∗ (s e^{−iωx}))(x₀)`:
//! demodulate by the carrier, low-pass with the envelope `w`, remodulate. The envelope here is a
//! Gaussian approximated by a cascade of three box filters (running sums, O(1) per sample
//! whatever σ is), which keeps the decoder in the tens of milliseconds. The cascade is symmetric,
//! so it introduces no phase bias of its own.

use rayon::prelude::*;

/// A row-major `f32` image plane.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width * height` samples, row-major.
    pub data: Vec<f32>,
}

impl Plane {
    /// A plane filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Wraps existing samples; `None` if the length does not match.
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Option<Self> {
        (data.len() == width * height).then_some(Self {
            width,
            height,
            data,
        })
    }

    /// Copies a [`crate::GrayF32`] image.
    pub fn from_gray(image: &crate::GrayF32) -> Self {
        let (w, h) = image.dimensions();
        Self {
            width: w as usize,
            height: h as usize,
            data: image.as_raw().clone(),
        }
    }

    /// Converts to a [`crate::GrayF32`] image.
    pub fn to_gray(&self) -> crate::GrayF32 {
        // The buffer length equals width * height by construction, so `from_raw` succeeds; the
        // fallback (an empty image) is unreachable.
        crate::GrayF32::from_raw(self.width as u32, self.height as u32, self.data.clone())
            .unwrap_or_else(|| crate::GrayF32::new(0, 0))
    }

    /// Sample at (x, y).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
}

/// Widths (odd, in pixels) of three box filters whose cascade has standard deviation close to
/// `sigma` (Wells 1986). A σ below ~0.6 px gives three unit boxes (no filtering).
pub fn box_widths_for_sigma(sigma: f64) -> [usize; 3] {
    let n = 3.0;
    let ideal = (12.0 * sigma * sigma / n + 1.0).sqrt();
    let mut lower = ideal.floor() as i64;
    if lower % 2 == 0 {
        lower -= 1;
    }
    let lower = lower.max(1);
    let upper = lower + 2;
    let l = lower as f64;
    let m = ((12.0 * sigma * sigma - n * l * l - 4.0 * n * l - 3.0 * n) / (-4.0 * l - 4.0)).round();
    let m = m.clamp(0.0, 3.0) as usize;
    let mut widths = [upper as usize; 3];
    for w in widths.iter_mut().take(m) {
        *w = lower as usize;
    }
    widths
}

/// Standard deviation of the box cascade with these widths, in pixels.
pub fn cascade_sigma(widths: [usize; 3]) -> f64 {
    widths
        .iter()
        .map(|&w| ((w * w) as f64 - 1.0) / 12.0)
        .sum::<f64>()
        .sqrt()
}

/// One box filter of odd width along a row of `K`-channel samples, zero outside:
/// `dst[i] = Σ src[i−r..=i+r] / width`.
fn box_row<const K: usize>(src: &[[f32; K]], dst: &mut [[f32; K]], width: usize) {
    let n = src.len();
    let r = width / 2;
    let scale = 1.0 / width as f32;
    let mut acc = [0.0f32; K];
    for v in src.iter().take(r.min(n)) {
        for c in 0..K {
            acc[c] += v[c];
        }
    }
    for i in 0..n {
        if i + r < n {
            let v = src[i + r];
            for c in 0..K {
                acc[c] += v[c];
            }
        }
        if i > r {
            let v = src[i - r - 1];
            for c in 0..K {
                acc[c] -= v[c];
            }
        }
        let d = &mut dst[i];
        for c in 0..K {
            d[c] = acc[c] * scale;
        }
    }
}

/// Low-pass along rows with the box cascade, in place. Parallel over rows.
pub fn blur_rows<const K: usize>(data: &mut [[f32; K]], width: usize, widths: [usize; 3]) {
    if widths.iter().all(|&w| w <= 1) || width == 0 {
        return;
    }
    data.par_chunks_mut(width).for_each_init(
        || vec![[0.0f32; K]; width],
        |scratch, row| {
            for &bw in widths.iter().filter(|&&bw| bw > 1) {
                box_row(row, scratch, bw);
                row.copy_from_slice(scratch);
            }
        },
    );
}

/// Rows of output each parallel task of the column filter produces.
const COLUMN_TASK_ROWS: usize = 32;

/// Low-pass along columns with the box cascade, in place. Parallel over bands of output rows,
/// each of which primes its own running sums.
pub fn blur_cols<const K: usize>(
    data: &mut [[f32; K]],
    width: usize,
    height: usize,
    widths: [usize; 3],
) {
    if widths.iter().all(|&w| w <= 1) || height == 0 || width == 0 {
        return;
    }
    for &bw in widths.iter().filter(|&&bw| bw > 1) {
        let src = data.to_vec();
        let r = bw / 2;
        let scale = 1.0 / bw as f32;
        data.par_chunks_mut(width * COLUMN_TASK_ROWS)
            .enumerate()
            .for_each(|(band, dst)| {
                let y0 = band * COLUMN_TASK_ROWS;
                let rows = dst.len() / width;
                let mut acc = vec![[0.0f32; K]; width];
                // Prime with the window of row y0 - 1, rows y0 - 1 - r ..= y0 - 1 + r (clipped):
                // the loop then slides it to row y0.
                let lo = y0.saturating_sub(r + 1);
                for y in lo..(y0 + r).min(height) {
                    let row = &src[y * width..(y + 1) * width];
                    for (a, v) in acc.iter_mut().zip(row) {
                        for c in 0..K {
                            a[c] += v[c];
                        }
                    }
                }
                for k in 0..rows {
                    let y = y0 + k;
                    if y + r < height {
                        let row = &src[(y + r) * width..(y + r + 1) * width];
                        for (a, v) in acc.iter_mut().zip(row) {
                            for c in 0..K {
                                a[c] += v[c];
                            }
                        }
                    }
                    if y > r {
                        let row = &src[(y - r - 1) * width..(y - r) * width];
                        for (a, v) in acc.iter_mut().zip(row) {
                            for c in 0..K {
                                a[c] -= v[c];
                            }
                        }
                    }
                    let out = &mut dst[k * width..(k + 1) * width];
                    for (o, a) in out.iter_mut().zip(&acc) {
                        for c in 0..K {
                            o[c] = a[c] * scale;
                        }
                    }
                }
            });
    }
}

/// A separable low-pass: box cascades along x (σ_x) then along y (σ_y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    /// Box widths along x.
    pub x: [usize; 3],
    /// Box widths along y.
    pub y: [usize; 3],
}

impl LowPass {
    /// A low-pass approximating a Gaussian of the given standard deviations (px).
    pub fn gaussian(sigma_x: f64, sigma_y: f64) -> Self {
        Self {
            x: box_widths_for_sigma(sigma_x),
            y: box_widths_for_sigma(sigma_y),
        }
    }

    /// Filters `K`-channel interleaved samples of a `width`-column image in place.
    pub fn apply<const K: usize>(&self, data: &mut [[f32; K]], width: usize) {
        if width == 0 {
            return;
        }
        let height = data.len() / width;
        blur_rows(data, width, self.x);
        blur_cols(data, width, height, self.y);
    }

    /// Filters a single-channel plane in place.
    pub fn apply_plane(&self, plane: &mut Plane) {
        let mut data: Vec<[f32; 1]> = plane.data.iter().map(|&v| [v]).collect();
        self.apply(&mut data, plane.width);
        for (d, v) in plane.data.iter_mut().zip(data) {
            *d = v[0];
        }
    }
}

/// A sampled Gaussian kernel of standard deviation `sigma` (px), radius ⌈3.5σ⌉, unit sum.
pub fn gaussian_kernel(sigma: f64) -> Vec<f32> {
    let r = (3.5 * sigma).ceil().max(1.0) as i64;
    let raw: Vec<f64> = (-r..=r)
        .map(|k| (-0.5 * (k as f64 / sigma.max(1e-6)).powi(2)).exp())
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|v| (v / sum) as f32).collect()
}

/// Convolves every row of `K`-channel samples with a symmetric FIR `kernel` (zero outside the
/// image), in place, through the FFT: channels are packed in pairs as complex rows, zero-padded
/// to a power of two ≥ width + kernel radius (so the circular convolution is the linear one),
/// multiplied by the kernel's (real) spectrum and transformed back. Same result as the direct
/// sum up to rounding, at O(log n) instead of O(kernel length) per sample: the Gaussian of the
/// first Gabor pass is 81 taps wide at λ_cam ≈ 22 px. Parallel over rows. Unlike the box
/// cascade its frequency response has no side lobes, which matters where the filter output is
/// used directly (the first Gabor pass).
pub fn fir_rows<const K: usize>(data: &mut [[f32; K]], width: usize, kernel: &[f32]) {
    use rustfft::{FftPlanner, num_complex::Complex32};
    if width == 0 || kernel.len() <= 1 {
        return;
    }
    let r = kernel.len() / 2;
    let n = (width + r + 1).next_power_of_two();
    let mut planner = FftPlanner::<f32>::new();
    let forward = planner.plan_fft_forward(n);
    let inverse = planner.plan_fft_inverse(n);
    // The kernel centred on index 0, wrapped; its spectrum is real because it is symmetric.
    let mut spectrum = vec![Complex32::new(0.0, 0.0); n];
    for (j, &k) in kernel.iter().enumerate() {
        spectrum[(j + n - r) % n] = Complex32::new(k, 0.0);
    }
    forward.process(&mut spectrum);
    let gain: Vec<f32> = spectrum.iter().map(|c| c.re / n as f32).collect();
    let scratch_len = forward
        .get_inplace_scratch_len()
        .max(inverse.get_inplace_scratch_len());
    data.par_chunks_mut(width).for_each_init(
        || {
            (
                vec![Complex32::new(0.0, 0.0); n],
                vec![Complex32::new(0.0, 0.0); scratch_len],
            )
        },
        |(buffer, scratch), row| {
            for c in (0..K).step_by(2) {
                buffer.fill(Complex32::new(0.0, 0.0));
                for (b, v) in buffer.iter_mut().zip(row.iter()) {
                    *b = Complex32::new(v[c], if c + 1 < K { v[c + 1] } else { 0.0 });
                }
                forward.process_with_scratch(buffer, scratch);
                for (b, &g) in buffer.iter_mut().zip(&gain) {
                    *b *= g;
                }
                inverse.process_with_scratch(buffer, scratch);
                for (v, b) in row.iter_mut().zip(buffer.iter()) {
                    v[c] = b.re;
                    if c + 1 < K {
                        v[c + 1] = b.im;
                    }
                }
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct sum `Σ_j k_j s_{x+j−r}` (zero outside the row).
    fn direct<const K: usize>(row: &[[f32; K]], kernel: &[f32]) -> Vec<[f32; K]> {
        let r = kernel.len() as i64 / 2;
        (0..row.len() as i64)
            .map(|x| {
                let mut acc = [0.0f32; K];
                for (j, &k) in kernel.iter().enumerate() {
                    let xi = x + j as i64 - r;
                    if (0..row.len() as i64).contains(&xi) {
                        for c in 0..K {
                            acc[c] += k * row[xi as usize][c];
                        }
                    }
                }
                acc
            })
            .collect()
    }

    #[test]
    fn fft_row_filter_equals_the_direct_sum() {
        let (w, h) = (301, 3);
        let data: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let x = i as f32;
                [
                    (0.37 * x).sin(),
                    (0.11 * x).cos() + 0.5,
                    if i % 7 == 0 { 0.0 } else { 1.0 },
                ]
            })
            .collect();
        let kernel = gaussian_kernel(9.0);
        let mut fast = data.clone();
        fir_rows(&mut fast, w, &kernel);
        for (row, out) in data.chunks(w).zip(fast.chunks(w)) {
            for (a, b) in direct(row, &kernel).iter().zip(out) {
                for c in 0..3 {
                    assert!((a[c] - b[c]).abs() < 1e-5, "{} vs {}", a[c], b[c]);
                }
            }
        }
    }

    #[test]
    fn box_cascade_matches_its_sigma() {
        for sigma in [1.5, 5.0, 11.3] {
            let widths = box_widths_for_sigma(sigma);
            assert!(
                (cascade_sigma(widths) - sigma).abs() < 0.5,
                "{widths:?} for σ {sigma}"
            );
        }
    }
}
