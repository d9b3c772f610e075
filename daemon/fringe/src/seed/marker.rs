//! Stage 5a: the marker band, found locally, anchors the absolute phase.
//!
//! Inside the band (projector columns `centre ± width/2`) the projector adds (or substitutes) a
//! grating along projector rows with period `λ_m`. [`marker_energy`] demodulates the signal
//! without its main carrier along camera y at the marker's camera period (sine/cosine Gabors
//! along y): local energy `E = G_sin² + G_cos²`, reported as the marker amplitude relative to
//! the main fringe amplitude. [`band_seeds`] finds the band row by row as the fringe cycle
//! whose energy stands out against both neighbouring cycles, keeps only vertical strips of
//! such pixels, and gives each pixel of the band's central half its absolute phase
//! `Φ_c + wrap(φ − φ_c)` directly: unwrapping then starts from these seeds
//! ([`super::unwrap::unwrap_from_seeds`]), so no region's 2π offset is ever guessed from a
//! global vote or carried across an occlusion.
//!
//! [`marker_model`] returns the marker grating as seen by the camera so that the phase
//! refinement can subtract it: the added grating is a step in the signal's mean at the band
//! edges, the main bias source there.

use super::filter::{
    ColumnCascadeBuffers, LowPass, Plane, Rect, bounding_box, box_cascade_columns, fast_atan2,
};
use rayon::prelude::*;
use std::f64::consts::TAU;

/// The marker grating's demodulated signal.
#[derive(Debug, Clone)]
pub struct MarkerEnergy {
    /// Marker amplitude relative to the local main fringe amplitude (≈ 1 in an added band,
    /// ≈ 0 outside), NaN where undefined.
    pub relative_amplitude: Plane,
    /// Marker amplitude in signal units.
    pub amplitude: Plane,
    /// Marker grating phase `ψ` (rad, wrapped) so that the grating is `amplitude·cos ψ`;
    /// `None` when it was not asked for (`with_phase` false).
    pub phase: Option<Plane>,
    /// The rows the column filters ran over (the weighted pixels' rows widened by the
    /// filters' reach; empty without weighted pixels), for [`marker_phase_in_columns`].
    pub rows: std::ops::Range<usize>,
}

/// Demodulates `residual` (the signal minus its main carrier) along y at `period_px`, over the
/// pixels `weight` marks; `main_amplitude` normalises the energy. The grating's phase over the
/// whole box (the marker subtraction's [`marker_model`] needs it) is computed when
/// `with_phase`, else `None`; the band refit takes it for its crop alone from
/// [`marker_phase_in_columns`].
///
/// All filtering is along y. The work is confined to the weighted pixels' bounding box (rows
/// widened by the filter's reach, so the result is exactly the whole image's) and split into
/// stripes of [`STRIPE_COLUMNS`] columns, in parallel: per stripe the local mean, the
/// demodulation and the Gaussian-like box cascade (σ = 0.75 marker periods) run down the
/// columns with the inner loops across the stripe ([`box_cascade_columns`]: per column the same
/// sums in the same order as a cascade along the column), then the stripes' rows are copied
/// into the image planes.
pub fn marker_energy(
    residual: &Plane,
    weight: &[bool],
    main_amplitude: &Plane,
    period_px: f64,
    with_phase: bool,
) -> MarkerEnergy {
    let (w, h) = (residual.width, residual.height);
    let mut out = MarkerEnergy {
        relative_amplitude: Plane::filled(w, h, f32::NAN),
        amplitude: Plane::filled(w, h, f32::NAN),
        phase: with_phase.then(|| Plane::filled(w, h, f32::NAN)),
        rows: 0..0,
    };
    let usable = |i: usize| weight[i] && residual.data[i].is_finite();
    let Some(b) = bounding_box(w, h, usable) else {
        return out;
    };
    let rows = ColumnDemodulation::rows_reaching(b.y0..b.y0 + b.height, period_px, h);
    let demodulation = ColumnDemodulation::with_rows(residual, weight, period_px, rows);
    let (y0, y1) = (demodulation.rows.start, demodulation.rows.end);
    out.rows = demodulation.rows.clone();
    let stripes = demodulation.stripes(b.x0..b.x0 + b.width, with_phase);
    out.amplitude.data[y0 * w..y1 * w]
        .par_chunks_mut(w)
        .zip(out.relative_amplitude.data[y0 * w..y1 * w].par_chunks_mut(w))
        .enumerate()
        .for_each(|(k, (amplitude, relative))| {
            let main = &main_amplitude.data[(y0 + k) * w..(y0 + k + 1) * w];
            for stripe in &stripes {
                for (x, &(amp, _)) in (stripe.x0..).zip(stripe.row(k)) {
                    amplitude[x] = amp;
                    let a = main[x];
                    if amp.is_finite() && a.is_finite() && a > 0.0 {
                        relative[x] = amp / a;
                    }
                }
            }
        });
    if let Some(phase) = &mut out.phase {
        phase.data[y0 * w..y1 * w]
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(k, phase)| {
                for stripe in &stripes {
                    for (x, &(_, psi)) in (stripe.x0..).zip(stripe.row(k)) {
                        phase[x] = psi;
                    }
                }
            });
    }
    out
}

