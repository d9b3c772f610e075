//! The I/O edge of reconstruction: reading camera frames from image files, and writing a
//! capture folder (DESIGN.md §7) atomically — everything goes into a hidden sibling folder
//! that is renamed to its final name only when complete, so a half-written output never looks
//! like a finished one.
//!
//! A reconstruction folder holds `depth.tiff` (float32 mm, NaN = none), `depth.png` (preview),
//! `mask.png` (255 = measured depth), `filled.png` (255 = depth filled in by hole filling),
//! `quality.png` (modulation), `texture.png`, the decoder's intermediates as colour-mapped
//! PNGs under `intermediates/`, `points.ply`, `mesh.ply`, `mesh.obj` + `mesh.mtl`, `mesh.wrl`,
//! `mesh.glb`, `pattern.json`, `calibration.json` and `report.json`.

use crate::Reconstruction;
use crate::export::{self, ply::PlyContent};
use rayon::prelude::*;
use rig_fringe::{GrayF32, IntermediateKind, PatternDescription};
use std::borrow::Cow;
use std::fs;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Why reading inputs or writing outputs failed. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// An image file could not be opened or decoded (missing, truncated, not an image).
    #[error("cannot read image {path}: {message}")]
    ReadImage {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A file or folder could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// An image could not be encoded.
    #[error("cannot encode {path}: {message}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// The output folder exists and overwriting was not requested.
    #[error("output folder {0} already exists (remove it or choose another)")]
    Exists(PathBuf),
    /// The output path has no final component to name the folder by.
    #[error("output path {0} does not name a folder")]
    BadPath(PathBuf),
}

fn write_err(path: &Path) -> impl FnOnce(io::Error) -> OutputError + '_ {
    move |source| OutputError::Write {
        path: path.to_owned(),
        source,
    }
}

/// Reads a camera frame: 8- or 16-bit grey PNG (or any format `image` reads) normalised to
/// `[0, 1]` (÷255, ÷65535); colour images become the mean of their red, green and blue
/// channels; alpha is ignored.
pub fn read_frame(path: &Path) -> Result<GrayF32, OutputError> {
    let fail = |message: String| OutputError::ReadImage {
        path: path.to_owned(),
        message,
    };
    let reader = image::ImageReader::open(path)
        .map_err(|e| fail(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| fail(e.to_string()))?;
    let img = reader.decode().map_err(|e| fail(e.to_string()))?;
    let (w, h) = (img.width(), img.height());
    use image::DynamicImage as D;
    let out = match img {
        D::ImageLuma8(g) => GrayF32::from_fn(w, h, |x, y| {
            image::Luma([f32::from(g.get_pixel(x, y).0[0]) / 255.0])
        }),
        D::ImageLuma16(g) => GrayF32::from_fn(w, h, |x, y| {
            image::Luma([f32::from(g.get_pixel(x, y).0[0]) / 65535.0])
        }),
        D::ImageLumaA8(g) => GrayF32::from_fn(w, h, |x, y| {
            image::Luma([f32::from(g.get_pixel(x, y).0[0]) / 255.0])
        }),
        D::ImageLumaA16(g) => GrayF32::from_fn(w, h, |x, y| {
            image::Luma([f32::from(g.get_pixel(x, y).0[0]) / 65535.0])
        }),
        D::ImageRgb16(_) | D::ImageRgba16(_) => {
            let rgb = img.to_rgb16();
            GrayF32::from_fn(w, h, |x, y| {
                let p = rgb.get_pixel(x, y).0;
                image::Luma([p.iter().map(|&c| f32::from(c)).sum::<f32>() / (3.0 * 65535.0)])
            })
        }
        other => {
            let rgb = other.to_rgb8();
            GrayF32::from_fn(w, h, |x, y| {
                let p = rgb.get_pixel(x, y).0;
                image::Luma([p.iter().map(|&c| f32::from(c)).sum::<f32>() / (3.0 * 255.0)])
            })
        }
    };
    Ok(out)
}

/// Bit depth of a grey PNG written by [`write_gray_png`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BitDepth {
    /// 8 bits per sample.
    Eight,
    /// 16 bits per sample.
    Sixteen,
}

