//! iceoryx2: the shared-memory services a pipeline publishes, and how other processes find them.
//!
//! Per process group there are two `ipc` publish–subscribe services:
//! - `pliant/<pipeline>/<group>/frame` — payload `[u64]`, one sample per tick (see
//!   [`crate::frame`]); the layout hash is also a service attribute that openers must match;
//! - `pliant/<pipeline>/<group>/layout` — the [`FrameLayout`] as RON text, re-sent every
//!   100 ms so late subscribers learn where each port is.
//!
//! The runtime owns every port; plugins never link iceoryx2 (two copies in one process break
//! node identity). iceoryx2's own signal handling is disabled: pliant handles SIGINT/SIGTERM.

use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;

use crate::frame::FrameLayout;

/// Default iceoryx2 file prefix of pliant (files in /dev/shm and /tmp/iceoryx2 start with it).
pub const DEFAULT_PREFIX: &str = "pliant_iox2_";
const LAYOUT_ATTRIBUTE: &str = "pliant.layout_hash";

/// The prefix in force: `PLIANT_IPC_PREFIX`, or [`DEFAULT_PREFIX`].
pub fn prefix_from_env() -> String {
    std::env::var("PLIANT_IPC_PREFIX").unwrap_or_else(|_| DEFAULT_PREFIX.to_string())
}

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
    /// A port (publisher, subscriber, listener, notifier) could not be created.
    Port {
        /// The service.
        service: String,
        /// Which kind of port.
        role: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// A sample could not be loaned or sent.
    Sample {
        /// What was being done: `loan a frame`, `send`, …
        action: &'static str,
        /// iceoryx2's error.
        detail: String,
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
            E::Port {
                service,
                role,
                detail,
            } => write!(f, "cannot create a {role} on `{service}`: {detail}"),
            E::Sample { action, detail } => write!(f, "cannot {action}: {detail}"),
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

impl std::error::Error for TransportError {}

impl From<TransportError> for String {
    fn from(e: TransportError) -> String {
        e.to_string()
    }
}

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

/// A tool's publisher could not be created: "busy" when the service has as many as it takes.
fn publisher_error(
    service: &ServiceName,
    e: iceoryx2::port::publisher::PublisherCreateError,
) -> TransportError {
    match e {
        iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers => {
            TransportError::Busy {
                service: service.to_string(),
            }
        }
        e => port_error(service, "publisher")(format!("{e:?}")),
    }
}

fn port_error(service: &ServiceName, role: &'static str) -> impl FnOnce(String) -> TransportError {
    let service = service.to_string();
    move |detail| TransportError::Port {
        service,
        role,
        detail,
    }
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

impl<S: Service + 'static> Drop for ServiceNode<S> {
    fn drop(&mut self) {
        // SAFETY: dropped once, here, and never used after.
        unsafe { std::mem::ManuallyDrop::drop(&mut self.node) };
        if std::any::TypeId::of::<S>() == std::any::TypeId::of::<ipc::Service>() {
            remove_if_unused(&self.prefix);
        }
    }
}

/// Where iceoryx2 keeps its shared-memory files (POSIX shared memory on Linux).
const SHM_DIR: &str = "/dev/shm";

/// The shared-memory files under `prefix` with their metadata, and this process's user id.
fn files_under(prefix: &str) -> (Vec<(std::path::PathBuf, std::fs::Metadata)>, u32) {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let files = std::fs::read_dir(SHM_DIR)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| Some((e.path(), e.metadata().ok()?)))
        .collect();
    (files, me)
}

/// Refuses to share a prefix with another user: a file of theirs under it (say, a pre-created
/// or overwritten node-counter segment) could stop every pliant process of the prefix.
fn refuse_foreign_files(prefix: &str) -> Result<(), TransportError> {
    use std::os::unix::fs::MetadataExt;
    let (files, me) = files_under(prefix);
    match files.into_iter().find(|(_, m)| m.uid() != me) {
        Some((path, m)) => Err(TransportError::ForeignFile {
            path: path.display().to_string(),
            uid: m.uid(),
        }),
        None => Ok(()),
    }
}

/// iceoryx2 0.10 creates its node-counter segment (`….global_mgmt`) writable by everyone
/// (and has no setting for it); every other file it makes is owner-only already. Make that one
/// owner-only too, so no other user can write it.
fn restrict_to_owner(prefix: &str) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let (files, me) = files_under(prefix);
    for (path, m) in files {
        let mgmt = path.to_string_lossy().ends_with(".global_mgmt");
        if mgmt && m.uid() == me && m.mode() & 0o077 != 0 {
            let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
        }
    }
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
        refuse_foreign_files(prefix)?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(TransportError::Node)?;
        restrict_to_owner(prefix);
        Ok(ServiceNode {
            node: std::mem::ManuallyDrop::new(node),
            prefix: prefix.to_string(),
        })
    }

    fn service_name(
        &self,
        layout_pipeline: &str,
        group: &str,
        what: &str,
    ) -> Result<ServiceName, TransportError> {
        let s = format!("pliant/{layout_pipeline}/{group}/{what}");
        ServiceName::new(&s).map_err(|e| TransportError::InvalidName {
            detail: format!("{e:?}"),
            name: s,
        })
    }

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
            self.node
                .service_builder(&name)
                .publish_subscribe::<[u64]>()
                .max_publishers(1)
                .max_subscribers(16)
                .subscriber_max_buffer_size(RECORDER_BUFFER_FRAMES)
                .subscriber_max_borrowed_samples(4)
                .history_size(0)
                .enable_safe_overflow(true)
        };
        use iceoryx2::service::builder::publish_subscribe::{
            PublishSubscribeCreateError, PublishSubscribeOpenError,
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
            .node
            .service_builder(&lname)
            .publish_subscribe::<[u8]>()
            .max_publishers(1)
            .max_subscribers(16)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|error| TransportError::OpenOrCreateService {
                service: lname.to_string(),
                error,
            })?;
        let layout_publisher = lservice
            .publisher_builder()
            .initial_max_slice_len(text.len())
            .create()
            .map_err(|e| port_error(&lname, "publisher")(format!("{e:?}")))?;
        let p = FramePublisher {
            service,
            publisher,
            layout_publisher,
            layout_text: text,
            last_layout: None,
            loans: 0,
        };
        Ok(p)
    }

    /// Finds the layout of the group that owns port `qualified` (`stage.port`), waiting up to
    /// `timeout` for a running pipeline to announce it.
    pub fn find_port(
        &self,
        qualified: &str,
        timeout: Duration,
    ) -> Result<FrameLayout, TransportError> {
        self.find_layout_among_running(|l| l.find(qualified).is_some(), timeout)
            .map_err(|seen| {
                if seen.is_empty() {
                    return self.nothing_running();
                }
                TransportError::NoSuchPort {
                    port: qualified.to_string(),
                    ports: seen
                        .iter()
                        .flat_map(|l| l.slots.iter().map(|s| s.qualified()))
                        .collect(),
                }
            })
    }

    /// The first announced layout for which `wanted` holds, waiting up to `timeout`.
    /// `Err(seen)`: every layout that was announced (empty: no pipeline runs; see
    /// [`IpcNode::nothing_running`]).
    pub fn find_layout(
        &self,
        wanted: impl Fn(&FrameLayout) -> bool,
        timeout: Duration,
    ) -> Result<FrameLayout, Vec<FrameLayout>> {
        self.search_layouts(wanted, timeout, false)
    }

    /// [`IpcNode::find_layout`] that gives up as soon as every running group has announced
    /// its layout and none is wanted (a wrong `--port` fails at once, not at the deadline);
    /// with nothing running it waits up to `timeout` for a pipeline to start. For a `wanted`
    /// that depends on one layout only.
    pub fn find_layout_among_running(
        &self,
        wanted: impl Fn(&FrameLayout) -> bool,
        timeout: Duration,
    ) -> Result<FrameLayout, Vec<FrameLayout>> {
        self.search_layouts(wanted, timeout, true)
    }

    fn search_layouts(
        &self,
        wanted: impl Fn(&FrameLayout) -> bool,
        timeout: Duration,
        settle: bool,
    ) -> Result<FrameLayout, Vec<FrameLayout>> {
        let deadline = Instant::now() + timeout;
        let mut seen: Vec<FrameLayout> = Vec::new();
        // Subscribe to every layout service at once, then listen to all of them together.
        let mut subscribers: Vec<(String, Subscriber<S, [u8], ()>)> = Vec::new();
        let mut last_list: Option<Instant> = None;
        let mut complete_since: Option<Instant> = None;
        loop {
            if last_list.is_none_or(|t| t.elapsed() > Duration::from_millis(200)) {
                last_list = Some(Instant::now());
                let mut names = Vec::new();
                let _ = S::list(self.node.config(), |s| {
                    let n = s.static_details.name().to_string();
                    if n.starts_with("pliant/") && n.ends_with("/layout") {
                        names.push(n);
                    }
                    CallbackProgression::Continue
                });
                for n in names {
                    if subscribers.iter().any(|(m, _)| *m == n) {
                        continue;
                    }
                    let Ok(name) = ServiceName::new(&n) else {
                        continue;
                    };
                    let Ok(service) = self
                        .node
                        .service_builder(&name)
                        .publish_subscribe::<[u8]>()
                        .open()
                    else {
                        continue;
                    };
                    if let Ok(sub) = service.subscriber_builder().create() {
                        subscribers.push((n, sub));
                    }
                }
            }
            for (_, sub) in &subscribers {
                while let Ok(Some(sample)) = sub.receive() {
                    let Ok(text) = core::str::from_utf8(sample.payload()) else {
                        continue;
                    };
                    let Ok(layout) = ron::from_str::<FrameLayout>(text) else {
                        continue;
                    };
                    if wanted(&layout) {
                        return Ok(layout);
                    }
                    seen.retain(|l| (&l.pipeline, &l.group) != (&layout.pipeline, &layout.group));
                    seen.push(layout);
                }
            }
            if Instant::now() >= deadline {
                return Err(seen);
            }
            // Every running group has announced its layout and none is wanted: waiting longer
            // would only repeat that (a wrong `--port` fails now, not at the deadline). Settled
            // over two listings, so a group that is still starting is not missed.
            let every_group_heard = || {
                seen.iter().all(|l| {
                    l.pipeline_groups.iter().all(|g| {
                        seen.iter()
                            .any(|o| o.pipeline == l.pipeline && o.group == *g)
                    })
                })
            };
            if settle
                && !subscribers.is_empty()
                && seen.len() >= subscribers.len()
                && every_group_heard()
            {
                let since = *complete_since.get_or_insert_with(Instant::now);
                if since.elapsed() > Duration::from_millis(450) {
                    return Err(seen);
                }
            } else {
                complete_since = None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// "Nothing is running under this prefix".
    pub fn nothing_running(&self) -> TransportError {
        TransportError::NotRunning {
            prefix: self.prefix.clone(),
        }
    }

    fn inject_service(
        &self,
        layout: &FrameLayout,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u64], ()>,
        TransportError,
    > {
        let name = self.service_name(&layout.pipeline, &layout.group, "inject")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[u64]>()
            .max_publishers(8)
            .max_subscribers(1)
            .history_size(0)
            .subscriber_max_buffer_size(16)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|error| TransportError::OpenOrCreateService {
                service: name.to_string(),
                error,
            })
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
            .map_err(|e| port_error(service.name(), "subscriber")(format!("{e:?}")))?;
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

    /// Subscribes to the frames of `layout`, refusing a service whose layout hash differs.
    pub fn frame_subscriber(
        &self,
        layout: &FrameLayout,
    ) -> Result<Subscriber<S, [u64], ()>, TransportError> {
        self.frame_subscriber_buffered(layout, 4)
    }

    /// [`ServiceNode::frame_subscriber`] holding up to `frames` unread frames (at most
    /// [`RECORDER_BUFFER_FRAMES`]): the recorder's, so a busy moment loses nothing.
    pub fn frame_subscriber_buffered(
        &self,
        layout: &FrameLayout,
        frames: usize,
    ) -> Result<Subscriber<S, [u64], ()>, TransportError> {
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
            .create()
            .map_err(|e| port_error(&name, "subscriber")(format!("{e:?}")))
    }

    fn recorded_service(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, u64, ()>,
        TransportError,
    > {
        let name = self.service_name(pipeline, group, "recorded")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<u64>()
            .max_publishers(1)
            .max_subscribers(4)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|error| TransportError::OpenOrCreateService {
                service: name.to_string(),
                error,
            })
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
            .map_err(|e| port_error(service.name(), "subscriber")(format!("{e:?}")))
    }
}

impl<S: Service + 'static> ServiceNode<S> {
    fn status_service(
        &self,
        pipeline: &str,
        group: &str,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], ()>,
        TransportError,
    > {
        let name = self.service_name(pipeline, group, "status")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .max_publishers(1)
            .max_subscribers(8)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|error| TransportError::OpenOrCreateService {
                service: name.to_string(),
                error,
            })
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
            .map_err(|e| port_error(service.name(), "subscriber")(format!("{e:?}")))
    }

    /// Every (pipeline, group) that has a status service under this prefix.
    pub fn status_services(&self) -> Vec<(String, String)> {
        let mut found = Vec::new();
        let _ = S::list(self.node.config(), |s| {
            let n = s.static_details.name().to_string();
            let parts: Vec<&str> = n.split('/').collect();
            if let ["pliant", pipeline, group, "status"] = parts.as_slice() {
                found.push((pipeline.to_string(), group.to_string()));
            }
            CallbackProgression::Continue
        });
        found.sort();
        found.dedup();
        found
    }
}

