//! The inject service of a group (`…/inject`): values written into its ports from another
//! process (`pliant send`, the bridge). The group is its one subscriber and checks every
//! value ([`crate::scheduler`]'s admission) before it touches a port.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as Factory;

use super::error::{loan_error, publisher_error, send_error, subscriber_error};
use super::{ServiceNode, Shape, TransportError, open_or_create_error};
use crate::frame::FrameLayout;

/// A few senders at once (more are told the pipeline is busy); one reader, the group.
const INJECT: Shape = Shape {
    publishers: 8,
    subscribers: 1,
    history: 0,
    buffer: 16,
};

/// The first four words of an injection sample; the message's bytes follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InjectHeader {
    /// Layout the sender saw; injections into another layout are refused.
    pub layout_hash: u64,
    /// Type id of the message.
    pub type_id: u64,
    /// Byte offset of the port's slot.
    pub offset: u64,
    /// Size of the message in bytes.
    pub size: u64,
}

impl<S: Service + 'static> ServiceNode<S> {
    fn inject_service(
        &self,
        layout: &FrameLayout,
    ) -> Result<Factory<S, [u64], ()>, TransportError> {
        let name = self.service_name(&layout.pipeline, &layout.group, "inject")?;
        self.publish_subscribe::<[u64]>(&name, INJECT)
            .open_or_create()
            .map_err(open_or_create_error(&name))
    }

    /// The runtime's side of `pliant send`: values written into a port from another process.
    pub fn inject_subscriber(
        &self,
        layout: &FrameLayout,
    ) -> Result<InjectSubscriber<S>, TransportError> {
        let service = self.inject_service(layout)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| subscriber_error(service.name(), e))?;
        Ok(InjectSubscriber {
            subscriber,
            service,
        })
    }

    /// A sender of values into the ports of `layout` (what `pliant send` uses). Keep it alive
    /// until the pipeline has taken the value: samples of a dropped publisher may be lost.
    pub fn injector(&self, layout: &FrameLayout) -> Result<Injector<S>, TransportError> {
        let max_words = 4 + layout.slots.iter().map(|s| s.size / 8).max().unwrap_or(0);
        let service = self.inject_service(layout)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_words)
            .create()
            .map_err(|e| publisher_error(service.name(), e))?;
        Ok(Injector {
            publisher,
            layout_hash: layout.hash,
        })
    }
}

/// The values sent into a group's ports ([`ServiceNode::inject_subscriber`]).
pub struct InjectSubscriber<S: Service = ipc::Service> {
    /// The subscriber.
    pub subscriber: Subscriber<S, [u64], ()>,
    service: Factory<S, [u64], ()>,
}

impl<S: Service> InjectSubscriber<S> {
    /// Whether any process holds a sender (`pliant send`): without one there is nothing to
    /// receive, and the loop need not ask (a counter in shared memory, cheaper than a receive).
    #[inline]
    pub fn has_senders(&self) -> bool {
        self.service.dynamic_config().number_of_publishers() > 0
    }
}

/// Sends values into ports of a running pipeline; see [`ServiceNode::injector`].
pub struct Injector<S: Service = ipc::Service> {
    publisher: Publisher<S, [u64], ()>,
    layout_hash: u64,
}

impl<S: Service> Injector<S> {
    /// Sends `message` (exactly the port's size) into `slot`; the runtime applies it right
    /// after the port's producer steps, stamped as written that tick.
    pub fn send(
        &self,
        slot: &crate::frame::PortSlot,
        message: &[u8],
    ) -> Result<(), TransportError> {
        if message.len() != slot.size || message.len() % 8 != 0 {
            return Err(TransportError::DoesNotFit {
                what: format!("a message for port `{}`", slot.qualified()),
                size: message.len(),
                room: slot.size,
            });
        }
        let mut words = vec![
            self.layout_hash,
            slot.type_id,
            slot.offset as u64,
            slot.size as u64,
        ];
        words.extend(
            message
                .chunks_exact(8)
                .map(|c| u64::from_ne_bytes(c.try_into().expect("8 bytes"))),
        );
        let sample = self
            .publisher
            .loan_slice_uninit(words.len())
            .map_err(|e| loan_error("loan", e))?;
        sample
            .write_from_slice(&words)
            .send()
            .map_err(|e| send_error("send", e))?;
        Ok(())
    }
}
