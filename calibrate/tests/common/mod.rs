//! Test bench: a minimal synthetic rig (area-sampled checkerboard through the full lens model,
//! projector phase-shift slides lit onto the board, noise and 8-bit quantisation), random
//! board poses, and a plain phase-shift decoder for test input.
#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::too_many_arguments,
    missing_docs
)]

use nalgebra::{Point2, Point3, Rotation3, Vector2, Vector3};
use rig_calibrate::BoardSpec;
use rig_calibration::{Distortion, Intrinsics, RigidTransform};
use rig_fringe::{
    Axis, Codec, GrayF32, PatternDescription, PhaseShiftAxis, PhaseShiftPattern, ProjectorSize,
};

/// A calibration sequence for `projector`: 4-step phase shift along columns (32 periods + a
/// one-period cue), then rows (`row_periods` + a cue), with a white frame first if asked.
pub fn calibration_pattern(
    projector: &Intrinsics,
    row_periods: f64,
    white_frame: bool,
) -> PatternDescription {
    let mut ps = PhaseShiftPattern::new(vec![
        PhaseShiftAxis {
            axis: Axis::Columns,
            steps: 4,
            periods_across: vec![32.0, 1.0],
        },
        PhaseShiftAxis {
            axis: Axis::Rows,
            steps: 4,
            periods_across: vec![row_periods, 1.0],
        },
    ]);
    ps.white_frame = white_frame;
    PatternDescription::new(
        ProjectorSize {
            width: projector.width,
            height: projector.height,
        },
        Codec::PhaseShift(ps),
    )
}