/// The marker grating's phase `ψ` over `crop` (row-major, NaN where there is none): exactly
/// [`marker_energy`]'s `phase` there (with `with_phase`) when `rows` is that energy's
/// [`MarkerEnergy::rows`], the filters running along y only, column by column. For a caller
/// that needs `ψ` in a small part of the image (the band refit's crop) instead of over the
/// whole bounding box.
pub fn marker_phase_in_columns(
    residual: &Plane,
    weight: &[bool],
    period_px: f64,
    rows: std::ops::Range<usize>,
    crop: Rect,
) -> Vec<f32> {
    let (cw, ch) = (crop.width, crop.height);
    let mut out = vec![f32::NAN; cw * ch];
    let demodulation = ColumnDemodulation::with_rows(residual, weight, period_px, rows);
    let (y0, y1) = (demodulation.rows.start, demodulation.rows.end);
    // The crop's rows that the filters ran over.
    let (r0, r1) = (crop.y0.max(y0), (crop.y0 + ch).min(y1));
    if r0 >= r1 || cw == 0 {
        return out;
    }
    let stripes = demodulation.stripes(crop.x0..crop.x0 + cw, true);
    out[(r0 - crop.y0) * cw..(r1 - crop.y0) * cw]
        .par_chunks_mut(cw)
        .enumerate()
        .for_each(|(k, row)| {
            let y = r0 + k - y0;
            for stripe in &stripes {
                for (o, &(_, psi)) in row[stripe.x0 - crop.x0..].iter_mut().zip(stripe.row(y)) {
                    *o = psi;
                }
            }
        });
    out
}

/// The column filters of the marker's demodulation: the residual, the pixels that take
/// part, the envelope along y (σ = 0.75 marker periods), the rows they run over and the
/// marker's carrier on each.
struct ColumnDemodulation<'a> {
    residual: &'a Plane,
    weight: &'a [bool],
    envelope: LowPass,
    rows: std::ops::Range<usize>,
    /// cos and sin of the marker's phase `ω y` on each of `rows`.
    carrier: Vec<(f32, f32)>,
}

impl<'a> ColumnDemodulation<'a> {
    /// The rows the filters run over for weighted pixels on the rows `weighted`: those rows
    /// widened by the envelope's reach, clipped to an image `height` rows tall.
    fn rows_reaching(
        weighted: std::ops::Range<usize>,
        period_px: f64,
        height: usize,
    ) -> std::ops::Range<usize> {
        let reach: usize = Self::envelope(period_px).y.iter().map(|b| b / 2).sum();
        weighted.start.saturating_sub(reach)..(weighted.end + reach).min(height)
    }

