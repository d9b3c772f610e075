//! Choosing a connector by name, a mode by preference or size/refresh, and a CRTC, on plain
//! data (summaries of what the kernel reported), so the choice is testable without a card.

use std::fmt;

/// Whether a monitor (projector) is attached to a connector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConnectorState {
    /// Attached.
    Connected,
    /// Nothing attached.
    Disconnected,
    /// The driver cannot tell (virtual connectors, some adapters): treated as usable.
    Unknown,
}

/// One display mode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModeSummary {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Vertical refresh, Hz (rounded, as the kernel reports it).
    pub refresh_hz: u32,
    /// The monitor's preferred mode.
    pub preferred: bool,
}

impl fmt::Display for ModeSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}@{}", self.width, self.height, self.refresh_hz)?;
        if self.preferred {
            f.write_str(" (preferred)")?;
        }
        Ok(())
    }
}

/// One connector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConnectorSummary {
    /// The kernel's name, e.g. `HDMI-A-1`, `Virtual-1`.
    pub name: String,
    /// Attachment state.
    pub state: ConnectorState,
    /// Modes, in the kernel's order.
    pub modes: Vec<ModeSummary>,
}

/// Which mode to set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ModeRequest {
    /// The monitor's preferred mode (the first listed when none is marked).
    #[default]
    Preferred,
    /// A mode of this size; at this refresh rate if given, else the preferred or fastest one.
    Size {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Refresh rate, Hz.
        refresh_hz: Option<u32>,
    },
}

impl fmt::Display for ModeRequest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModeRequest::Preferred => f.write_str("the preferred mode"),
            ModeRequest::Size {
                width,
                height,
                refresh_hz: Some(r),
            } => write!(f, "{width}x{height}@{r}"),
            ModeRequest::Size {
                width,
                height,
                refresh_hz: None,
            } => write!(f, "{width}x{height}"),
        }
    }
}

/// Why no connector or mode could be chosen.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SelectError {
    /// No connector of that name.
    #[error("no connector {name:?} (available: {})", join(available))]
    NoSuchConnector {
        /// Asked for.
        name: String,
        /// Connector names seen.
        available: Vec<String>,
    },
    /// The connector exists but nothing is attached.
    #[error("connector {name} is disconnected (is the projector on and plugged in?)")]
    Disconnected {
        /// Connector name.
        name: String,
    },
    /// No mode matches.
    #[error(
        "connector {connector} has no mode {requested} (available: {})",
        join(available)
    )]
    NoSuchMode {
        /// Connector name.
        connector: String,
        /// Asked for, as text.
        requested: String,
        /// Modes offered, as text.
        available: Vec<String>,
    },
}

fn join(items: &[String]) -> String {
    if items.is_empty() {
        "none".to_owned()
    } else {
        items.join(", ")
    }
}

/// The kernel's connector name: interface name and per-type id, e.g. `HDMI-A` and 1 →
/// `HDMI-A-1`.
pub fn connector_name(interface: &str, interface_id: u32) -> String {
    format!("{interface}-{interface_id}")
}

/// The index of the connector called `name` (case-insensitive); fails when it is missing or
/// known to be disconnected.
pub fn select_connector(connectors: &[ConnectorSummary], name: &str) -> Result<usize, SelectError> {
    let index = connectors
        .iter()
        .position(|c| c.name.eq_ignore_ascii_case(name))
        .ok_or_else(|| SelectError::NoSuchConnector {
            name: name.to_owned(),
            available: connectors.iter().map(|c| c.name.clone()).collect(),
        })?;
    if connectors[index].state == ConnectorState::Disconnected {
        return Err(SelectError::Disconnected {
            name: connectors[index].name.clone(),
        });
    }
    Ok(index)
}

/// The index of the mode matching `request` in `connector.modes`.
pub fn select_mode(
    connector: &ConnectorSummary,
    request: ModeRequest,
) -> Result<usize, SelectError> {
    let modes = &connector.modes;
    let found = match request {
        ModeRequest::Preferred => modes
            .iter()
            .position(|m| m.preferred)
            .or(if modes.is_empty() { None } else { Some(0) }),
        ModeRequest::Size {
            width,
            height,
            refresh_hz,
        } => {
            let sized = || {
                modes
                    .iter()
                    .enumerate()
                    .filter(move |(_, m)| m.width == width && m.height == height)
            };
            match refresh_hz {
                Some(r) => sized().find(|(_, m)| m.refresh_hz == r).map(|(i, _)| i),
                None => sized()
                    .find(|(_, m)| m.preferred)
                    .or_else(|| {
                        // Fastest; the first listed among equals.
                        sized().fold(
                            None,
                            |best: Option<(usize, &ModeSummary)>, cur| match best {
                                Some(b) if b.1.refresh_hz >= cur.1.refresh_hz => Some(b),
                                _ => Some(cur),
                            },
                        )
                    })
                    .map(|(i, _)| i),
            }
        }
    };
    found.ok_or_else(|| SelectError::NoSuchMode {
        connector: connector.name.clone(),
        requested: request.to_string(),
        available: modes.iter().map(|m| m.to_string()).collect(),
    })
}

