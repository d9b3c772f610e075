//! The frame code: a row of black/white cells stamped into a band of every slide the daemon
//! projects (a band of projector rows the subject never covers: above the head, on the booth's
//! backdrop) and read back from every captured frame, so the capture loop can prove which slide
//! a frame shows (DESIGN.md §5).
//!
//! The code holds the slide index and the low bits of the capture counter. Each bit is a pair
//! of cells, the bit and its complement, so reading needs no threshold: a bit is 1 when its cell
//! is brighter than its complement, and unreadable when the two differ by less than
//! [`FrameCodeReader::min_contrast`].
//!
//! Pure: slides and frames in, codes out. Where the cells land in the camera image is learned
//! once from a projector map (camera pixel → projector pixel), as a real rig measures it by
//! decoding a capture of the empty booth.

use rig_fringe::GrayF32;
use rig_hal::Frame;

/// Where the cells sit in the projector image and how many bits they carry.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameCodeBand {
    /// First projector row of the cells.
    pub top_row: u32,
    /// Height of the cells (projector rows).
    pub height_rows: u32,
    /// First projector column of the first cell.
    pub left_column: u32,
    /// Width of one cell (projector columns).
    pub cell_width: u32,
    /// Black rows kept above and below the cells (separates them from the pattern).
    pub guard_rows: u32,
    /// Bits of the slide index.
    pub slide_bits: u32,
    /// Bits of the capture counter.
    pub counter_bits: u32,
}

impl FrameCodeBand {
    /// The booth default for a 1280 × 1024 projector: rows 110–149 (seen above the head on the
    /// backdrop), 20 cells of 44 columns from column 300, 5 + 5 bits.
    pub fn booth_default() -> Self {
        Self {
            top_row: 110,
            height_rows: 40,
            left_column: 300,
            cell_width: 44,
            guard_rows: 6,
            slide_bits: 5,
            counter_bits: 5,
        }
    }

    /// Total bits carried.
    pub fn bits(&self) -> u32 {
        self.slide_bits + self.counter_bits
    }

    /// Checks the band fits a `width × height` projector and carries 1..=16 bits.
    pub fn validate(&self, width: u32, height: u32) -> Result<(), FrameCodeError> {
        let bits = self.bits();
        let bad = |reason: String| Err(FrameCodeError::BadBand(reason));
        if bits == 0 || bits > 16 {
            return bad(format!("{bits} bits (1..=16 supported)"));
        }
        if self.height_rows < 4 || self.cell_width < 4 {
            return bad("cells smaller than 4 projector pixels".into());
        }
        let right = u64::from(self.left_column) + 2 * u64::from(bits) * u64::from(self.cell_width);
        let bottom =
            u64::from(self.top_row) + u64::from(self.height_rows) + u64::from(self.guard_rows);
        if right > u64::from(width) || bottom > u64::from(height) {
            return bad(format!("band does not fit a {width}x{height} projector"));
        }
        Ok(())
    }

    /// The code of slide `slide_index` of capture number `capture_counter` (both truncated to
    /// their bits).
    pub fn code(&self, slide_index: usize, capture_counter: u64) -> FrameCode {
        let slide_mask = (1u64 << self.slide_bits) - 1;
        let counter_mask = (1u64 << self.counter_bits) - 1;
        let value = ((capture_counter & counter_mask) << self.slide_bits)
            | (slide_index as u64 & slide_mask);
        // At most 16 bits (validate), so the value fits.
        FrameCode(value as u16)
    }

    /// A copy of `slide` with the band stamped in: guard rows and cell rows black across the
    /// whole width, then the cells of `code` white ([`Self::stamp_in_place`]).
    pub fn stamp(&self, slide: &GrayF32, code: FrameCode) -> GrayF32 {
        let mut out = slide.clone();
        self.stamp_in_place(&mut out, code);
        out
    }

