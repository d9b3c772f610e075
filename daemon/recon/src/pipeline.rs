//! The pure reconstruction pipeline: decode → triangulate → fill small holes → points and
//! normals → mesh.
//!
//! A [`Reconstructor`] owns the [`Triangulator`] of one calibration (its per-pixel camera rays
//! are computed once) and is meant to be kept and reused for every capture made with that
//! calibration; [`reconstruct`] is the one-shot convenience.
//!
//! Stage names reported to the observer: `"linearise"` (only with a response to undo), the
//! decoder's own, then `"triangulate"`, `"fill"`, `"points"`, `"mesh"` (vertex normals included).

use crate::fill::{FillOptions, FillReport, fill_small_holes};
use crate::linearise::FrameLineariser;
use crate::mesh::{Mesh, MeshError, MeshOptions, MeshReport, build_mesh_with_point_normals};
use rig_calibration::{Calibration, ResponseCurve, TriangulationError, Triangulator};
use rig_fringe::decode::EarlyDecode;
use rig_fringe::{
    DecodeError, DecodeOptions, DecodeReport, Decoded, GrayF32, PatternDescription, StageObserver,
};
use std::sync::Arc;

/// All knobs of the pipeline.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReconOptions {
    /// Decoder options (unwrap order, modulation threshold).
    pub decode: DecodeOptions,
    /// Hole filling.
    pub fill: FillOptions,
    /// Mesh building.
    pub mesh: MeshOptions,
    /// Radiometric response to undo on the camera frames before decoding (see
    /// [`FrameLineariser`]); `None` decodes the frames as they are (a linear rig, or slides
    /// that were pre-distorted for the response instead).
    pub linearise_with: Option<ResponseCurve>,
    /// Precompute the triangulator's per-pixel column table
    /// ([`Triangulator::with_column_table`]): about 2.6 s CPU and 36 bytes per camera pixel
    /// once, then a 1280×1024 depth map with a distorted projector costs ~26 ms CPU instead of
    /// ~50 ms. For a [`Reconstructor`] kept across captures (the daemon), not for one-shot
    /// runs; no effect without projector distortion.
    pub column_table: bool,
}

/// Figures about one reconstruction (what `report.json` holds besides timings).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReconReport {
    /// The decoder's figures (codec, fringe period, residues, marker cycle and confidence,
    /// decoded fraction).
    pub decode: DecodeReport,
    /// Pixels with measured (triangulated) depth.
    pub measured_px: usize,
    /// Hole filling.
    pub fill: FillReport,
    /// Fraction of camera pixels with depth (measured or filled).
    pub depth_fraction: f64,
    /// Mesh figures.
    pub mesh: MeshReport,
}

/// The result of reconstructing one capture.
#[derive(Debug, Clone)]
pub struct Reconstruction {
    /// Depth z per camera pixel, mm, NaN where none (measured and filled).
    pub depth_mm: GrayF32,
    /// True where the depth was filled in by hole filling rather than measured (row-major).
    pub filled: Vec<bool>,
    /// The textured mesh (camera frame, mm).
    pub mesh: Mesh,
    /// The decoder's output: projector coordinates, modulation, mask, texture, intermediates.
    pub decoded: Decoded,
    /// Figures.
    pub report: ReconReport,
}

impl DepthMap {
    /// True where the pixel has measured (not filled) depth.
    pub fn measured(&self, index: usize) -> bool {
        measured(&self.depth_mm, &self.filled, index)
    }
}

fn measured(depth_mm: &GrayF32, filled: &[bool], index: usize) -> bool {
    depth_mm.as_raw().get(index).is_some_and(|z| z.is_finite())
        && !filled.get(index).copied().unwrap_or(false)
}

impl Reconstruction {
    /// True where the pixel has measured (not filled) depth.
    pub fn measured(&self, index: usize) -> bool {
        measured(&self.depth_mm, &self.filled, index)
    }
}