    /// The filters over `rows` (clipped to the image).
    fn with_rows(
        residual: &'a Plane,
        weight: &'a [bool],
        period_px: f64,
        rows: std::ops::Range<usize>,
    ) -> Self {
        let rows = rows.start.min(residual.height)..rows.end.min(residual.height);
        let omega = TAU / period_px;
        let carrier = rows
            .clone()
            .map(|y| {
                let p = (omega * y as f64) % TAU;
                (p.cos() as f32, p.sin() as f32)
            })
            .collect();
        Self {
            residual,
            weight,
            envelope: Self::envelope(period_px),
            rows,
            carrier,
        }
    }

    /// The envelope along y: σ = 0.75 marker periods.
    fn envelope(period_px: f64) -> LowPass {
        LowPass::gaussian(0.0, 0.75 * period_px)
    }

    /// The demodulated stripes of [`STRIPE_COLUMNS`] columns covering `columns`, in parallel:
    /// per stripe the local mean, the demodulation and the Gaussian-like box cascade run down
    /// the columns with the inner loops across the stripe ([`box_cascade_columns`]: per
    /// column the same sums in the same order as a cascade along the column), giving each
    /// sample's `(amplitude, ψ)` (ψ NaN unless `with_phase`).
    fn stripes(&self, columns: std::ops::Range<usize>, with_phase: bool) -> Vec<Stripe> {
        let (w, envelope) = (self.residual.width, self.envelope);
        let (y0, y1) = (self.rows.start, self.rows.end);
        let usable = |i: usize| self.weight[i] && self.residual.data[i].is_finite();
        columns
            .clone()
            .step_by(STRIPE_COLUMNS)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map_init(
                || (Vec::new(), Vec::new(), ColumnCascadeBuffers::default()),
                |(column, mean, buffers): &mut (Vec<f32>, Vec<[f32; 2]>, _), x0| {
                    let sw = STRIPE_COLUMNS.min(columns.end - x0);
                    // The stripe's samples, NaN where they do not take part.
                    column.clear();
                    for y in y0..y1 {
                        column.extend((y * w + x0..y * w + x0 + sw).map(|i| {
                            if usable(i) {
                                self.residual.data[i]
                            } else {
                                f32::NAN
                            }
                        }));
                    }
                    mean.clear();
                    mean.extend(
                        column
                            .iter()
                            .map(|&v| if v.is_finite() { [1.0, v] } else { [0.0, 0.0] }),
                    );
                    box_cascade_columns(mean, sw, buffers, envelope.y);
                    let mut demod: Vec<[f32; 2]> = Vec::with_capacity(column.len());
                    for ((samples, means), &(c, s)) in column
                        .chunks_exact(sw)
                        .zip(mean.chunks_exact(sw))
                        .zip(&self.carrier)
                    {
                        demod.extend(samples.iter().zip(means).map(|(&v, m)| {
                            if v.is_finite() && m[0] > 0.0 {
                                let v = v - m[1] / m[0];
                                [v * c, -v * s]
                            } else {
                                [0.0, 0.0]
                            }
                        }));
                    }
                    box_cascade_columns(&mut demod, sw, buffers, envelope.y);
                    let mut values = Vec::with_capacity(column.len());
                    for (((samples, means), demods), &(c, s)) in column
                        .chunks_exact(sw)
                        .zip(mean.chunks_exact(sw))
                        .zip(demod.chunks_exact(sw))
                        .zip(&self.carrier)
                    {
                        values.extend(samples.iter().zip(means).zip(demods).map(|((v, m), d)| {
                            let support = m[0];
                            if !v.is_finite() || support < super::gabor::MIN_SUPPORT {
                                return (f32::NAN, f32::NAN);
                            }
                            let (br, bi) = (d[0] / support, d[1] / support);
                            let psi = if with_phase {
                                fast_atan2(br * s + bi * c, br * c - bi * s)
                            } else {
                                f32::NAN
                            };
                            (2.0 * (br * br + bi * bi).sqrt(), psi)
                        }));
                    }
                    Stripe {
                        x0,
                        width: sw,
                        values,
                    }
                },
            )
            .collect()
    }
}

