//! Radiometric response from a grey-ramp capture: the projector shows uniform levels in
//! `[0, 1]`, the camera mean over the well-lit region is taken per level, and a monotone
//! (non-decreasing) curve is fitted by isotonic regression (pool-adjacent-violators). The
//! result is a [`rig_calibration::ResponseCurve`] plus a report (raw means, how much the
//! monotone fit moved them, an effective gamma, saturation).

use crate::report::CalibrateError;
use rig_calibration::ResponseCurve;
use rig_fringe::GrayF32;
use serde::{Deserialize, Serialize};

/// Options of the ramp measurement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResponseOptions {
    /// A pixel is in the well-lit region when its brightest-minus-darkest difference is at
    /// least this fraction of the 99th percentile of that difference.
    pub lit_fraction: f32,
    /// Pixels at or above this level in the brightest frame are left out as saturated
    /// (unless fewer than 100 pixels would remain).
    pub saturation_level: f32,
}

impl Default for ResponseOptions {
    fn default() -> Self {
        Self {
            lit_fraction: 0.5,
            saturation_level: 0.99,
        }
    }
}

/// What the fit saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResponseReport {
    /// Projector levels, increasing.
    pub projector_levels: Vec<f64>,
    /// Camera mean per level before the monotone fit, `[0, 1]`.
    pub camera_means: Vec<f64>,
    /// The monotone fit per level.
    pub fitted: Vec<f64>,
    /// Largest change the monotone fit made to a mean (noise or flicker if large).
    pub max_monotone_adjustment: f64,
    /// Exponent γ of the best `camera ∝ level^γ` over the normalised curve (1 = linear).
    pub gamma: Option<f64>,
    /// Pixels averaged per level.
    pub pixels_used: usize,
    /// Pixels left out as saturated.
    pub pixels_saturated: usize,
}

/// A fitted response.
#[derive(Debug, Clone, PartialEq)]
pub struct ResponseFit {
    /// The curve for the calibration file.
    pub curve: ResponseCurve,
    /// The report.
    pub report: ResponseReport,
}

/// Isotonic (non-decreasing) least-squares fit, pool-adjacent-violators, equal weights.
pub(crate) fn isotonic(values: &[f64]) -> Vec<f64> {
    // Blocks of (sum, count).
    let mut blocks: Vec<(f64, usize)> = Vec::with_capacity(values.len());
    for &v in values {
        blocks.push((v, 1));
        while blocks.len() >= 2 {
            let (s1, n1) = blocks[blocks.len() - 1];
            let (s0, n0) = blocks[blocks.len() - 2];
            if s0 / n0 as f64 > s1 / n1 as f64 {
                blocks.pop();
                blocks.pop();
                blocks.push((s0 + s1, n0 + n1));
            } else {
                break;
            }
        }
    }
    blocks
        .into_iter()
        .flat_map(|(s, n)| std::iter::repeat_n(s / n as f64, n))
        .collect()
}

/// Fits the response from per-level camera means (`[0, 1]`, any order of levels).
pub fn fit_response(
    projector_levels: &[f64],
    camera_means: &[f64],
) -> Result<ResponseFit, CalibrateError> {
    fit_inner(projector_levels, camera_means, 0, 0)
}

fn fit_inner(
    projector_levels: &[f64],
    camera_means: &[f64],
    pixels_used: usize,
    pixels_saturated: usize,
) -> Result<ResponseFit, CalibrateError> {
    if projector_levels.len() != camera_means.len() || projector_levels.len() < 2 {
        return Err(CalibrateError::InvalidInput(format!(
            "{} levels and {} camera means: need the same number, at least 2",
            projector_levels.len(),
            camera_means.len()
        )));
    }
    if projector_levels
        .iter()
        .chain(camera_means)
        .any(|v| !v.is_finite() || !(0.0..=1.0).contains(v))
    {
        return Err(CalibrateError::InvalidInput(
            "levels and camera means must be finite and in [0, 1]".into(),
        ));
    }
    let mut pairs: Vec<(f64, f64)> = projector_levels
        .iter()
        .copied()
        .zip(camera_means.iter().copied())
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    if pairs.windows(2).any(|w| w[1].0 <= w[0].0) {
        return Err(CalibrateError::InvalidInput(
            "projector levels must be distinct".into(),
        ));
    }
    let levels: Vec<f64> = pairs.iter().map(|p| p.0).collect();
    let means: Vec<f64> = pairs.iter().map(|p| p.1).collect();
    let fitted = isotonic(&means);
    let max_adj = means
        .iter()
        .zip(&fitted)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    let (c0, c1) = (fitted[0], fitted[fitted.len() - 1]);
    if (c1 - c0).is_nan() || c1 - c0 <= 1e-4 {
        return Err(CalibrateError::InvalidInput(
            "the camera does not respond to the projector levels (flat ramp)".into(),
        ));
    }
    // Effective gamma: least squares of ln(normalised camera) on ln(normalised level).
    let (l0, l1) = (levels[0], levels[levels.len() - 1]);
    let mut sxx = 0.0;
    let mut sxy = 0.0;
    for (l, c) in levels.iter().zip(&fitted) {
        let x = (l - l0) / (l1 - l0);
        let y = (c - c0) / (c1 - c0);
        if x > 0.05 && x < 0.95 && y > 1e-4 && y < 1.0 {
            sxx += x.ln() * x.ln();
            sxy += x.ln() * y.ln();
        }
    }
    let gamma = (sxx > 0.0).then(|| sxy / sxx);
    let curve = ResponseCurve::new(levels.clone(), fitted.clone())
        .map_err(|e| CalibrateError::InvalidInput(e.to_string()))?;
    Ok(ResponseFit {
        curve,
        report: ResponseReport {
            projector_levels: levels,
            camera_means: means,
            fitted,
            max_monotone_adjustment: max_adj,
            gamma,
            pixels_used,
            pixels_saturated,
        },
    })
}

