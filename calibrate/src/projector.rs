//! Projector coordinates of board corners from decoded phase maps.
//!
//! For each camera corner, the decoded projector column `up(x, y)` and row `vp(x, y)` are
//! fitted, separately, by a **robust local quadratic polynomial** in the camera offsets
//! `(dx, dy)` from the corner — `a0 + a1 dx + a2 dy + a3 dx² + a4 dx dy + a5 dy²` — over a
//! disc of about 0.4 squares, by iteratively re-weighted least squares with Huber weights
//! (scale from the MAD of the residuals). Only pixels the decoder trusts (mask, finite
//! coordinates) take part, and by default only the well modulated ones (at least half the
//! window's 90th-percentile modulation, which leaves out the black squares;
//! [`CornerFitPixels`]). The corner's projector
//! coordinate is the fitted value at `(0, 0)`. When the quadratic is ill-conditioned the fit
//! falls back to an affine polynomial. (No local homography is fitted.)

use crate::rig::CornerFitPixels;
use nalgebra::{DMatrix, DVector, Point2};

/// Decoded maps of one view, camera-sized, row-major.
pub(crate) struct ProjectorMaps<'a> {
    pub width: usize,
    pub height: usize,
    pub up: &'a [f32],
    pub vp: &'a [f32],
    pub modulation: &'a [f32],
    pub mask: &'a [f32],
}

/// A corner's projector coordinate and the robust spread of the fit.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CornerFit {
    pub px_in_projector: Point2<f64>,
    /// Robust residual scale (1.4826·MAD) of the up and vp fits, projector px.
    pub residual_px: f64,
}

/// Fits the corner at `corner_px`; `None` when too few good pixels.
pub(crate) fn fit_corner(
    maps: &ProjectorMaps<'_>,
    corner_px: Point2<f64>,
    radius_px: f64,
    pixels: CornerFitPixels,
) -> Option<CornerFit> {
    let r = radius_px.max(2.0);
    let x0 = (corner_px.x - r).floor().max(0.0) as usize;
    let y0 = (corner_px.y - r).floor().max(0.0) as usize;
    let x1 = ((corner_px.x + r).ceil() as usize).min(maps.width.saturating_sub(1));
    let y1 = ((corner_px.y + r).ceil() as usize).min(maps.height.saturating_sub(1));
    if !(corner_px.x.is_finite() && corner_px.y.is_finite()) || x0 >= x1 || y0 >= y1 {
        return None;
    }
    let mut pix = Vec::new();
    for y in y0..=y1 {
        for x in x0..=x1 {
            let dx = x as f64 - corner_px.x;
            let dy = y as f64 - corner_px.y;
            if dx * dx + dy * dy > r * r {
                continue;
            }
            let i = y * maps.width + x;
            let (u, v, m) = (maps.up[i], maps.vp[i], maps.modulation[i]);
            if maps.mask[i] > 0.5 && u.is_finite() && v.is_finite() && m.is_finite() {
                pix.push((dx, dy, f64::from(u), f64::from(v), f64::from(m)));
            }
        }
    }
    if pix.len() < 12 {
        return None;
    }
    if pixels == CornerFitPixels::WellModulated {
        let mut mods: Vec<f64> = pix.iter().map(|p| p.4).collect();
        mods.sort_by(f64::total_cmp);
        let m90 = mods[(mods.len() - 1) * 9 / 10];
        pix.retain(|p| p.4 >= 0.5 * m90);
        if pix.len() < 12 {
            return None;
        }
    }
    let (u0, su, _) = robust_poly_fit(&pix, |p| p.2, r)?;
    let (v0, sv, _) = robust_poly_fit(&pix, |p| p.3, r)?;
    Some(CornerFit {
        px_in_projector: Point2::new(u0, v0),
        residual_px: su.max(sv),
    })
}

/// Huber-IRLS polynomial fit of `value(p)` over the pixels' offsets; returns the value at
/// the origin, the robust residual scale, and the number of pixels with non-zero weight.
fn robust_poly_fit(
    pix: &[(f64, f64, f64, f64, f64)],
    value: impl Fn(&(f64, f64, f64, f64, f64)) -> f64,
    radius: f64,
) -> Option<(f64, f64, usize)> {
    // Offsets scaled by the radius for conditioning; values centred on their median.
    let mut vals: Vec<f64> = pix.iter().map(&value).collect();
    let mut sorted = vals.clone();
    sorted.sort_by(f64::total_cmp);
    let centre = sorted[sorted.len() / 2];
    for v in &mut vals {
        *v -= centre;
    }
    for terms in [6usize, 3] {
        let design = |dx: f64, dy: f64| -> [f64; 6] {
            let (x, y) = (dx / radius, dy / radius);
            [1.0, x, y, x * x, x * y, y * y]
        };
        let mut w = vec![1.0; pix.len()];
        let mut coef = None;
        let mut scale = 0.0;
        for _ in 0..6 {
            let mut ata = DMatrix::<f64>::zeros(terms, terms);
            let mut atb = DVector::<f64>::zeros(terms);
            for (k, p) in pix.iter().enumerate() {
                let row = design(p.0, p.1);
                for i in 0..terms {
                    atb[i] += w[k] * row[i] * vals[k];
                    for j in 0..terms {
                        ata[(i, j)] += w[k] * row[i] * row[j];
                    }
                }
            }
            // Reject a badly conditioned system (e.g. pixels on a line).
            let eig = nalgebra::SymmetricEigen::new(ata.clone());
            let max = eig.eigenvalues.iter().fold(0.0f64, |a, v| a.max(*v));
            let min = eig.eigenvalues.iter().fold(f64::MAX, |a, v| a.min(*v));
            if !(max > 0.0 && min / max > 1e-6) {
                coef = None;
                break;
            }
            let Some(sol) = ata.cholesky().map(|c| c.solve(&atb)) else {
                coef = None;
                break;
            };
            let res: Vec<f64> = pix
                .iter()
                .zip(&vals)
                .map(|(p, v)| {
                    let row = design(p.0, p.1);
                    v - (0..terms).map(|i| row[i] * sol[i]).sum::<f64>()
                })
                .collect();
            let mut abs: Vec<f64> = res.iter().map(|r| r.abs()).collect();
            abs.sort_by(f64::total_cmp);
            scale = (1.4826 * abs[abs.len() / 2]).max(1e-3);
            let k = 1.345 * scale;
            for (wk, rk) in w.iter_mut().zip(&res) {
                let a = rk.abs();
                // Huber weights, with gross outliers (> 6 scales) removed entirely.
                *wk = if a <= k {
                    1.0
                } else if a <= 6.0 * scale {
                    k / a
                } else {
                    0.0
                };
            }
            coef = Some(sol);
        }
        if let Some(c) = coef {
            let used = w.iter().filter(|&&x| x > 0.0).count();
            if used >= 2 * terms {
                return Some((c[0] + centre, scale, used));
            }
        }
    }
    None
}
