//! Packing grey slides into XRGB8888 scan-out buffers (`0x00GGGGGG` per pixel, little endian,
//! rows `pitch` bytes apart).

use rig_fringe::GrayF32;

/// Why a slide does not fit the buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SlideError {
    /// The slide's size differs from the display mode.
    #[error("slide is {got_width}x{got_height}, the projector shows {width}x{height}")]
    Size {
        /// Slide width.
        got_width: u32,
        /// Slide height.
        got_height: u32,
        /// Mode width.
        width: u32,
        /// Mode height.
        height: u32,
    },
    /// The sample count does not match the stated size.
    #[error("slide has {got} samples for {width}x{height}")]
    SampleCount {
        /// Samples given.
        got: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The scan-out buffer is smaller than `pitch × height` or the pitch is below a row.
    #[error("scan-out buffer of {len} bytes, pitch {pitch}, cannot hold {width}x{height}")]
    Buffer {
        /// Buffer length.
        len: usize,
        /// Row pitch.
        pitch: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
}

/// Converts a `[0, 1]` slide to 8-bit grey (rounded; out-of-range values clamped, NaN → 0).
pub fn grey8_from_f32(slide: &GrayF32) -> Vec<u8> {
    slide
        .as_raw()
        .iter()
        .map(|&v| {
            if v.is_nan() {
                0
            } else {
                // In [0, 255] after the clamp, so the cast is exact.
                (v.clamp(0.0, 1.0) * 255.0).round() as u8
            }
        })
        .collect()
}

/// Writes `grey` (`width × height` samples) into an XRGB8888 buffer with row `pitch`.
pub fn write_xrgb8888(
    dst: &mut [u8],
    pitch: usize,
    grey: &[u8],
    width: u32,
    height: u32,
) -> Result<(), SlideError> {
    let (w, h) = (width as usize, height as usize);
    if grey.len() != w * h {
        return Err(SlideError::SampleCount {
            got: grey.len(),
            width,
            height,
        });
    }
    if pitch < w * 4 || dst.len() < pitch * h {
        return Err(SlideError::Buffer {
            len: dst.len(),
            pitch,
            width,
            height,
        });
    }
    if w == 0 {
        return Ok(());
    }
    for (row, src) in dst.chunks_mut(pitch).zip(grey.chunks_exact(w)) {
        for (px, &g) in row[..w * 4].chunks_exact_mut(4).zip(src) {
            px.copy_from_slice(&[g, g, g, 0]);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packs_grey_into_xrgb_with_pitch() {
        // 2x2 into pitch 12 (one spare pixel per row, pre-filled with 0xAA).
        let mut dst = vec![0xAA; 24];
        write_xrgb8888(&mut dst, 12, &[1, 2, 3, 4], 2, 2).unwrap();
        assert_eq!(
            dst,
            vec![
                1, 1, 1, 0, 2, 2, 2, 0, 0xAA, 0xAA, 0xAA, 0xAA, //
                3, 3, 3, 0, 4, 4, 4, 0, 0xAA, 0xAA, 0xAA, 0xAA
            ]
        );
        // As little-endian u32: 0x00GGGGGG.
        assert_eq!(
            u32::from_le_bytes([dst[4], dst[5], dst[6], dst[7]]),
            0x0002_0202
        );
    }

    #[test]
    fn rejects_mismatched_sizes() {
        let mut dst = vec![0; 32];
        assert!(matches!(
            write_xrgb8888(&mut dst, 16, &[0; 3], 2, 2),
            Err(SlideError::SampleCount { .. })
        ));
        assert!(matches!(
            write_xrgb8888(&mut dst, 4, &[0; 4], 2, 2),
            Err(SlideError::Buffer { .. })
        ));
        assert!(matches!(
            write_xrgb8888(&mut dst[..20], 16, &[0; 4], 2, 2),
            Err(SlideError::Buffer { .. })
        ));
    }

    #[test]
    fn float_slides_round_and_clamp() {
        let slide = GrayF32::from_raw(5, 1, vec![0.0, 0.5, 1.0, 2.0, f32::NAN]).unwrap();
        assert_eq!(grey8_from_f32(&slide), vec![0, 128, 255, 255, 0]);
        let slide = GrayF32::from_raw(2, 1, vec![-1.0, 1.0 / 255.0]).unwrap();
        assert_eq!(grey8_from_f32(&slide), vec![0, 1]);
    }
}