/// Measures and fits the response from a grey-ramp capture: `frames[i]` was captured while
/// the projector showed the uniform level `projector_levels[i]`.
pub fn measure_response(
    frames: &[GrayF32],
    projector_levels: &[f64],
    options: &ResponseOptions,
) -> Result<ResponseFit, CalibrateError> {
    if frames.len() != projector_levels.len() || frames.len() < 2 {
        return Err(CalibrateError::InvalidInput(format!(
            "{} frames for {} levels: need one frame per level, at least 2",
            frames.len(),
            projector_levels.len()
        )));
    }
    let dims = frames[0].dimensions();
    if frames.iter().any(|f| f.dimensions() != dims) || dims.0 == 0 || dims.1 == 0 {
        return Err(CalibrateError::InvalidInput(
            "ramp frames must be non-empty and of one size".into(),
        ));
    }
    let (lo_i, hi_i) = {
        let mut idx: Vec<usize> = (0..frames.len()).collect();
        idx.sort_by(|&a, &b| projector_levels[a].total_cmp(&projector_levels[b]));
        (idx[0], idx[idx.len() - 1])
    };
    let lo = frames[lo_i].as_raw();
    let hi = frames[hi_i].as_raw();
    let range: Vec<f32> = lo
        .iter()
        .zip(hi)
        .map(|(a, b)| {
            if a.is_finite() && b.is_finite() {
                b - a
            } else {
                f32::NAN
            }
        })
        .collect();
    let mut sorted: Vec<f32> = range.iter().copied().filter(|v| v.is_finite()).collect();
    if sorted.is_empty() {
        return Err(CalibrateError::InvalidInput(
            "ramp frames are not finite".into(),
        ));
    }
    sorted.sort_by(f32::total_cmp);
    let p99 = sorted[(sorted.len() - 1) * 99 / 100];
    if p99.is_nan() || p99 <= 0.0 {
        return Err(CalibrateError::InvalidInput(
            "the brightest ramp frame is not brighter than the darkest".into(),
        ));
    }
    let lit: Vec<usize> = (0..range.len())
        .filter(|&i| range[i] >= options.lit_fraction * p99)
        .filter(|&i| frames.iter().all(|f| f.as_raw()[i].is_finite()))
        .collect();
    let unsaturated: Vec<usize> = lit
        .iter()
        .copied()
        .filter(|&i| hi[i] < options.saturation_level)
        .collect();
    let (region, saturated) = if unsaturated.len() >= 100 {
        (unsaturated.clone(), lit.len() - unsaturated.len())
    } else {
        (lit.clone(), 0)
    };
    if region.is_empty() {
        return Err(CalibrateError::InvalidInput(
            "no well-lit pixels in the ramp".into(),
        ));
    }
    let means: Vec<f64> = frames
        .iter()
        .map(|f| {
            let raw = f.as_raw();
            let s: f64 = region.iter().map(|&i| f64::from(raw[i])).sum();
            (s / region.len() as f64).clamp(0.0, 1.0)
        })
        .collect();
    fit_inner(projector_levels, &means, region.len(), saturated)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isotonic_pools_violators() {
        assert_eq!(isotonic(&[1.0, 3.0, 2.0, 4.0]), vec![1.0, 2.5, 2.5, 4.0]);
        assert_eq!(isotonic(&[3.0, 2.0, 1.0]), vec![2.0, 2.0, 2.0]);
        assert_eq!(isotonic(&[0.0, 1.0]), vec![0.0, 1.0]);
    }

    #[test]
    fn ramp_with_gamma_and_noise_gives_monotone_curve_and_gamma() {
        // Camera = 0.05 + 0.85 · level^2.2 on a lit disc, dark elsewhere; one noisy level.
        let levels: Vec<f64> = (0..=16).map(|i| f64::from(i) / 16.0).collect();
        let frames: Vec<GrayF32> = levels
            .iter()
            .enumerate()
            .map(|(k, &l)| {
                let bump = if k == 9 { -0.01 } else { 0.0 };
                GrayF32::from_fn(64, 48, |x, y| {
                    let lit = (f64::from(x) - 32.0).powi(2) + (f64::from(y) - 24.0).powi(2) < 300.0;
                    let v = if lit {
                        0.05 + 0.85 * l.powf(2.2) + bump
                    } else {
                        0.02
                    };
                    image::Luma([v as f32])
                })
            })
            .collect();
        let fit = measure_response(&frames, &levels, &ResponseOptions::default()).unwrap();
        let r = &fit.report;
        assert!(r.fitted.windows(2).all(|w| w[1] >= w[0]));
        let g = r.gamma.unwrap();
        assert!((g - 2.2).abs() < 0.1, "gamma {g}");
        assert!(r.max_monotone_adjustment < 0.02);
        assert!((r.fitted[16] - 0.9).abs() < 1e-3);
    }

    #[test]
    fn bad_ramps_are_errors() {
        assert!(fit_response(&[0.0], &[0.1]).is_err());
        assert!(fit_response(&[0.0, 1.0], &[0.5, 0.5]).is_err());
        assert!(fit_response(&[0.0, f64::NAN], &[0.1, 0.5]).is_err());
        let f = GrayF32::new(8, 8);
        assert!(
            measure_response(&[f.clone(), f], &[0.0, 1.0], &ResponseOptions::default()).is_err()
        );
    }
}