/// Columns per parallel task of [`marker_energy`] (the inner loops' length).
const STRIPE_COLUMNS: usize = 32;

/// One stripe of columns of [`marker_energy`]: its first column, its width and its
/// `(amplitude, phase)` samples, row-major over the stripe's rows.
struct Stripe {
    x0: usize,
    width: usize,
    values: Vec<(f32, f32)>,
}

impl Stripe {
    /// The stripe's samples on its row `k`.
    fn row(&self, k: usize) -> &[(f32, f32)] {
        &self.values[k * self.width..(k + 1) * self.width]
    }
}

/// Pixels whose absolute phase the marker band gives directly, without unwrapping.
#[derive(Debug, Clone, Default)]
pub struct BandSeeds {
    /// `(pixel index, absolute phase Φ (rad))` of every accepted seed.
    pub seeds: Vec<(u32, f32)>,
    /// Cluster (0-based) of each seed, in the order of `seeds`.
    pub cluster_of_seed: Vec<u32>,
    /// Accepted clusters (vertical strips of band pixels).
    pub clusters: usize,
    /// Candidate pixels dropped with their too small clusters.
    pub rejected: Vec<u32>,
    /// Median over the accepted seeds' row segments of `1 − E_neighbours / E_band`.
    pub contrast: f64,
}

/// A row cycle's mean core energy must be at least this (relative marker amplitude).
pub const MIN_SEED_ENERGY: f32 = 0.12;
/// ... and this many times the mean core energy of both neighbouring cycles in the row.
pub const MIN_SEED_CONTRAST: f32 = 2.0;
/// A seed cluster must span at least this many marker periods in rows (and
/// [`MIN_CLUSTER_ROWS`]): the band crosses whole surfaces, spurious energy (an eyebrow's albedo
/// edge gives a 32-row cluster on the simulated face) does not ...
pub const MIN_CLUSTER_MARKER_PERIODS: f64 = 0.5;
/// ... and at least this many rows whatever the marker period ...
pub const MIN_CLUSTER_ROWS: usize = 12;
/// ... and hold at least this many pixels.
pub const MIN_CLUSTER_PIXELS: usize = 120;
/// Largest |Δ wrap(φ − φ_c)| (rad) between linked seeds of one cluster.
const MAX_CLUSTER_STEP: f32 = 1.0;
/// Seeds link to seeds up to this many rows below ...
const CLUSTER_GAP_ROWS: usize = 8;
/// ... and this many columns to either side (the band moves by a whole period, ~20 px, at an
/// occlusion; linking two true band pieces would be harmless anyway, every seed carries its
/// own absolute phase).
const CLUSTER_GAP_COLUMNS: usize = 3;

/// One fringe cycle of a row: `[start, end)` between two wraps of `φ − φ_c`.
#[derive(Debug, Clone, Copy)]
struct RowCycle {
    start: usize,
    end: usize,
    /// Mean relative marker energy over the cycle's core (`|wrap(φ − φ_c)| < π/2`), NaN
    /// without core pixels.
    core_energy: f32,
}

