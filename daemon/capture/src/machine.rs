//! The capture state machine, sans-IO: it never touches a device, a file or a clock. The
//! driver feeds it [`Input`]s stamped with the time ([`MonoTime`]) and performs the
//! [`Action`]s it returns.
//!
//! ```text
//! Idle ──trigger──▶ Capturing(step i of n: show → [wait settle] → grab, check code) ──all n──▶
//! Decoding ──▶ Storing ──▶ Idle (stored)
//!        any failure (device error, sync lost, decode/store error, abort) ──▶ Idle (failed)
//! ```
//!
//! Verified sync: every grab's frame code is compared with the slide's. The first
//! `latency_frames` grabs after a flip and frames time-stamped before flip + settle are
//! discarded unchecked; a frame whose code does not match is rejected and re-grabbed, at most
//! `max_sync_retries` times per slide. The grabs it took per slide are measured and reported.
//! One capture at a time: a trigger while busy is refused with [`Refusal::Busy`]; while a
//! device is down with [`Refusal::DeviceDown`].

use crate::framecode::{FrameCode, FrameCodeBand};
use rig_hal::{DeviceKind, MonoTime};
use std::time::Duration;

/// The machine's tunables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MachineConfig {
    /// Slides per capture (the pattern's frame count).
    pub slide_count: usize,
    /// Grabs discarded unchecked after each flip (the projector's known latency, in frames).
    pub latency_frames: u32,
    /// Time to wait after a flip before grabbing (projector response); frames stamped earlier
    /// are discarded.
    pub settle: Duration,
    /// Code mismatches tolerated per slide before the capture fails.
    pub max_sync_retries: u32,
    /// The frame-code layout (to compute expected codes).
    pub band: FrameCodeBand,
}

/// Identifies one capture attempt: a counter that grows with every accepted trigger.
pub type CaptureNumber = u64;

/// What the machine is doing.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    /// Waiting for a trigger.
    Idle,
    /// Showing slide `step` and grabbing its frame.
    Capturing {
        /// Which capture.
        capture: CaptureNumber,
        /// Slide index.
        step: usize,
        /// Where in the step.
        phase: StepPhase,
    },
    /// Frames complete, reconstruction running.
    Decoding {
        /// Which capture.
        capture: CaptureNumber,
    },
    /// Writing and committing the capture.
    Storing {
        /// Which capture.
        capture: CaptureNumber,
    },
}

/// Progress within one slide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StepPhase {
    /// Waiting for the projector's flip.
    Flipping,
    /// Waiting until the settle time has passed.
    Settling,
    /// Waiting for a grabbed frame.
    Grabbing,
}

/// An event from the driver.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// The projector flipped to the requested slide.
    Shown {
        /// When the flip completed.
        flipped_at: MonoTime,
    },
    /// The settle timer fired.
    Timer,
    /// A frame arrived; `code` is what [`crate::FrameCodeReader`] read from it (`None`:
    /// unreadable).
    Grabbed {
        /// The frame's own timestamp.
        frame_time: MonoTime,
        /// Its frame code.
        code: Option<FrameCode>,
    },
    /// A device call failed.
    DeviceFailed {
        /// Which device.
        device: DeviceKind,
        /// Whether the device is out of order (unplugged, or not answering within its
        /// timeout): triggers are refused until [`Input::DeviceUp`].
        gone: bool,
        /// What happened.
        reason: String,
    },
    /// A device came back.
    DeviceUp(DeviceKind),
    /// Reconstruction finished.
    Reconstructed,
    /// Reconstruction failed.
    ReconstructFailed(String),
    /// The capture was committed.
    Stored,
    /// Writing the capture failed.
    StoreFailed(String),
    /// Stop the capture in flight (shutdown, operator).
    Abort(String),
}