/// The "group" name under which the supervisor of a multi-process run says how its groups are
/// (not a plain identifier, so no group of a pipeline can have it).
pub const SUPERVISOR_STATUS: &str = "supervisor-groups";

/// The values sent into a group's ports ([`ServiceNode::inject_subscriber`]).
pub struct InjectSubscriber<S: Service = ipc::Service> {
    /// The subscriber.
    pub subscriber: Subscriber<S, [u64], ()>,
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u64], ()>,
}

impl<S: Service> InjectSubscriber<S> {
    /// Whether any process holds a sender (`pliant send`): without one there is nothing to
    /// receive, and the loop need not ask (a counter in shared memory, cheaper than a receive).
    #[inline]
    pub fn has_senders(&self) -> bool {
        self.service.dynamic_config().number_of_publishers() > 0
    }
}

/// Sends status text ([`ServiceNode::status_publisher`]).
pub struct StatusPublisher<S: Service = ipc::Service>(
    Publisher<S, [u8], ()>,
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], ()>,
);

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

/// Frames a subscriber may hold unread at most (the recorder's buffer: 128 ms at 8 kHz).
pub const RECORDER_BUFFER_FRAMES: usize = 1024;

/// Sends values into ports of a running pipeline; see [`IpcNode::injector`].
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
            .map_err(|e| sample_error("loan", e))?;
        sample
            .write_from_slice(&words)
            .send()
            .map_err(|e| sample_error("send", e))?;
        Ok(())
    }
}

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