/// Finds the marker band's pixels locally and gives each its absolute phase.
///
/// The band is centred on the absolute phase `Φ_c` and one period wide, so a pixel in its
/// central half (`|wrap(φ − φ_c)| < π/2`) has `Φ = Φ_c + wrap(φ − φ_c)`, known without any
/// unwrapping. Each row of valid pixels is cut into fringe cycles at the wraps of `φ − φ_c`
/// (the band's edges); a cycle is the band when its core's mean marker energy is at least
/// [`MIN_SEED_ENERGY`] and [`MIN_SEED_CONTRAST`] times that of both neighbouring cycles of the
/// same run (a one-period strip, not a bright patch). Candidates are then grouped into
/// 4-connected clusters (continuous `φ − φ_c` across neighbours) and only clusters that form a
/// vertical strip ([`MIN_CLUSTER_MARKER_PERIODS`] of `marker_period_px` camera rows,
/// [`MIN_CLUSTER_PIXELS`] pixels) are kept: spurious
/// energy (an eyebrow edge, a nostril) is small, while the band crosses the whole surface, so
/// every surface that sees the band (the face, the neck below the chin's occlusion) gets its
/// own seeds and no cycle has to be guessed or carried across an occlusion.
pub fn band_seeds(
    wrapped: &Plane,
    valid: &[bool],
    energy: &Plane,
    band_centre_phase: f64,
    marker_period_px: f64,
) -> BandSeeds {
    let min_rows =
        MIN_CLUSTER_ROWS.max((MIN_CLUSTER_MARKER_PERIODS * marker_period_px).ceil() as usize);
    let (w, h) = (wrapped.width, wrapped.height);
    let centre = (band_centre_phase % TAU) as f32;
    let offset = |i: usize| super::gabor::wrap(wrapped.data[i] - centre);
    // Per row: candidate pixels (index) and their segment's contrast.
    let rows: Vec<(Vec<u32>, Vec<f32>)> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut candidates = Vec::new();
            let mut contrasts = Vec::new();
            let mut x = 0;
            while x < w {
                if !valid[y * w + x] {
                    x += 1;
                    continue;
                }
                let run_start = x;
                while x < w && valid[y * w + x] {
                    x += 1;
                }
                let cycles = row_cycles(run_start, x, |x| {
                    let i = y * w + x;
                    (offset(i), energy.data[i])
                });
                for k in 1..cycles.len().saturating_sub(1) {
                    let (prev, c, next) = (cycles[k - 1], cycles[k], cycles[k + 1]);
                    // A neighbour without core pixels (NaN) cannot show the contrast.
                    let neighbour = prev.core_energy.max(next.core_energy);
                    if prev.core_energy.is_finite()
                        && next.core_energy.is_finite()
                        && c.core_energy >= MIN_SEED_ENERGY
                        && c.core_energy >= MIN_SEED_CONTRAST * neighbour
                    {
                        for cx in c.start..c.end {
                            let i = y * w + cx;
                            if offset(i).abs() < std::f32::consts::FRAC_PI_2 {
                                candidates.push(i as u32);
                            }
                        }
                        contrasts.push(1.0 - neighbour / c.core_energy);
                    }
                }
            }
            (candidates, contrasts)
        })
        .collect();
    let mut is_candidate = vec![false; w * h];
    let mut contrasts = Vec::new();
    for (c, k) in &rows {
        for &i in c {
            is_candidate[i as usize] = true;
        }
        contrasts.extend_from_slice(k);
    }
    // Clusters: candidates linked across small gaps (the band is interrupted where a row's
    // cycles are cut by the mask), never across a phase step.
    let candidates: Vec<(u32, f32)> = rows
        .iter()
        .flat_map(|(c, _)| {
            c.iter()
                .map(|&i| (i, (band_centre_phase as f32) + offset(i as usize)))
        })
        .collect();
    let mut out = strip_clusters(
        candidates,
        |&(i, _)| offset(i as usize),
        (w, h),
        min_rows,
        MIN_CLUSTER_PIXELS,
    );
    out.contrast = f64::from(super::difference::median(&mut contrasts).unwrap_or(0.0));
    out
}