/// Something the driver must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Show slide `step` stamped with `code`.
    Show {
        /// Slide index.
        step: usize,
        /// The code to stamp into it.
        code: FrameCode,
    },
    /// Feed [`Input::Timer`] at `at`.
    WaitUntil(MonoTime),
    /// Grab one frame and feed [`Input::Grabbed`].
    Grab,
    /// The last grabbed frame is slide `step`'s frame: keep it.
    KeepFrame {
        /// Slide index.
        step: usize,
    },
    /// Show black.
    Blank,
    /// Reconstruct the kept frames and feed the result.
    Reconstruct,
    /// Store the capture and feed the result.
    Store,
    /// Drop the capture's frames and staged files.
    Discard,
    /// Tell the world.
    Notify(Notice),
}

/// Per-slide sync measurements.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct StepStats {
    /// Grabs until the kept frame (1 = the first grab after the latency frames matched).
    pub grabs: u32,
    /// Frames discarded unchecked (latency frames, stamped before settle).
    pub discarded: u32,
    /// Frames whose code did not match (or was unreadable).
    pub rejected: u32,
    /// From flip to the kept frame's timestamp.
    pub flip_to_frame_ms: u64,
}

/// A capture's sync report: one entry per slide.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize)]
pub struct SyncReport {
    /// Per slide, in order.
    pub steps: Vec<StepStats>,
}

impl SyncReport {
    /// Rejected frames over all slides.
    pub fn rejected(&self) -> u32 {
        self.steps.iter().map(|s| s.rejected).sum()
    }
}

/// What happened, for the event stream.
#[derive(Debug, Clone, PartialEq)]
pub enum Notice {
    /// A capture started.
    Started(CaptureNumber),
    /// All frames are in: the subject may move.
    FramesGrabbed {
        /// Which capture.
        capture: CaptureNumber,
        /// Sync measurements.
        sync: SyncReport,
        /// Trigger to last frame.
        elapsed: Duration,
    },
    /// The capture is stored.
    Stored {
        /// Which capture.
        capture: CaptureNumber,
        /// Trigger to stored.
        elapsed: Duration,
    },
    /// The capture failed.
    Failed {
        /// Which capture.
        capture: CaptureNumber,
        /// Why.
        reason: FailReason,
    },
    /// A device went down.
    DeviceDown(DeviceKind),
    /// A device came back.
    DeviceUp(DeviceKind),
}

/// Why a capture failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FailReason {
    /// A device call failed.
    #[error("{device}: {reason}")]
    Device {
        /// Which device.
        device: DeviceKind,
        /// What happened.
        reason: String,
    },
    /// Frames kept showing the wrong slide.
    #[error(
        "sync lost on slide {step}: {rejected} frames did not show its frame code {expected:?}"
    )]
    SyncLost {
        /// Slide index.
        step: usize,
        /// The code expected.
        expected: FrameCode,
        /// Frames rejected.
        rejected: u32,
    },
    /// Reconstruction failed.
    #[error("reconstruction failed: {0}")]
    Reconstruct(String),
    /// Storing failed.
    #[error("storing failed: {0}")]
    Store(String),
    /// Aborted.
    #[error("aborted: {0}")]
    Aborted(String),
}

impl FailReason {
    /// A stable machine-readable code.
    pub fn code(&self) -> &'static str {
        match self {
            FailReason::Device { .. } => "device",
            FailReason::SyncLost { .. } => "sync_lost",
            FailReason::Reconstruct(_) => "reconstruct",
            FailReason::Store(_) => "store",
            FailReason::Aborted(_) => "aborted",
        }
    }
}

/// Why a trigger was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    /// A capture is in progress.
    #[error("a capture is in progress")]
    Busy,
    /// A device is down.
    #[error("{0} is down")]
    DeviceDown(DeviceKind),
}