/// The CRTC to drive the connector: the one its current encoder already uses, else the first
/// CRTC any of its encoders can drive. `encoder_crtcs[e]` lists the CRTC indices encoder `e`
/// can drive.
pub fn select_crtc(current: Option<usize>, encoder_crtcs: &[Vec<usize>]) -> Option<usize> {
    current.or_else(|| encoder_crtcs.iter().flatten().next().copied())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mode(w: u32, h: u32, r: u32, preferred: bool) -> ModeSummary {
        ModeSummary {
            width: w,
            height: h,
            refresh_hz: r,
            preferred,
        }
    }

    fn connectors() -> Vec<ConnectorSummary> {
        vec![
            ConnectorSummary {
                name: "DP-1".into(),
                state: ConnectorState::Disconnected,
                modes: vec![],
            },
            ConnectorSummary {
                name: "HDMI-A-1".into(),
                state: ConnectorState::Connected,
                modes: vec![
                    mode(1920, 1080, 60, true),
                    mode(1920, 1080, 50, false),
                    mode(1280, 1024, 75, false),
                    mode(1280, 1024, 60, false),
                    mode(1280, 1024, 85, false),
                ],
            },
            ConnectorSummary {
                name: "Virtual-1".into(),
                state: ConnectorState::Unknown,
                modes: vec![mode(1024, 768, 60, false), mode(800, 600, 60, false)],
            },
        ]
    }

    #[test]
    fn connector_by_name() {
        let c = connectors();
        assert_eq!(select_connector(&c, "HDMI-A-1"), Ok(1));
        assert_eq!(select_connector(&c, "hdmi-a-1"), Ok(1));
        assert_eq!(select_connector(&c, "Virtual-1"), Ok(2));
        assert_eq!(connector_name("HDMI-A", 1), "HDMI-A-1");
    }

    #[test]
    fn missing_connector_lists_the_available_ones() {
        let e = select_connector(&connectors(), "HDMI-A-2").unwrap_err();
        assert_eq!(
            e.to_string(),
            "no connector \"HDMI-A-2\" (available: DP-1, HDMI-A-1, Virtual-1)"
        );
        assert!(matches!(
            select_connector(&connectors(), "DP-1"),
            Err(SelectError::Disconnected { .. })
        ));
        assert!(matches!(
            select_connector(&[], "HDMI-A-1"),
            Err(SelectError::NoSuchConnector { .. })
        ));
    }

    #[test]
    fn preferred_mode() {
        let c = connectors();
        assert_eq!(select_mode(&c[1], ModeRequest::Preferred), Ok(0));
        // None marked preferred: the first.
        assert_eq!(select_mode(&c[2], ModeRequest::Preferred), Ok(0));
        assert!(select_mode(&c[0], ModeRequest::Preferred).is_err());
    }

    #[test]
    fn mode_by_size_and_refresh() {
        let c = connectors();
        let size = |w, h, r| ModeRequest::Size {
            width: w,
            height: h,
            refresh_hz: r,
        };
        assert_eq!(select_mode(&c[1], size(1280, 1024, Some(60))), Ok(3));
        // No rate: the fastest of that size.
        assert_eq!(select_mode(&c[1], size(1280, 1024, None)), Ok(4));
        // No rate, one of them preferred: the preferred.
        assert_eq!(select_mode(&c[1], size(1920, 1080, None)), Ok(0));
        assert_eq!(select_mode(&c[1], size(1920, 1080, Some(50))), Ok(1));
        let e = select_mode(&c[2], size(1280, 1024, Some(60))).unwrap_err();
        assert_eq!(
            e.to_string(),
            "connector Virtual-1 has no mode 1280x1024@60 (available: 1024x768@60, 800x600@60)"
        );
    }

    #[test]
    fn crtc_choice() {
        assert_eq!(select_crtc(Some(2), &[vec![0, 1]]), Some(2));
        assert_eq!(select_crtc(None, &[vec![], vec![1, 0]]), Some(1));
        assert_eq!(select_crtc(None, &[vec![]]), None);
    }
}
