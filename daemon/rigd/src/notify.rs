//! systemd readiness and watchdog notifications (`sd_notify(3)` over `$NOTIFY_SOCKET`, through
//! the `sd-notify` crate). Without `$NOTIFY_SOCKET` (not started by systemd) every call is a
//! no-op; a failed send is logged, never fatal.

use rig_capture::ServiceStatus;
use sd_notify::NotifyState;
use std::time::Duration;

/// Sends notifications to the service manager; cheap to clone.
#[derive(Debug, Clone)]
pub struct Notifier {
    watchdog: Option<Duration>,
}

impl Notifier {
    /// Reads `$WATCHDOG_USEC` (and `$WATCHDOG_PID`) once.
    pub fn from_env() -> Self {
        Self {
            watchdog: sd_notify::watchdog_enabled(),
        }
    }

    /// The watchdog period systemd expects pings within (`WatchdogSec=`), if enabled.
    pub fn watchdog_period(&self) -> Option<Duration> {
        self.watchdog
    }

    fn send(&self, states: &[NotifyState]) {
        if let Err(e) = sd_notify::notify(states) {
            tracing::warn!("cannot notify systemd: {e}");
        }
    }

    /// `READY=1` with a status line.
    pub fn ready(&self, status: &str) {
        self.send(&[NotifyState::Ready, NotifyState::Status(status)]);
    }

    /// `STATUS=…`.
    pub fn status(&self, status: &str) {
        self.send(&[NotifyState::Status(status)]);
    }

    /// `WATCHDOG=1`.
    pub fn watchdog(&self) {
        self.send(&[NotifyState::Watchdog]);
    }

    /// `STOPPING=1`.
    pub fn stopping(&self) {
        self.send(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
    }
}

/// One line for `STATUS=` (what `systemctl status rigd` shows).
pub fn status_line(s: &ServiceStatus) -> String {
    let mut line = match (&s.capture, s.step) {
        (Some(id), Some(step)) => {
            format!("{} {id} (slide {}/{})", s.state, step + 1, s.slide_count)
        }
        (Some(id), None) => format!("{} {id}", s.state),
        _ => s.state.to_owned(),
    };
    let mut down = Vec::new();
    if !s.camera_up {
        down.push("camera");
    }
    if !s.projector_up {
        down.push("projector");
    }
    if s.pedal_up == Some(false) {
        down.push("pedal");
    }
    if !down.is_empty() {
        line.push_str(&format!("; down: {}", down.join(", ")));
    }
    if s.store.below_floor {
        line.push_str("; store full");
    }
    line.push_str(&format!("; {} stored, {} failed", s.stored, s.failed));
    if let Some((code, message)) = &s.last_error {
        line.push_str(&format!("; last error {code}: {message}"));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_line_names_state_devices_down_and_counts() {
        let mut s = ServiceStatus {
            state: "idle",
            capture: None,
            step: None,
            slide_count: 12,
            camera_up: true,
            camera_fault: None,
            projector_up: true,
            projector_fault: None,
            store: Default::default(),
            pedal_up: None,
            last_error: None,
            stored: 3,
            failed: 1,
        };
        assert_eq!(status_line(&s), "idle; 3 stored, 1 failed");
        s.camera_up = false;
        s.pedal_up = Some(false);
        s.store.below_floor = true;
        s.last_error = Some(("device".into(), "camera: camera disconnected".into()));
        assert_eq!(
            status_line(&s),
            "idle; down: camera, pedal; store full; 3 stored, 1 failed; last error device: camera: camera disconnected"
        );
    }
}
