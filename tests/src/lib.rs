//! Shared helpers for the end-to-end tests in `tests/tests/`: locating `../shared/data`, PLY
//! reading, ground-truth accuracy statistics, measuring (percentiles, CPU time, load).

use std::path::PathBuf;

pub mod accuracy;
pub mod measure;
pub mod ply;

/// The shared data folder (`../shared/data` from the repository root), if present.
///
/// Tests that need it print that they were skipped when it is absent, and must pass when it
/// is present.
pub fn shared_data() -> Option<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    root.is_dir().then_some(root)
}
