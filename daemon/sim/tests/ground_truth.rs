//! Ground truth and rendering of the simulated rig checked against analytic geometry.
// Helpers outside `#[test]` functions panic on setup failure like the tests themselves.
#![allow(clippy::expect_used)]

use nalgebra::{Point2, Point3, Rotation3, Vector3};
use rig_sim::{
    BitDepth, CameraSettings, FaceMesh, GrayF32, ProjectorSettings, RawFrame, Scene, SimRig,
};
use std::f64::consts::TAU;

/// A rig with a noiseless, blur-free, 16-bit camera (for exact comparisons).
fn ideal_rig() -> SimRig {
    let mut rig = SimRig::default_booth();
    rig.camera = CameraSettings {
        noise_dn: 0.0,
        psf_sigma_px: 0.0,
        bit_depth: BitDepth::Sixteen,
        ..CameraSettings::default()
    };
    rig
}

fn uniform_slide(v: f32) -> GrayF32 {
    GrayF32::from_pixel(1280, 1024, image::Luma([v]))
}

fn centre_ray(rig: &SimRig, x: u32, y: u32) -> Vector3<f64> {
    rig.calibration
        .camera
        .ray(Point2::new(f64::from(x), f64::from(y)))
        .expect("undistortion converges inside the image")
}

#[test]
fn fronto_parallel_plane_depth_is_the_plane_to_1e_6_mm() {
    let rig = ideal_rig();
    let geometry = rig.trace(&Scene::default_plane()).expect("trace");
    let gt = geometry.ground_truth();
    let seen = gt.camera_sees_surface.iter().filter(|&&s| s).count();
    // The 600 × 500 mm plane at 600 mm fills the whole 349 × 279 mm view.
    assert_eq!(seen, 1280 * 1024);
    for (i, (&z, &zm)) in gt.depth_mm.iter().zip(&gt.depth_mean_mm).enumerate() {
        assert!((z - 600.0).abs() < 1e-6, "pixel {i}: z = {z} mm");
        assert!((zm - 600.0).abs() < 1e-6, "pixel {i}: mean z = {zm} mm");
    }
    assert!(gt.edge.iter().all(|&e| !e));
}

#[test]
fn tilted_plane_depth_matches_ray_plane_intersection_to_1e_6_mm() {
    let rig = ideal_rig();
    let rotation = Rotation3::from_euler_angles(0.35, -0.5, 0.2);
    let scene = Scene::plane_at(620.0, rotation);
    let geometry = rig.trace(&scene).expect("trace");
    let gt = geometry.ground_truth();
    let normal = rotation * Vector3::z();
    let origin = Vector3::new(0.0, 0.0, 620.0);
    let mut checked = 0;
    for y in (0..1024).step_by(7) {
        for x in (0..1280).step_by(5) {
            let i = gt.index(x, y);
            if !gt.camera_sees_surface[i] {
                continue;
            }
            let r = centre_ray(&rig, x, y);
            // Ray z = 1, so the depth is the ray parameter.
            let z = normal.dot(&origin) / normal.dot(&r);
            assert!(
                (gt.depth_mm[i] - z).abs() < 1e-6,
                "({x}, {y}): {} vs {z} mm",
                gt.depth_mm[i]
            );
            checked += 1;
        }
    }
    assert!(checked > 30_000, "{checked}");
}

