//! Pixel conversion from a driver buffer to grey samples: GREY (copy), Y16 (little-endian
//! `u16`), YUYV (keep the luma bytes), MJPEG (decode, then luma).
//!
//! Every function takes the driver's row stride (`bytes_per_line`) and the bytes the driver
//! filled (`bytesused`), and fails rather than reading past them.

use rig_hal::Pixels;

/// Why a buffer could not be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    /// The buffer holds fewer bytes than the frame needs.
    #[error("buffer has {got} bytes, a {width}x{height} frame with stride {stride} needs {needed}")]
    ShortBuffer {
        /// Bytes available.
        got: usize,
        /// Bytes needed.
        needed: usize,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Row stride in bytes.
        stride: usize,
    },
    /// The stride is shorter than a row.
    #[error("stride {stride} is shorter than a row of {row} bytes")]
    StrideTooSmall {
        /// Row stride in bytes.
        stride: usize,
        /// Bytes in one row of pixels.
        row: usize,
    },
    /// The JPEG did not decode.
    #[error("MJPEG frame does not decode: {0}")]
    Jpeg(String),
    /// The JPEG decoded to a different size than negotiated.
    #[error("MJPEG frame is {got_width}x{got_height}, negotiated {width}x{height}")]
    JpegSize {
        /// Decoded width.
        got_width: u32,
        /// Decoded height.
        got_height: u32,
        /// Negotiated width.
        width: u32,
        /// Negotiated height.
        height: u32,
    },
}

/// Checks the geometry and returns the bytes per row of pixels.
fn check(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    bytes_per_pixel: usize,
) -> Result<usize, ConvertError> {
    let row = width as usize * bytes_per_pixel;
    if stride < row {
        return Err(ConvertError::StrideTooSmall { stride, row });
    }
    // The last row need not be padded out to the stride.
    let needed = match height as usize {
        0 => 0,
        h => stride * (h - 1) + row,
    };
    if data.len() < needed {
        return Err(ConvertError::ShortBuffer {
            got: data.len(),
            needed,
            width,
            height,
            stride,
        });
    }
    Ok(row)
}

/// The pixel bytes of each row (stride padding removed), after checking the geometry.
fn rows(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
    bytes_per_pixel: usize,
) -> Result<impl Iterator<Item = &[u8]>, ConvertError> {
    let row = check(data, width, height, stride, bytes_per_pixel)?;
    Ok((0..height as usize).map(move |y| &data[y * stride..y * stride + row]))
}

