//! The files of a stored capture, encoded in memory (the store checksums what it writes):
//! raw frames (`frames/NNN.png`), `depth.tiff` (float32 mm, NaN = none), `depth.png` (colour
//! preview), `mask.png`,
//! `texture.png`, `mesh.glb`, `mesh.ply` (off by default, see [`OutputSet`]), `pattern.json`,
//! `calibration.json`, `report.json`. OBJ/VRML and the decoder intermediates are left to
//! `rigd reconstruct`. Every file is encoded straight into the store's sink (hashed and
//! written as it is produced) and fsynced by the thread that wrote it: frames while the later
//! slides are grabbed ([`FrameWriters`]), the depth map's files while the mesh is built. The
//! GLB, written once the mesh is there (hashed and written at the same time, ~20 MB), is the
//! last file: the commit fsyncs it together with the small files ([`write_outputs`]).

use image::ImageEncoder;
use rig_fringe::{IntermediateKind, PatternDescription, StageObserver};
use rig_hal::{Clock, Frame, MonoTime, Pixels};
use rig_recon::export::ply::PlyContent;
use rig_recon::output::StageTiming;
use rig_recon::{DepthMap, Mesh, Reconstruction};
use rig_store::{FileSink, StagedCapture, WrittenFile};
use std::io::Write;
use std::sync::Arc;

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

/// `data` (`width × height` pixels of `colour`) as PNG into `out`, fast compression: captures
/// are written on the trigger-to-stored path.
fn png(
    out: impl std::io::Write,
    width: u32,
    height: u32,
    data: &[u8],
    colour: image::ExtendedColorType,
) -> Result<(), String> {
    image::codecs::png::PngEncoder::new_with_quality(
        out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(data, width, height, colour)
    .map_err(|e| e.to_string())
}

fn png_frame(frame: &Frame, out: impl std::io::Write) -> Result<(), String> {
    match &frame.pixels {
        Pixels::Gray8(v) => png(
            out,
            frame.width,
            frame.height,
            v,
            image::ExtendedColorType::L8,
        ),
        Pixels::Gray16(v) => {
            // PNG stores 16-bit samples big-endian; the encoder takes native-endian bytes.
            let bytes: Vec<u8> = v.iter().flat_map(|p| p.to_ne_bytes()).collect();
            png(
                out,
                frame.width,
                frame.height,
                &bytes,
                image::ExtendedColorType::L16,
            )
        }
    }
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

/// What writing one file of a capture cost, kept in its `capture.json` (`files_ms`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FileTiming {
    /// Name inside the capture.
    pub file: String,
    /// Size (bytes).
    pub bytes: u64,
    /// Encoding, hashing and writing to the page cache (ms).
    pub write_ms: f64,
    /// Its fsync (ms; 0 for a file the commit fsyncs).
    pub fsync_ms: f64,
}

/// A file written and fsynced, to hand back to its staged capture, with its cost.
#[derive(Debug)]
pub struct FinishedFile {
    /// For [`StagedCapture::add_written`].
    pub written: WrittenFile,
    /// What it cost.
    pub timing: FileTiming,
}

/// Encodes into `sink` (`encode`), then fsyncs it, timing both with `clock`.
fn write_through(
    sink: Result<FileSink, String>,
    clock: &dyn Clock,
    encode: impl FnOnce(&mut FileSink) -> Result<(), String>,
) -> Result<FinishedFile, String> {
    write_and_close(sink, clock, Durability::Fsync, encode)
}

/// Whether a file's writer fsyncs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Durability {
    /// The writer fsyncs it (in the background, while the capture goes on).
    Fsync,
    /// The commit fsyncs it, with the small files (the last file written: its fsync then
    /// overlaps theirs instead of coming before them).
    AtCommit,
}

/// Encodes into `sink` (`encode`) and closes it, fsynced or left to the commit, timing both
/// with `clock`.
fn write_and_close(
    sink: Result<FileSink, String>,
    clock: &dyn Clock,
    durability: Durability,
    encode: impl FnOnce(&mut FileSink) -> Result<(), String>,
) -> Result<FinishedFile, String> {
    let mut sink = sink?;
    let name = sink.name().to_string();
    let started = clock.now();
    encode(&mut sink).map_err(|e| format!("writing {name}: {e}"))?;
    let encoded = clock.now();
    let written = match durability {
        Durability::Fsync => sink.finish(),
        Durability::AtCommit => sink.close(),
    }
    .map_err(|e| e.to_string())?;
    let synced = clock.now();
    Ok(FinishedFile {
        timing: FileTiming {
            file: name,
            bytes: written.entry().size,
            write_ms: encoded.since(started).as_secs_f64() * 1e3,
            fsync_ms: synced.since(encoded).as_secs_f64() * 1e3,
        },
        written,
    })
}

