//! The DRM/KMS projector backend: [`KmsProjector`] plus its plain-data parts ([`select`]
//! connector/mode/CRTC choice, [`slide`] packing grey slides into XRGB8888).

pub mod device;
pub mod error;
pub mod select;
pub mod slide;

pub use device::{FlipReport, KmsProjector};
pub use error::ProjectorError;
pub use select::{ConnectorState, ConnectorSummary, ModeRequest, ModeSummary};
