//! The radiometric response of the rig: projector level → camera level, both in `[0, 1]`, as a
//! monotone lookup table with linear interpolation. Codecs use its inverse to linearise captured
//! fringes (DESIGN.md §4, "Radiometric").

use serde::{Deserialize, Serialize};

use crate::validate::CalibrationError;

/// A monotone response curve: `camera = f(projector)`, piecewise linear through the table.
///
/// Projector levels strictly increase; camera levels never decrease (flat runs, e.g. at
/// saturation, are allowed) and the last is above the first. Both lie in `[0, 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ResponseTable", into = "ResponseTable")]
pub struct ResponseCurve {
    projector_levels: Vec<f64>,
    camera_levels: Vec<f64>,
}

/// The JSON shape of a [`ResponseCurve`].
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResponseTable {
    projector_levels: Vec<f64>,
    camera_levels: Vec<f64>,
}

impl TryFrom<ResponseTable> for ResponseCurve {
    type Error = CalibrationError;
    fn try_from(table: ResponseTable) -> Result<Self, CalibrationError> {
        ResponseCurve::new(table.projector_levels, table.camera_levels)
    }
}

impl From<ResponseCurve> for ResponseTable {
    fn from(curve: ResponseCurve) -> Self {
        ResponseTable {
            projector_levels: curve.projector_levels,
            camera_levels: curve.camera_levels,
        }
    }
}

fn bad(reason: String) -> CalibrationError {
    CalibrationError::BadResponse { reason }
}

impl ResponseCurve {
    /// A curve through the points `(projector_levels[i], camera_levels[i])`, validated.
    pub fn new(
        projector_levels: Vec<f64>,
        camera_levels: Vec<f64>,
    ) -> Result<Self, CalibrationError> {
        if projector_levels.len() != camera_levels.len() {
            return Err(bad(format!(
                "projector_levels has {} entries, camera_levels {}",
                projector_levels.len(),
                camera_levels.len()
            )));
        }
        if projector_levels.len() < 2 {
            return Err(bad("needs at least 2 points".into()));
        }
        for (name, levels) in [
            ("projector_levels", &projector_levels),
            ("camera_levels", &camera_levels),
        ] {
            for (i, &v) in levels.iter().enumerate() {
                if !v.is_finite() {
                    return Err(CalibrationError::NotFinite {
                        field: format!("response.{name}[{i}]"),
                        value: v,
                    });
                }
                if !(0.0..=1.0).contains(&v) {
                    return Err(bad(format!("{name}[{i}] = {v} is outside [0, 1]")));
                }
            }
        }
        for i in 1..projector_levels.len() {
            if projector_levels[i] <= projector_levels[i - 1] {
                return Err(bad(format!(
                    "projector_levels must strictly increase: [{}] = {} after {}",
                    i,
                    projector_levels[i],
                    projector_levels[i - 1]
                )));
            }
            if camera_levels[i] < camera_levels[i - 1] {
                return Err(bad(format!(
                    "camera_levels must not decrease: [{}] = {} after {}",
                    i,
                    camera_levels[i],
                    camera_levels[i - 1]
                )));
            }
        }
        // Both vectors have ≥ 2 entries (checked above).
        let (first, last) = (camera_levels[0], camera_levels[camera_levels.len() - 1]);
        if last <= first {
            return Err(bad(
                "camera_levels are constant: the curve has no inverse".into()
            ));
        }
        Ok(Self {
            projector_levels,
            camera_levels,
        })
    }

    /// The identity response (a linear rig).
    pub fn identity() -> Self {
        Self {
            projector_levels: vec![0.0, 1.0],
            camera_levels: vec![0.0, 1.0],
        }
    }

    /// The table's projector levels.
    pub fn projector_levels(&self) -> &[f64] {
        &self.projector_levels
    }

    /// The table's camera levels.
    pub fn camera_levels(&self) -> &[f64] {
        &self.camera_levels
    }

    /// Camera level for a projector level (clamped to the table's range; NaN stays NaN).
    pub fn apply(&self, projector_level: f64) -> f64 {
        interpolate(&self.projector_levels, &self.camera_levels, projector_level)
    }

    /// Projector level that gives a camera level (clamped to the table's range; NaN stays
    /// NaN). On a flat run of the curve the lowest such projector level is returned.
    pub fn inverse(&self, camera_level: f64) -> f64 {
        interpolate(&self.camera_levels, &self.projector_levels, camera_level)
    }

