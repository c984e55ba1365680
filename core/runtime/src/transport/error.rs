//! Why shared memory could not be had: one typed error whose variants name the operation
//! that failed and keep iceoryx2's own error as their [`source`](std::error::Error::source).

use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::ServiceName;

/// Why shared memory could not be had; every variant says what to do in its message.
#[derive(Debug)]
pub enum TransportError {
    /// The file prefix is not usable (`PLIANT_IPC_PREFIX`).
    InvalidPrefix {
        /// The prefix.
        prefix: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A node or service name is not usable (a pipeline or group name iceoryx2 refuses).
    InvalidName {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The iceoryx2 node could not be created.
    Node(iceoryx2::node::NodeCreationFailure),
    /// A shared-memory file under this prefix belongs to another user.
    ForeignFile {
        /// The file.
        path: String,
        /// Its owner.
        uid: u32,
    },
    /// A service could not be created.
    CreateService {
        /// The service.
        service: String,
        /// iceoryx2's error.
        error: iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError,
    },
    /// A service could not be opened.
    OpenService {
        /// The service.
        service: String,
        /// iceoryx2's error.
        error: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError,
    },
    /// A service could be neither opened nor created.
    OpenOrCreateService {
        /// The service.
        service: String,
        /// iceoryx2's error.
        error: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
    },
    /// A group's wake-up word ([`crate::wake`]) could be neither opened nor created.
    Wake {
        /// Its file.
        path: String,
        /// The operating system's reason.
        error: std::io::Error,
    },
    /// The pipeline's frame service exists with another layout: another version of the
    /// pipeline runs (or ran and left its service behind).
    OtherLayout {
        /// The service.
        service: String,
        /// The pipeline.
        pipeline: String,
    },
    /// The group's frame already has a publisher: the same pipeline runs in another process.
    AlreadyRunning {
        /// The service.
        service: String,
        /// The pipeline.
        pipeline: String,
    },
    /// As many tools as a service allows are writing to it at this moment.
    Busy {
        /// The service.
        service: String,
    },
    /// A publisher or subscriber could not be created.
    Port {
        /// The service.
        service: String,
        /// iceoryx2's error.
        error: PortFailure,
    },
    /// A sample could not be loaned or sent.
    Sample {
        /// What was being done: `loan a frame`, `send a message`, …
        action: &'static str,
        /// iceoryx2's error.
        error: SampleFailure,
    },
    /// No pipeline runs under this prefix.
    NotRunning {
        /// The prefix.
        prefix: String,
    },
    /// No running pipeline has the port asked for.
    NoSuchPort {
        /// The port (`stage.port`).
        port: String,
        /// The ports there are.
        ports: Vec<String>,
    },
    /// A message does not fit where it was to go.
    DoesNotFit {
        /// What.
        what: String,
        /// Its size [bytes].
        size: usize,
        /// The room [bytes].
        room: usize,
    },
}

impl core::fmt::Display for TransportError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        use TransportError as E;
        match self {
            E::InvalidPrefix { prefix, detail } => write!(
                f,
                "`{prefix}` is not a valid shared-memory prefix ({detail}); use letters, digits and `_`"
            ),
            E::InvalidName { name, detail } => write!(
                f,
                "`{name}` is not a valid shared-memory name ({detail}); use letters, digits and `_` in pipeline and group names"
            ),
            E::Node(e) => write!(f, "cannot create the iceoryx2 node: {e:?}"),
            E::ForeignFile { path, uid } => write!(
                f,
                "the shared-memory file {path} belongs to another user (uid {uid}), who could stop or disturb this pipeline through it; pliant uses only its own user's files: choose another prefix (PLIANT_IPC_PREFIX=…) or have that user remove the file"
            ),
            E::CreateService { service, error } => write!(
                f,
                "cannot create shared-memory service `{service}`: {error:?}"
            ),
            E::OpenService { service, error } => write!(
                f,
                "cannot open shared-memory service `{service}` ({error:?}); the pipeline may have restarted, try again"
            ),
            E::OpenOrCreateService { service, error } => write!(
                f,
                "cannot open or create shared-memory service `{service}`: {error:?}"
            ),
            E::Wake { path, error } => {
                write!(f, "cannot open or create the wake-up word {path}: {error}")
            }
            E::OtherLayout { service, pipeline } => write!(
                f,
                "shared-memory service `{service}` exists with another layout: a pliant run of another version of pipeline `{pipeline}` runs; stop it, or rename this pipeline"
            ),
            E::AlreadyRunning { service, pipeline } => write!(
                f,
                "cannot publish on `{service}`: another `pliant run` of pipeline `{pipeline}` is running under this shared-memory prefix; stop it, rename this pipeline, or run this one apart with its own prefix (`PLIANT_IPC_PREFIX=mine_ pliant run …`; on a shared account each user should set one)"
            ),
            E::Busy { service } => write!(
                f,
                "the pipeline is busy: as many other processes as `{service}` takes are sending to it right now; try again in a moment"
            ),
            E::Port { service, error } => {
                write!(
                    f,
                    "cannot create a {} on `{service}`: {error}",
                    error.role()
                )
            }
            E::Sample { action, error } => write!(f, "cannot {action}: {error}"),
            E::NotRunning { prefix } => write!(
                f,
                "no running pliant pipeline found (prefix `{prefix}`); start one with `pliant run` first"
            ),
            E::NoSuchPort { port, ports } => write!(
                f,
                "no running pipeline has a port `{port}`; the ports are: {}",
                ports.join(", ")
            ),
            E::DoesNotFit { what, size, room } => {
                write!(f, "{what} of {size} bytes does not fit ({room} bytes)")
            }
        }
    }
}