/// SplitMix64 + Box–Muller: deterministic test randomness.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
    pub fn gauss(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

pub fn camera_1280() -> Intrinsics {
    Intrinsics {
        width: 1280,
        height: 1024,
        fx: 1600.0,
        fy: 1602.0,
        cx: 645.3,
        cy: 508.6,
        skew: 0.0,
        distortion: Distortion {
            k1: -0.12,
            k2: 0.09,
            p1: 0.0006,
            p2: -0.0004,
            k3: 0.0,
        },
    }
}

pub fn projector_1280() -> Intrinsics {
    Intrinsics {
        width: 1280,
        height: 800,
        fx: 1450.0,
        fy: 1450.0,
        cx: 652.0,
        cy: 600.0,
        skew: 0.0,
        distortion: Distortion {
            k1: -0.03,
            ..Distortion::NONE
        },
    }
}

/// Projector 150 mm to the camera's right and 40 mm below, turned 14° towards it.
pub fn projector_from_camera() -> RigidTransform {
    let rotation = Rotation3::from_euler_angles(0.03, 0.245, 0.02);
    // Projector centre at (150, 40, 5) in camera frame: t = −R·C.
    let centre = Vector3::new(150.0, 40.0, 5.0);
    RigidTransform {
        rotation,
        translation_mm: -(rotation * centre),
    }
}

/// Pixel-corner ray grid of a lens ((W+1)×(H+1) directions with z = 1).
pub struct RayGrid {
    pub w: usize,
    pub h: usize,
    pub rays: Vec<Vector2<f64>>,
}

impl RayGrid {
    pub fn new(lens: &Intrinsics) -> Self {
        let (w, h) = (lens.width as usize, lens.height as usize);
        let mut rays = Vec::with_capacity((w + 1) * (h + 1));
        for y in 0..=h {
            for x in 0..=w {
                let px = Point2::new(x as f64 - 0.5, y as f64 - 0.5);
                let n = lens
                    .normalized_from_pixel(px)
                    .unwrap_or_else(|| lens.distorted_from_pixel(px));
                rays.push(n);
            }
        }
        Self { w, h, rays }
    }
    fn at(&self, x: usize, y: usize) -> Vector2<f64> {
        self.rays[y * (self.w + 1) + x]
    }
}

/// What the board looks like.
#[derive(Clone, Copy)]
pub struct Look {
    pub black: f64,
    pub white: f64,
    pub background: f64,
    /// White margin around the squares, in squares.
    pub margin_squares: f64,
    /// Illumination gain = 1 + gradient·(x/W − 0.5) + vignette·r².
    pub gradient: f64,
    pub vignette: f64,
}

impl Default for Look {
    fn default() -> Self {
        Self {
            black: 0.08,
            white: 0.85,
            background: 0.35,
            margin_squares: 0.8,
            gradient: 0.0,
            vignette: 0.0,
        }
    }
}

fn albedo(board: &BoardSpec, look: &Look, bx: f64, by: f64) -> f64 {
    let s = board.square_mm;
    let i = (bx / s).floor() as i64 + 1;
    let j = (by / s).floor() as i64 + 1;
    let (c, r) = (i64::from(board.cols), i64::from(board.rows));
    if (0..=c).contains(&i) && (0..=r).contains(&j) {
        if (i + j) % 2 == 0 {
            look.black
        } else {
            look.white
        }
    } else {
        let m = look.margin_squares * s;
        if bx >= -s - m && bx <= c as f64 * s + m && by >= -s - m && by <= r as f64 * s + m {
            look.white
        } else {
            look.background
        }
    }
}

/// Board coordinates (mm) where the ray `(n, 1)` meets the board, or None.
fn hit(t: &RigidTransform, n: Vector2<f64>) -> Option<Point2<f64>> {
    let normal = t.rotation * Vector3::z();
    let d = normal.dot(&t.translation_mm);
    let ray = Vector3::new(n.x, n.y, 1.0);
    let den = normal.dot(&ray);
    if den.abs() < 1e-12 {
        return None;
    }
    let s = d / den;
    if s <= 0.0 {
        return None;
    }
    let p = ray * s;
    let b = t.rotation.inverse() * (p - t.translation_mm);
    Some(Point2::new(b.x, b.y))
}

/// Renders the board's albedo × illumination per pixel (area sampled 4×4), values in [0, 1].
pub fn render_albedo(
    grid: &RayGrid,
    board: &BoardSpec,
    camera_from_board: &RigidTransform,
    look: &Look,
) -> Vec<f64> {
    let (w, h) = (grid.w, grid.h);
    let mut out = vec![look.background; w * h];
    const S: usize = 4;
    for y in 0..h {
        for x in 0..w {
            let corners = [
                hit(camera_from_board, grid.at(x, y)),
                hit(camera_from_board, grid.at(x + 1, y)),
                hit(camera_from_board, grid.at(x, y + 1)),
                hit(camera_from_board, grid.at(x + 1, y + 1)),
            ];
            let [Some(a), Some(b), Some(c), Some(d)] = corners else {
                continue;
            };
            let mut acc = 0.0;
            for sy in 0..S {
                let fy = (sy as f64 + 0.5) / S as f64;
                for sx in 0..S {
                    let fx = (sx as f64 + 0.5) / S as f64;
                    let top = a.coords * (1.0 - fx) + b.coords * fx;
                    let bot = c.coords * (1.0 - fx) + d.coords * fx;
                    let p = top * (1.0 - fy) + bot * fy;
                    acc += albedo(board, look, p.x, p.y);
                }
            }
            let xn = x as f64 / w as f64 - 0.5;
            let yn = y as f64 / h as f64 - 0.5;
            let gain = 1.0 + look.gradient * xn - look.vignette * (xn * xn + yn * yn);
            out[y * w + x] = acc / (S * S) as f64 * gain;
        }
    }
    out
}

/// Adds Gaussian noise of `sigma_dn` (8-bit DN) and quantises to 8 bits.
pub fn to_u8(values: &[f64], w: usize, h: usize, sigma_dn: f64, rng: &mut Rng) -> image::GrayImage {
    image::GrayImage::from_fn(w as u32, h as u32, |x, y| {
        let v = values[y as usize * w + x as usize] * 255.0 + sigma_dn * rng.gauss();
        image::Luma([v.round().clamp(0.0, 255.0) as u8])
    })
}

pub fn u8_to_f32(img: &image::GrayImage) -> GrayF32 {
    GrayF32::from_fn(img.width(), img.height(), |x, y| {
        image::Luma([f32::from(img.get_pixel(x, y)[0]) / 255.0])
    })
}

/// A random board pose that keeps the whole board (plus a square) inside the camera image,
/// and, when `projector` is given, inside the projector image too.
pub fn random_pose(
    rng: &mut Rng,
    board: &BoardSpec,
    cam: &Intrinsics,
    projector: Option<(&Intrinsics, &RigidTransform)>,
    distance_mm: (f64, f64),
    max_tilt_deg: f64,
) -> RigidTransform {
    let centre = Vector3::new(
        f64::from(board.cols - 1) * board.square_mm / 2.0,
        f64::from(board.rows - 1) * board.square_mm / 2.0,
        0.0,
    );
    let s = board.square_mm;
    let outline = [
        Point3::new(-s, -s, 0.0),
        Point3::new(f64::from(board.cols) * s, -s, 0.0),
        Point3::new(-s, f64::from(board.rows) * s, 0.0),
        Point3::new(f64::from(board.cols) * s, f64::from(board.rows) * s, 0.0),
    ];
    for _ in 0..10_000 {
        let z = rng.range(distance_mm.0, distance_mm.1);
        let x = rng.range(-0.3, 0.3) * z * f64::from(cam.width) / cam.fx;
        let y = rng.range(-0.3, 0.3) * z * f64::from(cam.height) / cam.fy;
        let t = max_tilt_deg.to_radians();
        let rot =
            Rotation3::from_euler_angles(rng.range(-t, t), rng.range(-t, t), rng.range(-0.3, 0.3));
        let p = Vector3::new(x, y, z);
        let pose = RigidTransform {
            rotation: rot,
            translation_mm: p - rot * centre,
        };
        let in_cam = outline.iter().all(|c| {
            cam.project(&pose.apply(c)).is_some_and(|px| {
                px.x > 5.0
                    && px.y > 5.0
                    && px.x < f64::from(cam.width) - 6.0
                    && px.y < f64::from(cam.height) - 6.0
            })
        });
        let in_proj = projector.is_none_or(|(pl, pfc)| {
            outline.iter().all(|c| {
                pl.project(&pfc.apply(&pose.apply(c)))
                    .is_some_and(|px| pl.contains(px))
            })
        });
        if in_cam && in_proj {
            return pose;
        }
    }
    panic!("no pose found");
}

/// True corners (px) of a pose.
pub fn true_corners(
    board: &BoardSpec,
    cam: &Intrinsics,
    pose: &RigidTransform,
) -> Vec<Point2<f64>> {
    board
        .corners_in_board()
        .iter()
        .map(|c| cam.project(&pose.apply(c)).unwrap())
        .collect()
}

/// Renders one rig view: the frames of `(axis_is_columns, periods, steps)` groups in order
/// (`periods == 0`: one white frame), as 8-bit images with noise. Each frame = albedo·(ambient + projector·slide).
pub fn render_rig_view(
    grid: &RayGrid,
    board: &BoardSpec,
    cam: &Intrinsics,
    proj: &Intrinsics,
    projector_from_camera: &RigidTransform,
    pose: &RigidTransform,
    look: &Look,
    groups: &[(bool, f64, u32)],
    sigma_dn: f64,
    rng: &mut Rng,
) -> Vec<GrayF32> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let alb = render_albedo(grid, board, pose, look);
    // Projector coordinates of the board point seen at each pixel centre.
    let mut uv = vec![(f64::NAN, f64::NAN); w * h];
    for y in 0..h {
        for x in 0..w {
            let a = grid.at(x, y);
            let b = grid.at(x + 1, y + 1);
            let n = (a + b) / 2.0;
            if let Some(bp) = hit(pose, n) {
                let pc = pose.apply(&Point3::new(bp.x, bp.y, 0.0));
                if let Some(q) = proj.project(&projector_from_camera.apply(&pc))
                    && proj.contains(q)
                {
                    uv[y * w + x] = (q.x, q.y);
                }
            }
        }
    }
    let ambient = 0.15;
    let mut frames = Vec::new();
    for &(columns, periods, steps) in groups {
        let extent = if columns { proj.width } else { proj.height } as f64;
        if periods == 0.0 {
            // The white frame.
            let vals: Vec<f64> = (0..w * h)
                .map(|i| {
                    let lit = if uv[i].0.is_finite() { 0.8 } else { 0.0 };
                    (alb[i] * (ambient + lit)).min(1.0)
                })
                .collect();
            frames.push(u8_to_f32(&to_u8(&vals, w, h, sigma_dn, rng)));
            continue;
        }
        let pitch = extent / periods;
        for k in 0..steps {
            let vals: Vec<f64> = (0..w * h)
                .map(|i| {
                    let (u, v) = uv[i];
                    let c = if columns { u } else { v };
                    let slide = if c.is_finite() {
                        0.5 + 0.5
                            * (std::f64::consts::TAU * c / pitch
                                - std::f64::consts::TAU * f64::from(k) / f64::from(steps))
                            .cos()
                    } else {
                        0.0
                    };
                    (alb[i] * (ambient + 0.8 * slide)).min(1.0)
                })
                .collect();
            frames.push(u8_to_f32(&to_u8(&vals, w, h, sigma_dn, rng)));
        }
    }
    frames
}