/// A capture reconstructed up to its hole-filled depth map: what a live preview needs.
/// [`Reconstructor::finish`] adds points, normals and the mesh.
#[derive(Debug, Clone)]
pub struct DepthMap {
    /// Depth z per camera pixel, mm, NaN where none (measured and filled).
    pub depth_mm: GrayF32,
    /// True where the depth was filled in by hole filling rather than measured (row-major).
    pub filled: Vec<bool>,
    /// The decoder's output.
    pub decoded: Decoded,
    /// Pixels with measured (triangulated) depth.
    pub measured_px: usize,
    /// Hole filling.
    pub fill: FillReport,
}

/// Why a capture could not be reconstructed.
#[derive(Debug, thiserror::Error)]
pub enum ReconError {
    /// The frames do not have the calibrated camera's size.
    #[error(
        "the calibration is for a {calibration_width}x{calibration_height} camera but the frames \
         are {frame_width}x{frame_height}"
    )]
    CameraSizeMismatch {
        /// Camera width in the calibration (px).
        calibration_width: u32,
        /// Camera height in the calibration (px).
        calibration_height: u32,
        /// Frame width (px).
        frame_width: u32,
        /// Frame height (px).
        frame_height: u32,
    },
    /// The frames could not be decoded.
    #[error("decoding failed")]
    Decode(#[from] DecodeError),
    /// The decoder produced neither projector columns nor rows.
    #[error("the decoder produced no projector coordinates")]
    NoProjectorCoordinates,
    /// No camera pixel could be decoded.
    #[error("no camera pixel could be decoded (no fringe signal anywhere)")]
    NothingDecoded,
    /// Decoded pixels exist but none triangulates in front of both devices: the calibration
    /// does not belong to these frames.
    #[error(
        "{decoded} pixels were decoded but none gives a valid depth with this calibration \
         (wrong calibration or pattern?)"
    )]
    NoDepth {
        /// Pixels decoded.
        decoded: usize,
    },
    /// The calibration cannot be used for triangulation.
    #[error("triangulation is not possible with this calibration")]
    Triangulation(#[from] TriangulationError),
    /// The mesh could not be built.
    #[error("cannot build the mesh")]
    Mesh(#[from] MeshError),
}

/// The pipeline for one calibration; keep it and reuse it for many captures.
#[derive(Debug, Clone)]
pub struct Reconstructor {
    triangulator: Triangulator,
    lineariser: Option<Arc<FrameLineariser>>,
    options: ReconOptions,
}

/// The part of a depth map's decode that can run while a capture's later frames are still
/// being grabbed ([`rig_fringe::decode::early_groups`]), for one pattern: `Send + 'static`,
/// so a capture loop can run it on its own thread as each group of frames comes in.
#[derive(Debug, Clone)]
pub struct EarlyDecoder {
    pattern: PatternDescription,
    lineariser: Option<Arc<FrameLineariser>>,
}

impl EarlyDecoder {
    /// The groups of frames (capture order) that can be decoded early, ordered by their last
    /// frame.
    pub fn groups(&self) -> Vec<std::ops::Range<usize>> {
        rig_fringe::decode::early_groups(&self.pattern)
    }

    /// The early part of the decode of `group`'s frames (as given to
    /// [`Reconstructor::depth_map_with_early`]: linearised here like there).
    pub fn decode(
        &self,
        group: std::ops::Range<usize>,
        frames: &[GrayF32],
    ) -> Result<EarlyDecode, ReconError> {
        let decoded = match &self.lineariser {
            Some(lineariser) => {
                let linear: Vec<GrayF32> = frames.iter().map(|f| lineariser.frame(f)).collect();
                rig_fringe::decode::decode_early(&self.pattern, group, &linear)
            }
            None => rig_fringe::decode::decode_early(&self.pattern, group, frames),
        };
        Ok(decoded?)
    }
}

impl Reconstructor {
    /// Validates the calibration and precomputes its camera rays (and the column table when
    /// [`ReconOptions::column_table`] is set).
    pub fn new(calibration: &Calibration, options: ReconOptions) -> Result<Self, ReconError> {
        let triangulator = Triangulator::new(calibration)?;
        let triangulator = if options.column_table {
            triangulator.with_column_table().0
        } else {
            triangulator
        };
        Ok(Self::from_triangulator(triangulator, options))
    }

    /// Uses an existing triangulator.
    pub fn from_triangulator(triangulator: Triangulator, options: ReconOptions) -> Self {
        Self {
            triangulator,
            lineariser: options
                .linearise_with
                .as_ref()
                .map(|curve| Arc::new(FrameLineariser::new(curve))),
            options,
        }
    }

    /// The options in use.
    pub fn options(&self) -> &ReconOptions {
        &self.options
    }

    /// The calibrated camera size `(width, height)`, px.
    pub fn camera_size(&self) -> (u32, u32) {
        self.triangulator.camera_size()
    }

    /// Reconstructs one capture from its frames (in the capture order of
    /// [`rig_fringe::slides`]): [`depth_map`](Self::depth_map), then
    /// [`finish`](Self::finish).
    pub fn reconstruct(
        &self,
        pattern: &PatternDescription,
        frames: &[GrayF32],
        observer: &mut dyn StageObserver,
    ) -> Result<Reconstruction, ReconError> {
        let depth = self.depth_map(pattern, frames, observer)?;
        self.finish(depth, observer)
    }

    /// Decodes, triangulates and fills small holes (stages up to `"fill"`).
    pub fn depth_map(
        &self,
        pattern: &PatternDescription,
        frames: &[GrayF32],
        observer: &mut dyn StageObserver,
    ) -> Result<DepthMap, ReconError> {
        self.depth_map_with_early(pattern, frames, Vec::new(), observer)
    }

    /// The early decoder of `pattern` with this reconstruction's frame preparation.
    pub fn early_decoder(&self, pattern: &PatternDescription) -> EarlyDecoder {
        EarlyDecoder {
            pattern: pattern.clone(),
            lineariser: self.lineariser.clone(),
        }
    }

    /// [`depth_map`](Self::depth_map), with the parts of the decode in `early` (from
    /// [`EarlyDecoder::decode`] of these same frames) taken as they are: the same depth map.
    pub fn depth_map_with_early(
        &self,
        pattern: &PatternDescription,
        frames: &[GrayF32],
        early: Vec<EarlyDecode>,
        observer: &mut dyn StageObserver,
    ) -> Result<DepthMap, ReconError> {
        let (cal_w, cal_h) = self.triangulator.camera_size();
        if let Some(first) = frames.first() {
            let (frame_w, frame_h) = first.dimensions();
            if (frame_w, frame_h) != (cal_w, cal_h) {
                return Err(ReconError::CameraSizeMismatch {
                    calibration_width: cal_w,
                    calibration_height: cal_h,
                    frame_width: frame_w,
                    frame_height: frame_h,
                });
            }
        }
        let linearised: Option<Vec<GrayF32>> = self.lineariser.as_ref().map(|lineariser| {
            let out = frames.iter().map(|f| lineariser.frame(f)).collect();
            observer.stage_done("linearise");
            out
        });
        let decoded = rig_fringe::decode::decode_with_early(
            pattern,
            linearised.as_deref().unwrap_or(frames),
            early,
            &self.options.decode,
            observer,
        )?;
        drop(linearised);
        let (width, height) = decoded.modulation.dimensions();

        // Projector coordinates of trusted pixels only.
        let (coordinates, columns) = match (&decoded.projector_x, &decoded.projector_y) {
            (Some(x), _) => (x, true),
            (None, Some(y)) => (y, false),
            (None, None) => return Err(ReconError::NoProjectorCoordinates),
        };
        let trusted: Vec<f32> = coordinates
            .as_raw()
            .iter()
            .zip(decoded.mask.as_raw())
            .map(|(&c, &m)| if m >= 0.5 { c } else { f32::NAN })
            .collect();
        let decoded_px = trusted.iter().filter(|c| c.is_finite()).count();
        if decoded_px == 0 {
            return Err(ReconError::NothingDecoded);
        }
        let mut depth = if columns {
            self.triangulator.depth_from_columns(&trusted)?
        } else {
            self.triangulator.depth_from_rows(&trusted)?
        };
        drop(trusted);
        let measured_px = depth.iter().filter(|z| z.is_finite()).count();
        observer.stage_done("triangulate");
        if measured_px == 0 {
            return Err(ReconError::NoDepth {
                decoded: decoded_px,
            });
        }

        let (filled, fill_report) = fill_small_holes(
            width as usize,
            height as usize,
            &mut depth,
            &self.options.fill,
        );
        observer.stage_done("fill");
        let depth_mm = GrayF32::from_raw(width, height, depth).ok_or(MeshError::GridSize {
            what: "depth map",
            width,
            height,
            expected: width as usize * height as usize,
            got: 0,
        })?;
        Ok(DepthMap {
            depth_mm,
            filled,
            decoded,
            measured_px,
            fill: fill_report,
        })
    }

    /// Points, normals and the mesh of a depth map (stages `"points"`, `"mesh"`): the
    /// rest of [`reconstruct`](Self::reconstruct).
    pub fn finish(
        &self,
        depth_map: DepthMap,
        observer: &mut dyn StageObserver,
    ) -> Result<Reconstruction, ReconError> {
        let mesh = self.mesh(&depth_map, observer)?;
        Ok(Reconstruction::assemble(depth_map, mesh))
    }

    /// The mesh of a depth map (stages `"points"`, `"mesh"`), borrowing it so that its
    /// other outputs can be encoded meanwhile; [`Reconstruction::assemble`] puts the two
    /// together.
    pub fn mesh(
        &self,
        depth_map: &DepthMap,
        observer: &mut dyn StageObserver,
    ) -> Result<(Mesh, MeshReport), ReconError> {
        let (width, height) = depth_map.depth_mm.dimensions();
        let points = self.triangulator.points(depth_map.depth_mm.as_raw());
        observer.stage_done("points");
        // Each vertex's normal is computed where the vertex is made: no full-size normal grid
        // at the pipeline's memory peak.
        let mesh = build_mesh_with_point_normals(
            width,
            height,
            &points,
            &depth_map.decoded.texture,
            &self.options.mesh,
        )?;
        observer.stage_done("mesh");
        Ok(mesh)
    }
}

impl Reconstruction {
    /// A depth map and its mesh ([`Reconstructor::mesh`]) as one reconstruction.
    pub fn assemble(depth_map: DepthMap, (mesh, mesh_report): (Mesh, MeshReport)) -> Self {
        let DepthMap {
            depth_mm,
            filled,
            decoded,
            measured_px,
            fill: fill_report,
        } = depth_map;
        let (width, height) = depth_mm.dimensions();
        let with_depth = measured_px + fill_report.filled_px;
        let report = ReconReport {
            decode: decoded.report.clone(),
            measured_px,
            fill: fill_report,
            depth_fraction: with_depth as f64 / (f64::from(width) * f64::from(height)),
            mesh: mesh_report,
        };
        Self {
            depth_mm,
            filled,
            mesh,
            decoded,
            report,
        }
    }
}

/// One-shot reconstruction: builds a [`Reconstructor`] for `calibration` and runs it once.
/// Callers reconstructing many captures should keep a [`Reconstructor`] instead.
pub fn reconstruct(
    pattern: &PatternDescription,
    calibration: &Calibration,
    frames: &[GrayF32],
    options: &ReconOptions,
    observer: &mut dyn StageObserver,
) -> Result<Reconstruction, ReconError> {
    Reconstructor::new(calibration, options.clone())?.reconstruct(pattern, frames, observer)
}
