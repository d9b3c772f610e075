//! The files of a stored capture, encoded in memory (the store checksums what it writes):
//! raw frames (`frames/NNN.png`), `depth.tiff` (float32 mm, NaN = none), `depth.png` (colour
//! preview), `mask.png`,
//! `texture.png`, `mesh.ply`, `mesh.glb`, `pattern.json`, `calibration.json`, `report.json`.
//! OBJ/VRML and the decoder intermediates are left to `rigd reconstruct`.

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

/// Encodes every file of a capture: `(name, bytes)` in writing order.
pub fn encode_outputs(
    rec: &Reconstruction,
    frames: &[&Frame],
    pattern: &PatternDescription,
    calibration_json: &str,
    timings: &[StageTiming],
) -> Result<Vec<(String, Vec<u8>)>, String> {
    let mut files = Vec::new();
    for (i, frame) in frames.iter().enumerate() {
        files.push((format!("frames/{i:03}.png"), png_frame(frame)?));
    }
    let (w, h) = rec.depth_mm.dimensions();
    files.push(("depth.tiff".into(), tiff_f32(w, h, rec.depth_mm.as_raw())?));
    // The depth as a colour-mapped preview (viridis over the robust depth range) for browsers.
    let depth_preview = rig_recon::output::colour_map(&rec.depth_mm, IntermediateKind::Scalar);
    files.push((
        "depth.png".into(),
        png(w, h, depth_preview.as_raw(), image::ExtendedColorType::Rgb8)?,
    ));
    let mask: Vec<u8> = (0..(w as usize * h as usize))
        .map(|i| if rec.measured(i) { 255 } else { 0 })
        .collect();
    files.push(("mask.png".into(), png_gray8(w, h, &mask)?));
    let texture =
        rig_recon::export::texture_png(&rec.decoded.texture).map_err(|e| e.to_string())?;
    let mut ply = Vec::new();
    rig_recon::export::ply::write_ply(&rec.mesh, PlyContent::Mesh, &mut ply)
        .map_err(|e| e.to_string())?;
    files.push(("mesh.ply".into(), ply));
    let mut glb = Vec::new();
    rig_recon::export::gltf::write_glb(&rec.mesh, &texture, &mut glb).map_err(|e| e.to_string())?;
    files.push(("mesh.glb".into(), glb));
    files.push(("texture.png".into(), texture));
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