    /// Stamps the band of `code` into `slide`: guard rows and cell rows black across the
    /// whole width, then the cells of `code` white. Only the band's rows change, so a slide
    /// stamped once can be re-stamped with another code (the daemon keeps one stamped copy
    /// per slide instead of copying the whole slide for every step).
    pub fn stamp_in_place(&self, slide: &mut GrayF32, code: FrameCode) {
        let (w, h) = slide.dimensions();
        let (w, rows) = (w as usize, self.rows());
        let data: &mut [f32] = slide;
        let band_start = (rows.start.min(h) as usize) * w;
        let band_end = (rows.end.min(h) as usize) * w;
        data[band_start..band_end].fill(0.0);
        for cell in 0..2 * self.bits() {
            if !self.cell_is_white(cell, code) {
                continue;
            }
            let x0 = (self.left_column + cell * self.cell_width).min(w as u32) as usize;
            let x1 = (self.left_column + (cell + 1) * self.cell_width).min(w as u32) as usize;
            for y in self.top_row..(self.top_row + self.height_rows).min(h) {
                let row = y as usize * w;
                data[row + x0..row + x1].fill(1.0);
            }
        }
    }

    /// Projector rows the band blacks out or uses: `top_row − guard .. top_row + height + guard`.
    pub fn rows(&self) -> std::ops::Range<u32> {
        self.top_row.saturating_sub(self.guard_rows)
            ..self.top_row + self.height_rows + self.guard_rows
    }

    /// Cell `2i` carries bit `i`, cell `2i + 1` its complement.
    fn cell_is_white(&self, cell: u32, code: FrameCode) -> bool {
        let bit = (code.0 >> (cell / 2)) & 1 == 1;
        if cell.is_multiple_of(2) { bit } else { !bit }
    }
}

/// A frame code value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub struct FrameCode(pub u16);

/// Why a band or a frame code cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameCodeError {
    /// The band description is unusable.
    #[error("frame-code band: {0}")]
    BadBand(String),
    /// Too few camera pixels see a cell (the band is off the backdrop or hidden).
    #[error("frame-code cell {cell} is seen by {pixels} camera pixels (need {needed})")]
    CellNotVisible {
        /// Cell index.
        cell: u32,
        /// Camera pixels inside the cell.
        pixels: usize,
        /// Minimum required.
        needed: usize,
    },
    /// The projector map does not match the camera size.
    #[error("projector map has {got} entries, the camera {expected}")]
    MapSize {
        /// Camera pixels.
        expected: usize,
        /// Map entries.
        got: usize,
    },
    /// The frame is not the size the reader was built for.
    #[error("frame is {got_width}x{got_height}, the reader expects {width}x{height}")]
    FrameSize {
        /// Expected width.
        width: u32,
        /// Expected height.
        height: u32,
        /// Frame width.
        got_width: u32,
        /// Frame height.
        got_height: u32,
    },
    /// A bit's cell and complement differ too little to tell.
    #[error("frame-code bit {bit} unreadable (contrast {contrast:.3})")]
    Unreadable {
        /// Bit index.
        bit: u32,
        /// Measured contrast (fraction of full scale).
        contrast: f32,
    },
}

/// Reads frame codes from camera frames.
#[derive(Debug, Clone)]
pub struct FrameCodeReader {
    band: FrameCodeBand,
    width: u32,
    height: u32,
    /// Camera pixel indices inside each cell.
    cells: Vec<Vec<usize>>,
    /// Camera pixel indices that see any projector row of the band (guard rows included).
    band_pixels: Vec<usize>,
    /// Smallest cell/complement difference (fraction of full scale) that counts as a bit.
    pub min_contrast: f32,
}

/// Camera pixels needed inside each cell.
const MIN_CELL_PIXELS: usize = 12;

