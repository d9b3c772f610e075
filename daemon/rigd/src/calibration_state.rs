//! Calibration as state in the data folder (DESIGN.md §4: "calibration is state, not config"):
//!
//! - `calibration/current.json` — the calibration the daemon captures with (rigd JSON);
//! - `calibration/history/<UTC time>-<id>.json` — every calibration ever installed, oldest
//!   first by name.
//!
//! Installing writes the history entry, then replaces `current.json` atomically (temporary
//! file, fsync, rename, fsync of the folder), so a crash leaves either the old or the new
//! calibration current, never a torn file. Installing the calibration that is already current
//! changes nothing. Each capture stores the calibration it used (`calibration.json`) and its
//! [`InstalledCalibration::id`] in `capture.json`.

use anyhow::{Context, Result};
use rig_calibration::CalibrationFile;
use sha2::{Digest, Sha256};
use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Folder of the calibration state inside the data folder.
pub const CALIBRATION_DIR: &str = "calibration";
/// The current calibration's file name.
pub const CURRENT_FILE: &str = "current.json";
/// The history folder's name.
pub const HISTORY_DIR: &str = "history";

/// The calibration in force.
#[derive(Debug, Clone)]
pub struct InstalledCalibration {
    /// The calibration.
    pub file: CalibrationFile,
    /// Its JSON text as stored (what captures snapshot).
    pub json: String,
    /// `sha256:` + the first 16 hex digits of the JSON's SHA-256.
    pub id: String,
    /// Whether this call installed it (`false`: it was already current).
    pub changed: bool,
}

/// Content id of a calibration's JSON text.
pub fn calibration_id(json: &str) -> String {
    let digest = Sha256::digest(json.as_bytes());
    let hex: String = digest.iter().take(8).map(|b| format!("{b:02x}")).collect();
    format!("sha256:{hex}")
}

/// The calibration folder of `data_dir`.
pub fn state_dir(data_dir: &Path) -> PathBuf {
    data_dir.join(CALIBRATION_DIR)
}

/// Reads `calibration/current.json`, if any.
pub fn load_current(data_dir: &Path) -> Result<Option<InstalledCalibration>> {
    let path = state_dir(data_dir).join(CURRENT_FILE);
    let json = match fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    let file = CalibrationFile::from_json(&json)
        .with_context(|| format!("{} is not a usable calibration", path.display()))?;
    Ok(Some(InstalledCalibration {
        id: calibration_id(&json),
        file,
        json,
        changed: false,
    }))
}

/// Makes `file` the current calibration (unless it already is); `compact_utc` names the
/// history entry (e.g. `20261213T150102Z`).
pub fn install(
    data_dir: &Path,
    file: &CalibrationFile,
    compact_utc: &str,
) -> Result<InstalledCalibration> {
    let json = file.to_json().context("cannot serialise the calibration")?;
    let id = calibration_id(&json);
    if let Some(current) = load_current(data_dir)?
        && current.id == id
    {
        return Ok(current);
    }
    let dir = state_dir(data_dir);
    let history = dir.join(HISTORY_DIR);
    fs::create_dir_all(&history).with_context(|| format!("cannot create {}", history.display()))?;
    let digits = id.trim_start_matches("sha256:");
    write_durably(&history, &format!("{compact_utc}-{digits}.json"), &json)?;
    write_durably(&dir, CURRENT_FILE, &json)?;
    Ok(InstalledCalibration {
        file: file.clone(),
        json,
        id,
        changed: true,
    })
}

/// Writes `dir/name` through a temporary file, fsyncs it, renames it into place and fsyncs
/// `dir`.
fn write_durably(dir: &Path, name: &str, text: &str) -> Result<()> {
    let target = dir.join(name);
    let temporary = dir.join(format!(".tmp-{name}"));
    let context = || format!("cannot write {}", target.display());
    let mut out = File::create(&temporary).with_context(context)?;
    out.write_all(text.as_bytes()).with_context(context)?;
    out.sync_all().with_context(context)?;
    drop(out);
    fs::rename(&temporary, &target).with_context(context)?;
    File::open(dir)
        .and_then(|d| d.sync_all())
        .with_context(context)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn booth(fx: f64) -> CalibrationFile {
        let mut calibration = rig_sim::SimRig::default_booth().calibration;
        calibration.camera.fx = fx;
        CalibrationFile::from(calibration)
    }

    #[test]
    fn install_keeps_history_and_is_idempotent() {
        let dir = tempfile::tempdir().unwrap();
        assert!(load_current(dir.path()).unwrap().is_none());
        let first = install(dir.path(), &booth(2200.0), "20261213T100000Z").unwrap();
        assert!(first.changed);
        let again = install(dir.path(), &booth(2200.0), "20261213T110000Z").unwrap();
        assert!(!again.changed);
        assert_eq!(again.id, first.id);
        let second = install(dir.path(), &booth(2201.0), "20261213T120000Z").unwrap();
        assert!(second.changed);
        assert_ne!(second.id, first.id);
        let current = load_current(dir.path()).unwrap().unwrap();
        assert_eq!(current.id, second.id);
        assert_eq!(current.file.calibration.camera.fx, 2201.0);
        let mut names: Vec<String> = fs::read_dir(state_dir(dir.path()).join(HISTORY_DIR))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names.len(), 2, "{names:?}");
        assert!(names[0].starts_with("20261213T100000Z-"), "{names:?}");
        assert!(names[1].starts_with("20261213T120000Z-"), "{names:?}");
        // No temporary file is left behind.
        assert!(fs::read_dir(state_dir(dir.path())).unwrap().all(|e| {
            !e.unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with(".tmp-")
        }));
    }

    #[test]
    fn a_torn_current_file_is_reported_not_used() {
        let dir = tempfile::tempdir().unwrap();
        fs::create_dir_all(state_dir(dir.path())).unwrap();
        fs::write(state_dir(dir.path()).join(CURRENT_FILE), "{\"format\": ").unwrap();
        let err = load_current(dir.path()).unwrap_err();
        assert!(format!("{err:#}").contains("current.json"), "{err:#}");
    }
}
