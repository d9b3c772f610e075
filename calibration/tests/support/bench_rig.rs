//! The rig the triangulation benchmark (`benches/triangulate.rs`) and the CPU-time report
//! (`tests/cpu_times.rs`) both measure: a 1280×1024 camera with Brown–Conrady distortion, a
//! 1280×800 projector ~200 mm to the side, `projector_distortion` as given. One definition so
//! the two sets of figures in docs/NOTES.md are of the same rig.

use nalgebra::{Rotation3, Vector3};
use rig_calibration::{Calibration, Distortion, Intrinsics, RigidTransform};

/// The benchmark rig with `projector_distortion`.
pub fn calibration(projector_distortion: Distortion) -> Calibration {
    Calibration {
        camera: Intrinsics {
            width: 1280,
            height: 1024,
            fx: 1500.0,
            fy: 1500.0,
            cx: 639.5,
            cy: 511.5,
            skew: 0.0,
            distortion: Distortion {
                k1: -0.1,
                k2: 0.05,
                p1: 0.0005,
                p2: -0.0003,
                k3: 0.0,
            },
        },
        projector: Intrinsics {
            width: 1280,
            height: 800,
            fx: 1800.0,
            fy: 1800.0,
            cx: 640.0,
            cy: 780.0,
            skew: 0.0,
            distortion: projector_distortion,
        },
        projector_from_camera: RigidTransform {
            rotation: Rotation3::from_euler_angles(0.02, 0.25, 0.01),
            translation_mm: Vector3::new(-180.0, 5.0, 30.0),
        },
    }
}
