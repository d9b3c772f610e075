//! Camera frames and formats: plain data, 8- or 16-bit grey.

use crate::clock::MonoTime;

/// Pixel layout of a grey frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PixelFormat {
    /// 8 bits per pixel.
    Gray8,
    /// 16 bits per pixel (full scale 65535).
    Gray16,
}

/// What the camera agreed to deliver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameFormat {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Pixel layout.
    pub pixel_format: PixelFormat,
}

/// Pixel samples, row-major, `width * height` of them.
#[derive(Debug, Clone, PartialEq)]
pub enum Pixels {
    /// 8-bit grey.
    Gray8(Vec<u8>),
    /// 16-bit grey.
    Gray16(Vec<u16>),
}

impl Pixels {
    /// Number of samples.
    pub fn len(&self) -> usize {
        match self {
            Pixels::Gray8(v) => v.len(),
            Pixels::Gray16(v) => v.len(),
        }
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `i` normalised to `[0, 1]` (`None` out of range).
    pub fn normalized(&self, i: usize) -> Option<f32> {
        match self {
            Pixels::Gray8(v) => v.get(i).map(|&p| f32::from(p) / 255.0),
            Pixels::Gray16(v) => v.get(i).map(|&p| f32::from(p) / 65535.0),
        }
    }
}

/// One grabbed frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// The samples.
    pub pixels: Pixels,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The driver's frame sequence number (gaps mean dropped frames).
    pub sequence: u64,
    /// When the exposure ended, on the device clock's monotonic timeline.
    pub timestamp: MonoTime,
}

impl Frame {
    /// The frame as `f32` in `[0, 1]`, the decoders' image type. `None` when the sample count
    /// does not match `width × height`.
    pub fn to_gray_f32(&self) -> Option<rig_fringe::GrayF32> {
        let data: Vec<f32> = match &self.pixels {
            Pixels::Gray8(v) => v.iter().map(|&p| f32::from(p) / 255.0).collect(),
            Pixels::Gray16(v) => v.iter().map(|&p| f32::from(p) / 65535.0).collect(),
        };
        rig_fringe::GrayF32::from_raw(self.width, self.height, data)
    }

    /// Sample at `(x, y)` normalised to `[0, 1]` (`None` outside the frame).
    pub fn normalized_at(&self, x: u32, y: u32) -> Option<f32> {
        if x >= self.width || y >= self.height {
            return None;
        }
        self.pixels
            .normalized(y as usize * self.width as usize + x as usize)
    }
}