/// Creates `name` in `staged`; the error as text (it surfaces when the capture is stored).
fn sink(staged: &mut StagedCapture, name: &str) -> Result<FileSink, String> {
    staged.create_file(name, None).map_err(|e| e.to_string())
}

/// The raw frames, each PNG-encoded, written and fsynced on a background thread as soon as it
/// is kept (while the next slides are shown and grabbed); collected when the capture is
/// stored.
#[derive(Debug, Default)]
pub struct FrameWriters {
    pending: Vec<(usize, Writing)>,
}

#[derive(Debug)]
enum Writing {
    Running(std::thread::JoinHandle<Result<FinishedFile, String>>),
    Done(Result<FinishedFile, String>),
}

impl FrameWriters {
    /// Starts writing slide `step`'s frame as `frames/NNN.png` into `staged`.
    pub fn start(
        &mut self,
        staged: &mut StagedCapture,
        step: usize,
        frame: Frame,
        clock: Arc<dyn Clock>,
    ) {
        let sink = sink(staged, &format!("frames/{step:03}.png"));
        let writing = match std::thread::Builder::new()
            .name("rigd-frame-png".into())
            .spawn(move || write_through(sink, clock.as_ref(), |out| png_frame(&frame, out)))
        {
            Ok(handle) => Writing::Running(handle),
            // The capture then fails to store (its folder goes with it).
            Err(e) => Writing::Done(Err(format!("cannot start a frame writer: {e}"))),
        };
        self.pending.push((step, writing));
    }

    /// Drops every writer (a failed capture, whose folder goes); running ones finish on
    /// their own.
    pub fn clear(&mut self) {
        self.pending.clear();
    }

    /// Waits for every writer, by slide.
    pub fn finish(&mut self) -> Vec<Result<FinishedFile, String>> {
        let mut pending = std::mem::take(&mut self.pending);
        pending.sort_by_key(|(step, _)| *step);
        pending
            .into_iter()
            .map(|(step, writing)| match writing {
                Writing::Running(handle) => handle
                    .join()
                    .unwrap_or_else(|_| Err(format!("writing frame {step} panicked"))),
                Writing::Done(result) => result,
            })
            .collect()
    }
}

