//! The frame service of a group (`…/frame`, one `[u64]` sample per tick, one publisher: the
//! group) and its layout service (`…/layout`, the layout as RON text, the latest kept).

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as Factory;

use super::error::{loan_error, publisher_error, subscriber_error};
use super::{ServiceNode, Shape, TransportError, open_or_create_error};
use crate::frame::FrameLayout;

/// Frames a subscriber may hold unread at most (the recorder's buffer: 128 ms at 8 kHz).
pub const RECORDER_BUFFER_FRAMES: usize = 1024;

const LAYOUT_ATTRIBUTE: &str = "pliant.layout_hash";

/// One publisher (the group), other groups and tools subscribe. The last frame is kept as
/// history for the other groups' links only (tools ask for none: to them a frame is news
/// only in its tick): iceoryx2 0.10 retries a connection that failed to establish only when
/// the port lists change, so a link that stays silent re-subscribes and must then get the
/// frame it missed, or a simulated-clock pair of groups waits for each other forever.
const FRAME: Shape = Shape {
    publishers: 1,
    subscribers: 16,
    history: 1,
    buffer: RECORDER_BUFFER_FRAMES,
};

/// One publisher (the group); the latest layout is kept for whoever subscribes later.
const LAYOUT: Shape = Shape {
    publishers: 1,
    subscribers: 16,
    history: 1,
    buffer: 1,
};

/// A frame received from another group, held while the tick reads it.
pub type FrameSample<S = ipc::Service> = iceoryx2::sample::Sample<S, [u64], ()>;
/// A frame loaned for this tick, to be filled and sent.
pub type FrameSampleMut<S = ipc::Service> = SampleMut<S, [u64], ()>;
/// A frame subscriber.
pub type FrameSubscriber<S = ipc::Service> = Subscriber<S, [u64], ()>;

/// The layout hash as the frame service's attribute (key, value).
fn layout_attribute(
    layout: &FrameLayout,
) -> (
    iceoryx2::service::attribute::AttributeKey,
    iceoryx2::service::attribute::AttributeValue,
) {
    (
        LAYOUT_ATTRIBUTE.try_into().expect("valid key"),
        format!("{:016x}", layout.hash)
            .as_str()
            .try_into()
            .expect("valid value"),
    )
}

/// What an opener of a frame service requires: the layout hash it expects.
fn layout_verifier(layout: &FrameLayout) -> AttributeVerifier {
    let (key, value) = layout_attribute(layout);
    AttributeVerifier::new()
        .require(&key, &value)
        .expect("one attribute fits")
}

