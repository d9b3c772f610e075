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

/// `n` copies of `value`, written in parallel when `n` is large (see [`Plane::filled`]).
pub fn filled_vec<T: Copy + Send + Sync>(n: usize, value: T) -> Vec<T> {
    /// Below this many samples one thread fills faster than a fork-join.
    const PARALLEL_FILL: usize = 1 << 16;
    if n < PARALLEL_FILL {
        vec![value; n]
    } else {
        rayon::iter::repeat_n(value, n).collect()
    }
}

impl Plane {
    /// A plane filled with `value` (in parallel: a fresh image-sized plane's first writes
    /// are page faults, which one thread would take alone while the others wait).
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: filled_vec(width * height, value),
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

    /// Converts to a [`crate::GrayF32`] image without copying the samples.
    pub fn into_gray(self) -> crate::GrayF32 {
        // As in `to_gray`: the length matches by construction, the fallback is unreachable.
        crate::GrayF32::from_raw(self.width as u32, self.height as u32, self.data)
            .unwrap_or_else(|| crate::GrayF32::new(0, 0))
    }

    /// Sample at (x, y).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// The samples of the rectangle `r` (inside the plane), row-major (the tests' reference
    /// for crop-sized results).
    #[cfg(test)]
    pub(crate) fn crop(&self, r: Rect) -> Vec<f32> {
        (r.y0..r.y0 + r.height)
            .flat_map(|y| &self.data[y * self.width + r.x0..y * self.width + r.x0 + r.width])
            .copied()
            .collect()
    }
}

/// A rectangle of image pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl Rect {
    /// Image index (image `image_width` columns wide) of the rectangle's row-major sample `k`.
    #[inline]
    pub fn image_index(&self, k: usize, image_width: usize) -> usize {
        if self.width == image_width {
            // Whole rows: the same index without a division per pixel.
            self.y0 * image_width + self.x0 + k
        } else {
            (self.y0 + k / self.width) * image_width + self.x0 + k % self.width
        }
    }

    /// The rectangle grown by `margin` on every side, clipped to a `width × height` image.
    pub fn grown(&self, margin: usize, width: usize, height: usize) -> Self {
        let (x0, y0) = (
            self.x0.saturating_sub(margin),
            self.y0.saturating_sub(margin),
        );
        let x1 = (self.x0 + self.width + margin).min(width);
        let y1 = (self.y0 + self.height + margin).min(height);
        Self {
            x0,
            y0,
            width: x1.saturating_sub(x0),
            height: y1.saturating_sub(y0),
        }
    }
}

/// Fills two row-major buffers of the rectangle `r` of an `image_width`-column image:
/// `fill(image index, a, b)` for each of its samples, in parallel over rows, without a
/// division per pixel.
pub fn fill_rect_pair<A: Send, B: Send>(
    r: Rect,
    image_width: usize,
    a: &mut [A],
    b: &mut [B],
    fill: impl Fn(usize, &mut A, &mut B) + Sync,
) {
    if r.width == 0 {
        return;
    }
    a.par_chunks_mut(r.width)
        .zip(b.par_chunks_mut(r.width))
        .enumerate()
        .for_each(|(k, (a, b))| {
            let start = (r.y0 + k) * image_width + r.x0;
            for ((a, b), i) in a.iter_mut().zip(b.iter_mut()).zip(start..) {
                fill(i, a, b);
            }
        });
}

/// Per row of a `width × height` image, the first and last column for which
/// `inside(x, y)` holds (`None` for a row without such a pixel). Parallel over rows.
pub fn row_extents(
    width: usize,
    height: usize,
    inside: impl Fn(usize, usize) -> bool + Sync,
) -> Vec<Option<(usize, usize)>> {
    (0..height)
        .into_par_iter()
        .map(|y| {
            let first = (0..width).find(|&x| inside(x, y))?;
            let last = (0..width).rev().find(|&x| inside(x, y))?;
            Some((first, last))
        })
        .collect()
}

/// Per row `y` of an image `width` columns wide, the columns of `spans[t]` for every row `t`
/// within `reach_y` of `y`, each widened by `reach_x` on both sides, as one range from the
/// first to the last (clipped to the row; empty when no such row has columns): where a
/// separable filter of that reach, applied to samples confined to `spans`, can be non-zero.
pub fn grown_spans(
    spans: &[std::ops::Range<usize>],
    reach_x: usize,
    reach_y: usize,
    width: usize,
) -> Vec<std::ops::Range<usize>> {
    let h = spans.len();
    (0..h)
        .map(|y| {
            spans[y.saturating_sub(reach_y)..(y + reach_y + 1).min(h)]
                .iter()
                .filter(|s| !s.is_empty())
                .map(|s| {
                    let start = s.start.saturating_sub(reach_x).min(width);
                    start..(s.end + reach_x).min(width).max(start)
                })
                .reduce(|a, b| a.start.min(b.start)..a.end.max(b.end))
                .unwrap_or(0..0)
        })
        .collect()
}