/// The capture state machine.
#[derive(Debug, Clone)]
pub struct CaptureMachine {
    config: MachineConfig,
    state: State,
    next_capture: CaptureNumber,
    started_at: MonoTime,
    flipped_at: MonoTime,
    step_stats: StepStats,
    sync: SyncReport,
    /// Why the camera is down (`None`: up).
    camera_fault: Option<String>,
    /// Why the projector is down (`None`: up).
    projector_fault: Option<String>,
    last_failure: Option<FailReason>,
    /// Slides of the capture in flight (the configured count, or a preview's).
    slides_in_flight: usize,
}

impl CaptureMachine {
    /// An idle machine with both devices up.
    pub fn new(config: MachineConfig) -> Self {
        Self {
            state: State::Idle,
            next_capture: 1,
            started_at: MonoTime::default(),
            flipped_at: MonoTime::default(),
            step_stats: StepStats::default(),
            sync: SyncReport::default(),
            camera_fault: None,
            projector_fault: None,
            last_failure: None,
            slides_in_flight: config.slide_count,
            config,
        }
    }

    /// The current state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The configuration.
    pub fn config(&self) -> &MachineConfig {
        &self.config
    }

    /// Whether a device is up (as far as the machine was told).
    pub fn device_up(&self, device: DeviceKind) -> bool {
        self.device_fault(device).is_none()
    }

    /// Why a device is down (the failure that took it down), `None` while it is up.
    pub fn device_fault(&self, device: DeviceKind) -> Option<&str> {
        match device {
            DeviceKind::Camera => self.camera_fault.as_deref(),
            DeviceKind::Projector => self.projector_fault.as_deref(),
        }
    }

    /// The last capture failure, if the last capture failed.
    pub fn last_failure(&self) -> Option<&FailReason> {
        self.last_failure.as_ref()
    }

    /// The sync report of the capture in flight (complete once frames are grabbed).
    pub fn sync_report(&self) -> &SyncReport {
        &self.sync
    }

    /// A trigger (API or pedal) at `now`.
    pub fn trigger(&mut self, now: MonoTime) -> Result<(CaptureNumber, Vec<Action>), Refusal> {
        self.trigger_with_slides(now, self.config.slide_count)
    }

    /// A trigger of a capture of `slide_count` slides (a live preview's pattern, shorter than
    /// the configured one), otherwise as [`trigger`](Self::trigger).
    pub fn trigger_with_slides(
        &mut self,
        now: MonoTime,
        slide_count: usize,
    ) -> Result<(CaptureNumber, Vec<Action>), Refusal> {
        if self.state != State::Idle {
            return Err(Refusal::Busy);
        }
        if !self.device_up(DeviceKind::Camera) {
            return Err(Refusal::DeviceDown(DeviceKind::Camera));
        }
        if !self.device_up(DeviceKind::Projector) {
            return Err(Refusal::DeviceDown(DeviceKind::Projector));
        }
        let capture = self.next_capture;
        self.next_capture += 1;
        self.slides_in_flight = slide_count.max(1);
        self.started_at = now;
        self.sync = SyncReport::default();
        let mut actions = vec![Action::Notify(Notice::Started(capture))];
        actions.extend(self.begin_step(capture, 0));
        Ok((capture, actions))
    }

    fn begin_step(&mut self, capture: CaptureNumber, step: usize) -> Vec<Action> {
        self.step_stats = StepStats::default();
        self.state = State::Capturing {
            capture,
            step,
            phase: StepPhase::Flipping,
        };
        vec![Action::Show {
            step,
            code: self.config.band.code(step, capture),
        }]
    }