    /// Linearises a camera level: the projector level that would give it, like
    /// [`Self::inverse`] inside the table, but continued past both ends along the end
    /// segments (with a non-zero camera step) instead of clamped, so pixels darker or brighter
    /// than the ramp's mean lit pixel keep their fringe contrast. NaN stays NaN.
    ///
    /// For a camera-side response `camera = C(ambient + k · projector)` this is affine in
    /// `C⁻¹(camera)` for every pixel whatever its albedo, which is what phase decoding needs.
    pub fn linearise(&self, camera_level: f64) -> f64 {
        if camera_level.is_nan() {
            return f64::NAN;
        }
        let (c, p) = (&self.camera_levels, &self.projector_levels);
        let n = c.len();
        if camera_level < c[0] {
            // First segment with a camera step (one exists: last > first, checked in `new`).
            let i = c.iter().position(|&v| v > c[0]).unwrap_or(n - 1);
            let slope = (p[i] - p[0]) / (c[i] - c[0]);
            return p[0] + slope * (camera_level - c[0]);
        }
        if camera_level > c[n - 1] {
            let i = c.iter().rposition(|&v| v < c[n - 1]).unwrap_or(0);
            // On a flat top the run's start is the inverse of its level (see `inverse`).
            let top = c.partition_point(|&v| v < c[n - 1]);
            let slope = (p[top] - p[i]) / (c[n - 1] - c[i]);
            return p[top] + slope * (camera_level - c[n - 1]);
        }
        self.inverse(camera_level)
    }

    /// Pre-distorts a slide value: the projector level at which the camera sees the fraction
    /// `linear_level` (clamped to `[0, 1]`) of the way from the response at the lowest
    /// projector level to the response at the highest one. Slides passed through this give
    /// a camera signal linear in the intended value; exact for a projector-side response
    /// (`camera = ambient + k · P(projector)`) whatever the pixel's albedo. NaN stays NaN.
    pub fn predistort(&self, linear_level: f64) -> f64 {
        if linear_level.is_nan() {
            return f64::NAN;
        }
        let (c, n) = (&self.camera_levels, self.camera_levels.len());
        let target = c[0] + linear_level.clamp(0.0, 1.0) * (c[n - 1] - c[0]);
        self.inverse(target)
    }
}