/// The bounding box of the pixels of a `width × height` image for which `inside(index)` holds,
/// or `None` when there are none. Parallel over rows.
pub fn bounding_box(
    width: usize,
    height: usize,
    inside: impl Fn(usize) -> bool + Sync,
) -> Option<Rect> {
    let extents = row_extents(width, height, |x, y| inside(y * width + x));
    let (x0, x1, y0, y1) = extents
        .iter()
        .enumerate()
        .filter_map(|(y, e)| e.map(|(a, b)| (a, b, y, y)))
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1), a.2.min(b.2), a.3.max(b.3)))?;
    Some(Rect {
        x0,
        y0,
        width: x1 + 1 - x0,
        height: y1 + 1 - y0,
    })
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
    let n = src.len().min(dst.len());
    let r = width / 2;
    let scale = 1.0 / width as f32;
    let mut acc = [0.0f32; K];
    for v in src.iter().take(r.min(n)) {
        for c in 0..K {
            acc[c] += v[c];
        }
    }
    // Three runs without branches in the loop: the window's leading sample enters while
    // `i + r < n`, its trailing one leaves once `i > r` (same sums in the same order as one
    // loop testing both per sample).
    let enter_end = n.saturating_sub(r);
    let leave_start = (r + 1).min(n);
    let both = leave_start..enter_end.max(leave_start);
    // Non-empty only when `leave_start = r + 1` and `both.end + r ≤ n`.
    let (entering, leaving) = if both.is_empty() {
        (&src[..0], &src[..0])
    } else {
        (
            &src[both.start + r..both.end + r],
            &src[both.start - leave_start..both.end - leave_start],
        )
    };
    for i in 0..leave_start {
        if i < enter_end {
            let v = src[i + r];
            for c in 0..K {
                acc[c] += v[c];
            }
        }
        let d = &mut dst[i];
        for c in 0..K {
            d[c] = acc[c] * scale;
        }
    }
    for ((d, enter), leave) in dst[both.clone()].iter_mut().zip(entering).zip(leaving) {
        for c in 0..K {
            acc[c] += enter[c];
        }
        for c in 0..K {
            acc[c] -= leave[c];
        }
        for c in 0..K {
            d[c] = acc[c] * scale;
        }
    }
    for i in both.end..n {
        if i < enter_end {
            let v = src[i + r];
            for c in 0..K {
                acc[c] += v[c];
            }
        }
        let v = src[i - r - 1];
        for c in 0..K {
            acc[c] -= v[c];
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
/// each of which primes its own running sums; the passes alternate between `data` and one
/// scratch copy.
pub fn blur_cols<const K: usize>(
    data: &mut [[f32; K]],
    width: usize,
    height: usize,
    widths: [usize; 3],
) {
    if widths.iter().all(|&w| w <= 1) || height == 0 || width == 0 {
        return;
    }
    let mut scratch = vec![[0.0f32; K]; data.len()];
    let mut in_scratch = false;
    for &bw in widths.iter().filter(|&&bw| bw > 1) {
        if in_scratch {
            box_cols_banded(&scratch, data, width, height, bw);
        } else {
            box_cols_banded(data, &mut scratch, width, height, bw);
        }
        in_scratch = !in_scratch;
    }
    if in_scratch {
        data.copy_from_slice(&scratch);
    }
}

/// One box filter of odd width along columns, `src` into `dst`, parallel over bands of
/// [`COLUMN_TASK_ROWS`] output rows.
fn box_cols_banded<const K: usize>(
    src: &[[f32; K]],
    dst: &mut [[f32; K]],
    width: usize,
    height: usize,
    bw: usize,
) {
    let r = bw / 2;
    let scale = 1.0 / bw as f32;
    dst.par_chunks_mut(width * COLUMN_TASK_ROWS)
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

/// The FIR kernel equal to the cascade of box filters of these (odd) widths: the boxes
/// convolved with each other, unit sum, length `Σ (width − 1) + 1`. Zero-padded boxes commute,
/// so filtering rows first and columns second with it equals [`blur_cols`] after [`blur_rows`].
pub fn box_cascade_kernel(widths: [usize; 3]) -> Vec<f32> {
    let mut kernel = vec![1.0f64];
    for &bw in widths.iter().filter(|&&bw| bw > 1) {
        let mut next = vec![0.0f64; kernel.len() + bw - 1];
        for (i, &k) in kernel.iter().enumerate() {
            for v in &mut next[i..i + bw] {
                *v += k / bw as f64;
            }
        }
        kernel = next;
    }
    kernel.into_iter().map(|k| k as f32).collect()
}

/// Rows of a band for [`vertical_fir_band`] when `height` rows are split for the rayon pool:
/// about four bands per thread (load balance on a shared machine), at least 16 rows (each band
/// recomputes the kernel's reach above and below it).
pub fn band_rows(height: usize) -> usize {
    let bands = 4 * rayon::current_num_threads().max(1);
    height.div_ceil(bands).max(16)
}

/// One band of a separable filter, fused: `produce(y, row)` fills row `y` of `K`-channel
/// samples (already filtered along x by the caller), the rows are combined along y with the
/// symmetric FIR `kernel` (odd length, zero outside rows `0..height`), and `consume(y, filtered)` receives
/// each output row of `rows`, in order. Only `kernel.len()` produced rows are held at a time (a
/// ring), so no image-sized multi-channel buffer is ever written: the moments of a local fit
/// stay in cache. Serial; callers run bands in parallel.
///
/// `span_of(y)` is the columns outside which produced row `y` is zero: `produce` gets only
/// that part of the row (`row[0]` is column `span_of(y).start`), and the rows are combined
/// only over the union of the spans that reach an output row (the rest of it is zero). With
/// every span the whole row it is the plain fused filter; with a row's span the columns its
/// non-zero samples and the row filter's reach cover, the output is the same up to rounding
/// and the work is confined to where a masked input has samples.
pub fn vertical_fir_band<const K: usize>(
    width: usize,
    height: usize,
    kernel: &[f32],
    rows: std::ops::Range<usize>,
    span_of: &impl Fn(usize) -> std::ops::Range<usize>,
    produce: &mut impl FnMut(usize, usize, &mut [[f32; K]]),
    consume: &mut impl FnMut(usize, &[[f32; K]]),
) {
    let taps = kernel.len().max(1);
    let r = taps / 2;
    let span = |y: usize| {
        let s = span_of(y);
        s.start.min(width)..s.end.min(width)
    };
    let mut ring = vec![[0.0f32; K]; taps * width];
    // The columns of each ring slot (and of `out`) that may be non-zero.
    let mut written = vec![0..0; taps];
    let mut out = vec![[0.0f32; K]; width];
    let mut out_written = 0..0;
    // Next row to produce; a produced row t lives in ring slot t % taps.
    let mut next = rows.start.saturating_sub(r);
    for y in rows {
        let last = (y + r).min(height.saturating_sub(1));
        while next <= last {
            let slot = next % taps;
            let row = &mut ring[slot * width..(slot + 1) * width];
            let cols = span(next);
            zero_outside(row, written[slot].clone(), cols.clone());
            produce(next, cols.start, &mut row[cols.clone()]);
            written[slot] = cols;
            next += 1;
        }
        // The columns any contributing row may have non-zero.
        let reaching = (y.saturating_sub(r)..=last)
            .map(span)
            .filter(|s| !s.is_empty())
            .reduce(|a, b| a.start.min(b.start)..a.end.max(b.end))
            .unwrap_or(0..0);
        zero_outside(&mut out, out_written.clone(), reaching.clone());
        out_written = reaching.clone();
        let acc = out[reaching.clone()].as_flattened_mut();
        let row_of = |t: usize| {
            let slot = t % taps;
            ring[slot * width + reaching.start..slot * width + reaching.end].as_flattened()
        };
        // The centre tap, then the symmetric pairs (one multiply per pair).
        for (a, &v) in acc.iter_mut().zip(row_of(y)) {
            *a = kernel[r] * v;
        }
        for d in 1..=r {
            let k = kernel[r + d];
            match (y.checked_sub(d), (y + d < height).then_some(y + d)) {
                (Some(above), Some(below)) => {
                    for ((a, &u), &v) in acc.iter_mut().zip(row_of(above)).zip(row_of(below)) {
                        *a += k * (u + v);
                    }
                }
                (Some(t), None) | (None, Some(t)) => {
                    for (a, &v) in acc.iter_mut().zip(row_of(t)) {
                        *a += k * v;
                    }
                }
                (None, None) => {}
            }
        }
        consume(y, &out);
    }
}

/// Zeroes the samples of `row` in `written` that are not in `kept`.
fn zero_outside<const K: usize>(
    row: &mut [[f32; K]],
    written: std::ops::Range<usize>,
    kept: std::ops::Range<usize>,
) {
    let before = written.start..written.end.min(kept.start).max(written.start);
    let after = kept.end.max(written.start).min(written.end)..written.end;
    for part in [before, after] {
        row[part].fill([0.0; K]);
    }
}

/// Runs [`vertical_fir_band`] over all rows in parallel bands, every row produced whole.
/// `outputs` is split into the bands' rows (`per_row` elements per image row) and handed to
/// `consume(y, filtered, out_row)` as the slice of output row `y`. `produce(y, row, scratch)`
/// gets one scratch value per band (`S::default()` at the band's start, then reused row after
/// row: the row filters' buffers are allocated once per band, not once per row).
pub fn separable_filter<const K: usize, T: Send, S: Default>(
    width: usize,
    height: usize,
    kernel: &[f32],
    outputs: &mut [T],
    per_row: usize,
    produce: impl Fn(usize, &mut [[f32; K]], &mut S) + Sync,
    consume: impl Fn(usize, &[[f32; K]], &mut [T]) + Sync,
) {
    separable_filter_in_spans(
        width,
        height,
        kernel,
        outputs,
        per_row,
        |_| 0..width,
        |y, _, row, scratch| produce(y, row, scratch),
        consume,
    );
}

/// [`separable_filter`] with each row produced only over its span `span_of(y)` (see
/// [`vertical_fir_band`]): `produce(y, x0, part, scratch)` fills `part`, the row's columns
/// `x0..x0 + part.len()`; the row is zero elsewhere.
#[allow(clippy::too_many_arguments)] // the fused filter's parts: sizes, kernel, outputs, three callbacks
pub fn separable_filter_in_spans<const K: usize, T: Send, S: Default>(
    width: usize,
    height: usize,
    kernel: &[f32],
    outputs: &mut [T],
    per_row: usize,
    span_of: impl Fn(usize) -> std::ops::Range<usize> + Sync,
    produce: impl Fn(usize, usize, &mut [[f32; K]], &mut S) + Sync,
    consume: impl Fn(usize, &[[f32; K]], &mut [T]) + Sync,
) {
    if width == 0 || height == 0 || per_row == 0 {
        return;
    }
    let band = band_rows(height);
    outputs
        .par_chunks_mut(band * per_row)
        .enumerate()
        .for_each(|(b, chunk)| {
            let y0 = b * band;
            let y1 = (y0 + chunk.len() / per_row).min(height);
            let mut scratch = S::default();
            vertical_fir_band(
                width,
                height,
                kernel,
                y0..y1,
                &span_of,
                &mut |y, x0, row| produce(y, x0, row, &mut scratch),
                &mut |y, row| {
                    let k = y - y0;
                    consume(y, row, &mut chunk[k * per_row..(k + 1) * per_row]);
                },
            );
        });
}

/// Box cascade along one row of `K`-channel samples, in place (`scratch` holds one row; the
/// passes alternate between the two buffers).
pub fn box_cascade_row<const K: usize>(
    row: &mut [[f32; K]],
    scratch: &mut Vec<[f32; K]>,
    widths: [usize; 3],
) {
    scratch.resize(row.len(), [0.0; K]);
    let mut in_scratch = false;
    for &bw in widths.iter().filter(|&&bw| bw > 1) {
        if in_scratch {
            box_row(scratch, row, bw);
        } else {
            box_row(row, scratch, bw);
        }
        in_scratch = !in_scratch;
    }
    if in_scratch {
        row.copy_from_slice(scratch);
    }
}

/// One box filter of odd width along the columns of a `width`-column block of `K`-channel
/// samples (row-major), zero outside: the same sums in the same order as [`box_row`] on each
/// column, vectorised across the block's columns. `acc` is a scratch row.
fn box_columns<const K: usize>(
    src: &[[f32; K]],
    dst: &mut [[f32; K]],
    acc: &mut [[f32; K]],
    width: usize,
    box_width: usize,
) {
    let n = src.len() / width.max(1);
    let r = box_width / 2;
    let scale = 1.0 / box_width as f32;
    let acc = acc.as_flattened_mut();
    acc.fill(0.0);
    let row = |y: usize| src[y * width..(y + 1) * width].as_flattened();
    for y in 0..r.min(n) {
        for (a, &v) in acc.iter_mut().zip(row(y)) {
            *a += v;
        }
    }
    for i in 0..n {
        if i + r < n {
            for (a, &v) in acc.iter_mut().zip(row(i + r)) {
                *a += v;
            }
        }
        if i > r {
            for (a, &v) in acc.iter_mut().zip(row(i - r - 1)) {
                *a -= v;
            }
        }
        for (d, &a) in dst[i * width..(i + 1) * width]
            .as_flattened_mut()
            .iter_mut()
            .zip(acc.iter())
        {
            *d = a * scale;
        }
    }
}

/// Buffers of [`box_cascade_columns`], reused between calls.
#[derive(Default)]
pub struct ColumnCascadeBuffers<const K: usize> {
    scratch: Vec<[f32; K]>,
    acc: Vec<[f32; K]>,
}

/// Box cascade along the columns of a `width`-column block of `K`-channel samples (row-major),
/// in place: per column exactly [`box_cascade_row`] on that column (same sums, same order),
/// without transposing, the inner loops running across the block's columns. Serial; callers
/// run blocks of columns (stripes) in parallel.
pub fn box_cascade_columns<const K: usize>(
    data: &mut [[f32; K]],
    width: usize,
    buffers: &mut ColumnCascadeBuffers<K>,
    widths: [usize; 3],
) {
    if width == 0 {
        return;
    }
    buffers.scratch.resize(data.len(), [0.0; K]);
    buffers.acc.resize(width, [0.0; K]);
    let scratch = &mut buffers.scratch[..data.len()];
    let mut in_scratch = false;
    for &bw in widths.iter().filter(|&&bw| bw > 1) {
        if in_scratch {
            box_columns(scratch, data, &mut buffers.acc, width, bw);
        } else {
            box_columns(data, scratch, &mut buffers.acc, width, bw);
        }
        in_scratch = !in_scratch;
    }
    if in_scratch {
        data.copy_from_slice(scratch);
    }
}

/// `src` (width × height, row-major) transposed into `dst` (height × width), in cache blocks,
/// parallel over blocks of source columns.
pub fn transpose<T: Copy + Send + Sync>(src: &[T], width: usize, height: usize, dst: &mut [T]) {
    const BLOCK: usize = 32;
    if width == 0 || height == 0 {
        return;
    }
    // dst rows are source columns: split dst into bands of BLOCK source columns.
    dst.par_chunks_mut(BLOCK * height)
        .enumerate()
        .for_each(|(b, band)| {
            let x0 = b * BLOCK;
            let cols = band.len() / height;
            for y0 in (0..height).step_by(BLOCK) {
                let y1 = (y0 + BLOCK).min(height);
                for dx in 0..cols {
                    let x = x0 + dx;
                    for y in y0..y1 {
                        band[dx * height + y] = src[y * width + x];
                    }
                }
            }
        });
}

/// `atan2(y, x)` to within 1e-6 rad (a minimax polynomial for atan on [0, 1], Abramowitz &
/// Stegun 4.4.49, plus octant folding), several times faster than the library call; `(0, 0)`
/// gives 0 and NaN propagates.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (num, den) = if ay > ax { (ax, ay) } else { (ay, ax) };
    if den == 0.0 {
        return if x.is_nan() || y.is_nan() {
            f32::NAN
        } else {
            0.0
        };
    }
    let t = num / den;
    let t2 = t * t;
    let p = t
        * (1.0
            + t2 * (-0.333_331_45
                + t2 * (0.199_935_51
                    + t2 * (-0.142_089
                        + t2 * (0.106_562_64
                            + t2 * (-0.075_289_64
                                + t2 * (0.042_909_61
                                    + t2 * (-0.016_165_737 + t2 * 0.002_866_225))))))));
    let a = if ay > ax { FRAC_PI_2 - p } else { p };
    let a = if x < 0.0 { PI - a } else { a };
    if y < 0.0 { -a } else { a }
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

/// A symmetric FIR filter for rows of one width, applied through the FFT: channels are
/// packed in pairs as complex rows, zero-padded to a power of two ≥ width + kernel radius (so
/// the circular convolution is the linear one), multiplied by the kernel's (real) spectrum and
/// transformed back. Same result as the direct sum up to rounding, at O(log n) instead of
/// O(kernel length) per sample: the Gaussian of the first Gabor pass is 81 taps wide at
/// λ_cam ≈ 22 px. Unlike a box cascade (or a recursive Gaussian of low order, measured worse
/// on the simulated face: 1.9 instead of 0.9 mm RMS through a changed unwrapping) its frequency
/// response is the sampled Gaussian's, without side lobes, which matters where the filter
/// output is used directly (the first Gabor pass).
pub struct RowFir {
    forward: std::sync::Arc<dyn rustfft::Fft<f32>>,
    inverse: std::sync::Arc<dyn rustfft::Fft<f32>>,
    /// The kernel's spectrum divided by the transform length.
    gain: Vec<f32>,
    /// Transform length.
    n: usize,
    scratch_len: usize,
}

/// Per-thread buffers of [`RowFir::apply`].
#[derive(Default)]
pub struct RowFirBuffers {
    buffer: Vec<rustfft::num_complex::Complex32>,
    scratch: Vec<rustfft::num_complex::Complex32>,
}

impl RowFir {
    /// The filter of `kernel` (odd length, symmetric) for rows of `width` samples.
    pub fn new(kernel: &[f32], width: usize) -> Self {
        Self::with_length(kernel, Self::length_for(kernel, width))
    }

    /// The transform length for rows of `width` samples: the power of two ≥ width + kernel
    /// radius + 1.
    fn length_for(kernel: &[f32], width: usize) -> usize {
        (width + kernel.len() / 2 + 1).next_power_of_two()
    }

    /// The filter of `kernel` with transform length `n` (a power of two, for rows of up to
    /// `n − radius − 1` samples).
    fn with_length(kernel: &[f32], n: usize) -> Self {
        use rustfft::{FftPlanner, num_complex::Complex32};
        let r = kernel.len() / 2;
        let mut planner = FftPlanner::<f32>::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        // The kernel centred on index 0, wrapped; its spectrum is real because it is symmetric.
        let mut spectrum = vec![Complex32::new(0.0, 0.0); n];
        for (j, &k) in kernel.iter().enumerate() {
            spectrum[(j + n - r) % n] = Complex32::new(k, 0.0);
        }
        forward.process(&mut spectrum);
        let gain = spectrum.iter().map(|c| c.re / n as f32).collect();
        let scratch_len = forward
            .get_inplace_scratch_len()
            .max(inverse.get_inplace_scratch_len());
        Self {
            forward,
            inverse,
            gain,
            n,
            scratch_len,
        }
    }

    /// Filters channels `channels` (a range of at most `K` channels, taken in pairs) of one
    /// row in place.
    pub fn apply<const K: usize>(
        &self,
        row: &mut [[f32; K]],
        channels: std::ops::Range<usize>,
        buffers: &mut RowFirBuffers,
    ) {
        use rustfft::num_complex::Complex32;
        let zero = Complex32::new(0.0, 0.0);
        buffers.buffer.resize(self.n, zero);
        buffers.scratch.resize(self.scratch_len, zero);
        let end = channels.end.min(K);
        for c in channels.step_by(2) {
            if c >= end {
                break;
            }
            let pair = c + 1 < end;
            let buffer = &mut buffers.buffer;
            // The row's samples overwrite the head; only the padding needs clearing.
            buffer[row.len().min(self.n)..].fill(zero);
            for (b, v) in buffer.iter_mut().zip(row.iter()) {
                *b = Complex32::new(v[c], if pair { v[c + 1] } else { 0.0 });
            }
            self.forward
                .process_with_scratch(buffer, &mut buffers.scratch);
            for (b, &g) in buffer.iter_mut().zip(&self.gain) {
                *b *= g;
            }
            self.inverse
                .process_with_scratch(buffer, &mut buffers.scratch);
            for (v, b) in row.iter_mut().zip(buffer.iter()) {
                v[c] = b.re;
                if pair {
                    v[c + 1] = b.im;
                }
            }
        }
    }
}

/// [`RowFir`]s of one kernel for rows of every length up to a width, one per transform
/// length, so a row confined to a span is transformed at the length the span needs instead
/// of the whole row's.
pub struct RowFirSet {
    /// Ascending transform lengths, the last for rows of the whole width.
    firs: Vec<RowFir>,
    radius: usize,
}

impl RowFirSet {
    /// The filters of `kernel` (odd length, symmetric) for rows of 1 to `width` samples.
    pub fn new(kernel: &[f32], width: usize) -> Self {
        let longest = RowFir::length_for(kernel, width);
        let mut n = RowFir::length_for(kernel, 1);
        let mut firs = Vec::new();
        while n < longest {
            firs.push(RowFir::with_length(kernel, n));
            n *= 2;
        }
        firs.push(RowFir::with_length(kernel, longest));
        Self {
            firs,
            radius: kernel.len() / 2,
        }
    }

    /// The filter for rows of `len` samples: the shortest transform that holds them (the
    /// longest one beyond the set's width).
    pub fn for_len(&self, len: usize) -> &RowFir {
        let needed = len + self.radius + 1;
        let last = self.firs.len() - 1;
        // `new` pushes at least one filter, so `last` is an index.
        let k = self.firs.iter().position(|f| f.n >= needed).unwrap_or(last);
        &self.firs[k]
    }
}

/// Convolves every row of `K`-channel samples with a symmetric FIR `kernel` (zero outside the
/// image), in place, through [`RowFir`]. Parallel over rows.
pub fn fir_rows<const K: usize>(data: &mut [[f32; K]], width: usize, kernel: &[f32]) {
    if width == 0 || kernel.len() <= 1 {
        return;
    }
    let fir = RowFir::new(kernel, width);
    data.par_chunks_mut(width)
        .for_each_init(RowFirBuffers::default, |buffers, row| {
            fir.apply(row, 0..K, buffers)
        });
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
    fn bounding_box_of_marked_pixels() {
        let (w, h) = (20, 10);
        let marked = [3 * w + 4, 7 * w + 15, 5 * w + 9];
        let b = bounding_box(w, h, |i| marked.contains(&i));
        assert_eq!(
            b,
            Some(Rect {
                x0: 4,
                y0: 3,
                width: 12,
                height: 5
            })
        );
        assert_eq!(b.map(|b| b.image_index(0, w)), Some(3 * w + 4));
        assert!(bounding_box(w, h, |_| false).is_none());
    }

    /// Each filter of a set transforms rows of its lengths as the direct sum does (to 1e-6
    /// of the samples' scale), and a row gets the shortest transform that holds it.
    #[test]
    fn row_filter_set_fits_each_row_length() {
        let kernel = gaussian_kernel(5.0);
        let r = kernel.len() / 2;
        let set = RowFirSet::new(&kernel, 700);
        for len in [1, 2, 37, 100, 200, 511 - r, 512 - r, 700] {
            let fir = set.for_len(len);
            assert_eq!(fir.n, (len + r + 1).next_power_of_two().max(set.firs[0].n));
            let row: Vec<[f32; 2]> = (0..len)
                .map(|x| [(x as f32 * 0.7).sin(), 1.0 + (x % 5) as f32])
                .collect();
            let mut filtered = row.clone();
            fir.apply(&mut filtered, 0..2, &mut RowFirBuffers::default());
            for (a, b) in filtered.iter().zip(direct(&row, &kernel)) {
                for c in 0..2 {
                    assert!((a[c] - b[c]).abs() < 1e-5, "len {len}: {a:?} against {b:?}");
                }
            }
        }
        // Beyond the width: the longest transform.
        assert_eq!(set.for_len(5000).n, set.firs.last().unwrap().n);
    }

    #[test]
    fn grown_spans_take_the_union_of_the_rows_within_reach() {
        let spans = vec![0..0, 10..20, 0..0, 0..0, 30..35, 0..0];
        assert_eq!(
            grown_spans(&spans, 3, 1, 34),
            vec![7..23, 7..23, 7..23, 27..34, 27..34, 27..34]
        );
        assert_eq!(
            grown_spans(&spans, 0, 3, 40),
            vec![10..20, 10..35, 10..35, 10..35, 10..35, 30..35]
        );
        assert_eq!(grown_spans(&spans, 5, 0, 40)[0], 0..0);
        // Columns beyond the width are clipped to an empty range at its end.
        let beyond = vec![50..60, 0..0];
        assert_eq!(grown_spans(&beyond, 2, 0, 40), vec![40..40, 0..0]);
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
    fn fused_band_filter_equals_rows_then_columns() {
        let (w, h) = (37, 53);
        let data: Vec<[f32; 2]> = (0..w * h)
            .map(|i| [((i * 7919) % 101) as f32 / 101.0, (i % 13) as f32])
            .collect();
        let lp = LowPass::gaussian(4.0, 1.5);
        let mut reference = data.clone();
        lp.apply(&mut reference, w);
        let kernel = box_cascade_kernel(lp.y);
        assert!((kernel.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        let mut fused = vec![[0.0f32; 2]; w * h];
        separable_filter(
            w,
            h,
            &kernel,
            &mut fused,
            w,
            |y, row: &mut [[f32; 2]], scratch: &mut Vec<[f32; 2]>| {
                row.copy_from_slice(&data[y * w..(y + 1) * w]);
                box_cascade_row(row, scratch, lp.x);
            },
            |_, filtered, out| out.copy_from_slice(filtered),
        );
        // The cascade truncates each box's output to the image, the fused kernel only its
        // input: they differ within the kernel's reach (3 rows) of the top and bottom.
        let reach = kernel.len() / 2;
        for (i, (a, b)) in reference.iter().zip(&fused).enumerate() {
            if !(reach * w..(h - reach) * w).contains(&i) {
                continue;
            }
            for c in 0..2 {
                assert!((a[c] - b[c]).abs() < 1e-5, "{i} {c}: {} vs {}", a[c], b[c]);
            }
        }
    }

    #[test]
    fn filled_vec_is_vec_of_copies_on_both_sides_of_its_parallel_threshold() {
        for n in [0, 1, 65_535, 65_536, 200_003] {
            assert_eq!(
                filled_vec(n, [1.5f32, -2.0]),
                vec![[1.5f32, -2.0]; n],
                "n {n}"
            );
        }
    }

    #[test]
    fn filter_in_spans_equals_the_whole_rows_filter() {
        let (w, h) = (61, 47);
        let lp = LowPass::gaussian(3.0, 1.5);
        let reach: usize = lp.x.iter().map(|b| b / 2).sum();
        // Each row's non-zero samples in a run that moves and changes width from row to row;
        // some rows have none (empty spans, as a crop's rows outside a mask).
        let run = |y: usize| {
            let start = (y * 7) % 40;
            let len = if y % 9 == 4 { 0 } else { 3 + (y * 5) % 17 };
            start..(start + len).min(w)
        };
        let data: Vec<[f32; 2]> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if run(y).contains(&x) {
                    [1.0 + ((i * 7919) % 101) as f32 / 101.0, (i % 13) as f32]
                } else {
                    [0.0; 2]
                }
            })
            .collect();
        let kernel = box_cascade_kernel(lp.y);
        let row_filter = |y: usize, x0: usize, part: &mut [[f32; 2]], scratch: &mut Vec<_>| {
            part.copy_from_slice(&data[y * w + x0..y * w + x0 + part.len()]);
            box_cascade_row(part, scratch, lp.x);
        };
        let mut whole = vec![[f32::NAN; 2]; w * h];
        separable_filter(
            w,
            h,
            &kernel,
            &mut whole,
            w,
            |y, row: &mut [[f32; 2]], scratch: &mut Vec<[f32; 2]>| row_filter(y, 0, row, scratch),
            |_, filtered, out| out.copy_from_slice(filtered),
        );
        let mut in_spans = vec![[f32::NAN; 2]; w * h];
        separable_filter_in_spans(
            w,
            h,
            &kernel,
            &mut in_spans,
            w,
            |y| {
                let r = run(y);
                if r.is_empty() {
                    0..0
                } else {
                    r.start.saturating_sub(reach)..r.end + reach
                }
            },
            row_filter,
            |_, filtered, out| out.copy_from_slice(filtered),
        );
        // Rounding only: the running sums start at a span's edge instead of the row's.
        for (i, (a, b)) in whole.iter().zip(&in_spans).enumerate() {
            for c in 0..2 {
                assert!((a[c] - b[c]).abs() < 1e-5, "{i} {c}: {} vs {}", a[c], b[c]);
            }
        }
    }

    #[test]
    fn fast_atan2_within_a_microradian() {
        let mut worst = 0.0f32;
        for k in 0..20000 {
            let a = k as f32 * 0.000_314_16 - std::f32::consts::PI;
            for r in [1e-3f32, 1.0, 300.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                worst = worst.max((fast_atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 1e-6, "worst {worst} rad (tolerance 1e-6 rad)");
        assert_eq!(fast_atan2(0.0, 0.0), 0.0);
        assert!(fast_atan2(f32::NAN, 1.0).is_nan());
    }

    /// [`box_row`] against the one-loop form it was split from, for rows shorter and longer
    /// than the box (bit-exact: same sums in the same order).
    #[test]
    fn box_row_equals_the_single_loop_form_exactly() {
        fn single_loop(src: &[[f32; 2]], width: usize) -> Vec<[f32; 2]> {
            let (n, r, scale) = (src.len(), width / 2, 1.0 / width as f32);
            let mut acc = [0.0f32; 2];
            for v in src.iter().take(r.min(n)) {
                for c in 0..2 {
                    acc[c] += v[c];
                }
            }
            let mut dst = vec![[0.0f32; 2]; n];
            for i in 0..n {
                if i + r < n {
                    for c in 0..2 {
                        acc[c] += src[i + r][c];
                    }
                }
                if i > r {
                    for c in 0..2 {
                        acc[c] -= src[i - r - 1][c];
                    }
                }
                for c in 0..2 {
                    dst[i][c] = acc[c] * scale;
                }
            }
            dst
        }
        for n in [0, 1, 3, 5, 8, 9, 10, 17, 40] {
            let src: Vec<[f32; 2]> = (0..n)
                .map(|i| [((i * 7919) % 101) as f32 / 101.0, (i % 3) as f32])
                .collect();
            for width in [1, 3, 9, 17] {
                let mut dst = vec![[0.0f32; 2]; n];
                box_row(&src, &mut dst, width);
                assert_eq!(dst, single_loop(&src, width), "n {n}, width {width}");
            }
        }
    }

    #[test]
    fn column_cascade_equals_the_row_cascade_of_each_column_exactly() {
        let (w, h) = (13, 97);
        let data: Vec<[f32; 2]> = (0..w * h)
            .map(|i| {
                [
                    ((i * 7919) % 101) as f32 / 101.0,
                    if i % 5 == 0 { 0.0 } else { 1.0 },
                ]
            })
            .collect();
        let widths = box_widths_for_sigma(6.0);
        let mut columns = data.clone();
        box_cascade_columns(
            &mut columns,
            w,
            &mut ColumnCascadeBuffers::default(),
            widths,
        );
        for x in 0..w {
            let mut column: Vec<[f32; 2]> = (0..h).map(|y| data[y * w + x]).collect();
            box_cascade_row(&mut column, &mut Vec::new(), widths);
            for (y, v) in column.iter().enumerate() {
                assert_eq!(*v, columns[y * w + x], "column {x}, row {y}");
            }
        }
    }

    #[test]
    fn transpose_round_trips() {
        let (w, h) = (70, 45);
        let src: Vec<u32> = (0..(w * h) as u32).collect();
        let mut t = vec![0; w * h];
        transpose(&src, w, h, &mut t);
        assert_eq!(t[3 * h + 5], src[5 * w + 3]);
        let mut back = vec![0; w * h];
        transpose(&t, h, w, &mut back);
        assert_eq!(src, back);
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
