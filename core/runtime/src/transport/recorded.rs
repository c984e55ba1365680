//! The recorder's acknowledgements (`…/recorded`): the last tick of a group it has written, so
//! a run that ends waits until its last frames are on disk.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as Factory;

use super::error::{publisher_error, subscriber_error};
use super::{ServiceNode, Shape, TransportError, open_or_create_error};

/// One recorder; the latest acknowledgement kept for the group that asks.
const RECORDED: Shape = Shape {
    publishers: 1,
    subscribers: 4,
    history: 1,
    buffer: 1,
};

/// The recorder's acknowledgements (the last tick it wrote).
pub type RecordedPublisher<S = ipc::Service> = Publisher<S, u64, ()>;

impl<S: Service + 'static> ServiceNode<S> {
    fn recorded_service(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<Factory<S, u64, ()>, TransportError> {
        let name = self.service_name(pipeline, group, "recorded")?;
        self.publish_subscribe::<u64>(&name, RECORDED)
            .open_or_create()
            .map_err(open_or_create_error(&name))
    }

    /// The recorder's side of its acknowledgements: the last tick of group `group` it wrote
    /// (0 once it listens, before the first tick).
    pub fn recorded_publisher(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<RecordedPublisher<S>, TransportError> {
        let service = self.recorded_service(pipeline, group)?;
        service
            .publisher_builder()
            .create()
            .map_err(|e| publisher_error(service.name(), e))
    }

    /// The runner's side: what the recorder acknowledged (see
    /// [`ServiceNode::recorded_publisher`]).
    pub fn recorded_subscriber(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<Subscriber<S, u64, ()>, TransportError> {
        let service = self.recorded_service(pipeline, group)?;
        service
            .subscriber_builder()
            .create()
            .map_err(|e| subscriber_error(service.name(), e))
    }
}