/// Groups band seeds `(pixel index, absolute phase)` of a `w × h` image into clusters and keeps
/// the vertical strips. A seed links to the seeds up to [`CLUSTER_GAP_ROWS`] rows below and
/// [`CLUSTER_GAP_COLUMNS`] columns to either side (in its own row: the next column) whose
/// `key` (of the seed) differs from its own by less than [`MAX_CLUSTER_STEP`]: gaps where the band is cut by
/// the mask are bridged, phase steps are not. A cluster spanning at least `min_rows` rows with
/// at least `min_seeds` seeds is kept, in the order of its first seed; the other clusters'
/// seeds are rejected. `contrast` is left 0.
pub fn strip_clusters(
    seeds: Vec<(u32, f32)>,
    key: impl Fn(&(u32, f32)) -> f32,
    (w, h): (usize, usize),
    min_rows: usize,
    min_seeds: usize,
) -> BandSeeds {
    let mut slot = super::filter::filled_vec(w * h, u32::MAX);
    for (k, &(i, _)) in seeds.iter().enumerate() {
        slot[i as usize] = k as u32;
    }
    let mut parent: Vec<u32> = (0..seeds.len() as u32).collect();
    fn root(parent: &mut [u32], mut k: u32) -> u32 {
        while parent[k as usize] != k {
            let p = parent[parent[k as usize] as usize];
            parent[k as usize] = p;
            k = p;
        }
        k
    }
    for (k, &(i, _)) in seeds.iter().enumerate() {
        let (x, y) = (i as usize % w, i as usize / w);
        for dy in 0..=CLUSTER_GAP_ROWS {
            if y + dy >= h {
                break;
            }
            let (lo, hi) = if dy == 0 {
                (x + 1, (x + 1).min(w - 1))
            } else {
                (
                    x.saturating_sub(CLUSTER_GAP_COLUMNS),
                    (x + CLUSTER_GAP_COLUMNS).min(w - 1),
                )
            };
            for xx in lo..=hi {
                let j = (y + dy) * w + xx;
                let l = slot[j];
                if l != u32::MAX
                    && (key(&seeds[l as usize]) - key(&seeds[k])).abs() < MAX_CLUSTER_STEP
                {
                    let (a, b) = (root(&mut parent, k as u32), root(&mut parent, l));
                    if a != b {
                        parent[a.max(b) as usize] = a.min(b);
                    }
                }
            }
        }
    }
    let mut members: std::collections::BTreeMap<u32, Vec<usize>> = Default::default();
    for k in 0..seeds.len() {
        members
            .entry(root(&mut parent, k as u32))
            .or_default()
            .push(k);
    }
    let mut out = BandSeeds::default();
    for m in members.values() {
        let (y0, y1) = m.iter().fold((usize::MAX, 0), |(a, b), &k| {
            let y = seeds[k].0 as usize / w;
            (a.min(y), b.max(y))
        });
        if y1 + 1 - y0 >= min_rows && m.len() >= min_seeds {
            out.cluster_of_seed
                .extend(std::iter::repeat_n(out.clusters as u32, m.len()));
            out.clusters += 1;
            out.seeds.extend(m.iter().map(|&k| seeds[k]));
        } else {
            out.rejected.extend(m.iter().map(|&k| seeds[k].0));
        }
    }
    out
}

/// Cuts the row run `[start, end)` into fringe cycles at the wraps of `φ − φ_c`; `sample(x)`
/// gives `(wrap(φ − φ_c), energy)` of column `x`.
fn row_cycles(start: usize, end: usize, sample: impl Fn(usize) -> (f32, f32)) -> Vec<RowCycle> {
    let mut cycles = Vec::new();
    let mut cycle_start = start;
    let (mut sum, mut n) = (0.0f32, 0usize);
    let mut prev: Option<f32> = None;
    for x in start..end {
        let (d, e) = sample(x);
        if let Some(p) = prev
            && (d - p).abs() > std::f32::consts::PI
        {
            cycles.push(RowCycle {
                start: cycle_start,
                end: x,
                core_energy: if n > 0 { sum / n as f32 } else { f32::NAN },
            });
            cycle_start = x;
            (sum, n) = (0.0, 0);
        }
        if d.abs() < std::f32::consts::FRAC_PI_2 && e.is_finite() {
            sum += e;
            n += 1;
        }
        prev = Some(d);
    }
    if end > cycle_start {
        cycles.push(RowCycle {
            start: cycle_start,
            end,
            core_energy: if n > 0 { sum / n as f32 } else { f32::NAN },
        });
    }
    cycles
}

