//! Ground-truth accuracy statistics shared by the codec accuracy tests
//! (`tests/tests/seed_accuracy.rs`, `tests/tests/phase_shift_accuracy.rs`): the simulated booth,
//! capturing every slide of a pattern, and depth / projector-column errors against the
//! simulator's exact answer over a pixel mask.

use crate::measure::percentile;
use rig_calibration::triangulate::Triangulator;
use rig_fringe::{GrayF32, PatternDescription, slides};
use rig_sim::{CameraSettings, GeometryBuffer, GroundTruth, Scene, SimRig};

/// A depth error above this (mm) is a gross error.
pub const GROSS_MM: f64 = 2.0;

/// The simulated booth and its triangulator.
pub struct Booth {
    /// The rig (camera, projector, calibration).
    pub rig: SimRig,
    /// Triangulation with the rig's exact calibration.
    pub tri: Triangulator,
}

impl Booth {
    /// `SimRig::default_booth` (face at ~600 mm, 1280×1024, baseline ~200 mm).
    pub fn default_booth() -> Self {
        let rig = SimRig::default_booth();
        let tri = Triangulator::new(&rig.calibration).expect("the default booth triangulates");
        Self { rig, tri }
    }

    /// Ray-casts `scene` from the booth's camera.
    pub fn trace(&self, scene: &Scene) -> GeometryBuffer {
        self.rig.trace(scene).expect("default scenes trace")
    }
}

/// Every slide of `pattern` captured on `geometry` by `camera` (noise seeded per slide, so a
/// capture is deterministic), as normalised frames; `Err` carries the error's text.
pub fn capture(
    rig: &SimRig,
    geometry: &GeometryBuffer,
    pattern: &PatternDescription,
    camera: &CameraSettings,
) -> Result<Vec<GrayF32>, String> {
    slides(pattern)
        .iter()
        .enumerate()
        .map(|(i, s)| {
            geometry
                .capture_with(&s.image, 11 + i as u64, camera, &rig.projector)
                .map(|f| f.normalized)
                .map_err(|e| e.to_string())
        })
        .collect()
}

/// Errors of one decode over one pixel mask.
#[derive(Debug, Clone, Copy)]
pub struct DepthFigures {
    /// Pixels in the mask.
    pub pixels: usize,
    /// Median |Δz| (mm) over the reconstructed pixels of the mask.
    pub median_mm: f64,
    /// RMS |Δz| (mm).
    pub rms_mm: f64,
    /// Largest |Δz| (mm).
    pub max_mm: f64,
    /// Reconstructed fraction of the mask's pixels.
    pub coverage: f64,
    /// Reconstructed pixels off by more than [`GROSS_MM`].
    pub gross: usize,
    /// Median |Δx'| (projector px).
    pub median_px: f64,
    /// RMS |Δx'| (projector px).
    pub rms_px: f64,
    /// Median |Δx'| after removing whole fringe periods (projector px): the phase accuracy
    /// without cycle errors.
    pub median_px_within_period: f64,
    /// Reconstructed pixels whose projector column is half a fringe period or more off: the
    /// unwrapping gave them a wrong period (or their phase is off by more than π). 0 when the
    /// period is `f64::INFINITY`.
    pub period_errors: usize,
}

impl DepthFigures {
    /// Fraction of the reconstructed pixels off by more than [`GROSS_MM`].
    pub fn gross_fraction(&self) -> f64 {
        self.gross as f64 / ((self.coverage * self.pixels as f64).max(1.0))
    }
}