#[test]
fn sphere_depth_matches_the_analytic_sphere() {
    let rig = ideal_rig();
    let (centre, radius) = (Vector3::new(0.0, 0.0, 600.0), 80.0);
    let geometry = rig.trace(&Scene::default_sphere()).expect("trace");
    let gt = geometry.ground_truth();
    let mut seen = 0;
    let mut edges = 0;
    for y in 0..1024 {
        for x in 0..1280 {
            let i = gt.index(x, y);
            let r = centre_ray(&rig, x, y);
            // |t r − c|² = R²: nearest root.
            let a = r.norm_squared();
            let b = r.dot(&centre);
            let disc = b * b - a * (centre.norm_squared() - radius * radius);
            if gt.camera_sees_surface[i] {
                assert!(disc >= 0.0, "({x}, {y}) seen but the centre ray misses");
                let t = (b - disc.sqrt()) / a;
                assert!(
                    (gt.depth_mm[i] - t).abs() < 1e-6,
                    "({x}, {y}): {} vs {t}",
                    gt.depth_mm[i]
                );
                let p = Vector3::from(gt.point_mm[i]);
                assert!(((p - centre).norm() - radius).abs() < 1e-9);
                seen += 1;
            } else {
                assert!(gt.depth_mm[i].is_nan());
                edges += usize::from(gt.edge[i]);
            }
        }
    }
    // Disc of radius ≈ 2200 · 80 / 600 ≈ 293 px (slightly more: perspective), area ≈ 2.7e5 px.
    assert!((250_000..320_000).contains(&seen), "{seen} px");
    // The silhouette is about one pixel wide: 2π · 293 ≈ 1840 edge pixels.
    assert!((1_000..4_000).contains(&edges), "{edges} edge px");
}

#[test]
fn projector_coordinates_reproject_to_1e_6_px() {
    let rig = ideal_rig();
    let cal = &rig.calibration;
    for scene in [
        Scene::default_sphere(),
        Scene::plane_at(640.0, Rotation3::from_euler_angles(-0.2, 0.4, 0.0)),
        Scene::default_face().expect("face"),
    ] {
        let geometry = rig.trace(&scene).expect("trace");
        let gt = geometry.ground_truth();
        let mut checked = 0;
        for y in (0..1024).step_by(3) {
            for x in (0..1280).step_by(3) {
                let i = gt.index(x, y);
                if !gt.camera_sees_surface[i] {
                    continue;
                }
                let p = Point3::from(centre_ray(&rig, x, y) * gt.depth_mm[i]);
                let px = cal
                    .projector
                    .project(&cal.projector_from_camera.apply(&p))
                    .expect("in front of the projector");
                let err = ((px.x - gt.projector_x[i]).powi(2) + (px.y - gt.projector_y[i]).powi(2))
                    .sqrt();
                assert!(err < 1e-6, "({x}, {y}): {err} px");
                checked += 1;
            }
        }
        assert!(checked > 10_000, "{checked}");
    }
}