/// What an opener of a frame service requires: the layout hash it expects.
fn layout_verifier(layout: &FrameLayout) -> AttributeVerifier {
    let (key, value) = layout_attribute(layout);
    AttributeVerifier::new()
        .require(&key, &value)
        .expect("one attribute fits")
}

fn sample_error(action: &'static str, e: impl core::fmt::Debug) -> TransportError {
    TransportError::Sample {
        action,
        detail: format!("{e:?}"),
    }
}

/// A frame received from another group, held while the tick reads it.
pub type FrameSample<S = ipc::Service> = iceoryx2::sample::Sample<S, [u64], ()>;
/// A frame loaned for this tick, to be filled and sent.
pub type FrameSampleMut<S = ipc::Service> = SampleMut<S, [u64], ()>;
/// A frame subscriber.
pub type FrameSubscriber<S = ipc::Service> = Subscriber<S, [u64], ()>;
/// A reader of status text ([`ServiceNode::status_subscriber`]).
pub type StatusSubscriber<S = ipc::Service> = Subscriber<S, [u8], ()>;
/// The recorder's acknowledgements (the last tick it wrote).
pub type RecordedPublisher<S = ipc::Service> = Publisher<S, u64, ()>;
pub use crate::wake::{WakeListener, WakeNotifier};