    /// Feeds one input at `now`; returns what to do.
    pub fn handle(&mut self, now: MonoTime, input: Input) -> Vec<Action> {
        match input {
            Input::DeviceUp(device) => {
                let was_up = self.device_up(device);
                self.set_device(device, None);
                return if was_up {
                    Vec::new()
                } else {
                    vec![Action::Notify(Notice::DeviceUp(device))]
                };
            }
            Input::DeviceFailed {
                device,
                gone,
                reason,
            } => {
                let mut actions = Vec::new();
                if gone && self.device_up(device) {
                    self.set_device(device, Some(reason.clone()));
                    actions.push(Action::Notify(Notice::DeviceDown(device)));
                }
                if let Some(capture) = self.capture_in_flight() {
                    actions.extend(self.fail(capture, FailReason::Device { device, reason }));
                }
                return actions;
            }
            Input::Abort(reason) => {
                return match self.capture_in_flight() {
                    Some(capture) => self.fail(capture, FailReason::Aborted(reason)),
                    None => Vec::new(),
                };
            }
            _ => {}
        }
        match (self.state.clone(), input) {
            (
                State::Capturing {
                    capture,
                    step,
                    phase: StepPhase::Flipping,
                },
                Input::Shown { flipped_at },
            ) => {
                self.flipped_at = flipped_at;
                if self.config.settle.is_zero() {
                    self.set_phase(capture, step, StepPhase::Grabbing);
                    vec![Action::Grab]
                } else {
                    self.set_phase(capture, step, StepPhase::Settling);
                    vec![Action::WaitUntil(flipped_at.plus(self.config.settle))]
                }
            }
            (
                State::Capturing {
                    capture,
                    step,
                    phase: StepPhase::Settling,
                },
                Input::Timer,
            ) => {
                if now < self.flipped_at.plus(self.config.settle) {
                    return vec![Action::WaitUntil(self.flipped_at.plus(self.config.settle))];
                }
                self.set_phase(capture, step, StepPhase::Grabbing);
                vec![Action::Grab]
            }
            (
                State::Capturing {
                    capture,
                    step,
                    phase: StepPhase::Grabbing,
                },
                Input::Grabbed { frame_time, code },
            ) => self.on_frame(now, capture, step, frame_time, code),
            (State::Decoding { capture }, Input::Reconstructed) => {
                self.state = State::Storing { capture };
                vec![Action::Store]
            }
            (State::Decoding { capture }, Input::ReconstructFailed(reason)) => {
                self.fail(capture, FailReason::Reconstruct(reason))
            }
            (State::Storing { capture }, Input::Stored) => {
                self.state = State::Idle;
                self.last_failure = None;
                vec![Action::Notify(Notice::Stored {
                    capture,
                    elapsed: now.since(self.started_at),
                })]
            }
            (State::Storing { capture }, Input::StoreFailed(reason)) => {
                self.fail(capture, FailReason::Store(reason))
            }
            // Anything else is an input that does not belong to this state (a late timer, a
            // duplicate event): ignored.
            _ => Vec::new(),
        }
    }

    fn on_frame(
        &mut self,
        now: MonoTime,
        capture: CaptureNumber,
        step: usize,
        frame_time: MonoTime,
        code: Option<FrameCode>,
    ) -> Vec<Action> {
        let stats = &mut self.step_stats;
        let seen_after_flip = stats.discarded + stats.rejected + stats.grabs;
        if seen_after_flip < self.config.latency_frames
            || frame_time < self.flipped_at.plus(self.config.settle)
        {
            stats.discarded += 1;
            return vec![Action::Grab];
        }
        let expected = self.config.band.code(step, capture);
        if code != Some(expected) {
            stats.rejected += 1;
            if stats.rejected > self.config.max_sync_retries {
                let rejected = stats.rejected;
                return self.fail(
                    capture,
                    FailReason::SyncLost {
                        step,
                        expected,
                        rejected,
                    },
                );
            }
            return vec![Action::Grab];
        }
        stats.grabs = stats.rejected + 1;
        stats.flip_to_frame_ms = frame_time.since(self.flipped_at).as_millis() as u64;
        self.sync.steps.push(*stats);
        let mut actions = vec![Action::KeepFrame { step }];
        if step + 1 < self.slides_in_flight {
            actions.extend(self.begin_step(capture, step + 1));
        } else {
            self.state = State::Decoding { capture };
            actions.push(Action::Blank);
            actions.push(Action::Notify(Notice::FramesGrabbed {
                capture,
                sync: self.sync.clone(),
                elapsed: now.since(self.started_at),
            }));
            actions.push(Action::Reconstruct);
        }
        actions
    }

