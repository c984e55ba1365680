//! iceoryx2: the shared-memory services a pipeline publishes, and how other processes find them.
//!
//! One module per service; each says who publishes, who subscribes and how it is sized
//! (a [`Shape`]). Per process group:
//! - [`frame`]: `pliant/<pipeline>/<group>/frame` — payload `[u64]`, one sample per tick (see
//!   [`crate::frame`]); the layout hash is also a service attribute that openers must match;
//!   and `…/layout` — the [`FrameLayout`](crate::frame::FrameLayout) as RON text, re-sent every
//!   100 ms so late subscribers learn where each port is ([`discovery`] reads them);
//! - [`inject`]: `…/inject` — values written into a port from outside (`pliant send`);
//! - [`recorded`]: `…/recorded` — the last tick the recorder wrote;
//! - [`status`]: `…/status` — what a group says about itself (`pliant top`);
//! - [`control`]: `pliant/<pipeline>/control/swap_request|swap_reply` — live swaps;
//! - the wake-up word ([`crate::wake`]), a futex in a file of its own.
//!
//! [`files`] owns what iceoryx2 leaves on disk. The runtime owns every port; plugins never
//! link iceoryx2 (two copies in one process break node identity). iceoryx2's own signal
//! handling is disabled: pliant handles SIGINT/SIGTERM.

mod control;
mod discovery;
mod error;
mod files;
mod frame;
mod inject;
mod recorded;
mod status;

use core::fmt::Debug;

use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder;

pub use crate::wake::{WakeListener, WakeNotifier};
pub use control::{MAX_CONTROL_MESSAGE, TextPublisher, TextSubscriber};
pub use error::{PortFailure, SampleFailure, TransportError};
pub use files::{remove_files_with_prefix, remove_if_unused};
pub use frame::{
    FramePublisher, FrameSample, FrameSampleMut, FrameSubscriber, RECORDER_BUFFER_FRAMES,
};
pub use inject::{InjectHeader, InjectSubscriber, Injector};
pub use recorded::RecordedPublisher;
pub use status::{SUPERVISOR_STATUS, StatusPublisher, StatusSubscriber};

/// Default iceoryx2 file prefix of pliant (files in /dev/shm and /tmp/iceoryx2 start with it).
pub const DEFAULT_PREFIX: &str = "pliant_iox2_";

/// The prefix in force: `PLIANT_IPC_PREFIX`, or [`DEFAULT_PREFIX`].
pub fn prefix_from_env() -> String {
    std::env::var("PLIANT_IPC_PREFIX").unwrap_or_else(|_| DEFAULT_PREFIX.to_string())
}

/// One iceoryx2 node of this process, of service variant `S` ([`IpcNode`]: shared memory
/// between processes; `local::Service` in tests: within one process).
///
/// When the last node of a prefix on this machine ends (this one, with no other alive), it
/// removes what iceoryx2 would leave behind ([`remove_if_unused`]), so a run, a simulator or a
/// tool leaves nothing in /dev/shm or iceoryx2's node folder.
pub struct ServiceNode<S: Service + 'static> {
    node: std::mem::ManuallyDrop<Node<S>>,
    /// The prefix its files carry.
    pub prefix: String,
}

/// The node of a pipeline process: iceoryx2's `ipc` service, shared memory between processes.
pub type IpcNode = ServiceNode<ipc::Service>;

impl<S: Service + 'static> Drop for ServiceNode<S> {
    fn drop(&mut self) {
        // SAFETY: dropped once, here, and never used after.
        unsafe { std::mem::ManuallyDrop::drop(&mut self.node) };
        if std::any::TypeId::of::<S>() == std::any::TypeId::of::<ipc::Service>() {
            remove_if_unused(&self.prefix);
        }
    }
}