impl<S: Service + 'static> ServiceNode<S> {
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

/// The publishing side of one group's frame.
pub struct FramePublisher<S: Service = ipc::Service> {
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u64], ()>,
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
            .map_err(|e| sample_error("loan a frame", e))?;
        self.loans += 1;
        Ok(sample.write_from_slice(previous))
    }

    /// Samples loaned so far (frames and layout announcements): iceoryx2 0.10 allocates a
    /// small shared-state block per loan, the one allocation a tick makes.
    pub fn loans(&self) -> u64 {
        self.loans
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

/// When no process uses `prefix` any more (no live iceoryx2 node of it on this machine),
/// removes what is left under it: the resources of nodes whose process died without ending
/// them (by iceoryx2's own stale-resource removal, which frees their ports and the services no
/// one else holds), iceoryx2's node-counter segment (`….global_mgmt`, persistent by its
/// design) and the groups' wake words ([`crate::wake`], opened only by a process with a live
/// node). Nothing of a live node is touched. A process starting meanwhile loses
/// nothing: the counter is only mixed with the pid and the time into new node ids, and the
/// next node creates it again. Returns whether it removed anything.
pub fn remove_if_unused(prefix: &str) -> bool {
    let mut config = Config::default();
    let Ok(name) = FileName::new(prefix.as_bytes()) else {
        return false;
    };
    config.global.prefix = name;
    let (mut others, mut dead) = (0, Vec::new());
    let listed = Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => dead.push(view),
            // Alive, or not ours to judge (another user's, half made): leave everything.
            _ => others += 1,
        }
        CallbackProgression::Continue
    });
    if listed.is_err() || others > 0 {
        return false;
    }
    let mut removed = false;
    for view in dead {
        removed |= view.try_remove_stale_resources().is_ok();
    }
    let (files, me) = files_under(prefix);
    for (path, m) in files {
        use std::os::unix::fs::MetadataExt;
        let name = path
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        let ours = name.ends_with(".global_mgmt")
            || name[prefix.len().min(name.len())..].starts_with(crate::wake::FILE_MARK);
        if ours && m.uid() == me {
            removed |= std::fs::remove_file(&path).is_ok();
        }
    }
    removed
}

