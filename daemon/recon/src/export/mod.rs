//! Mesh and point-cloud exporters. Each writes to any [`std::io::Write`], so they are testable
//! in memory and usable for files and HTTP responses alike.
//!
//! Coordinates are written as the [`crate::Mesh`] holds them: millimetres in the camera frame
//! (x right, y down, z forward; DESIGN.md §7), except where a format's own convention demands
//! otherwise — glTF, whose viewers expect y up and metres, gets a node transform (see
//! [`gltf`]); the vertex data stay camera-frame millimetres in every format.
//!
//! - [`ply`]: binary little-endian PLY, points or mesh, with normals and colours.
//! - [`obj`]: Wavefront OBJ + MTL referencing the texture PNG.
//! - [`vrml`]: VRML 2.0 `IndexedFaceSet` with colours and normals.
//! - [`gltf`]: glTF 2.0 binary (GLB) with the texture embedded.

pub mod gltf;
pub mod obj;
pub mod ply;
pub mod vrml;

use rig_fringe::GrayF32;

/// Encodes a grey image (`[0, 1]`, NaN → 0) as an 8-bit grey PNG in memory: the texture the
/// OBJ, VRML and glTF exports refer to.
pub fn texture_png(texture: &GrayF32) -> Result<Vec<u8>, image::ImageError> {
    let grey = image::GrayImage::from_fn(texture.width(), texture.height(), |x, y| {
        image::Luma([unit_to_byte(texture.get_pixel(x, y).0[0])])
    });
    let mut bytes = Vec::new();
    // Fast compression: the daemon writes this on every capture's trigger-to-stored path.
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new_with_quality(
            &mut bytes,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        ),
        grey.as_raw(),
        grey.width(),
        grey.height(),
        image::ExtendedColorType::L8,
    )?;
    Ok(bytes)
}

/// `[0, 1]` → `0..=255`, rounding; NaN → 0.
pub(crate) fn unit_to_byte(v: f32) -> u8 {
    if v.is_finite() {
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    } else {
        0
    }
}

/// Appends `value` with exactly `decimals` fractional digits (fixed point, no exponent) to
/// `out`. Text exporters write millions of numbers; integer formatting of the scaled value
/// (`itoa`) is several times faster than `format!("{:.3}")` or `write!`. Non-finite values are
/// written as 0.
pub(crate) fn push_fixed(out: &mut Vec<u8>, value: f32, decimals: u32) {
    let scale = 10u64.pow(decimals);
    let scaled = if value.is_finite() {
        (f64::from(value) * scale as f64).round() as i64
    } else {
        0
    };
    if scaled < 0 {
        out.push(b'-');
    }
    let magnitude = scaled.unsigned_abs();
    push_u64(out, magnitude / scale);
    if decimals > 0 {
        out.push(b'.');
        let mut digits = itoa::Buffer::new();
        let fraction = digits.format(magnitude % scale).as_bytes();
        // Zero-padded to `decimals` digits.
        out.extend(std::iter::repeat_n(
            b'0',
            decimals as usize - fraction.len(),
        ));
        out.extend_from_slice(fraction);
    }
}

/// Appends the decimal digits of `value` to `out`.
#[inline]
pub(crate) fn push_u64(out: &mut Vec<u8>, value: u64) {
    out.extend_from_slice(itoa::Buffer::new().format(value).as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_formatting() {
        let cases: [(f32, u32, &str); 10] = [
            (1.5, 3, "1.500"),
            (7.001, 3, "7.001"),
            (-2.0625, 4, "-2.0625"),
            (1234567.0, 1, "1234567.0"),
            (-0.25, 2, "-0.25"),
            (-0.0004, 3, "0.000"),
            (612.3456, 3, "612.346"),
            (0.999_96, 4, "1.0000"),
            (f32::NAN, 2, "0.00"),
            (-12.0, 0, "-12"),
        ];
        for (v, d, want) in cases {
            let mut out = Vec::new();
            push_fixed(&mut out, v, d);
            assert_eq!(
                String::from_utf8(out).unwrap(),
                want,
                "{v} with {d} decimals"
            );
        }
    }

    #[test]
    fn texture_png_round_trips() {
        let t = GrayF32::from_fn(5, 3, |x, y| image::Luma([(x + 5 * y) as f32 / 14.0]));
        let bytes = texture_png(&t).unwrap();
        let back = image::load_from_memory(&bytes).unwrap().to_luma8();
        assert_eq!(back.dimensions(), (5, 3));
        assert_eq!(back.get_pixel(4, 2).0[0], 255);
        assert_eq!(back.get_pixel(0, 0).0[0], 0);
        assert_eq!(back.get_pixel(2, 1).0[0], unit_to_byte(7.0 / 14.0));
    }
}

#[cfg(test)]
pub(crate) mod tests_support {
    use crate::mesh::{Mesh, MeshOptions, build_mesh};
    use rig_fringe::GrayF32;

    /// A small curved mesh (a bump 600 mm away, one pixel missing, a depth step in one corner)
    /// with varied normals, texture coordinates and colours.
    pub(crate) fn sample_mesh() -> Mesh {
        let (w, h) = (7u32, 5u32);
        let points: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                if i == 9 {
                    return [f32::NAN; 3];
                }
                let step = if x >= 6.0 && y >= 4.0 { 100.0 } else { 0.0 };
                let z = 600.0 + 0.3 * (x - 3.0).powi(2) + 0.2 * (y - 2.0).powi(2) + step;
                [(x - 3.0) * z / 1000.0, (y - 2.0) * z / 1000.0, z]
            })
            .collect();
        let normals: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let n = [0.6 * (x - 3.0), 0.4 * (y - 2.0), -10.0];
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                [n[0] / len, n[1] / len, n[2] / len]
            })
            .collect();
        let texture = GrayF32::from_fn(w, h, |x, y| image::Luma([(x + y) as f32 / 10.0]));
        let (mesh, report) = build_mesh(w, h, &points, &normals, &texture, &MeshOptions::default())
            .expect("consistent grids");
        assert!(report.triangles_dropped > 0 && report.triangles > 20);
        mesh
    }
}