impl std::error::Error for TransportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        use TransportError as E;
        match self {
            E::Node(e) => Some(e),
            E::CreateService { error, .. } => Some(error),
            E::OpenService { error, .. } => Some(error),
            E::OpenOrCreateService { error, .. } => Some(error),
            E::Wake { error, .. } => Some(error),
            E::Port { error, .. } => Some(error.source_error()),
            E::Sample { error, .. } => Some(error.source_error()),
            _ => None,
        }
    }
}

/// iceoryx2's reason a port could not be made.
#[derive(Debug)]
pub enum PortFailure {
    /// Creating a publisher.
    Publisher(PublisherCreateError),
    /// Creating a subscriber.
    Subscriber(SubscriberCreateError),
}

impl PortFailure {
    fn role(&self) -> &'static str {
        match self {
            PortFailure::Publisher(_) => "publisher",
            PortFailure::Subscriber(_) => "subscriber",
        }
    }

    fn source_error(&self) -> &(dyn std::error::Error + 'static) {
        match self {
            PortFailure::Publisher(e) => e,
            PortFailure::Subscriber(e) => e,
        }
    }
}

impl core::fmt::Display for PortFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PortFailure::Publisher(e) => write!(f, "{e:?}"),
            PortFailure::Subscriber(e) => write!(f, "{e:?}"),
        }
    }
}

/// iceoryx2's reason a sample could not be had or sent.
#[derive(Debug)]
pub enum SampleFailure {
    /// Loaning the sample (no room in the publisher's pool).
    Loan(LoanError),
    /// Delivering it.
    Send(SendError),
}

impl SampleFailure {
    fn source_error(&self) -> &(dyn std::error::Error + 'static) {
        match self {
            SampleFailure::Loan(e) => e,
            SampleFailure::Send(e) => e,
        }
    }
}

impl core::fmt::Display for SampleFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            SampleFailure::Loan(e) => write!(f, "{e:?}"),
            SampleFailure::Send(e) => write!(f, "{e:?}"),
        }
    }
}

/// A tool's publisher could not be created: "busy" when the service has as many as it takes.
pub(super) fn publisher_error(
    service: &ServiceName,
    error: PublisherCreateError,
) -> TransportError {
    match error {
        PublisherCreateError::ExceedsMaxSupportedPublishers => TransportError::Busy {
            service: service.to_string(),
        },
        error => TransportError::Port {
            service: service.to_string(),
            error: PortFailure::Publisher(error),
        },
    }
}

/// A subscriber could not be created.
pub(super) fn subscriber_error(
    service: &ServiceName,
    error: SubscriberCreateError,
) -> TransportError {
    TransportError::Port {
        service: service.to_string(),
        error: PortFailure::Subscriber(error),
    }
}

/// A sample could not be loaned.
pub(super) fn loan_error(action: &'static str, error: LoanError) -> TransportError {
    TransportError::Sample {
        action,
        error: SampleFailure::Loan(error),
    }
}

/// A sample could not be sent.
pub(super) fn send_error(action: &'static str, error: SendError) -> TransportError {
    TransportError::Sample {
        action,
        error: SampleFailure::Send(error),
    }
}

impl From<TransportError> for String {
    fn from(e: TransportError) -> String {
        e.to_string()
    }
}
