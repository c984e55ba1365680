//! The control services of a pipeline (`pliant/<pipeline>/control/swap_request` and
//! `…/swap_reply`): RON text between the pipeline and the tools that ask it to swap a stage.
//! A tool only opens them, so no tool ever creates a pipeline's services.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as Factory;

use super::error::{loan_error, publisher_error, send_error, subscriber_error};
use super::{ServiceNode, Shape, TransportError, open_or_create_error};

/// Largest control message (a swap request with its config text, a reply) [bytes].
pub const MAX_CONTROL_MESSAGE: usize = 64 * 1024;

/// Every group process of the pipeline and a few tools at once, on either side.
const CONTROL: Shape = Shape {
    publishers: 16,
    subscribers: 16,
    history: 0,
    buffer: 8,
};

/// Which end of a control service a port is on.
#[derive(Clone, Copy, PartialEq, Eq)]
enum ControlEnd {
    /// The running pipeline: creates the service if it is not there yet.
    Pipeline,
    /// A tool (`pliant swap`): opens only.
    Tool,
}

/// Sends RON text messages on a control service (swap requests and replies).
pub struct TextPublisher<S: Service = ipc::Service> {
    publisher: Publisher<S, [u8], ()>,
}

impl<S: Service> TextPublisher<S> {
    /// Sends `text` (at most [`MAX_CONTROL_MESSAGE`] bytes).
    pub fn send(&self, text: &str) -> Result<(), TransportError> {
        if text.len() > MAX_CONTROL_MESSAGE {
            return Err(TransportError::DoesNotFit {
                what: "a control message".into(),
                size: text.len(),
                room: MAX_CONTROL_MESSAGE,
            });
        }
        let sample = self
            .publisher
            .loan_slice_uninit(text.len())
            .map_err(|e| loan_error("loan", e))?;
        sample
            .write_from_slice(text.as_bytes())
            .send()
            .map_err(|e| send_error("send", e))?;
        Ok(())
    }
}

/// Receives RON text messages of a control service.
pub struct TextSubscriber<S: Service = ipc::Service> {
    subscriber: Subscriber<S, [u8], ()>,
}

impl<S: Service> TextSubscriber<S> {
    /// The next message, if one is waiting (messages that are not UTF-8 are skipped).
    pub fn receive(&self) -> Option<String> {
        while let Ok(Some(sample)) = self.subscriber.receive() {
            if let Ok(text) = core::str::from_utf8(sample.payload()) {
                return Some(text.to_string());
            }
        }
        None
    }
}

impl<S: Service + 'static> ServiceNode<S> {
    fn control_service(
        &self,
        pipeline: &str,
        what: &str,
        end: ControlEnd,
    ) -> Result<Factory<S, [u8], ()>, TransportError> {
        let name = self.service_name(pipeline, "control", what)?;
        let builder = self.publish_subscribe::<[u8]>(&name, CONTROL);
        match end {
            ControlEnd::Pipeline => builder
                .open_or_create()
                .map_err(open_or_create_error(&name)),
            ControlEnd::Tool => builder.open().map_err(|error| TransportError::OpenService {
                service: name.to_string(),
                error,
            }),
        }
    }

    fn control_publisher(
        &self,
        pipeline: &str,
        what: &str,
        end: ControlEnd,
    ) -> Result<TextPublisher<S>, TransportError> {
        let service = self.control_service(pipeline, what, end)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(MAX_CONTROL_MESSAGE)
            .create()
            .map_err(|e| publisher_error(service.name(), e))?;
        Ok(TextPublisher { publisher })
    }

    fn control_subscriber(
        &self,
        pipeline: &str,
        what: &str,
        end: ControlEnd,
    ) -> Result<TextSubscriber<S>, TransportError> {
        let service = self.control_service(pipeline, what, end)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| subscriber_error(service.name(), e))?;
        Ok(TextSubscriber { subscriber })
    }

    /// The pipeline's side of live swaps: requests in, replies out.
    pub fn swap_server(
        &self,
        pipeline: &str,
    ) -> Result<(TextSubscriber<S>, TextPublisher<S>), TransportError> {
        Ok((
            self.control_subscriber(pipeline, "swap_request", ControlEnd::Pipeline)?,
            self.control_publisher(pipeline, "swap_reply", ControlEnd::Pipeline)?,
        ))
    }

    /// The tool's side of live swaps (`pliant swap`): requests out, replies in. Subscribes
    /// before it returns, so no reply to a request sent afterwards is missed.
    pub fn swap_client(
        &self,
        pipeline: &str,
    ) -> Result<(TextPublisher<S>, TextSubscriber<S>), TransportError> {
        let replies = self.control_subscriber(pipeline, "swap_reply", ControlEnd::Tool)?;
        let requests = self.control_publisher(pipeline, "swap_request", ControlEnd::Tool)?;
        Ok((requests, replies))
    }

    /// Names of the running pipelines that take swap requests.
    pub fn pipelines_taking_swaps(&self) -> Vec<String> {
        let mut names: Vec<String> = self
            .service_names()
            .iter()
            .filter_map(|n| {
                n.strip_prefix("pliant/")
                    .and_then(|r| r.strip_suffix("/control/swap_request"))
                    .map(str::to_string)
            })
            .collect();
        names.sort();
        names.dedup();
        names
    }
}
