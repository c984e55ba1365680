//! The status service of a group (`…/status`): what it says about itself a few times a
//! second, as text (`pliant top`); the latest kept for new readers.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as Factory;

use super::error::{publisher_error, subscriber_error};
use super::{ServiceNode, Shape, TransportError, open_or_create_error};

/// The "group" name under which the supervisor of a multi-process run says how its groups are
/// (not a plain identifier, so no group of a pipeline can have it).
pub const SUPERVISOR_STATUS: &str = "supervisor-groups";

/// One speaker (the group); a few readers; the latest kept.
const STATUS: Shape = Shape {
    publishers: 1,
    subscribers: 8,
    history: 1,
    buffer: 1,
};

/// A reader of status text ([`ServiceNode::status_subscriber`]).
pub type StatusSubscriber<S = ipc::Service> = Subscriber<S, [u8], ()>;

impl<S: Service + 'static> ServiceNode<S> {
    fn status_service(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<Factory<S, [u8], ()>, TransportError> {
        let name = self.service_name(pipeline, group, "status")?;
        self.publish_subscribe::<[u8]>(&name, STATUS)
            .open_or_create()
            .map_err(open_or_create_error(&name))
    }

    /// Where group `group` (or the supervisor, [`SUPERVISOR_STATUS`]) says how it is
    /// (`pliant top`): text, a few times a second, the latest kept for new readers.
    pub fn status_publisher(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<StatusPublisher<S>, TransportError> {
        let service = self.status_service(pipeline, group)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| publisher_error(service.name(), e))?;
        Ok(StatusPublisher(publisher, service))
    }

    /// A reader of what group `group` says about itself.
    pub fn status_subscriber(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<StatusSubscriber<S>, TransportError> {
        let service = self.status_service(pipeline, group)?;
        service
            .subscriber_builder()
            .create()
            .map_err(|e| subscriber_error(service.name(), e))
    }

    /// Every (pipeline, group) that has a status service under this prefix.
    pub fn status_services(&self) -> Vec<(String, String)> {
        let mut found: Vec<(String, String)> = self
            .service_names()
            .iter()
            .filter_map(|n| match n.split('/').collect::<Vec<_>>().as_slice() {
                ["pliant", pipeline, group, "status"] => {
                    Some((pipeline.to_string(), group.to_string()))
                }
                _ => None,
            })
            .collect();
        found.sort();
        found.dedup();
        found
    }
}

/// Sends status text ([`ServiceNode::status_publisher`]).
pub struct StatusPublisher<S: Service = ipc::Service>(Publisher<S, [u8], ()>, Factory<S, [u8], ()>);

impl<S: Service> StatusPublisher<S> {
    /// Sends `text` (failures are ignored: a status is advice, never the loop's business).
    pub fn send(&self, text: &str) {
        if let Ok(s) = self.0.loan_slice_uninit(text.len()) {
            let _ = s.write_from_slice(text.as_bytes()).send();
        }
    }

    /// How many read it.
    pub fn subscribers(&self) -> usize {
        self.1.dynamic_config().number_of_subscribers()
    }
}