impl FrameCodeReader {
    /// Builds a reader from a projector map: for each camera pixel (row-major, `width ×
    /// height`) the projector pixel its ray sees (NaN: none). Only pixels well inside a cell
    /// (a quarter cell away from its edges) are used.
    pub fn from_projector_map(
        band: FrameCodeBand,
        width: u32,
        height: u32,
        projector_x: &[f64],
        projector_y: &[f64],
    ) -> Result<Self, FrameCodeError> {
        let expected = width as usize * height as usize;
        if projector_x.len() != expected || projector_y.len() != expected {
            return Err(FrameCodeError::MapSize {
                expected,
                got: projector_x.len().min(projector_y.len()),
            });
        }
        let n_cells = 2 * band.bits();
        let mut cells = vec![Vec::new(); n_cells as usize];
        let rows = band.rows();
        let (band_top, band_bottom) = (f64::from(rows.start) - 1.0, f64::from(rows.end) + 1.0);
        let band_pixels: Vec<usize> = projector_y
            .iter()
            .enumerate()
            .filter(|&(_, &py)| py.is_finite() && (band_top..band_bottom).contains(&py))
            .map(|(i, _)| i)
            .collect();
        let cw = f64::from(band.cell_width);
        let y0 = f64::from(band.top_row) + f64::from(band.height_rows) * 0.25;
        let y1 = f64::from(band.top_row) + f64::from(band.height_rows) * 0.75;
        for (i, (&px, &py)) in projector_x.iter().zip(projector_y).enumerate() {
            if !(px.is_finite() && py.is_finite()) || py < y0 || py > y1 {
                continue;
            }
            let u = (px - f64::from(band.left_column)) / cw;
            if u < 0.0 || u >= f64::from(n_cells) {
                continue;
            }
            let frac = u.fract();
            if (0.25..=0.75).contains(&frac) {
                cells[u as usize].push(i);
            }
        }
        for (cell, pixels) in cells.iter().enumerate() {
            if pixels.len() < MIN_CELL_PIXELS {
                return Err(FrameCodeError::CellNotVisible {
                    cell: cell as u32,
                    pixels: pixels.len(),
                    needed: MIN_CELL_PIXELS,
                });
            }
        }
        Ok(Self {
            band,
            width,
            height,
            cells,
            band_pixels,
            min_contrast: 0.04,
        })
    }

    /// The band this reader reads.
    pub fn band(&self) -> &FrameCodeBand {
        &self.band
    }

