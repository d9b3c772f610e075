//! The capture service against the simulated booth: stored captures contain only frames that
//! show their own slide, a second trigger is refused while busy, device faults fail the capture
//! and are reported.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test/bench code: a failed setup is a failed run

use rig_capture::simulated::{SimBooth, SimObject, SimOptions, build_sim_booth};
use rig_capture::{CaptureService, ServiceConfig, ServiceEvent, TriggerError};
use rig_hal::sim::{SimDeviceConfig, SimFaults};
use rig_hal::{Clock, Frame, MonoTime, Pixels, SystemClock};
use rig_store::{SessionId, Store, StoreConfig, SubjectId, Timestamp};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;

struct Rig {
    service: CaptureService,
    store: Store,
    faults: SimFaults,
    reader: rig_capture::FrameCodeReader,
    band: rig_capture::FrameCodeBand,
    /// Slides per capture (the booth pattern's frame count).
    slides: usize,
    _dir: tempfile::TempDir,
}

fn start(object: SimObject, latency_frames: u32) -> Rig {
    let clock: Arc<dyn Clock> = Arc::new(SystemClock::new());
    let SimBooth {
        world,
        devices,
        reader,
        machine,
        pattern,
    } = build_sim_booth(
        SimOptions {
            object,
            devices: SimDeviceConfig {
                latency_frames,
                exposure: Duration::ZERO,
            },
            seed: 7,
            camera_binning: 1,
            pattern: None,
        },
        clock.clone(),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    // A 1 MiB floor: the tests must not depend on how full the machine's disk is (the product
    // default is 2 GiB); the floor test raises it explicitly.
    let store = Store::open(StoreConfig {
        min_free_bytes: 1 << 20,
        ..StoreConfig::new(dir.path().join("store"))
    })
    .unwrap();
    let calibration = world.rig().calibration.clone();
    let now = Timestamp::from_unix_ms(clock.wall_unix_ms()).unwrap();
    let config = ServiceConfig {
        machine,
        pattern,
        reader: reader.clone(),
        reconstructor: rig_recon::Reconstructor::new(&calibration, Default::default()).unwrap(),
        calibration_json: serde_json::to_string(&calibration).unwrap(),
        store: store.clone(),
        outputs: Default::default(),
        session: SessionId::generate(now).unwrap(),
        default_subject: SubjectId::new("test").unwrap(),
        metadata: Default::default(),
        grab_timeout: Duration::from_secs(1),
        flip_timeout: Duration::from_millis(100),
        poll_interval: Duration::from_millis(20),
        event_capacity: 64,
        preview: None,
    };
    let faults = devices.faults.clone();
    let service = CaptureService::start(
        config,
        Box::new(devices.camera),
        Box::new(devices.projector),
        clock,
    )
    .unwrap();
    Rig {
        service,
        store,
        faults,
        reader,
        band: machine.band,
        slides: machine.slide_count,
        _dir: dir,
    }
}

/// The next service event, within 5 s.
async fn next_event(events: &mut broadcast::Receiver<ServiceEvent>) -> ServiceEvent {
    tokio::time::timeout(Duration::from_secs(5), events.recv())
        .await
        .expect("no event within 5 s")
        .unwrap()
}

async fn next_terminal(events: &mut broadcast::Receiver<ServiceEvent>) -> Vec<ServiceEvent> {
    let mut seen = Vec::new();
    loop {
        let ev = tokio::time::timeout(Duration::from_secs(60), events.recv())
            .await
            .expect("no event within 60 s")
            .unwrap();
        let done = matches!(
            ev,
            ServiceEvent::CaptureStored { .. } | ServiceEvent::CaptureFailed { .. }
        );
        seen.push(ev);
        if done {
            return seen;
        }
    }
}

fn frame_from_png(bytes: &[u8]) -> Frame {
    let img = image::load_from_memory(bytes).unwrap().into_luma8();
    Frame {
        width: img.width(),
        height: img.height(),
        pixels: Pixels::Gray8(img.into_raw()),
        sequence: 0,
        timestamp: MonoTime::default(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stale_frames_are_rejected_and_never_stored() {
    let rig = start(SimObject::Sphere, 1);
    let mut events = rig.service.subscribe();
    // Two stale frames beyond the configured latency: the first slide's check sees the
    // previous (black) slide twice and must re-grab.
    rig.faults.add_stale_grabs(2);
    let id = rig.service.trigger(None).await.unwrap();
    let seen = next_terminal(&mut events).await;
    assert_eq!(seen[0], ServiceEvent::CaptureStarted { id: id.clone() });
    let Some(ServiceEvent::FramesGrabbed { sync, .. }) = seen.get(1) else {
        panic!("{seen:?}")
    };
    assert_eq!(sync.steps.len(), rig.slides);
    assert_eq!(sync.steps[0].rejected, 2, "{sync:?}");
    assert!(
        matches!(seen.last(), Some(ServiceEvent::CaptureStored { id: stored, .. }) if *stored == id),
        "{seen:?}"
    );

    let record = rig.store.get(&id).unwrap();
    assert_eq!(record.metadata["sync"]["steps"][0]["rejected"], 2);
    for name in [
        "depth.tiff",
        "depth.png",
        "mask.png",
        "mesh.glb",
        "texture.png",
        "report.json",
    ] {
        assert!(record.file(name).is_some(), "{name} missing");
    }
    // PLY is off by default (the GLB carries the same mesh).
    assert!(record.file("mesh.ply").is_none());
    // Every stored frame carries its own slide's code of this capture.
    let number = record.metadata["capture_number"].as_u64().unwrap();
    for step in 0..rig.slides {
        let (mut file, _) = rig
            .store
            .open_file(&id, &format!("frames/{step:03}.png"))
            .unwrap();
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(&mut file, &mut bytes).unwrap();
        let code = rig.reader.read(&frame_from_png(&bytes)).unwrap();
        assert_eq!(code, rig.band.code(step, number), "frame {step}");
    }
    let status = rig.service.status();
    assert_eq!((status.state, status.stored, status.failed), ("idle", 1, 0));
    rig.service.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn busy_trigger_wrong_slide_forever_and_device_faults() {
    let rig = start(SimObject::Sphere, 1);
    let mut events = rig.service.subscribe();
    let id = rig.service.trigger(None).await.unwrap();
    assert_eq!(rig.service.trigger(None).await, Err(TriggerError::Busy));
    let seen = next_terminal(&mut events).await;
    assert!(
        matches!(seen.last(), Some(ServiceEvent::CaptureStored { .. })),
        "{seen:?}"
    );
    assert!(rig.store.get(&id).is_ok());

    // The camera keeps showing stale slides: sync lost, nothing stored.
    rig.faults.add_stale_grabs(1000);
    let id = rig.service.trigger(None).await.unwrap();
    let seen = next_terminal(&mut events).await;
    let Some(ServiceEvent::CaptureFailed { code, .. }) = seen.last() else {
        panic!("{seen:?}")
    };
    assert_eq!(code, "sync_lost", "{seen:?}");
    assert!(
        rig.store.get(&id).is_err(),
        "a failed capture is not stored"
    );
    assert_eq!(rig.service.status().last_error.unwrap().0, "sync_lost");
    rig.faults.clear_stale_grabs();

    // Flip never completes.
    rig.faults.set_flip_stalls(true);
    rig.service.trigger(None).await.unwrap();
    let seen = next_terminal(&mut events).await;
    let Some(ServiceEvent::CaptureFailed { code, message, .. }) = seen.last() else {
        panic!("{seen:?}")
    };
    assert_eq!(code, "device");
    assert!(message.contains("timed out"), "{message}");
    // A projector that does not flip is down until a probe flip works again.
    assert!(
        seen.contains(&ServiceEvent::DeviceDown {
            device: "projector".into()
        }),
        "{seen:?}"
    );
    let status = rig.service.status();
    assert!(!status.projector_up);
    assert!(
        status.projector_fault.unwrap().contains("timed out"),
        "the status says why"
    );
    assert_eq!(
        rig.service.trigger(None).await,
        Err(TriggerError::DeviceDown(rig_hal::DeviceKind::Projector))
    );
    rig.faults.set_flip_stalls(false);
    let ev = next_event(&mut events).await;
    assert_eq!(
        ev,
        ServiceEvent::DeviceUp {
            device: "projector".into()
        }
    );
    assert!(rig.service.status().projector_fault.is_none());

    // Camera unplugged: reported down, triggers refused; back up: captures work again.
    rig.faults.set_camera_gone(true);
    let ev = next_event(&mut events).await;
    assert_eq!(
        ev,
        ServiceEvent::DeviceDown {
            device: "camera".into()
        }
    );
    assert!(matches!(
        rig.service.trigger(None).await,
        Err(TriggerError::DeviceDown(_))
    ));
    assert!(!rig.service.status().camera_up);
    rig.faults.set_camera_gone(false);
    let ev = next_event(&mut events).await;
    assert_eq!(
        ev,
        ServiceEvent::DeviceUp {
            device: "camera".into()
        }
    );
    rig.service.trigger(None).await.unwrap();
    let seen = next_terminal(&mut events).await;
    assert!(
        matches!(seen.last(), Some(ServiceEvent::CaptureStored { .. })),
        "{seen:?}"
    );
    rig.service.shutdown().await;
    assert_eq!(rig.service.trigger(None).await, Err(TriggerError::Stopped));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_disk_floor_refuses_triggers_is_published_and_recovers() {
    let rig = start(SimObject::Sphere, 1);
    let mut events = rig.service.subscribe();
    assert!(!rig.service.status().store.below_floor);
    let floor = rig.store.min_free_bytes();
    // A floor above any disk's free space: the next trigger is refused and the stream told.
    rig.store.set_min_free_bytes(u64::MAX);
    let refused = rig.service.trigger(None).await.unwrap_err();
    let TriggerError::StoreFull {
        available_bytes,
        floor_bytes,
    } = refused
    else {
        panic!("{refused:?}")
    };
    assert_eq!(floor_bytes, u64::MAX);
    assert!(available_bytes > 0);
    let ev = next_event(&mut events).await;
    assert!(matches!(ev, ServiceEvent::StoreFull { .. }), "{ev:?}");
    let status = rig.service.status();
    assert!(status.store.below_floor);
    assert_eq!(status.store.floor_bytes, u64::MAX);
    // Space "returns" (the floor drops back): the idle loop publishes it within a poll.
    rig.store.set_min_free_bytes(floor);
    let ev = next_event(&mut events).await;
    assert!(matches!(ev, ServiceEvent::StoreOk { .. }), "{ev:?}");
    assert!(!rig.service.status().store.below_floor);
    let id = rig.service.trigger(None).await.unwrap();
    let seen = next_terminal(&mut events).await;
    assert!(
        matches!(seen.last(), Some(ServiceEvent::CaptureStored { .. })),
        "{seen:?}"
    );
    assert!(rig.store.get(&id).is_ok());
    rig.service.shutdown().await;
}