impl<S: Service + 'static> ServiceNode<S> {
    /// Creates the frame and layout services of `layout` and their publishers.
    pub fn frame_publisher(
        &self,
        layout: &FrameLayout,
    ) -> Result<FramePublisher<S>, TransportError> {
        let name = self.service_name(&layout.pipeline, &layout.group, "frame")?;
        let (key, value) = layout_attribute(layout);
        let attrs = AttributeSpecifier::new()
            .define(&key, &value)
            .expect("one attribute fits");
        // Create the service, or open the one a previous process of this group left (a
        // restarted group); the layout hash must match either way.
        let builder = || {
            self.publish_subscribe::<[u64]>(&name, FRAME)
                .subscriber_max_borrowed_samples(4)
        };
        let service = match builder().create_with_attributes(&attrs) {
            Ok(s) => s,
            // Opened only when it exists already; any other failure is reported as it is.
            Err(PublishSubscribeCreateError::AlreadyExists) => builder()
                .open_with_attributes(&layout_verifier(layout))
                .map_err(|error| match error {
                    PublishSubscribeOpenError::IncompatibleAttributes
                    | PublishSubscribeOpenError::IncompatibleTypes => TransportError::OtherLayout {
                        service: name.to_string(),
                        pipeline: layout.pipeline.clone(),
                    },
                    error => TransportError::OpenService {
                        service: name.to_string(),
                        error,
                    },
                })?,
            Err(error) => {
                return Err(TransportError::CreateService {
                    service: name.to_string(),
                    error,
                });
            }
        };
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(layout.words)
            .max_loaned_samples(2)
            .create()
            .map_err(|_| TransportError::AlreadyRunning {
                service: name.to_string(),
                pipeline: layout.pipeline.clone(),
            })?;

        let lname = self.service_name(&layout.pipeline, &layout.group, "layout")?;
        let text = ron::ser::to_string(layout)
            .expect("a layout serializes")
            .into_bytes();
        let lservice = self
            .publish_subscribe::<[u8]>(&lname, LAYOUT)
            .open_or_create()
            .map_err(open_or_create_error(&lname))?;
        let layout_publisher = lservice
            .publisher_builder()
            .initial_max_slice_len(text.len())
            .create()
            .map_err(|e| publisher_error(&lname, e))?;
        Ok(FramePublisher {
            service,
            publisher,
            layout_publisher,
            layout_text: text,
            last_layout: None,
            loans: 0,
        })
    }

    /// Subscribes to the frames of `layout`, refusing a service whose layout hash differs.
    pub fn frame_subscriber(
        &self,
        layout: &FrameLayout,
    ) -> Result<FrameSubscriber<S>, TransportError> {
        self.frame_subscriber_buffered(layout, 4)
    }

    /// A group's link to the frames of `layout`: as [`ServiceNode::frame_subscriber`], and
    /// handed the publisher's last frame when it connects (see `FRAME`).
    pub(crate) fn link_subscriber(
        &self,
        layout: &FrameLayout,
    ) -> Result<FrameSubscriber<S>, TransportError> {
        self.subscribe_frames(layout, 4, 1)
    }

    /// [`ServiceNode::frame_subscriber`] holding up to `frames` unread frames (at most
    /// [`RECORDER_BUFFER_FRAMES`]): the recorder's, so a busy moment loses nothing.
    pub fn frame_subscriber_buffered(
        &self,
        layout: &FrameLayout,
        frames: usize,
    ) -> Result<FrameSubscriber<S>, TransportError> {
        self.subscribe_frames(layout, frames, 0)
    }

    fn subscribe_frames(
        &self,
        layout: &FrameLayout,
        frames: usize,
        history: usize,
    ) -> Result<FrameSubscriber<S>, TransportError> {
        let name = self.service_name(&layout.pipeline, &layout.group, "frame")?;
        let service = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u64]>()
            .open_with_attributes(&layout_verifier(layout))
            .map_err(|error| TransportError::OpenService {
                service: name.to_string(),
                error,
            })?;
        service
            .subscriber_builder()
            .buffer_size(frames.clamp(1, RECORDER_BUFFER_FRAMES))
            .history_request(history)
            .create()
            .map_err(|e| subscriber_error(&name, e))
    }
}

/// The publishing side of one group's frame.
pub struct FramePublisher<S: Service = ipc::Service> {
    service: Factory<S, [u64], ()>,
    publisher: Publisher<S, [u64], ()>,
    layout_publisher: Publisher<S, [u8], ()>,
    layout_text: Vec<u8>,
    last_layout: Option<Instant>,
    loans: u64,
}

impl<S: Service> FramePublisher<S> {
    /// Loans this tick's frame, filled with `previous` (so untouched ports keep their values).
    #[inline]
    pub fn loan(&mut self, previous: &[u64]) -> Result<SampleMut<S, [u64], ()>, TransportError> {
        let sample = self
            .publisher
            .loan_slice_uninit(previous.len())
            .map_err(|e| loan_error("loan a frame", e))?;
        self.loans += 1;
        Ok(sample.write_from_slice(previous))
    }

    /// Samples loaned so far (frames and layout announcements): iceoryx2 0.10 allocates a
    /// small shared-state block per loan, the one allocation a tick makes.
    pub fn loans(&self) -> u64 {
        self.loans
    }

    /// Connects to subscribers that appeared since the last send (a send does this itself;
    /// a group that waits instead of sending calls it, so a re-subscribed link gets the last
    /// frame).
    pub fn refresh_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.publisher.update_connections();
    }

    /// How many subscribers the frame service has (other groups, `pliant echo`, …).
    pub fn subscribers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }

    /// Re-sends the layout if 100 ms have passed since the last time.
    pub fn announce_layout(&mut self) {
        let now = Instant::now();
        if self
            .last_layout
            .is_some_and(|t| now - t < Duration::from_millis(100))
        {
            return;
        }
        self.last_layout = Some(now);
        self.loans += 1;
        if let Ok(s) = self
            .layout_publisher
            .loan_slice_uninit(self.layout_text.len())
        {
            let _ = s.write_from_slice(&self.layout_text).send();
        }
    }
}