/// Removes every file iceoryx2 left under `prefix` in /dev/shm and /tmp/iceoryx2.
/// Call it only when no process uses the prefix any more (tests, CI, after a run).
pub fn remove_files_with_prefix(prefix: &str) -> usize {
    fn walk(dir: &std::path::Path, prefix: &str, removed: &mut usize) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
            if name.starts_with(prefix) {
                let r = if is_dir {
                    std::fs::remove_dir_all(&p)
                } else {
                    std::fs::remove_file(&p)
                };
                if r.is_ok() {
                    *removed += 1;
                }
            } else if is_dir {
                walk(&p, prefix, removed);
            }
        }
    }
    let mut removed = 0;
    walk(std::path::Path::new("/dev/shm"), prefix, &mut removed);
    walk(std::path::Path::new("/tmp/iceoryx2"), prefix, &mut removed);
    removed
}

/// The node of a pipeline process: iceoryx2's `ipc` service, shared memory between processes.
pub type IpcNode = ServiceNode<ipc::Service>;

/// Largest control message (a swap request with its config text, a reply) [bytes].
pub const MAX_CONTROL_MESSAGE: usize = 64 * 1024;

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
            .map_err(|e| sample_error("loan", e))?;
        sample
            .write_from_slice(text.as_bytes())
            .send()
            .map_err(|e| sample_error("send", e))?;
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

/// Which end of a control service a port is on.
#[derive(Clone, Copy, PartialEq, Eq)]
enum ControlEnd {
    /// The running pipeline: creates the service if it is not there yet.
    Pipeline,
    /// A tool (`pliant swap`): opens only, so no tool ever creates a pipeline's services.
    Tool,
}

impl<S: Service + 'static> ServiceNode<S> {
    fn control_service(
        &self,
        pipeline: &str,
        what: &str,
        end: ControlEnd,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], ()>,
        TransportError,
    > {
        let name = self.service_name(pipeline, "control", what)?;
        let builder = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .max_publishers(16)
            .max_subscribers(16)
            .history_size(0)
            .subscriber_max_buffer_size(8)
            .enable_safe_overflow(true);
        match end {
            ControlEnd::Pipeline => {
                builder
                    .open_or_create()
                    .map_err(|error| TransportError::OpenOrCreateService {
                        service: name.to_string(),
                        error,
                    })
            }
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
            .map_err(|e| port_error(service.name(), "subscriber")(format!("{e:?}")))?;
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
        let mut names = Vec::new();
        let _ = S::list(self.node.config(), |s| {
            let n = s.static_details.name().to_string();
            if let Some(p) = n
                .strip_prefix("pliant/")
                .and_then(|r| r.strip_suffix("/control/swap_request"))
                && !names.iter().any(|m: &String| m == p)
            {
                names.push(p.to_string());
            }
            CallbackProgression::Continue
        });
        names.sort();
        names
    }
}