/// How a publish–subscribe service is sized; every service of pliant states its own.
#[derive(Debug, Clone, Copy)]
struct Shape {
    /// Publishers at most.
    publishers: usize,
    /// Subscribers at most.
    subscribers: usize,
    /// Samples a new subscriber receives from before it came.
    history: usize,
    /// Unread samples a subscriber holds; a full buffer drops its oldest (safe overflow).
    buffer: usize,
}

impl<S: Service + 'static> ServiceNode<S> {
    /// A node under `prefix` (letters, digits, `_`, `-`, `.`), with signal handling disabled.
    pub fn new(prefix: &str, node_name: &str) -> Result<ServiceNode<S>, TransportError> {
        iceoryx2::prelude::set_log_level(LogLevel::Error);
        let mut config = Config::default();
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|e| TransportError::InvalidPrefix {
                prefix: prefix.to_string(),
                detail: format!("{e:?}"),
            })?;
        let name = NodeName::new(node_name).map_err(|e| TransportError::InvalidName {
            name: node_name.to_string(),
            detail: format!("{e:?}"),
        })?;
        files::refuse_foreign_files(prefix)?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(TransportError::Node)?;
        files::restrict_to_owner(prefix);
        Ok(ServiceNode {
            node: std::mem::ManuallyDrop::new(node),
            prefix: prefix.to_string(),
        })
    }

    /// `pliant/<pipeline>/<group>/<what>`.
    fn service_name(
        &self,
        pipeline: &str,
        group: &str,
        what: &str,
    ) -> Result<ServiceName, TransportError> {
        let s = format!("pliant/{pipeline}/{group}/{what}");
        ServiceName::new(&s).map_err(|e| TransportError::InvalidName {
            detail: format!("{e:?}"),
            name: s,
        })
    }

    /// The builder of service `name` with payload `P`, sized as `shape` says.
    fn publish_subscribe<P: Debug + IceoryxSend + ?Sized>(
        &self,
        name: &ServiceName,
        shape: Shape,
    ) -> Builder<P, (), S> {
        self.node
            .service_builder(name)
            .publish_subscribe::<P>()
            .max_publishers(shape.publishers)
            .max_subscribers(shape.subscribers)
            .history_size(shape.history)
            .subscriber_max_buffer_size(shape.buffer)
            .enable_safe_overflow(true)
    }

    /// Every service name under this node's prefix.
    fn service_names(&self) -> Vec<String> {
        let mut names = Vec::new();
        let _ = S::list(self.node.config(), |s| {
            names.push(s.static_details.name().to_string());
            CallbackProgression::Continue
        });
        names
    }

    /// "Nothing is running under this prefix".
    pub fn nothing_running(&self) -> TransportError {
        TransportError::NotRunning {
            prefix: self.prefix.clone(),
        }
    }

    /// The listener group `group` waits on (producers notify it after each frame).
    pub fn wake_listener(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<WakeListener, TransportError> {
        WakeListener::open(&self.prefix, pipeline, group)
            .map_err(|error| self.wake_error(pipeline, group, error))
    }

    /// A notifier that wakes group `group`.
    pub fn wake_notifier(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<WakeNotifier, TransportError> {
        WakeNotifier::open(&self.prefix, pipeline, group)
            .map_err(|error| self.wake_error(pipeline, group, error))
    }

    fn wake_error(&self, pipeline: &str, group: &str, error: std::io::Error) -> TransportError {
        TransportError::Wake {
            path: crate::wake::path(&self.prefix, pipeline, group)
                .display()
                .to_string(),
            error,
        }
    }

    /// Removes the ports of processes that died (a killed group), so a restarted group can
    /// take their place. Returns how many dead nodes were cleaned up.
    pub fn clean_up_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }
}

/// "Cannot open or create service `name`".
fn open_or_create_error(
    name: &ServiceName,
) -> impl FnOnce(
    iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> TransportError {
    let service = name.to_string();
    move |error| TransportError::OpenOrCreateService { service, error }
}

#[cfg(test)]
mod tests;
