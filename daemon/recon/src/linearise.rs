//! Radiometric linearisation of camera frames before decoding: every sample `c` becomes
//! `ResponseCurve::linearise(c)`, the projector level that would give it on the calibrated
//! rig (continued past the ramp's ends). This undoes a camera-side response (sensor gamma,
//! tone curve) exactly for every pixel whatever its albedo or ambient light, because it is
//! applied to the camera value itself; a projector-side response is better handled by
//! pre-distorting the slides (`rig_fringe::slides::predistort_slides`), which is exact there.

use rig_calibration::ResponseCurve;
use rig_fringe::GrayF32;

/// Table entries: one per 16-bit level, so 8-bit (`k / 255 = 257 k / 65535`) and 16-bit
/// frames hit entries exactly.
const LEVELS: usize = 65536;

/// A precomputed camera-level → linear-level table for one response curve.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLineariser {
    table: Vec<f32>,
}

impl FrameLineariser {
    /// Tabulates `curve.linearise` at the 65,536 levels `k / 65535`.
    pub fn new(curve: &ResponseCurve) -> Self {
        let scale = (LEVELS - 1) as f64;
        let table = (0..LEVELS)
            .map(|k| curve.linearise(k as f64 / scale) as f32)
            .collect();
        Self { table }
    }

    /// The linear level of one camera sample in `[0, 1]` (values outside are clamped to it;
    /// NaN stays NaN): exact at the 16-bit levels, linearly interpolated between them.
    pub fn apply(&self, camera_level: f32) -> f32 {
        if camera_level.is_nan() {
            return f32::NAN;
        }
        let scaled = camera_level.clamp(0.0, 1.0) * (LEVELS - 1) as f32;
        // In 0..=65535 after the clamp, so the cast is exact and in range.
        let i = (scaled as usize).min(LEVELS - 2);
        let t = scaled - i as f32;
        self.table[i] + t * (self.table[i + 1] - self.table[i])
    }

    /// A linearised copy of a frame.
    pub fn frame(&self, frame: &GrayF32) -> GrayF32 {
        let mut out = frame.clone();
        out.iter_mut().for_each(|v| *v = self.apply(*v));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undoes_a_camera_gamma_for_any_albedo_up_to_an_affine_map() {
        // Camera = (0.9 · projector)^(1/2.2), tabulated at 17 levels as a ramp would give.
        let p: Vec<f64> = (0..=16).map(|i| f64::from(i) / 16.0).collect();
        let c: Vec<f64> = p.iter().map(|v| (0.9 * v).powf(1.0 / 2.2)).collect();
        let lin = FrameLineariser::new(&ResponseCurve::new(p, c).expect("monotone"));
        // A pixel of another albedo and some ambient: irradiance 0.05 + 0.6 · s.
        // Linearised = (0.05 + 0.6 s) / 0.9 up to the table's piecewise-linear error.
        for k in 0..=20 {
            let s = f64::from(k) / 20.0;
            let camera = (0.05 + 0.6 * s).powf(1.0 / 2.2);
            let got = f64::from(lin.apply(camera as f32));
            let want = (0.05 + 0.6 * s) / 0.9;
            // Piecewise-linear interpolation of x^2.2 on 1/16-spaced knots in camera space:
            // ≤ 0.01 level near the top; 8-bit-level exactness is tested below.
            assert!((got - want).abs() < 0.01, "s {s}: {got} vs {want}");
        }
        assert!(lin.apply(f32::NAN).is_nan());
    }

    #[test]
    fn eight_bit_levels_hit_table_entries_exactly() {
        let curve = ResponseCurve::new(vec![0.0, 0.5, 1.0], vec![0.1, 0.3, 0.9]).expect("monotone");
        let lin = FrameLineariser::new(&curve);
        for k in 0..=255u32 {
            let c = k as f32 / 255.0;
            let exact = curve.linearise(f64::from(c)) as f32;
            assert!((lin.apply(c) - exact).abs() < 1e-6, "{k}");
        }
        // Between 16-bit levels, inside a straight segment: interpolation is exact up to f32
        // rounding.
        let frame = GrayF32::from_pixel(3, 2, image::Luma([0.2]));
        assert!(lin.frame(&frame).iter().all(|&v| (v - 0.25).abs() < 1e-5));
    }
}