/// Writes the outputs of a capture's depth map into `staged` while `mesh` runs on this
/// thread: `depth.tiff`, `depth.png`, `mask.png` and `texture.png` each on a thread of its
/// own from the start, then `mesh.glb` (and `mesh.ply`) once the mesh is there. Each file is
/// encoded straight into its sink (hashed and written as it is produced) and fsynced by the
/// thread that wrote it, except `mesh.glb`, which the commit fsyncs. `pattern.json`, `calibration.json` and `report.json` are left to
/// the caller (the report needs the finished timings). Returns the mesh and one result per
/// file.
pub fn write_outputs<M, E>(
    staged: &mut StagedCapture,
    depth: &DepthMap,
    outputs: &OutputSet,
    clock: &dyn Clock,
    mesh: impl FnOnce() -> Result<M, E>,
    mesh_of: impl Fn(&M) -> &Mesh,
) -> (Result<M, E>, Vec<Result<FinishedFile, String>>) {
    use CaptureOutput::*;
    let (w, h) = depth.depth_mm.dimensions();
    let mut sinks =
        |output: CaptureOutput, name: &str| outputs.contains(output).then(|| sink(staged, name));
    let depth_tiff = sinks(Depth, "depth.tiff");
    let depth_png = sinks(DepthPreview, "depth.png");
    let mask_png = sinks(Mask, "mask.png");
    let texture_png = sinks(Texture, "texture.png");
    let glb = sinks(MeshGlb, "mesh.glb");
    let ply = sinks(MeshPly, "mesh.ply");
    let want_texture = texture_png.is_some() || glb.is_some();
    std::thread::scope(|scope| {
        let mut jobs = Vec::new();
        if let Some(sink) = depth_tiff {
            jobs.push(scope.spawn(move || {
                write_through(sink, clock, |out| {
                    let tiff = rig_recon::output::f32_tiff_pieces(&depth.depth_mm)
                        .ok_or_else(|| "depth map too large for a TIFF".to_owned())?;
                    out.write_pieces(&[&tiff[0], &tiff[1]])
                        .map_err(|e| e.to_string())
                })
            }));
        }
        if let Some(sink) = depth_png {
            jobs.push(scope.spawn(move || {
                write_through(sink, clock, |out| {
                    // The depth as a colour-mapped preview (viridis over the robust range).
                    let preview =
                        rig_recon::output::colour_map(&depth.depth_mm, IntermediateKind::Scalar);
                    png(out, w, h, preview.as_raw(), image::ExtendedColorType::Rgb8)
                })
            }));
        }
        if let Some(sink) = mask_png {
            jobs.push(scope.spawn(move || {
                write_through(sink, clock, |out| {
                    let mask: Vec<u8> = (0..(w as usize * h as usize))
                        .map(|i| if depth.measured(i) { 255 } else { 0 })
                        .collect();
                    png(out, w, h, &mask, image::ExtendedColorType::L8)
                })
            }));
        }
        // The texture's PNG, also embedded in the GLB.
        let texture = want_texture.then(|| {
            scope.spawn(move || {
                let bytes = rig_recon::export::texture_png(&depth.decoded.texture)
                    .map_err(|e| e.to_string())?;
                let file = texture_png.map(|sink| {
                    write_through(sink, clock, |out| {
                        out.write_all(&bytes).map_err(|e| e.to_string())
                    })
                });
                Ok::<_, String>((bytes, file))
            })
        });
        let mesh = mesh();
        let mut files: Vec<Result<FinishedFile, String>> = Vec::new();
        let texture = texture.map(|t| {
            t.join()
                .unwrap_or_else(|_| Err("encoding the texture panicked".to_owned()))
        });
        let texture_bytes = match texture {
            Some(Ok((bytes, file))) => {
                files.extend(file);
                Some(Ok(bytes))
            }
            Some(Err(e)) => Some(Err(e)),
            None => None,
        };
        if let Ok(m) = &mesh {
            let mesh = mesh_of(m);
            // The mesh lives in this scope only: its writers get a scope of their own.
            std::thread::scope(|mesh_scope| {
                let ply_job = ply.map(|sink| {
                    mesh_scope.spawn(move || {
                        write_through(sink, clock, |out| {
                            rig_recon::export::ply::write_ply(mesh, PlyContent::Mesh, out)
                                .map_err(|e| e.to_string())
                        })
                    })
                });
                if let Some(sink) = glb {
                    files.push(match &texture_bytes {
                        Some(Ok(png)) => {
                            write_and_close(sink, clock, Durability::AtCommit, |out| {
                                // Hashed and written at the same time: ~20 MB on the
                                // trigger-to-stored path, after the mesh; fsynced by the commit.
                                let glb = rig_recon::export::gltf::glb_pieces(mesh, png)
                                    .map_err(|e| e.to_string())?;
                                out.write_pieces(&glb.pieces()).map_err(|e| e.to_string())
                            })
                        }
                        Some(Err(e)) => Err(e.clone()),
                        None => Err("no texture for mesh.glb".to_owned()),
                    });
                }
                if let Some(job) = ply_job {
                    files.push(
                        job.join()
                            .unwrap_or_else(|_| Err("writing mesh.ply panicked".to_owned())),
                    );
                }
            });
        } else if let Some(Err(e)) = &texture_bytes {
            files.push(Err(e.clone()));
        }
        for job in jobs {
            files.push(
                job.join()
                    .unwrap_or_else(|_| Err("an output writer panicked".to_owned())),
            );
        }
        (mesh, files)
    })
}

/// `pattern.json`, `calibration.json` and `report.json`: `(name, bytes)`.
pub fn small_outputs(
    rec: &Reconstruction,
    pattern: &PatternDescription,
    calibration_json: &str,
    timings: &[StageTiming],
) -> Result<Vec<(String, Vec<u8>)>, String> {
    let report = rig_recon::output::report_json(rec, timings);
    Ok(vec![
        ("pattern.json".into(), pattern.to_json().into_bytes()),
        (
            "calibration.json".into(),
            calibration_json.as_bytes().to_vec(),
        ),
        (
            "report.json".into(),
            serde_json::to_vec_pretty(&report).map_err(|e| e.to_string())?,
        ),
    ])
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
    let mut bytes = Vec::new();
    png(
        &mut bytes,
        sw,
        sh,
        rgb.as_raw(),
        image::ExtendedColorType::Rgb8,
    )?;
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
