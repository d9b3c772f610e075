//! The live event stream (`GET /api/v1/events`, server-sent events) and its back-pressure.
//!
//! The capture service publishes into a bounded broadcast channel whose `send` never waits for a
//! subscriber, so capture can never be stalled by a client. Each SSE client reads from its own
//! receiver at the pace its TCP connection drains; a client that falls more than the channel's
//! capacity behind loses the oldest events and is told so with a `lagged` event
//! (`{"type": "lagged", "missed": N}`) before the stream resumes with the newest.

use std::convert::Infallible;

use axum::response::sse::Event;
use futures_util::Stream;
use rig_capture::ServiceEvent;
use tokio::sync::{broadcast, watch};

/// The SSE event name of a service event.
pub(crate) fn event_name(event: &ServiceEvent) -> &'static str {
    match event {
        ServiceEvent::CaptureStarted { .. } => "capture_started",
        ServiceEvent::FramesGrabbed { .. } => "frames_grabbed",
        ServiceEvent::CaptureStored { .. } => "capture_stored",
        ServiceEvent::CaptureFailed { .. } => "capture_failed",
        ServiceEvent::DeviceDown { .. } => "device_down",
        ServiceEvent::DeviceUp { .. } => "device_up",
        ServiceEvent::StoreFull { .. } => "store_full",
        ServiceEvent::StoreOk { .. } => "store_ok",
        ServiceEvent::PreviewDepth { .. } => "preview_depth",
    }
}

/// One item of the stream, before it becomes an SSE [`Event`].
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum StreamItem {
    /// A service event.
    Service(ServiceEvent),
    /// This client fell behind and `missed` events were dropped for it.
    Lagged {
        /// How many.
        missed: u64,
    },
}

impl StreamItem {
    fn into_sse(self) -> Event {
        match self {
            StreamItem::Service(ev) => {
                let data = serde_json::to_string(&ev).unwrap_or_else(|_| "{}".into());
                Event::default().event(event_name(&ev)).data(data)
            }
            StreamItem::Lagged { missed } => Event::default()
                .event("lagged")
                .data(serde_json::json!({"type": "lagged", "missed": missed}).to_string()),
        }
    }
}

/// The items a subscriber sees, until the channel closes or `closing` turns true.
pub(crate) fn items(
    receiver: broadcast::Receiver<ServiceEvent>,
    closing: watch::Receiver<bool>,
) -> impl Stream<Item = StreamItem> {
    futures_util::stream::unfold((receiver, closing), |(mut rx, mut closing)| async move {
        if *closing.borrow_and_update() {
            return None;
        }
        let received = tokio::select! {
            r = rx.recv() => r,
            _ = closing.changed() => return None,
        };
        let item = match received {
            Ok(ev) => StreamItem::Service(ev),
            Err(broadcast::error::RecvError::Lagged(missed)) => StreamItem::Lagged { missed },
            Err(broadcast::error::RecvError::Closed) => return None,
        };
        Some((item, (rx, closing)))
    })
}

/// The SSE stream of a subscriber.
pub(crate) fn sse(
    receiver: broadcast::Receiver<ServiceEvent>,
    closing: watch::Receiver<bool>,
) -> impl Stream<Item = Result<Event, Infallible>> {
    use futures_util::StreamExt;
    items(receiver, closing).map(|item| Ok(item.into_sse()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::StreamExt;

    fn device_down(n: usize) -> ServiceEvent {
        ServiceEvent::DeviceDown {
            device: format!("camera-{n}"),
        }
    }

    #[tokio::test]
    async fn a_subscriber_that_falls_behind_loses_the_oldest_events_and_is_told() {
        let (tx, rx) = broadcast::channel(4);
        let (_close_tx, close_rx) = watch::channel(false);
        let stream = items(rx, close_rx);
        futures_util::pin_mut!(stream);
        // The publisher never waits: ten sends into a channel of four while nobody reads.
        for n in 0..10 {
            tx.send(device_down(n)).unwrap();
        }
        assert_eq!(stream.next().await, Some(StreamItem::Lagged { missed: 6 }));
        for n in 6..10 {
            assert_eq!(
                stream.next().await,
                Some(StreamItem::Service(device_down(n)))
            );
        }
        drop(tx);
        assert_eq!(stream.next().await, None);
    }

    #[tokio::test]
    async fn closing_ends_the_stream() {
        let (tx, rx) = broadcast::channel(4);
        let (close_tx, close_rx) = watch::channel(false);
        let stream = items(rx, close_rx);
        futures_util::pin_mut!(stream);
        tx.send(device_down(0)).unwrap();
        assert_eq!(
            stream.next().await,
            Some(StreamItem::Service(device_down(0)))
        );
        close_tx.send_replace(true);
        assert_eq!(stream.next().await, None);
    }
}
