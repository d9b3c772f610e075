//! The reconstruction pipeline and the capture outputs.
//!
//! Pure part ([`pipeline`], [`fill`], [`mesh`], [`export`]): camera frames and a calibration in,
//! a depth map with a filled-pixel mask and a textured mesh out — decode (`rig-fringe`) →
//! triangulate (`rig-calibration`) → fill small holes → points and normals → mesh, with the
//! frames first linearised by the calibration's radiometric response when asked
//! ([`linearise`]). No clock:
//! stage ends are reported to the caller's [`rig_fringe::StageObserver`]. The exporters write
//! to any [`std::io::Write`].
//!
//! I/O edge ([`output`]): reading frames from PNG files and writing a capture folder
//! (DESIGN.md §7) atomically.
//!
//! Geometry follows DESIGN.md §7: millimetres, camera frame x right / y down / z forward.

pub mod export;
pub mod fill;
pub mod linearise;
pub mod mesh;
pub mod output;
pub mod pipeline;

pub use fill::{FillOptions, FillReport, fill_small_holes};
pub use linearise::FrameLineariser;
pub use mesh::{
    Mesh, MeshError, MeshOptions, MeshReport, build_mesh, build_mesh_with_point_normals,
};
pub use pipeline::{
    DepthMap, EarlyDecoder, ReconError, ReconOptions, ReconReport, Reconstruction, Reconstructor,
    reconstruct,
};