/// 8-bit grey (`GREY`) rows, stride removed.
pub fn grey8_from_grey(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<Vec<u8>, ConvertError> {
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for line in rows(data, width, height, stride, 1)? {
        out.extend_from_slice(line);
    }
    Ok(out)
}

/// 16-bit grey from `Y16` (little-endian samples), stride removed.
pub fn grey16_from_y16(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<Vec<u16>, ConvertError> {
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for line in rows(data, width, height, stride, 2)? {
        out.extend(
            line.chunks_exact(2)
                .map(|p| u16::from_le_bytes([p[0], p[1]])),
        );
    }
    Ok(out)
}

/// 8-bit grey from packed `YUYV` (Y0 U Y1 V): the luma bytes, stride removed.
pub fn grey8_from_yuyv(
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<Vec<u8>, ConvertError> {
    let mut out = Vec::with_capacity(width as usize * height as usize);
    for line in rows(data, width, height, stride, 2)? {
        out.extend(line.iter().step_by(2));
    }
    Ok(out)
}

/// 8-bit grey from one MJPEG frame; fails unless it decodes to `width × height`.
pub fn grey8_from_mjpeg(data: &[u8], width: u32, height: u32) -> Result<Vec<u8>, ConvertError> {
    let decoded = image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
        .map_err(|e| ConvertError::Jpeg(e.to_string()))?;
    let luma = decoded.into_luma8();
    if luma.dimensions() != (width, height) {
        return Err(ConvertError::JpegSize {
            got_width: luma.width(),
            got_height: luma.height(),
            width,
            height,
        });
    }
    Ok(luma.into_raw())
}

/// Converts one buffer in `format` to grey [`Pixels`] (16-bit for Y16, 8-bit otherwise).
pub fn to_pixels(
    format: super::SourceFormat,
    data: &[u8],
    width: u32,
    height: u32,
    stride: usize,
) -> Result<Pixels, ConvertError> {
    use super::SourceFormat;
    Ok(match format {
        SourceFormat::Grey => Pixels::Gray8(grey8_from_grey(data, width, height, stride)?),
        SourceFormat::Y16 => Pixels::Gray16(grey16_from_y16(data, width, height, stride)?),
        SourceFormat::Yuyv => Pixels::Gray8(grey8_from_yuyv(data, width, height, stride)?),
        SourceFormat::Mjpeg => Pixels::Gray8(grey8_from_mjpeg(data, width, height)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::SourceFormat;

    #[test]
    fn grey_drops_row_padding() {
        // 3x2 with stride 5: two padding bytes per row (0xEE), last row unpadded.
        let data = [1, 2, 3, 0xEE, 0xEE, 4, 5, 6];
        assert_eq!(grey8_from_grey(&data, 3, 2, 5), Ok(vec![1, 2, 3, 4, 5, 6]));
    }

    #[test]
    fn y16_is_little_endian() {
        // 2x2 with stride 6: one padding sample (0x00, 0x01) after the first row.
        let data = [0x34, 0x12, 0xFF, 0xFF, 0x00, 0x01, 0xEE, 0x01, 0x00, 0x80];
        assert_eq!(
            grey16_from_y16(&data, 2, 2, 6),
            Ok(vec![0x1234, 0xFFFF, 0x01EE, 0x8000])
        );
    }

    #[test]
    fn yuyv_keeps_luma() {
        // 4x1: Y0 U Y1 V Y2 U Y3 V
        let data = [10, 128, 20, 129, 30, 130, 40, 131];
        assert_eq!(grey8_from_yuyv(&data, 4, 1, 8), Ok(vec![10, 20, 30, 40]));
        // 2x2 with 4 bytes of row padding.
        let data = [1, 9, 2, 9, 0, 0, 0, 0, 3, 9, 4, 9];
        assert_eq!(grey8_from_yuyv(&data, 2, 2, 8), Ok(vec![1, 2, 3, 4]));
    }

    #[test]
    fn short_buffers_and_strides_fail() {
        assert!(matches!(
            grey8_from_grey(&[0; 7], 3, 2, 5),
            Err(ConvertError::ShortBuffer {
                needed: 8,
                got: 7,
                ..
            })
        ));
        assert!(matches!(
            grey8_from_yuyv(&[0; 16], 4, 2, 6),
            Err(ConvertError::StrideTooSmall { stride: 6, row: 8 })
        ));
        assert!(matches!(
            grey16_from_y16(&[0; 3], 2, 1, 4),
            Err(ConvertError::ShortBuffer { .. })
        ));
    }

    fn gradient_jpeg(w: u32, h: u32) -> Vec<u8> {
        let img = image::GrayImage::from_fn(w, h, |x, _| image::Luma([(x * 255 / (w - 1)) as u8]));
        let mut out = Vec::new();
        let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95);
        enc.encode_image(&img).unwrap();
        out
    }

    #[test]
    fn mjpeg_decodes_to_luma() {
        let jpeg = gradient_jpeg(64, 16);
        let px = grey8_from_mjpeg(&jpeg, 64, 16).unwrap();
        assert_eq!(px.len(), 64 * 16);
        for y in 0..16 {
            for x in 0..64 {
                let want = (x * 255 / 63) as i32;
                let got = i32::from(px[y * 64 + x]);
                assert!((got - want).abs() <= 6, "({x},{y}): {got} vs {want}");
            }
        }
        // Via the format dispatcher, with the stride ignored for MJPEG.
        assert_eq!(
            to_pixels(SourceFormat::Mjpeg, &jpeg, 64, 16, 0),
            Ok(Pixels::Gray8(px))
        );
    }

    #[test]
    fn mjpeg_errors() {
        let jpeg = gradient_jpeg(32, 8);
        assert!(matches!(
            grey8_from_mjpeg(&jpeg, 64, 16),
            Err(ConvertError::JpegSize {
                got_width: 32,
                got_height: 8,
                ..
            })
        ));
        assert!(matches!(
            grey8_from_mjpeg(&[0xFF, 0xD8, 0x00], 32, 8),
            Err(ConvertError::Jpeg(_))
        ));
        // Truncated stream.
        assert!(grey8_from_mjpeg(&jpeg[..jpeg.len() / 3], 32, 8).is_err());
    }

    #[test]
    fn dispatcher_picks_depth() {
        assert_eq!(
            to_pixels(SourceFormat::Y16, &[1, 0, 2, 0], 2, 1, 4),
            Ok(Pixels::Gray16(vec![1, 2]))
        );
        assert_eq!(
            to_pixels(SourceFormat::Grey, &[7, 8], 2, 1, 2),
            Ok(Pixels::Gray8(vec![7, 8]))
        );
        assert_eq!(
            to_pixels(SourceFormat::Yuyv, &[7, 0, 8, 0], 2, 1, 4),
            Ok(Pixels::Gray8(vec![7, 8]))
        );
    }
}
