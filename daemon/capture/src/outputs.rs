//! The files of a stored capture, encoded in memory (the store checksums what it writes):
//! raw frames (`frames/NNN.png`), `depth.tiff` (float32 mm, NaN = none), `depth.png` (colour
//! preview), `mask.png`,
//! `texture.png`, `mesh.glb`, `mesh.ply` (off by default, see [`OutputSet`]), `pattern.json`,
//! `calibration.json`, `report.json`. OBJ/VRML and the decoder intermediates are left to
//! `rigd reconstruct`. Frames are encoded while the later slides are grabbed
//! ([`FrameEncodings`]), the other files in parallel once the reconstruction is done.

use image::ImageEncoder;
use rig_fringe::{IntermediateKind, PatternDescription, StageObserver};
use rig_hal::{Clock, Frame, MonoTime, Pixels};
use rig_recon::Reconstruction;
use rig_recon::export::ply::PlyContent;
use rig_recon::output::StageTiming;
use std::io::Cursor;

/// Times the reconstruction stages with a [`Clock`].
pub struct StageClock<'a> {
    clock: &'a dyn Clock,
    last: MonoTime,
    timings: Vec<StageTiming>,
}

impl<'a> StageClock<'a> {
    /// Starts timing now.
    pub fn new(clock: &'a dyn Clock) -> Self {
        Self {
            clock,
            last: clock.now(),
            timings: Vec::new(),
        }
    }

    /// The recorded timings.
    pub fn into_timings(self) -> Vec<StageTiming> {
        self.timings
    }
}

impl StageObserver for StageClock<'_> {
    fn stage_done(&mut self, stage: &'static str) {
        let now = self.clock.now();
        self.timings.push(StageTiming {
            stage: stage.to_owned(),
            ms: now.since(self.last).as_secs_f64() * 1e3,
        });
        self.last = now;
    }
}

/// A PNG of `data` (`width × height` pixels of `colour`), fast compression: captures are
/// written on the trigger-to-stored path.
fn png(
    width: u32,
    height: u32,
    data: &[u8],
    colour: image::ExtendedColorType,
) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(data, width, height, colour)
    .map_err(|e| e.to_string())?;
    Ok(out)
}

fn png_gray8(width: u32, height: u32, data: &[u8]) -> Result<Vec<u8>, String> {
    png(width, height, data, image::ExtendedColorType::L8)
}

fn png_frame(frame: &Frame) -> Result<Vec<u8>, String> {
    match &frame.pixels {
        Pixels::Gray8(v) => png_gray8(frame.width, frame.height, v),
        Pixels::Gray16(v) => {
            let bytes: Vec<u8> = v.iter().flat_map(|p| p.to_ne_bytes()).collect();
            png(
                frame.width,
                frame.height,
                &bytes,
                image::ExtendedColorType::L16,
            )
        }
    }
}

fn tiff_f32(width: u32, height: u32, data: &[f32]) -> Result<Vec<u8>, String> {
    let mut out = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut out)
        .and_then(|mut enc| {
            enc.write_image::<tiff::encoder::colortype::Gray32Float>(width, height, data)
        })
        .map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

/// One optional file (or group of files) of a stored capture; which are written is
/// configurable (`[capture] outputs` in the daemon's TOML). `pattern.json`,
/// `calibration.json` and `report.json` are always written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CaptureOutput {
    /// The raw camera frames, `frames/NNN.png`.
    Frames,
    /// `depth.tiff`: float32 depth (mm, NaN = none).
    Depth,
    /// `depth.png`: the depth colour-mapped for browsers.
    DepthPreview,
    /// `mask.png`: 255 where the depth is measured (not filled).
    Mask,
    /// `texture.png`: the decoded texture.
    Texture,
    /// `mesh.glb`: the textured mesh (glTF binary).
    MeshGlb,
    /// `mesh.ply`: the same mesh as PLY (untextured; off by default: it duplicates the GLB
    /// and costs ~20 MB per capture on the trigger-to-stored path).
    MeshPly,
}

/// Which optional outputs a capture gets.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputSet(std::collections::BTreeSet<CaptureOutput>);

impl Default for OutputSet {
    /// Everything but `mesh.ply`.
    fn default() -> Self {
        use CaptureOutput::*;
        Self::new([Frames, Depth, DepthPreview, Mask, Texture, MeshGlb])
    }
}

impl OutputSet {
    /// Exactly `outputs`.
    pub fn new(outputs: impl IntoIterator<Item = CaptureOutput>) -> Self {
        Self(outputs.into_iter().collect())
    }

    /// Every output.
    pub fn all() -> Self {
        use CaptureOutput::*;
        Self::new([Frames, Depth, DepthPreview, Mask, Texture, MeshGlb, MeshPly])
    }

    /// Whether `output` is written.
    pub fn contains(&self, output: CaptureOutput) -> bool {
        self.0.contains(&output)
    }
}

