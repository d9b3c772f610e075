//! The driver against the simulated firmware over real pseudo-terminals: handshake, events and
//! their latency, commands, unplug/replug, heartbeat loss, garbage and dropped bytes, version
//! mismatch, reboot. The driver opens a symlink at a stable path, as it would a udev by-id link.
//!
//! Timing figures are printed (run with `--nocapture`); assertions on time use generous bounds
//! so a loaded machine does not fail them, and state the units.

// Test code: panicking on unexpected values is the point.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::{Duration, Instant};

use rig_pedal::sim::{SimConfig, SimPedal};
use rig_pedal::{
    BuzzCommand, CommandError, DeviceIdentity, LedCommand, LedPattern, LinkStatus, PedalConfig,
    PedalEvent, PedalHandle,
};
use rig_protocol::{Capabilities, DownReason, FaultCode};
use tokio::sync::mpsc;

/// Heartbeat period of the stall test.
const HEARTBEAT: Duration = Duration::from_millis(300);

/// The simulated box of most tests: a 1 s heartbeat (loss declared after 1.5 s), so scheduling
/// stalls on a heavily loaded machine do not fake a heartbeat loss in tests about other things.
fn sim_config() -> SimConfig {
    SimConfig {
        heartbeat_period: Duration::from_secs(1),
        ..SimConfig::default()
    }
}

/// Discards queued events, so a following wait sees only what happens after this point.
fn drain(events: &mut mpsc::Receiver<PedalEvent>) {
    while events.try_recv().is_ok() {}
}

struct Rig {
    sim: SimPedal,
    handle: PedalHandle,
    events: mpsc::Receiver<PedalEvent>,
    _dir: tempfile::TempDir,
}

fn start(config: SimConfig) -> Rig {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pedal");
    let sim = SimPedal::start(SimConfig {
        link_path: Some(link.clone()),
        ..config
    })
    .unwrap();
    let (handle, events) = rig_pedal::spawn(PedalConfig::protocol(&link)).unwrap();
    Rig {
        sim,
        handle,
        events,
        _dir: dir,
    }
}

/// Waits up to `timeout` for an event matching `want`; returns it and the time waited.
async fn wait_for(
    events: &mut mpsc::Receiver<PedalEvent>,
    timeout: Duration,
    want: impl Fn(&PedalEvent) -> bool,
) -> Option<(PedalEvent, Duration)> {
    let started = Instant::now();
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        match tokio::time::timeout_at(deadline, events.recv()).await {
            Ok(Some(event)) if want(&event) => return Some((event, started.elapsed())),
            Ok(Some(_)) => continue,
            Ok(None) | Err(_) => return None,
        }
    }
}

fn is_up(event: &PedalEvent) -> bool {
    matches!(event, PedalEvent::Link(LinkStatus::Up(_)))
}

fn is_down(event: &PedalEvent) -> bool {
    matches!(event, PedalEvent::Link(LinkStatus::Down(_)))
}

async fn wait_up(rig: &mut Rig) -> DeviceIdentity {
    match wait_for(&mut rig.events, Duration::from_secs(5), is_up).await {
        Some((PedalEvent::Link(LinkStatus::Up(identity)), _)) => identity,
        other => panic!(
            "link did not come up: {other:?}, status {:?}",
            rig.handle.status()
        ),
    }
}