/// Writes a `[0, 1]` grey image (NaN → 0, clamped) as a grey PNG.
pub fn write_gray_png(path: &Path, image: &GrayF32, depth: BitDepth) -> Result<(), OutputError> {
    let (w, h) = image.dimensions();
    let result = match depth {
        BitDepth::Eight => image::GrayImage::from_fn(w, h, |x, y| {
            image::Luma([export::unit_to_byte(image.get_pixel(x, y).0[0])])
        })
        .save_with_format(path, image::ImageFormat::Png),
        BitDepth::Sixteen => {
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
                let v = image.get_pixel(x, y).0[0];
                let v = if v.is_finite() {
                    v.clamp(0.0, 1.0)
                } else {
                    0.0
                };
                image::Luma([(v * 65535.0).round() as u16])
            })
            .save_with_format(path, image::ImageFormat::Png)
        }
    };
    result.map_err(|e| OutputError::Encode {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// Writes a 0/255 mask PNG from a per-pixel predicate over the row-major index.
pub fn write_mask_png(
    path: &Path,
    width: u32,
    height: u32,
    is_set: impl Fn(usize) -> bool,
) -> Result<(), OutputError> {
    image::GrayImage::from_fn(width, height, |x, y| {
        image::Luma([if is_set(y as usize * width as usize + x as usize) {
            255
        } else {
            0
        }])
    })
    .save_with_format(path, image::ImageFormat::Png)
    .map_err(|e| OutputError::Encode {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// A float32 single-channel TIFF (e.g. depth in mm, NaN = none) as two pieces of bytes: the
/// header with its one IFD, then the samples as one uncompressed strip, borrowed from the
/// image on a little-endian machine (the daemon writes 5 MB of them per capture, hashed and
/// written at once). `None` when the samples exceed TIFF's 4 GiB.
pub fn f32_tiff_pieces(image: &GrayF32) -> Option<[Cow<'_, [u8]>; 2]> {
    // Header (8 bytes), IFD at 8: entry count, 10 entries of 12 bytes, next-IFD offset 0;
    // the strip starts at 136 (4-byte aligned).
    const STRIP_OFFSET: u32 = 136;
    const LONG: u16 = 4;
    const SHORT: u16 = 3;
    let (width, height) = image.dimensions();
    let strip_bytes = u32::try_from(image.as_raw().len().checked_mul(4)?).ok()?;
    STRIP_OFFSET.checked_add(strip_bytes)?;
    let entries: [(u16, u16, u32); 10] = [
        (256, LONG, width),        // ImageWidth
        (257, LONG, height),       // ImageLength
        (258, SHORT, 32),          // BitsPerSample
        (259, SHORT, 1),           // Compression: none
        (262, SHORT, 1),           // PhotometricInterpretation: BlackIsZero
        (273, LONG, STRIP_OFFSET), // StripOffsets
        (277, SHORT, 1),           // SamplesPerPixel
        (278, LONG, height),       // RowsPerStrip: one strip
        (279, LONG, strip_bytes),  // StripByteCounts
        (339, SHORT, 3),           // SampleFormat: IEEE floating point
    ];
    let mut head = Vec::with_capacity(STRIP_OFFSET as usize);
    head.extend_from_slice(b"II");
    head.extend_from_slice(&42u16.to_le_bytes());
    head.extend_from_slice(&8u32.to_le_bytes());
    head.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    for (tag, kind, value) in entries {
        head.extend_from_slice(&tag.to_le_bytes());
        head.extend_from_slice(&kind.to_le_bytes());
        head.extend_from_slice(&1u32.to_le_bytes());
        // A SHORT value sits in the first two bytes of the 4-byte field.
        if kind == SHORT {
            head.extend_from_slice(&(value as u16).to_le_bytes());
            head.extend_from_slice(&[0, 0]);
        } else {
            head.extend_from_slice(&value.to_le_bytes());
        }
    }
    head.extend_from_slice(&0u32.to_le_bytes());
    head.resize(STRIP_OFFSET as usize, 0);
    Some([Cow::Owned(head), f32_le_bytes(image.as_raw())])
}

/// `f32` samples as little-endian bytes, borrowed on a little-endian machine.
#[cfg(target_endian = "little")]
fn f32_le_bytes(values: &[f32]) -> Cow<'_, [u8]> {
    Cow::Borrowed(bytemuck::cast_slice(values))
}

/// `f32` samples as little-endian bytes.
#[cfg(not(target_endian = "little"))]
fn f32_le_bytes(values: &[f32]) -> Cow<'_, [u8]> {
    Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect())
}

/// Writes a float32 single-channel TIFF (e.g. depth in mm, NaN = none; [`f32_tiff_pieces`]).
pub fn write_f32_tiff(path: &Path, image: &GrayF32) -> Result<(), OutputError> {
    let pieces = f32_tiff_pieces(image).ok_or_else(|| OutputError::Encode {
        path: path.to_owned(),
        message: "image too large for a TIFF".to_owned(),
    })?;
    let mut file = fs::File::create(path).map_err(write_err(path))?;
    for piece in &pieces {
        file.write_all(piece).map_err(write_err(path))?;
    }
    Ok(())
}

/// Reads a float32 single-channel TIFF written by [`write_f32_tiff`].
pub fn read_f32_tiff(path: &Path) -> Result<GrayF32, OutputError> {
    let fail = |message: String| OutputError::ReadImage {
        path: path.to_owned(),
        message,
    };
    let file = fs::File::open(path).map_err(|e| fail(e.to_string()))?;
    let mut decoder =
        tiff::decoder::Decoder::new(io::BufReader::new(file)).map_err(|e| fail(e.to_string()))?;
    let (w, h) = decoder.dimensions().map_err(|e| fail(e.to_string()))?;
    match decoder.read_image().map_err(|e| fail(e.to_string()))? {
        tiff::decoder::DecodingResult::F32(data) => {
            GrayF32::from_raw(w, h, data).ok_or_else(|| fail("sample count mismatch".into()))
        }
        _ => Err(fail("not a float32 TIFF".into())),
    }
}

pub mod colormap {
    //! Colour maps for previews: viridis-like for non-negative scalars, a smooth cyclic map
    //! for phase, a blue–white–red diverging map for signed values, a small palette for
    //! labels. NaN is black everywhere.

    /// Viridis sampled at nine points (matplotlib's published values, rounded).
    const VIRIDIS: [[f32; 3]; 9] = [
        [68.0, 1.0, 84.0],
        [71.0, 44.0, 122.0],
        [59.0, 81.0, 139.0],
        [44.0, 113.0, 142.0],
        [33.0, 144.0, 141.0],
        [39.0, 173.0, 129.0],
        [92.0, 200.0, 99.0],
        [170.0, 220.0, 50.0],
        [253.0, 231.0, 37.0],
    ];

    fn lerp_stops(stops: &[[f32; 3]], t: f32) -> [u8; 3] {
        let t = t.clamp(0.0, 1.0) * (stops.len() - 1) as f32;
        let i = (t.floor() as usize).min(stops.len() - 2);
        let f = t - i as f32;
        let (a, b) = (stops[i], stops[i + 1]);
        std::array::from_fn(|k| (a[k] + f * (b[k] - a[k])).round() as u8)
    }

    /// Viridis-like map of `t` in `[0, 1]`.
    pub fn viridis(t: f32) -> [u8; 3] {
        if t.is_nan() {
            return [0, 0, 0];
        }
        lerp_stops(&VIRIDIS, t)
    }

    /// Smooth cyclic map of a phase (radians) with the given period: equal colours a period
    /// apart.
    pub fn cyclic(phase: f32, period: f32) -> [u8; 3] {
        if !phase.is_finite() || period.is_nan() || period <= 0.0 {
            return [0, 0, 0];
        }
        let theta = std::f32::consts::TAU * (phase / period);
        let third = std::f32::consts::TAU / 3.0;
        [theta, theta - third, theta + third].map(|a| (40.0 + 200.0 * (0.5 + 0.5 * a.cos())) as u8)
    }

    /// Blue–white–red map of `t` in `[-1, 1]`.
    pub fn diverging(t: f32) -> [u8; 3] {
        if t.is_nan() {
            return [0, 0, 0];
        }
        lerp_stops(
            &[
                [59.0, 76.0, 192.0],
                [221.0, 221.0, 221.0],
                [180.0, 4.0, 38.0],
            ],
            0.5 + 0.5 * t,
        )
    }

    /// Palette for small integer labels: 0 dark grey, +1 red, −1 blue, 2 yellow, −2 cyan,
    /// 3 green, anything else white.
    pub fn label(v: f32) -> [u8; 3] {
        if v.is_nan() {
            return [0, 0, 0];
        }
        match v.round() as i64 {
            0 => [40, 40, 40],
            1 => [230, 60, 50],
            -1 => [50, 100, 230],
            2 => [240, 200, 40],
            -2 => [40, 200, 230],
            3 => [60, 190, 80],
            _ => [255, 255, 255],
        }
    }
}

/// The 1st and 99th percentile of the finite values (a robust display range); `None` when
/// there are none.
pub fn robust_range(values: &[f32]) -> Option<(f32, f32)> {
    let mut finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let last = finite.len() - 1;
    let lo_i = last / 100;
    let hi_i = last - last / 100;
    let (_, lo, _) = finite.select_nth_unstable_by(lo_i, f32::total_cmp);
    let lo = *lo;
    let (_, hi, _) = finite.select_nth_unstable_by(hi_i, f32::total_cmp);
    Some((lo, *hi))
}

/// Renders a decoder intermediate (or any camera-sized scalar image) with the colour map its
/// kind calls for: phase → cyclic (period 2π for a wrapped phase, a sixteenth of the range for
/// an unwrapped one, so fringe orders stay visible), scalar → viridis over the robust range,
/// signed → diverging, labels → palette.
pub fn colour_map(image: &GrayF32, kind: IntermediateKind) -> image::RgbImage {
    let (w, h) = image.dimensions();
    let data = image.as_raw();
    let range = robust_range(data);
    let mut rgb = vec![0u8; data.len() * 3];
    // Each map is applied by a loop of its own (monomorphic, no call per pixel).
    fn apply(rgb: &mut [u8], data: &[f32], map: impl Fn(f32) -> [u8; 3]) {
        for (pixel, &v) in rgb.chunks_exact_mut(3).zip(data) {
            pixel.copy_from_slice(&map(v));
        }
    }
    match (kind, range) {
        // All black.
        (_, None) => {}
        (IntermediateKind::Phase, Some((lo, hi))) => {
            let tau = std::f32::consts::TAU;
            let period = if hi - lo <= tau * 1.01 {
                tau
            } else {
                ((hi - lo) / 16.0).max(tau)
            };
            apply(&mut rgb, data, move |v| colormap::cyclic(v, period));
        }
        (IntermediateKind::Scalar, Some((lo, hi))) => {
            // A table of 4096 steps over the range: within 1 DN of the exact map (the
            // steepest viridis segment moves < 700 DN over the whole range), a fraction of
            // its cost (the daemon colours every capture's depth).
            const STEPS: usize = 4096;
            let table: Vec<[u8; 3]> = (0..STEPS)
                .map(|i| colormap::viridis(i as f32 / (STEPS - 1) as f32))
                .collect();
            let scale = (STEPS - 1) as f32 / (hi - lo).max(f32::MIN_POSITIVE);
            apply(&mut rgb, data, move |v| {
                let t = (v - lo) * scale;
                if t.is_nan() {
                    [0, 0, 0]
                } else {
                    // Clamped into the table; the cast of a finite value in range is exact.
                    table[t.clamp(0.0, (STEPS - 1) as f32).round() as usize]
                }
            });
        }
        (IntermediateKind::Signed, Some((lo, hi))) => {
            let span = lo.abs().max(hi.abs()).max(f32::MIN_POSITIVE);
            apply(&mut rgb, data, move |v| colormap::diverging(v / span));
        }
        (IntermediateKind::Labels, Some(_)) => apply(&mut rgb, data, colormap::label),
    }
    // `data` holds w × h values, so `rgb` is exactly w × h × 3 bytes and `from_raw` succeeds;
    // the fallback is never taken.
    image::RgbImage::from_raw(w, h, rgb).unwrap_or_else(|| image::RgbImage::new(w, h))
}

fn save_rgb(path: &Path, img: &image::RgbImage) -> Result<(), OutputError> {
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| OutputError::Encode {
            path: path.to_owned(),
            message: e.to_string(),
        })
}

/// A folder being written under a hidden temporary name next to its final path; renamed into
/// place by [`AtomicDir::commit`], removed if dropped uncommitted.
#[derive(Debug)]
pub struct AtomicDir {
    temporary: PathBuf,
    target: PathBuf,
    overwrite: bool,
    committed: bool,
}

impl AtomicDir {
    /// Starts writing `target`. Fails with [`OutputError::Exists`] if `target` exists and
    /// `overwrite` is false (checked again at commit).
    pub fn create(target: &Path, overwrite: bool) -> Result<Self, OutputError> {
        check_target(target, overwrite)?;
        let name = target
            .file_name()
            .ok_or_else(|| OutputError::BadPath(target.to_owned()))?;
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        fs::create_dir_all(&parent).map_err(write_err(&parent))?;
        let temporary = parent.join(format!(
            ".{}.partial-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
        if temporary.exists() {
            fs::remove_dir_all(&temporary).map_err(write_err(&temporary))?;
        }
        fs::create_dir(&temporary).map_err(write_err(&temporary))?;
        Ok(Self {
            temporary,
            target: target.to_owned(),
            overwrite,
            committed: false,
        })
    }

    /// Where files are written until commit.
    pub fn path(&self) -> &Path {
        &self.temporary
    }

    /// The final path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Renames the finished folder to its final name (replacing an existing one when
    /// overwriting was requested).
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        check_target(&self.target, self.overwrite)?;
        if self.target.exists() {
            let old = self.temporary.with_extension("old");
            fs::rename(&self.target, &old).map_err(write_err(&self.target))?;
            fs::rename(&self.temporary, &self.target).map_err(write_err(&self.target))?;
            fs::remove_dir_all(&old).map_err(write_err(&old))?;
        } else {
            fs::rename(&self.temporary, &self.target).map_err(write_err(&self.target))?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for AtomicDir {
    fn drop(&mut self) {
        if !self.committed {
            // Best effort: a leftover hidden partial folder is harmless and never mistaken
            // for a finished output.
            let _ = fs::remove_dir_all(&self.temporary);
        }
    }
}

/// Fails if `target` exists and may not be replaced.
pub fn check_target(target: &Path, overwrite: bool) -> Result<(), OutputError> {
    if target.exists() && !overwrite {
        return Err(OutputError::Exists(target.to_owned()));
    }
    if target.exists() && !target.is_dir() {
        return Err(OutputError::BadPath(target.to_owned()));
    }
    Ok(())
}

/// Time one stage took, measured by the caller.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StageTiming {
    /// Stage name as reported to the observer.
    pub stage: String,
    /// Duration in milliseconds.
    pub ms: f64,
}

/// What goes into a reconstruction folder besides the reconstruction itself.
#[derive(Debug, Clone)]
pub struct CaptureContext<'a> {
    /// The pattern the frames were captured with.
    pub pattern: &'a PatternDescription,
    /// The calibration snapshot, as JSON text (written to `calibration.json`).
    pub calibration_json: &'a str,
    /// Stage timings measured by the caller, in order.
    pub timings: &'a [StageTiming],
}

fn write_file(
    dir: &Path,
    name: &str,
    write: impl FnOnce(&mut BufWriter<fs::File>) -> io::Result<()>,
) -> Result<(), OutputError> {
    let path = dir.join(name);
    let file = fs::File::create(&path).map_err(write_err(&path))?;
    let mut out = BufWriter::with_capacity(1 << 16, file);
    write(&mut out).map_err(write_err(&path))?;
    out.flush().map_err(write_err(&path))?;
    Ok(())
}

/// Median and extremes of the finite depths (mm).
fn depth_stats(depth: &[f32]) -> Option<serde_json::Value> {
    let mut finite: Vec<f32> = depth.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return None;
    }
    let mid = finite.len() / 2;
    let (_, median, _) = finite.select_nth_unstable_by(mid, f32::total_cmp);
    let median = *median;
    let min = finite.iter().copied().fold(f32::INFINITY, f32::min);
    let max = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    Some(serde_json::json!({"min": min, "median": median, "max": max}))
}

/// The `report.json` document.
pub fn report_json(rec: &Reconstruction, timings: &[StageTiming]) -> serde_json::Value {
    let r = &rec.report;
    let (w, h) = rec.depth_mm.dimensions();
    let total_ms: f64 = timings.iter().map(|t| t.ms).sum();
    serde_json::json!({
        "format": "rigd-reconstruction-report",
        "version": 1,
        "camera": {"width": w, "height": h},
        "codec": r.decode.codec,
        "timings_ms": timings,
        "total_ms": total_ms,
        "valid_fraction": r.decode.valid_fraction,
        "residues": r.decode.residues,
        "branch_cuts": r.decode.branch_cuts,
        "marker_cycle": r.decode.marker_cycle,
        "marker_confidence": r.decode.marker_confidence,
        "fringe_period_camera_px": r.decode.fringe_period_camera_px,
        "measured_px": r.measured_px,
        "filled_px": r.fill.filled_px,
        "holes_filled": r.fill.holes_filled,
        "holes_too_large": r.fill.holes_too_large,
        "depth_fraction": r.depth_fraction,
        "depth_mm": depth_stats(rec.depth_mm.as_raw()),
        "vertices": r.mesh.vertices,
        "triangles": r.mesh.triangles,
        "triangles_dropped": r.mesh.triangles_dropped,
    })
}

/// Writes every output of one reconstruction into `dir` (an existing, empty folder — use
/// [`AtomicDir`] for the atomic rename), the files in parallel on the rayon pool. On failure
/// the files written so far stay in `dir` (the caller's [`AtomicDir`] never commits it).
pub fn write_reconstruction(
    dir: &Path,
    rec: &Reconstruction,
    context: &CaptureContext<'_>,
) -> Result<(), OutputError> {
    let (w, h) = rec.depth_mm.dimensions();
    let texture_png =
        export::texture_png(&rec.decoded.texture).map_err(|e| OutputError::Encode {
            path: dir.join("texture.png"),
            message: e.to_string(),
        })?;
    let intermediates = dir.join("intermediates");
    fs::create_dir(&intermediates).map_err(write_err(&intermediates))?;
    let mesh = &rec.mesh;
    let texture_png = &texture_png;
    let report = report_json(rec, context.timings);
    // Every file is independent of the others (the folder is committed only when all are
    // written): they are encoded and written in parallel, and the first failure in this
    // order is the one reported.
    type Job<'a> = Box<dyn FnOnce() -> Result<(), OutputError> + Send + 'a>;
    let mut jobs: Vec<Job<'_>> = vec![
        Box::new(|| write_f32_tiff(&dir.join("depth.tiff"), &rec.depth_mm)),
        Box::new(|| {
            save_rgb(
                &dir.join("depth.png"),
                &colour_map(&rec.depth_mm, IntermediateKind::Scalar),
            )
        }),
        Box::new(|| write_mask_png(&dir.join("mask.png"), w, h, |i| rec.measured(i))),
        Box::new(|| {
            write_mask_png(&dir.join("filled.png"), w, h, |i| {
                rec.filled.get(i).copied().unwrap_or(false)
            })
        }),
        Box::new(|| {
            save_rgb(
                &dir.join("quality.png"),
                &colour_map(&rec.decoded.modulation, IntermediateKind::Scalar),
            )
        }),
        Box::new(|| write_file(dir, "texture.png", |out| out.write_all(texture_png))),
        Box::new(|| {
            write_file(dir, "points.ply", |out| {
                export::ply::write_ply(mesh, PlyContent::Points, out)
            })
        }),
        Box::new(|| {
            write_file(dir, "mesh.ply", |out| {
                export::ply::write_ply(mesh, PlyContent::Mesh, out)
            })
        }),
        Box::new(|| {
            write_file(dir, "mesh.obj", |out| {
                export::obj::write_obj(mesh, "mesh.mtl", out)
            })
        }),
        Box::new(|| {
            write_file(dir, "mesh.mtl", |out| {
                export::obj::write_mtl("texture.png", out)
            })
        }),
        Box::new(|| write_file(dir, "mesh.wrl", |out| export::vrml::write_vrml(mesh, out))),
        Box::new(|| {
            write_file(dir, "mesh.glb", |out| {
                export::gltf::write_glb(mesh, texture_png, out)
            })
        }),
        Box::new(|| {
            write_file(dir, "pattern.json", |out| {
                out.write_all(context.pattern.to_json().as_bytes())
            })
        }),
        Box::new(|| {
            write_file(dir, "calibration.json", |out| {
                out.write_all(context.calibration_json.as_bytes())
            })
        }),
        Box::new(|| {
            write_file(dir, "report.json", |out| {
                serde_json::to_writer_pretty(&mut *out, &report).map_err(io::Error::other)?;
                out.write_all(b"\n")
            })
        }),
    ];
    for im in &rec.decoded.intermediates {
        let safe: String = im
            .name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let path = intermediates.join(format!("{safe}.png"));
        jobs.push(Box::new(move || {
            save_rgb(&path, &colour_map(&im.image, im.kind))
        }));
    }
    let results: Vec<Result<(), OutputError>> = jobs.into_par_iter().map(|job| job()).collect();
    results.into_iter().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_read_8_bit_16_bit_and_rgb_normalised() {
        let dir = tempfile::tempdir().unwrap();
        let g8 = image::GrayImage::from_fn(4, 3, |x, _| image::Luma([(x * 85) as u8]));
        g8.save(dir.path().join("g8.png")).unwrap();
        let f = read_frame(&dir.path().join("g8.png")).unwrap();
        assert_eq!(f.dimensions(), (4, 3));
        assert_eq!(f.get_pixel(3, 0).0[0], 1.0);
        assert!((f.get_pixel(1, 0).0[0] - 85.0 / 255.0).abs() < 1e-7);

        let g16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(2, 2, |x, y| {
            image::Luma([(x + 2 * y) as u16 * 20000])
        });
        g16.save(dir.path().join("g16.png")).unwrap();
        let f = read_frame(&dir.path().join("g16.png")).unwrap();
        assert!((f.get_pixel(1, 1).0[0] - 60000.0 / 65535.0).abs() < 1e-7);

        let rgb = image::RgbImage::from_pixel(2, 2, image::Rgb([255, 0, 51]));
        rgb.save(dir.path().join("rgb.png")).unwrap();
        let f = read_frame(&dir.path().join("rgb.png")).unwrap();
        assert!((f.get_pixel(0, 0).0[0] - 306.0 / 765.0).abs() < 1e-6);
    }

    #[test]
    fn unreadable_and_truncated_frames_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.png");
        let err = read_frame(&missing).unwrap_err().to_string();
        assert!(err.contains("missing.png"), "{err}");

        let g = image::GrayImage::from_fn(64, 64, |x, y| image::Luma([(x ^ y) as u8]));
        let full = dir.path().join("full.png");
        g.save(&full).unwrap();
        let bytes = fs::read(&full).unwrap();
        let cut = dir.path().join("cut.png");
        fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_frame(&cut).unwrap_err().to_string();
        assert!(err.contains("cut.png"), "{err}");

        let junk = dir.path().join("junk.png");
        fs::write(&junk, b"not an image at all").unwrap();
        assert!(
            read_frame(&junk)
                .unwrap_err()
                .to_string()
                .contains("junk.png")
        );
    }

    #[test]
    fn depth_tiff_round_trips_with_nan() {
        let dir = tempfile::tempdir().unwrap();
        let depth = GrayF32::from_fn(5, 4, |x, y| {
            image::Luma([if x == 2 {
                f32::NAN
            } else {
                600.0 + x as f32 * 0.125 + y as f32
            }])
        });
        let path = dir.path().join("depth.tiff");
        write_f32_tiff(&path, &depth).unwrap();
        let back = read_f32_tiff(&path).unwrap();
        assert_eq!(back.dimensions(), (5, 4));
        for (a, b) in depth.as_raw().iter().zip(back.as_raw()) {
            assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()));
        }
    }

    #[test]
    fn atomic_dir_appears_only_on_commit_and_vanishes_on_drop() {
        let root = tempfile::tempdir().unwrap();
        let target = root.path().join("out");
        {
            let dir = AtomicDir::create(&target, false).unwrap();
            fs::write(dir.path().join("a.txt"), b"x").unwrap();
            assert!(!target.exists());
            // dropped without commit
        }
        assert!(!target.exists());
        assert_eq!(
            fs::read_dir(root.path()).unwrap().count(),
            0,
            "no leftovers"
        );

        let dir = AtomicDir::create(&target, false).unwrap();
        fs::write(dir.path().join("a.txt"), b"x").unwrap();
        dir.commit().unwrap();
        assert!(target.join("a.txt").exists());

        assert!(matches!(
            AtomicDir::create(&target, false),
            Err(OutputError::Exists(_))
        ));
        let dir = AtomicDir::create(&target, true).unwrap();
        fs::write(dir.path().join("b.txt"), b"y").unwrap();
        dir.commit().unwrap();
        assert!(target.join("b.txt").exists() && !target.join("a.txt").exists());
        assert_eq!(fs::read_dir(root.path()).unwrap().count(), 1);
    }

    #[test]
    fn colour_maps_cover_their_ranges() {
        assert_eq!(colormap::viridis(0.0), [68, 1, 84]);
        assert_eq!(colormap::viridis(1.0), [253, 231, 37]);
        assert_eq!(colormap::viridis(f32::NAN), [0, 0, 0]);
        let tau = std::f32::consts::TAU;
        assert_eq!(colormap::cyclic(0.3, tau), colormap::cyclic(0.3 + tau, tau));
        assert_ne!(colormap::cyclic(0.0, tau), colormap::cyclic(tau / 2.0, tau));
        assert_eq!(colormap::diverging(0.0), [221, 221, 221]);
        assert_ne!(colormap::label(1.0), colormap::label(-1.0));
        let img = GrayF32::from_fn(10, 1, |x, _| image::Luma([x as f32]));
        let rgb = colour_map(&img, IntermediateKind::Scalar);
        assert_eq!(rgb.get_pixel(0, 0).0, [68, 1, 84]);
        assert_eq!(rgb.get_pixel(9, 0).0, [253, 231, 37]);
    }

    #[test]
    fn the_tabulated_scalar_map_is_within_one_level_of_the_exact_one() {
        // A depth-like ramp (500..750 mm) with holes: the robust range is its 1st..99th
        // percentile, every pixel within 1 DN of viridis at its exact position.
        let n = 10_000u32;
        let img = GrayF32::from_fn(n, 1, |x, _| {
            image::Luma([if x % 97 == 0 {
                f32::NAN
            } else {
                500.0 + 0.025 * x as f32
            }])
        });
        let (lo, hi) = robust_range(img.as_raw()).unwrap();
        let rgb = colour_map(&img, IntermediateKind::Scalar);
        for x in 0..n {
            let v = img.get_pixel(x, 0).0[0];
            let exact = colormap::viridis((v - lo) / (hi - lo));
            let got = rgb.get_pixel(x, 0).0;
            for k in 0..3 {
                assert!(got[k].abs_diff(exact[k]) <= 1, "{v}: {got:?} vs {exact:?}");
            }
        }
    }
}
