//! Which lens parameters a calibration estimates, and the mapping between a lens
//! ([`Intrinsics`]) and the vector of free parameters the solver moves.

use rig_calibration::{Distortion, Intrinsics};
use serde::{Deserialize, Serialize};

/// Where the principal point comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "kebab-case")]
pub enum PrincipalPoint {
    /// Estimated.
    Free,
    /// Fixed at the image centre ((W−1)/2, (H−1)/2) (OpenCV `FIX_PRINCIPAL_POINT` with the
    /// default initial guess).
    FixedAtCentre,
    /// Fixed at the given pixel.
    Fixed {
        /// Principal point x, px.
        cx: f64,
        /// Principal point y, px.
        cy: f64,
    },
}

/// Constraints on a lens model during calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LensConstraints {
    /// `Some(r)`: `fy = r · fx` is imposed (`Some(1.0)` for square pixels, as OpenCV's
    /// `FIX_ASPECT_RATIO` with a unit initial ratio). `None`: fx and fy are free.
    pub fixed_aspect_ratio: Option<f64>,
    /// Principal point handling.
    pub principal_point: PrincipalPoint,
    /// Skew fixed at 0 (true) or estimated.
    pub zero_skew: bool,
    /// Which of `[k1, k2, p1, p2, k3]` are estimated; the others stay 0.
    pub free_distortion: [bool; 5],
}

impl Default for LensConstraints {
    /// fx, fy, cx, cy free, zero skew, k1 k2 p1 p2 free, k3 fixed at 0 (k3 is only worth
    /// freeing for wide-angle lenses with many well-spread views).
    fn default() -> Self {
        Self {
            fixed_aspect_ratio: None,
            principal_point: PrincipalPoint::Free,
            zero_skew: true,
            free_distortion: [true, true, true, true, false],
        }
    }
}

impl LensConstraints {
    /// SLStudio's camera model: fx = fy, principal point at the centre, only k1 free.
    pub fn slstudio_camera() -> Self {
        Self {
            fixed_aspect_ratio: Some(1.0),
            principal_point: PrincipalPoint::FixedAtCentre,
            zero_skew: true,
            free_distortion: [true, false, false, false, false],
        }
    }

    /// SLStudio's projector model: fx = fy, principal point free, only k1 free.
    pub fn slstudio_projector() -> Self {
        Self {
            fixed_aspect_ratio: Some(1.0),
            principal_point: PrincipalPoint::Free,
            zero_skew: true,
            free_distortion: [true, false, false, false, false],
        }
    }

    /// The fixed principal point for an image of the given size, if any.
    pub fn fixed_centre(&self, width: u32, height: u32) -> Option<(f64, f64)> {
        match self.principal_point {
            PrincipalPoint::Free => None,
            PrincipalPoint::FixedAtCentre => Some((
                (f64::from(width) - 1.0) / 2.0,
                (f64::from(height) - 1.0) / 2.0,
            )),
            PrincipalPoint::Fixed { cx, cy } => Some((cx, cy)),
        }
    }

    /// Checks the numbers in the constraints.
    pub(crate) fn validate(&self) -> Result<(), String> {
        if let Some(r) = self.fixed_aspect_ratio
            && !(r.is_finite() && r > 0.0)
        {
            return Err(format!("fixed aspect ratio {r} must be positive"));
        }
        if let PrincipalPoint::Fixed { cx, cy } = self.principal_point
            && !(cx.is_finite() && cy.is_finite())
        {
            return Err("fixed principal point must be finite".into());
        }
        Ok(())
    }
}

const DISTORTION_NAMES: [&str; 5] = ["k1", "k2", "p1", "p2", "k3"];

/// Maps a lens to and from its free parameters under constraints.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LensParameterisation {
    pub constraints: LensConstraints,
    /// The lens providing the values of fixed parameters and the image size.
    pub base: Intrinsics,
}

impl LensParameterisation {
    pub fn new(constraints: LensConstraints, base: Intrinsics) -> Self {
        let mut base = base;
        if let Some((cx, cy)) = constraints.fixed_centre(base.width, base.height) {
            base.cx = cx;
            base.cy = cy;
        }
        if let Some(r) = constraints.fixed_aspect_ratio {
            base.fy = r * base.fx;
        }
        if constraints.zero_skew {
            base.skew = 0.0;
        }
        let mut d: [f64; 5] = base.distortion.into();
        for (k, free) in constraints.free_distortion.iter().enumerate() {
            if !free {
                d[k] = 0.0;
            }
        }
        base.distortion = Distortion::from(d);
        Self { constraints, base }
    }

    /// Names of the free parameters in order.
    pub fn names(&self) -> Vec<&'static str> {
        let c = &self.constraints;
        let mut n = Vec::new();
        if c.fixed_aspect_ratio.is_some() {
            n.push("f");
        } else {
            n.push("fx");
            n.push("fy");
        }
        if c.fixed_centre(self.base.width, self.base.height).is_none() {
            n.push("cx");
            n.push("cy");
        }
        if !c.zero_skew {
            n.push("skew");
        }
        for (k, free) in c.free_distortion.iter().enumerate() {
            if *free {
                n.push(DISTORTION_NAMES[k]);
            }
        }
        n
    }

    pub fn len(&self) -> usize {
        self.names().len()
    }

    pub fn params_of(&self, lens: &Intrinsics) -> Vec<f64> {
        let c = &self.constraints;
        let mut p = vec![lens.fx];
        if c.fixed_aspect_ratio.is_none() {
            p.push(lens.fy);
        }
        if c.fixed_centre(self.base.width, self.base.height).is_none() {
            p.push(lens.cx);
            p.push(lens.cy);
        }
        if !c.zero_skew {
            p.push(lens.skew);
        }
        let d: [f64; 5] = lens.distortion.into();
        for (k, free) in c.free_distortion.iter().enumerate() {
            if *free {
                p.push(d[k]);
            }
        }
        p
    }

    pub fn lens_from(&self, p: &[f64]) -> Intrinsics {
        let c = &self.constraints;
        let mut lens = self.base;
        let mut i = 0;
        let mut next = || {
            let v = p[i];
            i += 1;
            v
        };
        lens.fx = next();
        lens.fy = match c.fixed_aspect_ratio {
            Some(r) => r * lens.fx,
            None => next(),
        };
        if c.fixed_centre(self.base.width, self.base.height).is_none() {
            lens.cx = next();
            lens.cy = next();
        }
        if !c.zero_skew {
            lens.skew = next();
        }
        let mut d: [f64; 5] = self.base.distortion.into();
        for (k, free) in c.free_distortion.iter().enumerate() {
            if *free {
                d[k] = next();
            }
        }
        lens.distortion = Distortion::from(d);
        lens
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_round_trip_under_constraints() {
        let lens = Intrinsics {
            width: 100,
            height: 80,
            fx: 500.0,
            fy: 500.0,
            cx: 49.5,
            cy: 39.5,
            skew: 0.0,
            distortion: Distortion {
                k1: -0.1,
                ..Distortion::NONE
            },
        };
        for c in [
            LensConstraints::default(),
            LensConstraints::slstudio_camera(),
            LensConstraints::slstudio_projector(),
        ] {
            let p = LensParameterisation::new(c, lens);
            let v = p.params_of(&lens);
            assert_eq!(v.len(), p.names().len());
            assert_eq!(p.lens_from(&v), lens);
        }
        assert_eq!(
            LensParameterisation::new(LensConstraints::slstudio_camera(), lens).names(),
            vec!["f", "k1"]
        );
    }
}