    fn set_phase(&mut self, capture: CaptureNumber, step: usize, phase: StepPhase) {
        self.state = State::Capturing {
            capture,
            step,
            phase,
        };
    }

    fn set_device(&mut self, device: DeviceKind, fault: Option<String>) {
        match device {
            DeviceKind::Camera => self.camera_fault = fault,
            DeviceKind::Projector => self.projector_fault = fault,
        }
    }

    /// The capture in progress, if any.
    pub fn capture_in_flight(&self) -> Option<CaptureNumber> {
        match self.state {
            State::Idle => None,
            State::Capturing { capture, .. }
            | State::Decoding { capture }
            | State::Storing { capture } => Some(capture),
        }
    }

    fn fail(&mut self, capture: CaptureNumber, reason: FailReason) -> Vec<Action> {
        let was_capturing = matches!(self.state, State::Capturing { .. });
        self.state = State::Idle;
        self.last_failure = Some(reason.clone());
        let mut actions = Vec::new();
        if was_capturing {
            actions.push(Action::Blank);
        }
        actions.push(Action::Discard);
        actions.push(Action::Notify(Notice::Failed { capture, reason }));
        actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> MachineConfig {
        MachineConfig {
            slide_count: 2,
            latency_frames: 1,
            settle: Duration::from_millis(5),
            max_sync_retries: 2,
            band: FrameCodeBand::booth_default(),
        }
    }

    fn t(ms: u64) -> MonoTime {
        MonoTime::from_millis(ms)
    }

    fn code(step: usize, capture: CaptureNumber) -> Option<FrameCode> {
        Some(FrameCodeBand::booth_default().code(step, capture))
    }

    fn grabbed(ms: u64, code: Option<FrameCode>) -> Input {
        Input::Grabbed {
            frame_time: t(ms),
            code,
        }
    }

    /// Shows slide `step` and settles: returns the actions after the settle timer.
    fn flip_and_settle(m: &mut CaptureMachine, at: u64) -> Vec<Action> {
        let a = m.handle(t(at), Input::Shown { flipped_at: t(at) });
        assert_eq!(a, vec![Action::WaitUntil(t(at + 5))]);
        // An early timer waits again.
        assert_eq!(
            m.handle(t(at + 1), Input::Timer),
            vec![Action::WaitUntil(t(at + 5))]
        );
        m.handle(t(at + 5), Input::Timer)
    }

    #[test]
    fn a_clean_capture_goes_idle_capturing_decoding_storing_idle() {
        let mut m = CaptureMachine::new(config());
        let (n, a) = m.trigger(t(0)).unwrap();
        assert_eq!(n, 1);
        assert_eq!(
            a,
            vec![
                Action::Notify(Notice::Started(1)),
                Action::Show {
                    step: 0,
                    code: FrameCodeBand::booth_default().code(0, 1)
                }
            ]
        );
        assert_eq!(m.trigger(t(1)), Err(Refusal::Busy));
        assert_eq!(flip_and_settle(&mut m, 10), vec![Action::Grab]);
        // Latency frame: discarded unchecked, whatever it shows.
        assert_eq!(m.handle(t(20), grabbed(20, None)), vec![Action::Grab]);
        let a = m.handle(t(30), grabbed(30, code(0, 1)));
        assert_eq!(a[0], Action::KeepFrame { step: 0 });
        assert!(matches!(a[1], Action::Show { step: 1, .. }));
        assert_eq!(flip_and_settle(&mut m, 40), vec![Action::Grab]);
        m.handle(t(50), grabbed(50, code(0, 1)));
        let a = m.handle(t(60), grabbed(60, code(1, 1)));
        assert_eq!(a[0], Action::KeepFrame { step: 1 });
        assert_eq!(a[1], Action::Blank);
        let Action::Notify(Notice::FramesGrabbed { sync, elapsed, .. }) = &a[2] else {
            panic!("{a:?}")
        };
        assert_eq!(*elapsed, Duration::from_millis(60));
        assert_eq!(sync.steps.len(), 2);
        assert_eq!(sync.steps[1].discarded, 1);
        assert_eq!(sync.steps[1].flip_to_frame_ms, 20);
        assert_eq!(a[3], Action::Reconstruct);
        assert_eq!(m.state(), &State::Decoding { capture: 1 });
        assert_eq!(m.trigger(t(61)), Err(Refusal::Busy));
        assert_eq!(m.handle(t(70), Input::Reconstructed), vec![Action::Store]);
        let a = m.handle(t(90), Input::Stored);
        assert_eq!(
            a,
            vec![Action::Notify(Notice::Stored {
                capture: 1,
                elapsed: Duration::from_millis(90)
            })]
        );
        assert_eq!(m.state(), &State::Idle);
        // The next capture has the next number and so other frame codes.
        let (n, _) = m.trigger(t(100)).unwrap();
        assert_eq!(n, 2);
    }

    #[test]
    fn wrong_slide_frames_are_rejected_and_regrabbed_then_sync_is_lost() {
        let mut m = CaptureMachine::new(config());
        m.trigger(t(0)).unwrap();
        flip_and_settle(&mut m, 0);
        m.handle(t(10), grabbed(10, None));
        // The previous capture's slide, then an unreadable frame, then the right one.
        assert_eq!(m.handle(t(20), grabbed(20, code(0, 0))), vec![Action::Grab]);
        assert_eq!(m.handle(t(30), grabbed(30, None)), vec![Action::Grab]);
        let a = m.handle(t(40), grabbed(40, code(0, 1)));
        assert_eq!(a[0], Action::KeepFrame { step: 0 });
        assert_eq!(m.sync_report().steps[0].rejected, 2);
        assert_eq!(m.sync_report().steps[0].grabs, 3);
        // Slide 1: the camera keeps showing slide 0.
        flip_and_settle(&mut m, 50);
        m.handle(t(60), grabbed(60, None));
        assert_eq!(m.handle(t(70), grabbed(70, code(0, 1))), vec![Action::Grab]);
        assert_eq!(m.handle(t(80), grabbed(80, code(0, 1))), vec![Action::Grab]);
        let a = m.handle(t(90), grabbed(90, code(0, 1)));
        assert!(!a.iter().any(|x| matches!(x, Action::KeepFrame { .. })));
        assert_eq!(a[0], Action::Blank);
        assert_eq!(a[1], Action::Discard);
        let Action::Notify(Notice::Failed { reason, .. }) = &a[2] else {
            panic!("{a:?}")
        };
        assert_eq!(reason.code(), "sync_lost");
        assert!(matches!(
            reason,
            FailReason::SyncLost {
                step: 1,
                rejected: 3,
                ..
            }
        ));
        assert_eq!(m.state(), &State::Idle);
        assert_eq!(m.last_failure().map(FailReason::code), Some("sync_lost"));
    }

    #[test]
    fn frames_stamped_before_settle_are_discarded() {
        let mut cfg = config();
        cfg.latency_frames = 0;
        let mut m = CaptureMachine::new(cfg);
        m.trigger(t(0)).unwrap();
        flip_and_settle(&mut m, 10);
        // Exposed before flip + settle (a buffer queued earlier): dropped even with the right code.
        assert_eq!(m.handle(t(16), grabbed(12, code(0, 1))), vec![Action::Grab]);
        let a = m.handle(t(20), grabbed(18, code(0, 1)));
        assert_eq!(a[0], Action::KeepFrame { step: 0 });
        assert_eq!(m.sync_report().steps[0].discarded, 1);
        assert_eq!(m.sync_report().steps[0].rejected, 0);
    }

    #[test]
    fn device_loss_fails_the_capture_and_refuses_triggers_until_it_returns() {
        let mut m = CaptureMachine::new(config());
        m.trigger(t(0)).unwrap();
        let a = m.handle(
            t(5),
            Input::DeviceFailed {
                device: DeviceKind::Camera,
                gone: true,
                reason: "camera disconnected".into(),
            },
        );
        assert_eq!(a[0], Action::Notify(Notice::DeviceDown(DeviceKind::Camera)));
        assert_eq!(a[1], Action::Blank);
        assert!(matches!(
            &a[3],
            Action::Notify(Notice::Failed {
                reason: FailReason::Device { .. },
                ..
            })
        ));
        assert_eq!(
            m.trigger(t(6)),
            Err(Refusal::DeviceDown(DeviceKind::Camera))
        );
        assert_eq!(
            m.handle(t(7), Input::DeviceUp(DeviceKind::Camera)),
            vec![Action::Notify(Notice::DeviceUp(DeviceKind::Camera))]
        );
        assert!(
            m.handle(t(8), Input::DeviceUp(DeviceKind::Camera))
                .is_empty()
        );
        assert!(m.trigger(t(9)).is_ok());
    }

    #[test]
    fn flip_timeout_decode_and_store_failures_and_abort_return_to_idle() {
        let mut m = CaptureMachine::new(config());
        m.trigger(t(0)).unwrap();
        let a = m.handle(
            t(100),
            Input::DeviceFailed {
                device: DeviceKind::Projector,
                gone: false,
                reason: "projector timed out".into(),
            },
        );
        assert!(!a.contains(&Action::Notify(Notice::DeviceDown(DeviceKind::Projector))));
        assert!(m.device_up(DeviceKind::Projector));
        assert_eq!(m.state(), &State::Idle);

        // Stray inputs while idle change nothing.
        assert!(m.handle(t(101), Input::Timer).is_empty());
        assert!(m.handle(t(101), Input::Stored).is_empty());
        assert!(m.handle(t(101), Input::Abort("x".into())).is_empty());

        let (n, _) = m.trigger(t(200)).unwrap();
        m.handle(t(200), Input::Shown { flipped_at: t(200) });
        let a = m.handle(t(201), Input::Abort("shutdown".into()));
        assert!(a.contains(&Action::Blank));
        assert!(a.contains(&Action::Discard));
        assert!(a.contains(&Action::Notify(Notice::Failed {
            capture: n,
            reason: FailReason::Aborted("shutdown".into())
        })));

        // Decode failure: no blank needed (already blanked), frames discarded.
        let mut cfg = config();
        cfg.slide_count = 1;
        cfg.latency_frames = 0;
        cfg.settle = Duration::ZERO;
        let mut m = CaptureMachine::new(cfg);
        let (n, _) = m.trigger(t(0)).unwrap();
        assert_eq!(
            m.handle(t(1), Input::Shown { flipped_at: t(1) }),
            vec![Action::Grab]
        );
        m.handle(t(2), grabbed(2, code(0, n)));
        let a = m.handle(t(3), Input::ReconstructFailed("nothing decoded".into()));
        assert_eq!(a[0], Action::Discard);
        let (n, _) = m.trigger(t(10)).unwrap();
        m.handle(t(11), Input::Shown { flipped_at: t(11) });
        m.handle(t(12), grabbed(12, code(0, n)));
        m.handle(t(13), Input::Reconstructed);
        let a = m.handle(t(14), Input::StoreFailed("disk full".into()));
        assert_eq!(a[0], Action::Discard);
        assert_eq!(m.last_failure().map(FailReason::code), Some("store"));
        assert_eq!(m.state(), &State::Idle);
    }
}