/// Piecewise-linear `ys(x)` through `(xs, ys)`, `xs` non-decreasing with ≥ 2 entries; clamps
/// outside; on a run of equal `xs` takes the first point of the run.
fn interpolate(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    let n = xs.len();
    if x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        // First index of the last run of equal values, so a flat top maps to its start.
        let first = xs.partition_point(|&v| v < xs[n - 1]);
        return ys[first];
    }
    // xs[i - 1] < x <= xs[i] with i in 1..n.
    let i = xs.partition_point(|&v| v < x);
    let (x0, x1, y0, y1) = (xs[i - 1], xs[i], ys[i - 1], ys[i]);
    if x == x1 {
        return y1;
    }
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gamma() -> ResponseCurve {
        let p: Vec<f64> = (0..=32).map(|i| f64::from(i) / 32.0).collect();
        let c = p.iter().map(|v| v.powf(2.2)).collect();
        ResponseCurve::new(p, c).expect("monotone")
    }

    #[test]
    fn apply_and_inverse_interpolate_and_invert_each_other() {
        let curve = gamma();
        assert_eq!(curve.apply(0.5), 0.5_f64.powf(2.2));
        let mid = 0.5 * (0.5_f64.powf(2.2) + (17.0_f64 / 32.0).powf(2.2));
        assert!((curve.apply(16.5 / 32.0) - mid).abs() < 1e-15);
        for i in 0..=100 {
            let p = f64::from(i) / 100.0;
            assert!((curve.inverse(curve.apply(p)) - p).abs() < 1e-12, "{p}");
        }
        assert_eq!(curve.apply(-1.0), 0.0);
        assert_eq!(curve.apply(2.0), 1.0);
        assert!(curve.inverse(f64::NAN).is_nan());
    }

    #[test]
    fn linearise_extends_the_end_segments_and_predistort_linearises_the_curve() {
        // camera = 0.1 + 0.8 · p^2.2 on a 33-point table.
        let p: Vec<f64> = (0..=32).map(|i| f64::from(i) / 32.0).collect();
        let c: Vec<f64> = p.iter().map(|v| 0.1 + 0.8 * v.powf(2.2)).collect();
        let curve = ResponseCurve::new(p.clone(), c.clone()).expect("monotone");
        // Inside the table it is the inverse.
        for k in 0..=50 {
            let v = 0.1 + 0.8 * f64::from(k) / 50.0;
            assert_eq!(curve.linearise(v), curve.inverse(v));
        }
        // Below and above: along the end segments.
        let low = (p[1] - p[0]) / (c[1] - c[0]);
        assert!((curve.linearise(0.05) - (0.0 - low * 0.05)).abs() < 1e-12);
        let high = (p[32] - p[31]) / (c[32] - c[31]);
        assert!((curve.linearise(0.95) - (1.0 + high * 0.05)).abs() < 1e-12);
        assert!(curve.linearise(f64::NAN).is_nan());
        // Pre-distorted levels give a camera response linear in the intended value.
        for k in 0..=20 {
            let v = f64::from(k) / 20.0;
            let seen = curve.apply(curve.predistort(v));
            assert!((seen - (0.1 + 0.8 * v)).abs() < 1e-12, "{v}: {seen}");
        }
        assert_eq!(curve.predistort(-1.0), 0.0);
        assert_eq!(curve.predistort(2.0), 1.0);
    }

    #[test]
    fn linearise_past_a_flat_top_uses_the_last_rising_segment() {
        let curve =
            ResponseCurve::new(vec![0.0, 0.5, 0.8, 1.0], vec![0.2, 0.6, 0.9, 0.9]).expect("valid");
        // Last rising segment (0.5, 0.6) → (0.8, 0.9): slope 1, continued from (0.8, 0.9).
        assert!((curve.linearise(0.95) - 0.85).abs() < 1e-12);
        // First segment slope 0.5 / 0.4, continued below (0, 0.2).
        assert!((curve.linearise(0.1) - (-0.125)).abs() < 1e-12);
    }

    #[test]
    fn flat_runs_invert_to_their_start() {
        let curve =
            ResponseCurve::new(vec![0.0, 0.5, 0.8, 1.0], vec![0.0, 0.6, 0.9, 0.9]).expect("valid");
        assert_eq!(curve.inverse(0.9), 0.8);
        assert_eq!(curve.inverse(1.0), 0.8);
        assert!((curve.inverse(0.3) - 0.25).abs() < 1e-15);
    }

    #[test]
    fn rejects_non_monotone_non_finite_and_out_of_range_tables() {
        let err = |p: Vec<f64>, c: Vec<f64>| ResponseCurve::new(p, c).expect_err("invalid");
        assert!(matches!(
            err(vec![0.0, 0.5, 0.4], vec![0.0, 0.1, 0.2]),
            CalibrationError::BadResponse { .. }
        ));
        assert!(matches!(
            err(vec![0.0, 0.5, 1.0], vec![0.0, 0.3, 0.2]),
            CalibrationError::BadResponse { .. }
        ));
        assert!(matches!(
            err(vec![0.0, 0.5, 1.0], vec![0.0, f64::NAN, 1.0]),
            CalibrationError::NotFinite { field, .. } if field == "response.camera_levels[1]"
        ));
        assert!(matches!(
            err(vec![0.0, 1.5], vec![0.0, 1.0]),
            CalibrationError::BadResponse { .. }
        ));
        assert!(matches!(
            err(vec![0.0], vec![0.0]),
            CalibrationError::BadResponse { .. }
        ));
        assert!(matches!(
            err(vec![0.0, 1.0], vec![0.5, 0.5]),
            CalibrationError::BadResponse { .. }
        ));
        assert!(matches!(
            err(vec![0.0, 1.0], vec![0.5]),
            CalibrationError::BadResponse { .. }
        ));
    }

    #[test]
    fn json_shape_is_validated() {
        let curve: ResponseCurve = serde_json::from_str(
            r#"{"projector_levels": [0, 0.5, 1], "camera_levels": [0, 0.2, 1]}"#,
        )
        .expect("valid");
        assert_eq!(curve.apply(0.25), 0.1);
        assert!(
            serde_json::from_str::<ResponseCurve>(
                r#"{"projector_levels": [0, 1], "camera_levels": [1, 0]}"#
            )
            .is_err()
        );
        assert!(
            serde_json::from_str::<ResponseCurve>(
                r#"{"projector_levels": [0, 1], "camera_levels": [0, 1], "gamma": 2}"#
            )
            .is_err()
        );
    }
}