async fn next_edge(rig: &mut Rig) -> rig_pedal::PedalEdge {
    match wait_for(&mut rig.events, Duration::from_secs(2), |e| {
        matches!(e, PedalEvent::Edge(_))
    })
    .await
    {
        Some((PedalEvent::Edge(edge), _)) => edge,
        other => panic!("no edge: {other:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn handshake_events_and_press_latency() {
    let mut rig = start(sim_config());
    let DeviceIdentity::Protocol(hello) = wait_up(&mut rig).await else {
        panic!("not protocol")
    };
    assert_eq!(hello.firmware, sim_config().firmware);
    assert_eq!(hello.heartbeat_period_ms, 1000);
    assert!(hello.capabilities.contains(Capabilities::BUZZER));

    const PRESSES: usize = 200;
    let mut latencies = Vec::with_capacity(2 * PRESSES);
    let mut expected_seq = None::<u16>;
    for i in 0..2 * PRESSES {
        let pressed = i % 2 == 0;
        let sent = Instant::now();
        if pressed {
            rig.sim.press(0).unwrap()
        } else {
            rig.sim.release(0).unwrap()
        }
        let edge = next_edge(&mut rig).await;
        latencies.push(sent.elapsed());
        assert_eq!(edge.pressed, pressed);
        assert!(edge.device_time.is_some());
        assert!(edge.at <= edge.received_at);
        let seq = edge.seq.unwrap();
        if let Some(expected) = expected_seq {
            assert_eq!(seq, expected, "sequence numbers are consecutive");
        }
        expected_seq = Some(seq.wrapping_add(1));
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    latencies.sort();
    let median = latencies[latencies.len() / 2];
    let p99 = latencies[latencies.len() * 99 / 100];
    println!(
        "press-to-event latency over a pty: median {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} edges)",
        median.as_secs_f64() * 1e3,
        p99.as_secs_f64() * 1e3,
        latencies[latencies.len() - 1].as_secs_f64() * 1e3,
        latencies.len()
    );
    // No spurious link changes during the run.
    while let Ok(event) = rig.events.try_recv() {
        assert!(!is_down(&event), "{event:?}");
    }
    rig.handle.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn led_and_buzzer_commands_are_acknowledged() {
    let mut rig = start(sim_config());
    wait_up(&mut rig).await;
    let led = LedCommand {
        pattern: LedPattern::Blink,
        rgb: [0, 0, 255],
        period_ms: 400,
    };
    rig.handle.set_led(led).await.unwrap();
    rig.handle
        .buzz(BuzzCommand {
            frequency_hz: 2000,
            duration_ms: 50,
        })
        .await
        .unwrap();
    let received = rig.sim.stats().received;
    assert!(
        received
            .iter()
            .any(|m| matches!(m, rig_protocol::HostMessage::SetLed { led: l, .. } if *l == led))
    );
    assert!(
        received
            .iter()
            .any(|m| matches!(m, rig_protocol::HostMessage::Buzz { .. }))
    );

    // A box without a buzzer: the driver refuses before sending.
    let mut quiet = start(SimConfig {
        capabilities: Capabilities::LED,
        ..sim_config()
    });
    wait_up(&mut quiet).await;
    let refused = quiet
        .handle
        .buzz(BuzzCommand {
            frequency_hz: 0,
            duration_ms: 10,
        })
        .await;
    assert_eq!(refused, Err(CommandError::Unsupported));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unplug_is_noticed_and_replug_reconnects() {
    let mut rig = start(sim_config());
    wait_up(&mut rig).await;
    for round in 0..3 {
        drain(&mut rig.events);
        rig.sim.unplug().unwrap();
        let (_, noticed) = wait_for(&mut rig.events, Duration::from_secs(5), is_down)
            .await
            .expect("unplug reported");
        // While unplugged, commands fail fast.
        let led = LedCommand {
            pattern: LedPattern::Off,
            rgb: [0; 3],
            period_ms: 0,
        };
        assert_eq!(
            rig.handle.set_led(led).await,
            Err(CommandError::NotConnected)
        );
        tokio::time::sleep(Duration::from_millis(700)).await;
        drain(&mut rig.events);
        rig.sim.replug().unwrap();
        let (_, reconnected) = wait_for(&mut rig.events, Duration::from_secs(5), is_up)
            .await
            .expect("reconnected");
        println!(
            "round {round}: unplug reported after {:.1} ms; reconnected {:.1} ms after replug",
            noticed.as_secs_f64() * 1e3,
            reconnected.as_secs_f64() * 1e3
        );
        // Target: within 1 s after the device reappears; bound with slack for a loaded machine.
        assert!(
            reconnected < Duration::from_secs(2),
            "reconnect took {reconnected:?}"
        );
        rig.sim.press(0).unwrap();
        let edge = next_edge(&mut rig).await;
        assert_eq!(edge.seq, Some(0), "a replugged box boots afresh");
        rig.sim.release(0).unwrap();
        next_edge(&mut rig).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stalled_device_is_lost_within_two_heartbeats_and_recovers() {
    let mut rig = start(SimConfig {
        heartbeat_period: HEARTBEAT,
        ..sim_config()
    });
    wait_up(&mut rig).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    drain(&mut rig.events);
    rig.sim.stall(Duration::from_secs(2));
    let (event, lost_after) = wait_for(&mut rig.events, Duration::from_secs(5), is_down)
        .await
        .expect("loss reported");
    assert_eq!(
        event,
        PedalEvent::Link(LinkStatus::Down(rig_pedal::driver::DownCause::Link(
            DownReason::HeartbeatLost
        )))
    );
    println!(
        "heartbeat loss reported {:.1} ms after the device hung (heartbeat period {} ms)",
        lost_after.as_secs_f64() * 1e3,
        HEARTBEAT.as_millis()
    );
    // The last heartbeat came at most one period before the stall, and loss is declared 1.5
    // periods after it: at most 1.5 periods after the stall. Bound: 2 periods + 200 ms slack.
    assert!(
        lost_after <= 2 * HEARTBEAT + Duration::from_millis(200),
        "{lost_after:?}"
    );
    // After the stall ends the driver's retries reconnect.
    wait_for(&mut rig.events, Duration::from_secs(6), is_up)
        .await
        .expect("recovered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_and_dropped_bytes_do_not_break_the_link() {
    let mut rig = start(sim_config());
    wait_up(&mut rig).await;
    // Garbage with and without zeros, an overlong run, and a truncated frame.
    rig.sim
        .inject_bytes(&[0xde, 0xad, 0x00, 0xbe, 0xef, 0x00, 0x00, 0x17])
        .unwrap();
    rig.sim.inject_bytes(&[0x55; 300]).unwrap();
    let partial = rig_protocol::DeviceMessage::Ack { command_seq: 1 }.encode();
    rig.sim.inject_bytes(&partial.as_bytes()[..5]).unwrap();
    rig.sim.press(0).unwrap();
    let first = next_edge(&mut rig).await;
    assert!(first.pressed);

    // Drop the whole frame of the release: the next edge reveals one missed event.
    let frame_len = rig_protocol::DeviceMessage::PedalEdge {
        event_seq: 0,
        device_time_us: 0,
        pedal: 0,
        pressed: false,
    }
    .encode()
    .as_bytes()
    .len();
    rig.sim.drop_next_bytes(frame_len);
    rig.sim.release(0).unwrap();
    rig.sim.press(0).unwrap();
    let (missed, _) = wait_for(&mut rig.events, Duration::from_secs(2), |e| {
        matches!(e, PedalEvent::MissedEvents { .. } | PedalEvent::Edge(_))
    })
    .await
    .unwrap();
    assert_eq!(missed, PedalEvent::MissedEvents { count: 1 });
    let after = next_edge(&mut rig).await;
    assert_eq!(after.seq, first.seq.map(|s| s.wrapping_add(2)));

    // Drop a few bytes in the middle of a frame: that frame is lost, the next one is fine.
    rig.sim.drop_next_bytes(3);
    rig.sim.release(0).unwrap();
    rig.sim.press(0).unwrap();
    let recovered = next_edge(&mut rig).await;
    assert!(recovered.pressed);
    // A fault report passes through.
    rig.sim.fault(FaultCode::SWITCH_STUCK, 0).unwrap();
    let (fault, _) = wait_for(&mut rig.events, Duration::from_secs(2), |e| {
        matches!(e, PedalEvent::Fault { .. })
    })
    .await
    .unwrap();
    assert_eq!(
        fault,
        PedalEvent::Fault {
            code: FaultCode::SWITCH_STUCK,
            detail: 0
        }
    );
    assert!(
        matches!(rig.handle.status(), LinkStatus::Up(_)),
        "{:?}",
        rig.handle.status()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn version_mismatch_is_reported_then_fixed_firmware_connects() {
    let mut rig = start(SimConfig {
        wire_version: 2,
        ..sim_config()
    });
    let (event, _) = wait_for(&mut rig.events, Duration::from_secs(5), is_down)
        .await
        .unwrap();
    assert_eq!(
        event,
        PedalEvent::Link(LinkStatus::Down(rig_pedal::driver::DownCause::Link(
            DownReason::VersionMismatch { device_version: 2 }
        )))
    );
    // "Reflash" the box with compatible firmware.
    rig.sim.set_wire_version(rig_protocol::PROTOCOL_VERSION);
    wait_up(&mut rig).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reboot_mid_session_is_reported() {
    let mut rig = start(sim_config());
    wait_up(&mut rig).await;
    rig.sim.press(0).unwrap();
    rig.sim.release(0).unwrap();
    next_edge(&mut rig).await;
    next_edge(&mut rig).await;
    rig.sim.reboot().unwrap();
    let (event, _) = wait_for(&mut rig.events, Duration::from_secs(2), |e| {
        matches!(e, PedalEvent::DeviceRebooted { .. })
    })
    .await
    .unwrap();
    assert!(matches!(event, PedalEvent::DeviceRebooted { .. }));
    rig.sim.press(0).unwrap();
    let edge = next_edge(&mut rig).await;
    assert_eq!(
        edge.seq,
        Some(0),
        "sequence restarts after reboot, and is not taken as a duplicate"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn absent_device_is_reported_and_found_when_it_appears() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pedal");
    let (handle, mut events) = rig_pedal::spawn(PedalConfig::protocol(&link)).unwrap();
    let (event, _) = wait_for(&mut events, Duration::from_secs(2), is_down)
        .await
        .unwrap();
    assert!(
        matches!(
            event,
            PedalEvent::Link(LinkStatus::Down(rig_pedal::driver::DownCause::Absent(_)))
        ),
        "{event:?}"
    );
    // Let the back-off reach its maximum, then plug the device in.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let _sim = SimPedal::start(SimConfig {
        link_path: Some(link),
        ..sim_config()
    })
    .unwrap();
    let (_, after) = wait_for(&mut events, Duration::from_secs(5), is_up)
        .await
        .unwrap();
    println!(
        "first connection {:.1} ms after the device appeared",
        after.as_secs_f64() * 1e3
    );
    assert!(after < Duration::from_secs(2), "{after:?}");
    handle.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn run_pedal_sim_serves_a_scripted_click_at_the_link_path() {
    use rig_pedal::sim::{SimAction, SimInput, SimOptions, run_pedal_sim};
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pedal");
    let script = SimAction::parse_script("wait 1s\nclick 0 50ms\nwait 300ms\nquit\n").unwrap();
    let options = SimOptions {
        device: SimConfig {
            link_path: Some(link.clone()),
            ..sim_config()
        },
        input: SimInput::Script(script),
        verbose: true,
    };
    let sim_thread = std::thread::spawn(move || run_pedal_sim(options));
    let (handle, mut events) = rig_pedal::spawn(PedalConfig::protocol(&link)).unwrap();
    wait_for(&mut events, Duration::from_secs(5), is_up)
        .await
        .expect("up");
    let led = LedCommand {
        pattern: LedPattern::Solid,
        rgb: [0, 255, 0],
        period_ms: 0,
    };
    handle.set_led(led).await.unwrap();
    let edges: Vec<bool> = {
        let mut edges = Vec::new();
        while edges.len() < 2 {
            match wait_for(&mut events, Duration::from_secs(5), |e| {
                matches!(e, PedalEvent::Edge(_))
            })
            .await
            {
                Some((PedalEvent::Edge(edge), _)) => edges.push(edge.pressed),
                other => panic!("{other:?}"),
            }
        }
        edges
    };
    assert_eq!(edges, [true, false]);
    sim_thread.join().unwrap().unwrap();
    // The simulator removed its link and closed the pty: the driver notices.
    wait_for(&mut events, Duration::from_secs(5), is_down)
        .await
        .expect("down after quit");
    assert!(!link.exists());
    handle.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn modem_line_mode_on_a_pty_reports_that_lines_cannot_be_read() {
    // A pty has no modem control lines (TIOCMGET fails with ENOTTY), so modem-line mode must
    // report the failure as an I/O cause and keep retrying rather than pretend a state.
    let sim = SimPedal::start(sim_config()).unwrap();
    let path = sim.slave_path().unwrap();
    let config = PedalConfig::modem_line(&path, rig_pedal::ModemLineConfig::default());
    let (handle, mut events) = rig_pedal::spawn(config).unwrap();
    let (event, _) = wait_for(&mut events, Duration::from_secs(3), is_down)
        .await
        .unwrap();
    let PedalEvent::Link(LinkStatus::Down(rig_pedal::DownCause::Io(message))) = event else {
        panic!("{event:?}")
    };
    assert!(message.contains("Cts"), "{message}");
    let led = LedCommand {
        pattern: LedPattern::Solid,
        rgb: [1, 1, 1],
        period_ms: 0,
    };
    assert_eq!(handle.set_led(led).await, Err(CommandError::NotConnected));
    handle.stop();
}