/// Fraction (0..1) of a pixel inside the band, from its absolute phase: a linear ramp one
/// pixel's phase step wide around each band edge.
#[inline]
pub fn band_fraction(
    absolute_phase: f64,
    centre_phase: f64,
    half_width_phase: f64,
    phase_per_px: f64,
) -> f32 {
    let d = (absolute_phase - centre_phase).abs();
    (0.5 + (half_width_phase - d) / phase_per_px.max(1e-6)).clamp(0.0, 1.0) as f32
}

/// The marker grating as the camera sees it, `fraction·A_m·(1 + cos ψ)` (its mean equals its
/// amplitude), to subtract from the signal before the final phase fit; `None` for an energy
/// made without the phase.
pub fn marker_model(marker: &MarkerEnergy, fraction: &[f32]) -> Option<Plane> {
    let (w, h) = (marker.amplitude.width, marker.amplitude.height);
    let phase = marker.phase.as_ref()?;
    let data = (0..w * h)
        .map(|i| {
            let (a, p, f) = (marker.amplitude.data[i], phase.data[i], fraction[i]);
            if f > 0.0 && a.is_finite() && p.is_finite() {
                f * a * (1.0 + p.cos())
            } else {
                0.0
            }
        })
        .collect();
    Some(Plane {
        width: w,
        height: h,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A phase ramp of period 10 px; the band (centred on 6 periods, one period wide) carries
    /// an added grating along y (period 20 px) and so does, when `spurious`, a patch of
    /// `patch` = (x range, y range).
    fn scene(
        w: usize,
        h: usize,
        patch: Option<(std::ops::Range<usize>, std::ops::Range<usize>)>,
        band: bool,
    ) -> (Plane, Plane, Vec<f64>) {
        let period = 10.0;
        let centre_phase = TAU * 6.0;
        let mut wrapped = Plane::filled(w, h, 0.0);
        let mut residual = Plane::filled(w, h, 0.0);
        let mut truth = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                let phi = TAU * (x as f64 + 0.5) / period;
                let i = y * w + x;
                truth[i] = phi;
                wrapped.data[i] = super::super::gabor::wrap(phi as f32);
                let in_band = band && ((phi - centre_phase) / TAU).round() == 0.0;
                let in_patch = patch
                    .as_ref()
                    .is_some_and(|(xs, ys)| xs.contains(&x) && ys.contains(&y));
                let m = if in_band || in_patch {
                    0.25 * (1.0 + (TAU * y as f64 / 20.0).cos())
                } else {
                    0.0
                };
                residual.data[i] = (0.25 + m) as f32;
            }
        }
        let e = marker_energy(
            &residual,
            &vec![true; w * h],
            &Plane::filled(w, h, 0.25),
            20.0,
            true,
        );
        (wrapped, e.relative_amplitude, truth)
    }

    /// The marker's phase over a crop is the whole box's, bit for bit: the same column
    /// filters over the same rows, the crop's rows outside them NaN. The weights have holes
    /// and the box does not start at the image's corner.
    #[test]
    fn marker_phase_in_columns_equals_the_energys_phase_in_the_crop() {
        let (w, h) = (150, 200);
        let residual = Plane {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f64, (i / w) as f64);
                    (0.3 + 0.2 * (TAU * y / 17.0 + 0.01 * x * x / 50.0).cos()) as f32
                })
                .collect(),
        };
        let weight: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (12..140).contains(&x) && (60..140).contains(&y) && (x * 7 + y * 3) % 11 != 0
            })
            .collect();
        let energy = marker_energy(&residual, &weight, &Plane::filled(w, h, 0.2), 17.0, true);
        assert!(!energy.rows.is_empty() && energy.rows.start > 0 && energy.rows.end < h);
        for crop in [
            Rect {
                x0: 40,
                y0: 20,
                width: 45,
                height: 70,
            },
            Rect {
                x0: 0,
                y0: 0,
                width: w,
                height: h,
            },
            Rect {
                x0: 100,
                y0: 120,
                width: 50,
                height: 80,
            },
        ] {
            let psi = marker_phase_in_columns(&residual, &weight, 17.0, energy.rows.clone(), crop);
            let expected = energy.phase.as_ref().expect("asked for").crop(crop);
            assert_eq!(psi.len(), expected.len());
            for (k, (a, b)) in psi.iter().zip(&expected).enumerate() {
                assert!(
                    a.to_bits() == b.to_bits(),
                    "{crop:?} sample {k}: {a} against {b}"
                );
            }
            assert!(psi.iter().any(|v| v.is_finite()));
        }
    }

    #[test]
    fn seeds_sit_in_the_band_core_with_their_absolute_phase() {
        let (w, h) = (200, 120);
        let (wrapped, energy, truth) = scene(w, h, None, true);
        let s = band_seeds(&wrapped, &vec![true; w * h], &energy, TAU * 6.0, 20.0);
        assert_eq!(s.clusters, 1);
        // The band core (|Φ − Φ_c| < π/2) is pixel centres 57.5 < x + 0.5 < 62.5: columns
        // 58..=61 over 120 rows.
        assert_eq!(s.seeds.len(), 4 * 120, "{} seeds", s.seeds.len());
        for &(i, p) in &s.seeds {
            let x = i as usize % w;
            assert!((58..=61).contains(&x), "seed at column {x}");
            let e = (f64::from(p) - truth[i as usize]).abs();
            assert!(e < 1e-4, "seed phase off by {e} rad");
        }
        assert!(s.contrast > 0.5, "contrast {}", s.contrast);
    }

    #[test]
    fn no_band_gives_no_seeds() {
        let (w, h) = (200, 120);
        let (wrapped, energy, _) = scene(w, h, None, false);
        let s = band_seeds(&wrapped, &vec![true; w * h], &energy, TAU * 6.0, 20.0);
        assert!(s.seeds.is_empty());
        let nan = Plane::filled(w, h, f32::NAN);
        assert!(
            band_seeds(&nan, &vec![false; w * h], &nan, 0.0, 20.0)
                .seeds
                .is_empty()
        );
    }

    /// A small bright patch one cycle wide (10 rows: an eyebrow edge) and a broad one (five
    /// cycles: no contrast with its neighbours) give no seeds; the band still does.
    #[test]
    fn spurious_marker_energy_is_not_a_band() {
        let (w, h) = (300, 160);
        let valid = vec![true; w * h];
        let (wrapped, energy, _) = scene(w, h, Some((200..210, 100..110)), false);
        let s = band_seeds(&wrapped, &valid, &energy, TAU * 20.0, 20.0);
        assert!(
            s.seeds.is_empty(),
            "{} seeds from a small patch",
            s.seeds.len()
        );
        let (wrapped, energy, _) = scene(w, h, Some((150..200, 20..140)), true);
        let s = band_seeds(&wrapped, &valid, &energy, TAU * 6.0, 20.0);
        assert_eq!(s.clusters, 1);
        let outside: Vec<_> = s
            .seeds
            .iter()
            .map(|&(i, _)| (i as usize % w, i as usize / w))
            .filter(|(x, _)| !(58..=61).contains(x))
            .collect();
        assert!(outside.is_empty(), "seeds outside the band: {outside:?}");
    }
}
