//! Branch-light scalar helpers of the phase-shift decoder (rounding, wrapping, `atan2` in
//! turns), written so that the loops calling them vectorise.

/// Rounds to the nearest integer (ties to even) for |x| < 2²²; NaN stays NaN. Unlike
/// `f32::round` this compiles to two additions on baseline x86-64, so loops vectorise.
#[inline]
pub(super) fn round_nearest(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³
    (x + MAGIC) - MAGIC
}

/// Wraps a phase in turns into `[0, 1)`.
#[inline]
pub(super) fn wrap_turns(t: f32) -> f32 {
    let nearest = round_nearest(t);
    let floor = if nearest > t { nearest - 1.0 } else { nearest };
    let r = t - floor;
    // `t - floor(t)` can round up to exactly 1.0 for tiny negative t.
    if r >= 1.0 { 0.0 } else { r }
}

/// `atan2(y, x)` in turns, in `[0, 1)`: a branch-light polynomial approximation (absolute error
/// below 1e-8 turns ≈ 6e-8 rad in exact arithmetic; `f32` rounding dominates), so that the
/// loop vectorises. NaN in → NaN out; `(0, 0)` gives 0.
#[inline]
pub(super) fn atan2_turns(y: f32, x: f32) -> f32 {
    // Minimax-style fit of atan(a)/a as a polynomial in a² on a ∈ [0, 1] (fitted for rigd).
    const C: [f32; 8] = [
        0.999_999_3,
        -0.333_298_6,
        0.199_465_57,
        -0.139_085_73,
        0.096_420_39,
        -0.055_910_055,
        0.021_861_339,
        -0.004_054_113,
    ];
    let ax = x.abs();
    let ay = y.abs();
    let hi = ax.max(ay);
    let lo = ax.min(ay);
    let a = if hi > 0.0 { lo / hi } else { 0.0 };
    let s = a * a;
    let poly = C[0]
        + s * (C[1] + s * (C[2] + s * (C[3] + s * (C[4] + s * (C[5] + s * (C[6] + s * C[7]))))));
    let mut r = a * poly * (1.0 / std::f32::consts::TAU);
    if ay > ax {
        r = 0.25 - r;
    }
    if x < 0.0 {
        r = 0.5 - r;
    }
    if y < 0.0 {
        r = 1.0 - r;
    }
    let r = if r >= 1.0 { 0.0 } else { r };
    // Written as a select, not an early return, so that the caller's loop vectorises.
    if x.is_nan() | y.is_nan() { f32::NAN } else { r }
}

/// `(sin, cos)` of the angle `x` turns (`2π x` rad): polynomials on the half angle and the
/// double-angle formulas (absolute error below 1e-6; `f32` rounding dominates), branch-free
/// so that the loop vectorises. NaN in → NaN out.
#[inline]
pub(super) fn sin_cos_turns(x: f32) -> (f32, f32) {
    // Half angle y = π (x − round(x)) ∈ [−π/2, π/2].
    let y = std::f32::consts::PI * (x - round_nearest(x));
    let y2 = y * y;
    // Taylor series to y¹¹ and y¹² (truncation below 6e-8 on [−π/2, π/2]).
    let sin_half = y
        * (1.0
            + y2 * (-1.0 / 6.0
                + y2 * (1.0 / 120.0
                    + y2 * (-1.0 / 5040.0 + y2 * (1.0 / 362_880.0 + y2 * (-1.0 / 39_916_800.0))))));
    let cos_half = 1.0
        + y2 * (-0.5
            + y2 * (1.0 / 24.0
                + y2 * (-1.0 / 720.0
                    + y2 * (1.0 / 40_320.0
                        + y2 * (-1.0 / 3_628_800.0 + y2 * (1.0 / 479_001_600.0))))));
    (2.0 * sin_half * cos_half, 1.0 - 2.0 * sin_half * sin_half)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sin_cos_turns_matches_std() {
        let mut worst = 0.0f32;
        for i in -40_000..40_000 {
            let x = i as f32 / 10_000.0;
            let (s, c) = sin_cos_turns(x);
            let (es, ec) = (std::f32::consts::TAU * x).sin_cos();
            worst = worst.max((s - es).abs()).max((c - ec).abs());
        }
        // Tolerance 2e-6 (of a unit phasor) over ±4 turns.
        assert!(worst < 2e-6, "worst {worst}");
        assert!(sin_cos_turns(f32::NAN).0.is_nan());
    }

    #[test]
    fn atan2_turns_matches_std_everywhere() {
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            let a = f64::from(i) / 20_000.0 * std::f64::consts::TAU;
            for r in [1e-3f64, 0.3, 7.0] {
                let (y, x) = ((a.sin() * r) as f32, (a.cos() * r) as f32);
                let exact = f64::from(y)
                    .atan2(f64::from(x))
                    .rem_euclid(std::f64::consts::TAU)
                    / std::f64::consts::TAU;
                let got = f64::from(atan2_turns(y, x));
                assert!((0.0..1.0).contains(&got));
                let mut d = (got - exact).abs();
                d = d.min(1.0 - d);
                worst = worst.max(d);
            }
        }
        // Tolerance in turns: 2e-7 turns = 1.3e-6 rad.
        assert!(worst < 2e-7, "worst {worst} turns");
        assert_eq!(atan2_turns(0.0, 0.0), 0.0);
        assert!(atan2_turns(f32::NAN, 1.0).is_nan());
    }
}