/// A plain N-step phase-shift decoder with temporal unwrapping (for test input while the
/// project's decoder is being written). Frames: per axis, the high frequency's N steps, then
/// the 1-period cue's N steps. Returns (coordinate map, modulation) per axis.
pub fn decode_axis(
    frames: &[GrayF32],
    periods: f64,
    steps: u32,
    extent: f64,
) -> (Vec<f32>, Vec<f32>) {
    let n = steps as usize;
    let (w, h) = frames[0].dimensions();
    let len = (w * h) as usize;
    let phase = |fs: &[GrayF32], i: usize| {
        let (mut s, mut c) = (0.0f64, 0.0f64);
        for (k, f) in fs.iter().enumerate() {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            let v = f64::from(f.as_raw()[i]);
            s += v * a.sin();
            c += v * a.cos();
        }
        (
            s.atan2(c).rem_euclid(std::f64::consts::TAU),
            2.0 / n as f64 * (s * s + c * c).sqrt(),
        )
    };
    let mut coord = vec![f32::NAN; len];
    let mut modulation = vec![0.0f32; len];
    for i in 0..len {
        let (ph, m) = phase(&frames[..n], i);
        let (cue, _) = phase(&frames[n..2 * n], i);
        let order = ((cue * periods - ph) / std::f64::consts::TAU).round();
        let abs = (ph + std::f64::consts::TAU * order) / periods;
        coord[i] = (abs * extent / std::f64::consts::TAU) as f32;
        modulation[i] = m as f32;
    }
    (coord, modulation)
}