/// The raw frames' PNGs, encoded on background threads as the frames are kept (while the
/// next slides are shown and grabbed), collected when the capture is stored.
#[derive(Debug, Default)]
pub struct FrameEncodings {
    pending: Vec<(usize, Encoding)>,
}

#[derive(Debug)]
enum Encoding {
    Running(std::thread::JoinHandle<Result<Vec<u8>, String>>),
    Done(Result<Vec<u8>, String>),
}

impl FrameEncodings {
    /// Starts encoding slide `step`'s frame.
    pub fn start(&mut self, step: usize, frame: Frame) {
        let frame = std::sync::Arc::new(frame);
        let for_thread = frame.clone();
        let encoding = match std::thread::Builder::new()
            .name("rigd-frame-png".into())
            .spawn(move || png_frame(&for_thread))
        {
            Ok(handle) => Encoding::Running(handle),
            // No thread to spare: encode here, in the capture loop.
            Err(_) => Encoding::Done(png_frame(&frame)),
        };
        self.pending.push((step, encoding));
    }

    /// Drops every encoding (a failed capture); running ones finish on their own.
    pub fn clear(&mut self) {
        self.pending.clear();
    }

    /// Waits for every encoding: `(frames/NNN.png, bytes)` by slide.
    pub fn finish(&mut self) -> Result<Vec<(String, Vec<u8>)>, String> {
        let mut pending = std::mem::take(&mut self.pending);
        pending.sort_by_key(|(step, _)| *step);
        pending
            .into_iter()
            .map(|(step, encoding)| {
                let bytes = match encoding {
                    Encoding::Running(handle) => handle
                        .join()
                        .map_err(|_| format!("encoding frame {step} panicked"))??,
                    Encoding::Done(result) => result?,
                };
                Ok((format!("frames/{step:03}.png"), bytes))
            })
            .collect()
    }
}

/// Encodes every file of a capture but the raw frames (see [`FrameEncodings`]): `(name,
/// bytes)`. The encoders run in parallel (one scoped thread per file).
pub fn encode_outputs(
    rec: &Reconstruction,
    outputs: &OutputSet,
    pattern: &PatternDescription,
    calibration_json: &str,
    timings: &[StageTiming],
) -> Result<Vec<(String, Vec<u8>)>, String> {
    type Encoder<'s> = Box<dyn FnOnce() -> Result<Vec<(String, Vec<u8>)>, String> + Send + 's>;
    let (w, h) = rec.depth_mm.dimensions();
    let mut jobs: Vec<Encoder<'_>> = Vec::new();
    if outputs.contains(CaptureOutput::Depth) {
        jobs.push(Box::new(move || {
            Ok(vec![(
                "depth.tiff".into(),
                tiff_f32(w, h, rec.depth_mm.as_raw())?,
            )])
        }));
    }
    if outputs.contains(CaptureOutput::DepthPreview) {
        jobs.push(Box::new(move || {
            // The depth as a colour-mapped preview (viridis over the robust depth range).
            let preview = rig_recon::output::colour_map(&rec.depth_mm, IntermediateKind::Scalar);
            Ok(vec![(
                "depth.png".into(),
                png(w, h, preview.as_raw(), image::ExtendedColorType::Rgb8)?,
            )])
        }));
    }
    if outputs.contains(CaptureOutput::Mask) {
        jobs.push(Box::new(move || {
            let mask: Vec<u8> = (0..(w as usize * h as usize))
                .map(|i| if rec.measured(i) { 255 } else { 0 })
                .collect();
            Ok(vec![("mask.png".into(), png_gray8(w, h, &mask)?)])
        }));
    }
    let glb = outputs.contains(CaptureOutput::MeshGlb);
    let texture = outputs.contains(CaptureOutput::Texture);
    if glb || texture {
        jobs.push(Box::new(move || {
            let png =
                rig_recon::export::texture_png(&rec.decoded.texture).map_err(|e| e.to_string())?;
            let mut files = Vec::new();
            if glb {
                let mut bytes = Vec::new();
                rig_recon::export::gltf::write_glb(&rec.mesh, &png, &mut bytes)
                    .map_err(|e| e.to_string())?;
                files.push(("mesh.glb".into(), bytes));
            }
            if texture {
                files.push(("texture.png".into(), png));
            }
            Ok(files)
        }));
    }
    if outputs.contains(CaptureOutput::MeshPly) {
        jobs.push(Box::new(move || {
            let mut ply = Vec::new();
            rig_recon::export::ply::write_ply(&rec.mesh, PlyContent::Mesh, &mut ply)
                .map_err(|e| e.to_string())?;
            Ok(vec![("mesh.ply".into(), ply)])
        }));
    }
    let mut files: Vec<(String, Vec<u8>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = jobs.into_iter().map(|job| scope.spawn(job)).collect();
        let mut files = Vec::new();
        for handle in handles {
            let encoded = handle
                .join()
                .map_err(|_| "an output encoder panicked".to_owned())??;
            files.extend(encoded);
        }
        Ok::<_, String>(files)
    })?;
    files.push(("pattern.json".into(), pattern.to_json().into_bytes()));
    files.push((
        "calibration.json".into(),
        calibration_json.as_bytes().to_vec(),
    ));
    let report = rig_recon::output::report_json(rec, timings);
    files.push((
        "report.json".into(),
        serde_json::to_vec_pretty(&report).map_err(|e| e.to_string())?,
    ));
    Ok(files)
}