/// Depth (`depth`, mm, NaN = none) and projector column (`px`) errors against `gt` over the
/// pixels where `mask` is true; `period_px` is the finest fringe period (projector px) for
/// [`DepthFigures::median_px_within_period`] (`f64::INFINITY`: whole periods are not removed).
pub fn depth_figures(
    depth: &[f32],
    px: &[f32],
    gt: &GroundTruth,
    mask: &[bool],
    period_px: f64,
) -> DepthFigures {
    let (mut dz, mut dpx, mut dpx_mod) = (Vec::new(), Vec::new(), Vec::new());
    let (mut pixels, mut period_errors) = (0usize, 0usize);
    for i in (0..depth.len()).filter(|&i| mask[i]) {
        pixels += 1;
        let z = depth[i];
        if z.is_finite() {
            dz.push((f64::from(z) - gt.depth_mm[i]).abs());
            let e = f64::from(px[i]) - gt.projector_x[i];
            dpx.push(e.abs());
            let periods = if period_px.is_finite() {
                (e / period_px).round()
            } else {
                0.0
            };
            // (Whole periods removed only when there are some: ∞ · 0 would be NaN.)
            let within = if periods == 0.0 {
                e
            } else {
                period_errors += 1;
                e - period_px * periods
            };
            dpx_mod.push(within.abs());
        }
    }
    let n = dz.len().max(1) as f64;
    let rms_mm = (dz.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let rms_px = (dpx.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let gross = dz.iter().filter(|&&e| e > GROSS_MM).count();
    for v in [&mut dz, &mut dpx, &mut dpx_mod] {
        v.sort_by(f64::total_cmp);
    }
    DepthFigures {
        pixels,
        median_mm: percentile(&dz, 0.5),
        rms_mm,
        max_mm: dz.last().copied().unwrap_or(f64::NAN),
        coverage: dz.len() as f64 / pixels.max(1) as f64,
        gross,
        median_px: percentile(&dpx, 0.5),
        rms_px,
        median_px_within_period: percentile(&dpx_mod, 0.5),
        period_errors,
    }
}

/// Pixels given a depth although camera and projector do not both see them.
pub fn decoded_outside(depth: &[f32], gt: &GroundTruth) -> usize {
    depth
        .iter()
        .zip(&gt.both_see)
        .filter(|&(z, &seen)| !seen && z.is_finite())
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Four pixels at 600 mm, projector column 100; the decode puts them 0.5, 9.9, 10.1 and
    /// −40.3 px off (the last two: one and two periods of 20 px), the depth 0.1 mm off.
    fn truth() -> GroundTruth {
        let n = 4;
        GroundTruth {
            width: 4,
            height: 1,
            depth_mm: vec![600.0; n],
            depth_mean_mm: vec![600.0; n],
            projector_x: vec![100.0; n],
            projector_y: vec![50.0; n],
            point_mm: vec![[0.0, 0.0, 600.0]; n],
            camera_sees_surface: vec![true; n],
            projector_lights: vec![true; n],
            both_see: vec![true; n],
            edge: vec![false; n],
            board_corners_px: None,
            board_corners_projector_px: None,
        }
    }

    #[test]
    fn pixels_half_a_period_or_more_off_are_counted_and_whole_periods_removed() {
        let gt = truth();
        let px = [100.5f32, 109.9, 110.1, 59.7];
        let depth = [600.1f32; 4];
        let f = depth_figures(&depth, &px, &gt, &gt.both_see, 20.0);
        assert_eq!(f.period_errors, 2);
        // Within a period: 0.5, 9.9, 9.9 and 0.3 px, whose nearest-rank median is 9.9; all of
        // |Δx'|: 0.5, 9.9, 10.1 and 40.3, median 10.1 (to 1e-4 px: f32 columns).
        assert!((f.median_px_within_period - 9.9).abs() < 1e-4, "{f:?}");
        assert!((f.median_px - 10.1).abs() < 1e-4, "{f:?}");
        // Without a period nothing is removed or counted.
        let g = depth_figures(&depth, &px, &gt, &gt.both_see, f64::INFINITY);
        assert_eq!(g.period_errors, 0);
        assert!((g.median_px_within_period - 10.1).abs() < 1e-4, "{g:?}");
    }
}
