//! Error paths that need no device: absent paths, files that are not V4L2 or DRM devices,
//! card search in directories without cards.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use rig_devices::camera::{CameraError, V4l2Camera};
use rig_devices::projector::{KmsProjector, ModeRequest, ProjectorError};
use std::path::Path;

#[test]
fn camera_absent_path() {
    let err = V4l2Camera::open("/dev/rig-camera-does-not-exist").unwrap_err();
    assert!(matches!(err, CameraError::Absent { .. }), "{err:?}");
    assert_eq!(
        err.to_string(),
        "camera /dev/rig-camera-does-not-exist: no such device"
    );
}

#[test]
fn camera_dev_null_is_not_v4l2() {
    let err = V4l2Camera::open("/dev/null").unwrap_err();
    assert!(matches!(err, CameraError::NotV4l2 { .. }), "{err:?}");
    assert_eq!(err.to_string(), "/dev/null is not a V4L2 device");
}

#[test]
fn camera_regular_file_and_directory_are_not_v4l2() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("video0");
    std::fs::write(&file, b"not a camera").unwrap();
    let err = V4l2Camera::open(&file).unwrap_err();
    assert!(matches!(err, CameraError::NotV4l2 { .. }), "{err:?}");
    let err = V4l2Camera::open(dir.path()).unwrap_err();
    assert!(matches!(err, CameraError::NotV4l2 { .. }), "{err:?}");
}

#[test]
fn projector_absent_path() {
    let err =
        KmsProjector::open("/dev/dri/card99", "HDMI-A-1", ModeRequest::Preferred).unwrap_err();
    assert!(matches!(err, ProjectorError::Absent { .. }), "{err:?}");
}

#[test]
fn projector_non_drm_files() {
    let err = KmsProjector::open("/dev/null", "HDMI-A-1", ModeRequest::Preferred).unwrap_err();
    assert!(matches!(err, ProjectorError::NotDrm { .. }), "{err:?}");
    assert_eq!(err.to_string(), "/dev/null is not a DRM device");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("card0");
    std::fs::write(&file, b"not a card").unwrap();
    let err = KmsProjector::open(&file, "HDMI-A-1", ModeRequest::Preferred).unwrap_err();
    assert!(matches!(err, ProjectorError::NotDrm { .. }), "{err:?}");
}

#[test]
fn projector_search_reports_every_card_tried() {
    let dir = tempfile::tempdir().unwrap();
    let err = KmsProjector::find(dir.path(), "HDMI-A-1", ModeRequest::Preferred).unwrap_err();
    assert!(
        matches!(&err, ProjectorError::NoCardWithConnector { seen, .. } if seen.is_empty()),
        "{err:?}"
    );
    // A fake card and a non-card file: the fake is tried and reported, the other ignored.
    std::fs::write(dir.path().join("card0"), b"x").unwrap();
    std::fs::write(dir.path().join("renderD128"), b"x").unwrap();
    let err = KmsProjector::find(dir.path(), "HDMI-A-1", ModeRequest::Preferred).unwrap_err();
    match &err {
        ProjectorError::NoCardWithConnector { seen, name, .. } => {
            assert_eq!(name, "HDMI-A-1");
            assert_eq!(seen.len(), 1, "{seen:?}");
            assert!(
                seen[0].contains("card0") && seen[0].contains("not a DRM device"),
                "{seen:?}"
            );
        }
        other => panic!("{other:?}"),
    }
    let err = KmsProjector::find(
        Path::new("/nonexistent-dri"),
        "HDMI-A-1",
        ModeRequest::Preferred,
    )
    .unwrap_err();
    assert!(matches!(err, ProjectorError::Absent { .. }), "{err:?}");
}