    /// Camera pixels (row-major indices) the reader samples, over all cells.
    pub fn sampled_pixels(&self) -> impl Iterator<Item = usize> + '_ {
        self.cells.iter().flatten().copied()
    }

    /// Blacks out the band in `image` (a camera frame as the decoders take it), so the code
    /// cells, which differ from slide to slide, do not look like signal to a decoder.
    pub fn mask_band(&self, image: &mut GrayF32) {
        if image.dimensions() != (self.width, self.height) {
            return;
        }
        let samples: &mut [f32] = image;
        for &i in &self.band_pixels {
            if let Some(v) = samples.get_mut(i) {
                *v = 0.0;
            }
        }
    }

    /// Reads the code from `frame`.
    pub fn read(&self, frame: &Frame) -> Result<FrameCode, FrameCodeError> {
        if (frame.width, frame.height) != (self.width, self.height)
            || frame.pixels.len() != self.width as usize * self.height as usize
        {
            return Err(FrameCodeError::FrameSize {
                width: self.width,
                height: self.height,
                got_width: frame.width,
                got_height: frame.height,
            });
        }
        let mean = |cell: &[usize]| -> f32 {
            let sum: f32 = cell
                .iter()
                .filter_map(|&i| frame.pixels.normalized(i))
                .sum();
            sum / cell.len().max(1) as f32
        };
        let mut value = 0u16;
        for bit in 0..self.band.bits() {
            let on = mean(&self.cells[2 * bit as usize]);
            let off = mean(&self.cells[2 * bit as usize + 1]);
            let contrast = (on - off).abs();
            if contrast < self.min_contrast {
                return Err(FrameCodeError::Unreadable { bit, contrast });
            }
            if on > off {
                value |= 1 << bit;
            }
        }
        Ok(FrameCode(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_hal::{MonoTime, Pixels};

    /// An identity "projector map" (camera pixel = projector pixel) and frames made straight
    /// from slides.
    fn identity_map(w: u32, h: u32) -> (Vec<f64>, Vec<f64>) {
        let mut xs = Vec::new();
        let mut ys = Vec::new();
        for y in 0..h {
            for x in 0..w {
                xs.push(f64::from(x));
                ys.push(f64::from(y));
            }
        }
        (xs, ys)
    }

    fn frame_of(slide: &GrayF32) -> Frame {
        Frame {
            pixels: Pixels::Gray8(
                slide
                    .as_raw()
                    .iter()
                    .map(|v| (v * 200.0 + 20.0) as u8)
                    .collect(),
            ),
            width: slide.width(),
            height: slide.height(),
            sequence: 1,
            timestamp: MonoTime::default(),
        }
    }

    /// A small band on a 100×40 slide: 3 slide bits, 3 counter bits.
    fn small_band() -> FrameCodeBand {
        FrameCodeBand {
            top_row: 10,
            height_rows: 8,
            left_column: 4,
            cell_width: 6,
            guard_rows: 2,
            slide_bits: 3,
            counter_bits: 3,
        }
    }

    #[test]
    fn every_code_round_trips_through_stamp_and_read() {
        let band = small_band();
        band.validate(100, 40).unwrap();
        let (xs, ys) = identity_map(100, 40);
        let reader = FrameCodeReader::from_projector_map(band, 100, 40, &xs, &ys).unwrap();
        let pattern = GrayF32::from_fn(100, 40, |x, _| image::Luma([(x % 7) as f32 / 6.0]));
        for counter in 0..8u64 {
            for slide in 0..8usize {
                let code = band.code(slide, counter);
                let read = reader.read(&frame_of(&band.stamp(&pattern, code))).unwrap();
                assert_eq!(read, code, "slide {slide} counter {counter}");
            }
        }
        // Truncation: counter 9 has the same low 3 bits as 1.
        assert_eq!(band.code(2, 9), band.code(2, 1));
        assert_ne!(band.code(2, 1), band.code(3, 1));
    }

    #[test]
    fn restamping_in_place_equals_stamping_a_fresh_copy() {
        let band = small_band();
        let pattern = GrayF32::from_fn(100, 40, |x, y| image::Luma([((x + y) % 7) as f32 / 6.0]));
        let mut reused = band.stamp(&pattern, band.code(5, 7));
        for (slide, counter) in [(5usize, 0u64), (0, 7), (3, 2), (7, 5)] {
            let code = band.code(slide, counter);
            band.stamp_in_place(&mut reused, code);
            assert_eq!(
                reused,
                band.stamp(&pattern, code),
                "slide {slide} counter {counter}"
            );
        }
        // Outside the band's rows (4..24) the slide is untouched.
        let fresh = band.stamp(&pattern, band.code(1, 1));
        for y in (0..4).chain(24..40) {
            for x in 0..100 {
                assert_eq!(fresh.get_pixel(x, y), pattern.get_pixel(x, y));
            }
        }
    }

    #[test]
    fn a_frame_without_the_band_is_unreadable_and_bad_bands_are_refused() {
        let band = FrameCodeBand {
            top_row: 10,
            height_rows: 8,
            left_column: 4,
            cell_width: 6,
            guard_rows: 2,
            slide_bits: 2,
            counter_bits: 2,
        };
        let (xs, ys) = identity_map(100, 40);
        let reader = FrameCodeReader::from_projector_map(band, 100, 40, &xs, &ys).unwrap();
        let grey = GrayF32::from_pixel(100, 40, image::Luma([0.5]));
        assert!(matches!(
            reader.read(&frame_of(&grey)),
            Err(FrameCodeError::Unreadable { bit: 0, .. })
        ));
        let small = GrayF32::from_pixel(10, 10, image::Luma([0.5]));
        assert!(matches!(
            reader.read(&frame_of(&small)),
            Err(FrameCodeError::FrameSize { .. })
        ));
        assert!(band.validate(30, 40).is_err(), "too narrow");
        let none = vec![f64::NAN; 4000];
        assert!(matches!(
            FrameCodeReader::from_projector_map(band, 100, 40, &none, &none),
            Err(FrameCodeError::CellNotVisible { cell: 0, .. })
        ));
        assert!(FrameCodeReader::from_projector_map(band, 100, 40, &xs[..10], &ys).is_err());
    }
}
