//! The coverage map: how much of a device's image the accepted board views cover, as a small
//! colour image (board outlines filled by count, corners dotted) and a summary with advice.

use crate::report::CoverageSummary;
use image::{Rgb, RgbImage};
use nalgebra::Point2;

/// Longest side of the coverage image, px.
const MAX_SIDE: u32 = 480;

/// Outline of a board from its row-major corners: the perimeter corners in order.
fn outline(corners: &[Point2<f64>], cols: usize, rows: usize) -> Vec<Point2<f64>> {
    let at = |c: usize, r: usize| corners[r * cols + c];
    let mut o = Vec::new();
    for c in 0..cols {
        o.push(at(c, 0));
    }
    for r in 1..rows {
        o.push(at(cols - 1, r));
    }
    for c in (0..cols - 1).rev() {
        o.push(at(c, rows - 1));
    }
    for r in (1..rows - 1).rev() {
        o.push(at(0, r));
    }
    o
}

fn inside(poly: &[Point2<f64>], x: f64, y: f64) -> bool {
    let mut c = false;
    let n = poly.len();
    let mut j = n - 1;
    for i in 0..n {
        let (pi, pj) = (poly[i], poly[j]);
        if (pi.y > y) != (pj.y > y) && x < (pj.x - pi.x) * (y - pi.y) / (pj.y - pi.y) + pi.x {
            c = !c;
        }
        j = i;
    }
    c
}

/// One view's points for the map: either a full row-major grid (`cols × rows`), whose outline
/// is filled, or scattered points (only dotted).
pub(crate) struct CoverageView<'a> {
    pub points: &'a [Point2<f64>],
    pub grid: Option<(usize, usize)>,
}

/// Renders the map and summarises it.
pub(crate) fn coverage_map(
    width: u32,
    height: u32,
    views: &[CoverageView<'_>],
) -> (RgbImage, CoverageSummary) {
    let scale = f64::from(MAX_SIDE) / f64::from(width.max(height).max(1));
    let scale = scale.min(1.0);
    let w = ((f64::from(width) * scale).round() as u32).max(1);
    let h = ((f64::from(height) * scale).round() as u32).max(1);
    let mut count = vec![0u32; (w * h) as usize];
    for v in views {
        let poly: Vec<Point2<f64>> = match v.grid {
            Some((c, r)) if c >= 2 && r >= 2 && v.points.len() == c * r => outline(v.points, c, r)
                .iter()
                .map(|p| Point2::new(p.x * scale, p.y * scale))
                .collect(),
            _ => Vec::new(),
        };
        if poly.len() < 3 {
            continue;
        }
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in &poly {
            x0 = x0.min(p.x);
            x1 = x1.max(p.x);
            y0 = y0.min(p.y);
            y1 = y1.max(p.y);
        }
        let xa = x0.floor().max(0.0) as u32;
        let xb = (x1.ceil().max(0.0) as u32).min(w - 1);
        let ya = y0.floor().max(0.0) as u32;
        let yb = (y1.ceil().max(0.0) as u32).min(h - 1);
        for y in ya..=yb {
            for x in xa..=xb {
                if inside(&poly, f64::from(x), f64::from(y)) {
                    count[(y * w + x) as usize] += 1;
                }
            }
        }
    }
    let max = count.iter().copied().max().unwrap_or(0).max(1);
    let mut img = RgbImage::from_fn(w, h, |x, y| {
        let c = count[(y * w + x) as usize];
        if c == 0 {
            Rgb([40, 40, 40])
        } else {
            let t = f64::from(c) / f64::from(max);
            Rgb([
                (30.0 + 20.0 * t) as u8,
                (90.0 + 165.0 * t) as u8,
                (60.0 + 40.0 * t) as u8,
            ])
        }
    });
    let mut ninths = [0usize; 9];
    for v in views {
        for p in v.points {
            if !(p.x.is_finite() && p.y.is_finite()) {
                continue;
            }
            let cx = (p.x / f64::from(width) * 3.0).floor();
            let cy = (p.y / f64::from(height) * 3.0).floor();
            if (0.0..3.0).contains(&cx) && (0.0..3.0).contains(&cy) {
                ninths[(cy as usize) * 3 + cx as usize] += 1;
            }
            let (x, y) = ((p.x * scale).round(), (p.y * scale).round());
            if x >= 0.0 && y >= 0.0 && x < f64::from(w) && y < f64::from(h) {
                img.put_pixel(x as u32, y as u32, Rgb([230, 60, 50]));
            }
        }
    }
    let covered = count.iter().filter(|&&c| c > 0).count() as f64 / count.len() as f64;
    const NAMES: [&str; 9] = [
        "top-left",
        "top-centre",
        "top-right",
        "middle-left",
        "centre",
        "middle-right",
        "bottom-left",
        "bottom-centre",
        "bottom-right",
    ];
    let mut advice: Vec<String> = ninths
        .iter()
        .zip(NAMES)
        .filter(|(n, _)| **n == 0)
        .map(|(_, name)| format!("no corners in the {name} of the image; add a view there"))
        .collect();
    if covered < 0.5 {
        advice.push(format!(
            "boards cover only {:.0} % of the image; distortion is extrapolated outside",
            100.0 * covered
        ));
    }
    (
        img,
        CoverageSummary {
            covered_fraction: covered,
            corners_per_ninth: ninths,
            advice,
        },
    )
}