/// Möller–Trumbore written independently of the crate's BVH.
fn ray_triangle(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> Option<f64> {
    let (e1, e2) = (b - a, c - a);
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-14 {
        return None;
    }
    let s = o - a;
    let u = s.dot(&p) / det;
    let q = s.cross(&e1);
    let v = d.dot(&q) / det;
    let t = e2.dot(&q) / det;
    (u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0).then_some(t)
}

#[test]
fn face_ground_truth_lies_on_the_mesh_by_brute_force() {
    let rig = ideal_rig();
    let scene = Scene::default_face().expect("face");
    let Scene::Face {
        camera_from_mesh, ..
    } = &scene
    else {
        unreachable!()
    };
    let mesh = FaceMesh::embedded().expect("mesh");
    let geometry = rig.trace(&scene).expect("trace");
    let gt = geometry.ground_truth();
    let corners: Vec<[Vector3<f64>; 3]> = mesh
        .triangles
        .iter()
        .map(|t| t.map(|i| camera_from_mesh.apply(&mesh.positions[i as usize]).coords))
        .collect();
    let mut checked = 0;
    for y in (40..1024).step_by(61) {
        for x in (40..1280).step_by(47) {
            let i = gt.index(x, y);
            let r = centre_ray(&rig, x, y);
            let nearest = corners
                .iter()
                .filter_map(|[a, b, c]| ray_triangle(&Vector3::zeros(), &r, a, b, c))
                .min_by(f64::total_cmp);
            if gt.camera_sees_surface[i] {
                let t = nearest.expect("seen pixel's centre ray hits the mesh");
                assert!(
                    (gt.depth_mm[i] - t).abs() < 1e-6,
                    "({x}, {y}): {} vs {t} mm",
                    gt.depth_mm[i]
                );
                checked += 1;
            } else if !gt.edge[i] && gt.point_mm[i][0].is_nan() {
                // Not a hit at all or the inner side: either no triangle, or its facing is away.
                if let Some(t) = nearest {
                    let p = r * t;
                    assert!(p.z.is_finite());
                }
            }
        }
    }
    assert!(checked > 150, "{checked}");
}

#[test]
fn face_is_placed_nose_first_at_about_600_mm_and_fills_the_image() {
    let rig = SimRig::default_booth();
    let geometry = rig
        .trace(&Scene::default_face().expect("face"))
        .expect("trace");
    let gt = geometry.ground_truth();
    let seen: Vec<f64> = gt
        .depth_mm
        .iter()
        .copied()
        .filter(|z| z.is_finite())
        .collect();
    let nearest = seen.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((nearest - 560.0).abs() < 0.5, "nose tip at {nearest} mm");
    let mut sorted = seen.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!((580.0..660.0).contains(&median), "median depth {median} mm");
    // A face filling most of the image: over a third of the pixels measurable.
    let both = gt.both_see_count();
    assert!(both > 400_000, "both_see {both} px");
    // The nose shadows part of the face: seen but not lit.
    let shadowed = (0..gt.depth_mm.len())
        .filter(|&i| gt.camera_sees_surface[i] && !gt.projector_lights[i])
        .count();
    assert!(shadowed > 2_000, "{shadowed} shadowed px");
}

#[test]
fn a_pixel_the_projector_cannot_see_is_unlit() {
    let mut rig = ideal_rig();
    rig.projector.black_level = 0.02;
    let geometry = rig
        .trace(&Scene::default_face().expect("face"))
        .expect("trace");
    let gt = geometry.ground_truth();
    let (cam, proj) = (rig.camera, rig.projector);
    let white = geometry.irradiance(&uniform_slide(1.0), &cam, &proj);
    let black = geometry.irradiance(&uniform_slide(0.0), &cam, &proj);
    // In a dark room, only projector light is left.
    let dark_room = CameraSettings {
        ambient: 0.0,
        ..cam
    };
    let projector_only = geometry.irradiance(&uniform_slide(1.0), &dark_room, &proj);
    let mut shadowed = 0;
    let mut lit = 0;
    for i in 0..white.len() {
        if !gt.camera_sees_surface[i] {
            continue;
        }
        if gt.projector_lights[i] {
            // Lit (possibly at grazing incidence): full white adds light.
            assert!(
                white[i] > black[i] && projector_only[i] > 0.0,
                "pixel {i}: {} vs {}",
                white[i],
                black[i]
            );
            lit += 1;
        } else if gt.point_mm[i][2].is_finite() {
            let p = Point3::from(gt.point_mm[i]);
            if !projector_blocked(&rig, &p) {
                continue;
            }
            // The centre point is geometrically shadowed (checked by brute force below); if
            // no subsample gets light, not even the projector's black level reaches the pixel.
            if projector_only[i] == 0.0 {
                assert_eq!(white[i], black[i], "pixel {i}");
                shadowed += 1;
            }
        }
    }
    assert!(
        shadowed > 1_000 && lit > 100_000,
        "{shadowed} shadowed, {lit} lit"
    );
}

/// True when the segment from the projector centre to `p` crosses the face mesh before `p`
/// (brute force over a coarse subset is too weak, so this uses every triangle).
fn projector_blocked(rig: &SimRig, p: &Point3<f64>) -> bool {
    use std::sync::OnceLock;
    static CORNERS: OnceLock<Vec<[Vector3<f64>; 3]>> = OnceLock::new();
    let corners = CORNERS.get_or_init(|| {
        let scene = Scene::default_face().expect("face");
        let Scene::Face {
            camera_from_mesh, ..
        } = scene
        else {
            unreachable!()
        };
        let mesh = FaceMesh::embedded().expect("mesh");
        mesh.triangles
            .iter()
            .map(|t| t.map(|i| camera_from_mesh.apply(&mesh.positions[i as usize]).coords))
            .collect()
    });
    let o = rig.projector_centre_in_camera().coords;
    let d = p.coords - o;
    corners
        .iter()
        .filter_map(|[a, b, c]| ray_triangle(&o, &d, a, b, c))
        .any(|t| t < 1.0 - 1e-7)
}

#[test]
fn frames_are_deterministic_by_seed() {
    let rig = SimRig::default_booth();
    let geometry = rig.trace(&Scene::default_sphere()).expect("trace");
    let slide = uniform_slide(0.6);
    let a = geometry.capture(&slide, 7);
    let b = geometry.capture(&slide, 7);
    let c = geometry.capture(&slide, 8);
    assert_eq!(a, b);
    assert_ne!(a.raw, c.raw);
    assert_eq!(a.clean, c.clean);
}

#[test]
fn noise_sigma_on_a_flat_patch_matches_the_setting_within_10_percent() {
    for (bits, sigma_dn) in [(BitDepth::Eight, 2.0), (BitDepth::Sixteen, 300.0)] {
        let mut rig = SimRig::default_booth();
        rig.camera.bit_depth = bits;
        rig.camera.noise_dn = sigma_dn;
        let geometry = rig.trace(&Scene::default_plane()).expect("trace");
        let frame = geometry.capture(&uniform_slide(0.5), 42);
        let full = bits.full_scale();
        let (mut sum, mut sum2, mut n) = (0.0, 0.0, 0.0);
        for y in 400..600 {
            for x in 500..800 {
                let d = f64::from(
                    frame.normalized.get_pixel(x, y).0[0] - frame.clean.get_pixel(x, y).0[0],
                ) * full;
                sum += d;
                sum2 += d * d;
                n += 1.0;
            }
        }
        let mean = sum / n;
        let sigma = (sum2 / n - mean * mean).sqrt();
        assert!(
            (sigma - sigma_dn).abs() < 0.1 * sigma_dn,
            "{bits:?}: σ = {sigma} DN, want {sigma_dn}"
        );
        assert!(mean.abs() < 0.05 * sigma_dn, "{bits:?}: mean {mean}");
    }
}

#[test]
fn board_corners_are_the_exact_projections_and_look_like_corners() {
    let rig = SimRig::default_booth();
    let (cols, rows, square) = (9, 6, 25.0);
    let rotation = Rotation3::from_euler_angles(0.25, -0.35, 0.1);
    let pose = Scene::board_pose(cols, rows, square, 620.0, rotation);
    let geometry = rig
        .trace(&Scene::board(cols, rows, square, pose))
        .expect("trace");
    let gt = geometry.ground_truth();
    let corners = gt.board_corners_px.as_ref().expect("board corners");
    assert_eq!(corners.len(), (cols * rows) as usize);
    let frame = geometry.capture(&uniform_slide(1.0), 0);
    let img = &frame.clean;
    let cam = &rig.calibration.camera;
    for j in 0..rows {
        for i in 0..cols {
            let k = (j * cols + i) as usize;
            let in_board = Point3::new(f64::from(i) * square, f64::from(j) * square, 0.0);
            let in_camera = pose.apply(&in_board);
            let px = cam.project(&in_camera).expect("in front");
            assert!((px.x - corners[k][0]).abs() < 1e-9 && (px.y - corners[k][1]).abs() < 1e-9);
            // The ray through the reported pixel meets the board at the corner (1e-6 mm).
            let r = cam
                .ray(Point2::new(corners[k][0], corners[k][1]))
                .expect("ray");
            let n = rotation * Vector3::z();
            let t = n.dot(&pose.translation_mm) / n.dot(&r);
            assert!((r * t - in_camera.coords).norm() < 1e-6);
            // Diagonal neighbours 4 px away: same colour across the corner, opposite colour
            // along the other diagonal.
            let at = |dx: f64, dy: f64| {
                img.get_pixel((px.x + dx).round() as u32, (px.y + dy).round() as u32)
                    .0[0]
            };
            let (a, b, c, d) = (at(-4.0, -4.0), at(4.0, 4.0), at(4.0, -4.0), at(-4.0, 4.0));
            let contrast = (a.min(b) - c.max(d)).max(c.min(d) - a.max(b));
            assert!(contrast > 0.3, "corner ({i}, {j}) at {px}: {a} {b} {c} {d}");
        }
    }
    assert!(
        gt.board_corners_projector_px
            .as_ref()
            .is_some_and(|p| p.len() == corners.len())
    );
}

#[test]
fn fringe_on_a_plane_has_the_projector_phase() {
    let rig = ideal_rig();
    let scene = Scene::plane_at(600.0, Rotation3::from_euler_angles(0.1, 0.3, 0.0));
    let geometry = rig.trace(&scene).expect("trace");
    let gt = geometry.ground_truth();
    let period = 20.0;
    let steps = 4;
    let frames: Vec<GrayF32> = (0..steps)
        .map(|k| {
            let shift = TAU * f64::from(k) / f64::from(steps);
            let slide = GrayF32::from_fn(1280, 1024, |x, _| {
                image::Luma([(0.5 + 0.5 * (TAU * f64::from(x) / period - shift).cos()) as f32])
            });
            geometry.capture(&slide, 0).normalized
        })
        .collect();
    let (mut sum2, mut n, mut worst) = (0.0, 0.0, 0.0f64);
    for y in (0..1024).step_by(2) {
        for x in (0..1280).step_by(2) {
            let i = gt.index(x, y);
            if !gt.both_see[i] {
                continue;
            }
            let (mut s, mut c) = (0.0, 0.0);
            for (k, f) in frames.iter().enumerate() {
                let shift = TAU * k as f64 / f64::from(steps);
                let v = f64::from(f.get_pixel(x, y).0[0]);
                s += v * shift.sin();
                c += v * shift.cos();
            }
            let measured = s.atan2(c);
            let expected = TAU * gt.projector_x[i] / period;
            let err = (measured - expected + TAU * 0.5).rem_euclid(TAU) - TAU * 0.5;
            sum2 += err * err;
            n += 1.0;
            worst = worst.max(err.abs());
        }
    }
    let rms = (sum2 / n).sqrt();
    assert!(n > 50_000.0, "{n} px");
    // 0.01 rad is 0.03 projector px at λ = 20.
    assert!(
        rms < 0.005 && worst < 0.02,
        "phase error rms {rms} rad, worst {worst} rad"
    );
}

#[test]
fn raw_frame_matches_normalized_and_saturates_by_clipping() {
    let mut rig = SimRig::default_booth();
    rig.projector.gain = 3.0;
    let geometry = rig.trace(&Scene::default_plane()).expect("trace");
    let frame = geometry.capture(&uniform_slide(1.0), 3);
    let RawFrame::Gray8(raw) = &frame.raw else {
        panic!("8-bit by default")
    };
    for (r, n) in raw.pixels().zip(frame.normalized.pixels()) {
        assert_eq!(f32::from(r.0[0]) / 255.0, n.0[0]);
    }
    assert!(
        raw.pixels().all(|p| p.0[0] == 255),
        "over-exposed plane clips at 255"
    );
}

#[test]
fn camera_response_projector_gamma_and_black_level_follow_their_definitions() {
    let rig = ideal_rig();
    let geometry = rig.trace(&Scene::default_sphere()).expect("trace");
    let (cam, proj) = (rig.camera, rig.projector);
    // Camera response: the clean output is the linear output to the power 1/γ, pixel by
    // pixel (the PSF acts on irradiance, before the response).
    let blurred = CameraSettings {
        psf_sigma_px: 0.7,
        ..cam
    };
    let gamma_camera = CameraSettings {
        response_gamma: 2.2,
        ..blurred
    };
    let slide = uniform_slide(0.7);
    let linear = geometry
        .capture_with(&slide, 0, &blurred, &proj)
        .expect("valid settings");
    let encoded = geometry
        .capture_with(&slide, 0, &gamma_camera, &proj)
        .expect("valid settings");
    let mut compared = 0;
    for (l, e) in linear.clean.pixels().zip(encoded.clean.pixels()) {
        let (l, e) = (f64::from(l.0[0]), f64::from(e.0[0]));
        if l > 0.01 && l < 0.99 {
            assert!((l.powf(1.0 / 2.2) - e).abs() < 1e-5, "{l} -> {e}");
            compared += 1;
        }
    }
    assert!(compared > 200_000, "{compared}");

    // Projector gamma: slide v under gamma 2.2 emits what slide v^2.2 emits when linear.
    let dark = CameraSettings {
        ambient: 0.0,
        ..cam
    };
    let gamma_projector = ProjectorSettings { gamma: 2.2, ..proj };
    let a = geometry.irradiance(&uniform_slide(0.5), &dark, &gamma_projector);
    let b = geometry.irradiance(&uniform_slide(0.5f32.powf(2.2)), &dark, &proj);
    let white = geometry.irradiance(&uniform_slide(1.0), &dark, &proj);
    let mut lit = 0;
    for i in 0..a.len() {
        assert!(
            (a[i] - b[i]).abs() <= 1e-6 * white[i].max(1e-3),
            "pixel {i}: {} vs {}",
            a[i],
            b[i]
        );
        lit += usize::from(white[i] > 0.0);
    }
    assert!(lit > 200_000, "{lit}");

    // Black level: slide 0 emits `black` times full white.
    let black_level = ProjectorSettings {
        black_level: 0.03,
        ..proj
    };
    let black = geometry.irradiance(&uniform_slide(0.0), &dark, &black_level);
    for i in 0..black.len() {
        assert!(
            (black[i] - 0.03 * white[i]).abs() <= 1e-6 * white[i].max(1e-3),
            "pixel {i}"
        );
    }
}

/// The seed pattern's marker band (projector column 480) must fall mid-face, not on the
/// shoulder or the head's edge: the projector's principal point is off-centre (cx 511, an
/// offset-lens projector) for that. Predicted: nose tip ≈ column 470, median over the head
/// rows ≈ 509 (both see, rows above 800).
#[test]
fn marker_column_480_falls_mid_face() {
    let rig = SimRig::default_booth();
    let geometry = rig
        .trace(&Scene::default_face().expect("face"))
        .expect("trace");
    let gt = geometry.ground_truth();
    let w = gt.width as usize;
    // The nose tip is on the camera's optical axis.
    let (cx, cy) = (
        rig.calibration.camera.cx.round() as usize,
        rig.calibration.camera.cy.round() as usize,
    );
    let nose = gt.projector_x[cy * w + cx];
    let mut head: Vec<f64> = (0..gt.depth_mm.len())
        .filter(|&i| gt.both_see[i] && i / w < 800)
        .map(|i| gt.projector_x[i])
        .collect();
    head.sort_by(f64::total_cmp);
    let median = head[head.len() / 2];
    eprintln!("nose tip at projector column {nose:.1}, head median {median:.1}");
    assert!((460.0..490.0).contains(&nose), "nose tip at column {nose}");
    assert!(
        (480.0..530.0).contains(&median),
        "head median column {median}"
    );
    // On the nose's row the band (480 ± 10) lies well inside the face, not at its edge.
    let row: Vec<usize> = (0..w).filter(|&x| gt.both_see[cy * w + x]).collect();
    let band: Vec<usize> = row
        .iter()
        .copied()
        .filter(|&x| (gt.projector_x[cy * w + x] - 480.0).abs() < 10.0)
        .collect();
    let (first, last) = (row[0], row[row.len() - 1]);
    assert!(!band.is_empty(), "band not on the nose row");
    assert!(
        band[0] > first + 100 && band[band.len() - 1] + 100 < last,
        "band at x {}..{} on a face row spanning {first}..{last}",
        band[0],
        band[band.len() - 1]
    );
}