/// A live-preview depth map, ready for the event stream.
#[derive(Debug, Clone, PartialEq)]
pub struct PreviewPng {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Depth at the bottom of the colour scale (mm; NaN without depth).
    pub z_min_mm: f32,
    /// Depth at the top (mm).
    pub z_max_mm: f32,
    /// Fraction of pixels with depth.
    pub depth_fraction: f32,
    /// The colour-mapped PNG, base64.
    pub base64: String,
}

/// `depth_mm` shrunk by `shrink` (mean of the finite depths of each `shrink × shrink` block,
/// NaN when none), colour-mapped over its robust range (viridis) and PNG-encoded (fast).
pub fn preview_png(depth_mm: &rig_fringe::GrayF32, shrink: u32) -> Result<PreviewPng, String> {
    use base64::Engine as _;
    let k = shrink.max(1);
    let (w, h) = depth_mm.dimensions();
    let (sw, sh) = (w.div_ceil(k).max(1), h.div_ceil(k).max(1));
    let data = depth_mm.as_raw();
    let mut small = vec![f32::NAN; sw as usize * sh as usize];
    for (i, out) in small.iter_mut().enumerate() {
        let (bx, by) = (i as u32 % sw, i as u32 / sw);
        let (mut sum, mut n) = (0.0f64, 0u32);
        for y in by * k..((by + 1) * k).min(h) {
            let row = &data[(y * w) as usize..((y + 1) * w) as usize];
            for &z in &row[(bx * k) as usize..((bx + 1) * k).min(w) as usize] {
                if z.is_finite() {
                    sum += f64::from(z);
                    n += 1;
                }
            }
        }
        if n > 0 {
            *out = (sum / f64::from(n)) as f32;
        }
    }
    let with_depth = small.iter().filter(|z| z.is_finite()).count();
    let (z_min_mm, z_max_mm) =
        rig_recon::output::robust_range(&small).unwrap_or((f32::NAN, f32::NAN));
    let small = rig_fringe::GrayF32::from_raw(sw, sh, small)
        .ok_or_else(|| "preview size mismatch".to_owned())?;
    let rgb = rig_recon::output::colour_map(&small, IntermediateKind::Scalar);
    let bytes = png(sw, sh, rgb.as_raw(), image::ExtendedColorType::Rgb8)?;
    Ok(PreviewPng {
        width: sw,
        height: sh,
        z_min_mm,
        z_max_mm,
        depth_fraction: with_depth as f32 / (sw as f32 * sh as f32),
        base64: base64::engine::general_purpose::STANDARD.encode(bytes),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_preview_averages_blocks_and_keeps_holes() {
        // 8×4 depth map: left half 500 mm, right half 600 mm with one NaN, and a 4×4 block
        // without any depth at all on a third column of blocks.
        let (w, h) = (12u32, 4u32);
        let mut depth = vec![f32::NAN; (w * h) as usize];
        for y in 0..h {
            for x in 0..8 {
                depth[(y * w + x) as usize] = if x < 4 { 500.0 } else { 600.0 };
            }
        }
        depth[(w + 5) as usize] = f32::NAN;
        let map = rig_fringe::GrayF32::from_raw(w, h, depth).unwrap();
        let preview = preview_png(&map, 4).unwrap();
        assert_eq!((preview.width, preview.height), (3, 1));
        assert_eq!((preview.z_min_mm, preview.z_max_mm), (500.0, 600.0));
        assert!((preview.depth_fraction - 2.0 / 3.0).abs() < 1e-6);
        use base64::Engine as _;
        let png = base64::engine::general_purpose::STANDARD
            .decode(&preview.base64)
            .unwrap();
        let image = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(image.dimensions(), (3, 1));
        // The two measured blocks get different colours.
        assert_ne!(image.get_pixel(0, 0), image.get_pixel(1, 0));
    }

    #[test]
    fn ply_is_off_by_default_and_every_output_has_a_name() {
        assert!(!OutputSet::default().contains(CaptureOutput::MeshPly));
        assert!(OutputSet::all().contains(CaptureOutput::MeshPly));
        let parsed: Vec<CaptureOutput> =
            serde_json::from_str(r#"["frames", "depth-preview", "mesh-glb", "mesh-ply"]"#).unwrap();
        assert_eq!(
            parsed,
            [
                CaptureOutput::Frames,
                CaptureOutput::DepthPreview,
                CaptureOutput::MeshGlb,
                CaptureOutput::MeshPly
            ]
        );
    }
}
