//! `pipeline.ron`: what a pipeline file may say, and reading it with every error located.

use serde::Deserialize;

use crate::diag::{Diagnostic, Diagnostics, Location};
use crate::spans::{self, Node};

/// A whole pipeline file.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename = "Pipeline", deny_unknown_fields)]
pub struct PipelineConfig {
    /// Name of the pipeline; also names its shared-memory services.
    pub name: String,
    /// Tick rate [Hz] (default 1000).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Real time, or simulated (as fast as possible, deterministic).
    #[serde(default)]
    pub clock: Clock,
    /// How long to run [s] of pipeline time; `None` runs until SIGINT/SIGTERM (real time) or
    /// until a stage asks to stop (simulated, with a 60 s cap).
    #[serde(default)]
    pub duration_s: Option<f64>,
    /// What to do when a tick overruns its period.
    #[serde(default)]
    pub overrun: OverrunPolicy,
    /// How the real-time scheduler waits for the next period.
    #[serde(default)]
    pub wait: WaitStrategy,
    /// Pin the scheduler thread to this CPU (optional; warns when not permitted).
    #[serde(default)]
    pub cpu: Option<usize>,
    /// Where the processes of a multi-process pipeline run (default `OneCore`).
    #[serde(default)]
    pub placement: Placement,
    /// Run the scheduler thread with SCHED_FIFO at this priority (1–99; optional; warns when
    /// not permitted).
    #[serde(default)]
    pub fifo_priority: Option<i32>,
    /// Text variables: `${name}` in any stage's `config` is replaced by the value, for
    /// example `{"scenario": "scenarios/detour_1.ron"}`. `pliant run --var name=value`
    /// overrides them.
    #[serde(default, deserialize_with = "wiring")]
    pub vars: Vec<(String, String)>,
    /// The stages, in any order: the runtime orders them by their wiring.
    pub stages: Vec<StageConfig>,
    /// Process groups: which stages share a process. Stages no group lists run in the group
    /// `main`. With one group (the default) everything runs in one process.
    #[serde(default)]
    pub groups: Vec<GroupConfig>,
    /// Deadline of every cross-process link, in periods: a group whose inputs have not arrived
    /// by then ticks anyway with stale inputs (so the drive holds) and counts a deadline miss.
    #[serde(default = "default_deadline_periods")]
    pub deadline_periods: u32,
    /// The robot description every stage that reads the arm uses: a RON file, relative to
    /// the working directory, e.g. `Some("robots/thesis_arm.ron")`.
    #[serde(default)]
    pub robot: Option<String>,
    /// Motion ceilings (speed, acceleration, contact threshold, joint speed). Omitted: the
    /// defaults of collaborative practice ([`pliant_sdk::MotionLimits::DEFAULT`]); a field
    /// given raises (or lowers) that ceiling, and `pliant run` prints the raised ones.
    #[serde(default)]
    pub limits: pliant_sdk::MotionLimits,
    /// Device simulators `pliant run` starts before the stages and stops after the last tick
    /// (the pipeline's devices then talk to them as to the hardware). Only pliant's own
    /// simulators, on loopback.
    #[serde(default)]
    pub simulators: Vec<SimulatorConfig>,
    /// The pipeline's door to other machines: where its zenoh bridge listens (and every
    /// remote group and `--remote` tool connects). `None`: no bridge, nothing leaves this
    /// machine. `pliant run` starts the bridge as a process of its own, never in the loop.
    #[serde(default)]
    pub bridge: Option<BridgeConfig>,
    /// The pipeline as a ROS 2 node over zenoh (rmw_zenoh's conventions), in the bridge's
    /// process and session: ports published as topics of ROS 2's standard types, and targets
    /// taken from one topic. Needs `bridge` (its endpoint is where ROS 2 connects).
    #[serde(default)]
    pub ros2: Option<Ros2Config>,
}

/// The pipeline's ROS 2 face (`ros2: Some(Ros2(…))`): which ports are published as which
/// topics, and the one topic whose poses become targets.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(rename = "Ros2", deny_unknown_fields)]
pub struct Ros2Config {
    /// The ROS domain (`ROS_DOMAIN_ID`), 0–232.
    #[serde(default)]
    pub domain_id: u32,
    /// The node's namespace; topics not starting with `/` are under it.
    #[serde(default = "default_ros2_namespace")]
    pub namespace: String,
    /// The node's name (`ros2 node list` shows `<namespace>/<node>`).
    #[serde(default = "default_ros2_node")]
    pub node: String,
    /// The type hashes in the keys: `Jazzy` (and later: `RIHS01_…`) or `Humble`.
    #[serde(default)]
    pub distro: Ros2Distro,
    /// At most this many messages per second of pipeline time on each topic (1–1000).
    #[serde(default = "default_ros2_rate")]
    pub max_rate_hz: f64,
    /// Ports published as topics, e.g. `Topic(port: "frame.wrench", topic: "wrench")`.
    #[serde(default)]
    pub publish: Vec<Ros2Topic>,
    /// A `JointState` port whose joints pose the arm's links on `/tf`.
    #[serde(default)]
    pub tf: Option<String>,
    /// The topic whose `geometry_msgs/msg/PoseStamped` (position in `base_link`) become targets
    /// in `port` (an injectable `CartesianTarget` port), checked as `pliant send target`.
    #[serde(default)]
    pub target: Option<Ros2Topic>,
}

/// One port and its topic.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(rename = "Topic", deny_unknown_fields)]
pub struct Ros2Topic {
    /// `stage.port`.
    pub port: String,
    /// The topic: absolute (`/tf`) or under the namespace (`wrench`).
    pub topic: String,
}

/// Which ROS 2 distribution's key form to speak.
#[derive(Debug, Clone, Copy, Default, Deserialize, PartialEq, Eq)]
pub enum Ros2Distro {
    /// Humble: keys carry `TypeHashNotSupported`.
    Humble,
    /// Jazzy and later: keys carry the RIHS01 type hash.
    #[default]
    Jazzy,
}

fn default_ros2_namespace() -> String {
    "/pliant".into()
}
fn default_ros2_node() -> String {
    "pliant".into()
}
fn default_ros2_rate() -> f64 {
    100.0
}

impl Ros2Config {
    /// `topic` as an absolute name: under the namespace unless it starts with `/`.
    pub fn absolute(&self, topic: &str) -> String {
        if topic.starts_with('/') {
            topic.to_string()
        } else if self.namespace == "/" {
            format!("/{topic}")
        } else {
            format!("{}/{topic}", self.namespace)
        }
    }
}

/// Where a pipeline's zenoh bridge listens, and how peers prove who they are.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(rename = "Bridge", deny_unknown_fields)]
pub struct BridgeConfig {
    /// A zenoh endpoint on this machine: `tcp/127.0.0.1:7447` (loopback, the default
    /// kind), or `tls/ADDRESS:PORT` with `tls` set to reach beyond this machine.
    pub endpoint: String,
    /// Certificates for zenoh's TLS with mutual authentication: only peers holding a
    /// certificate signed by `root_ca` connect. Required for an endpoint beyond loopback.
    #[serde(default)]
    pub tls: Option<TlsConfig>,
}

/// zenoh TLS with mutual authentication (paths relative to the working directory; each
/// machine keeps its own certificate and key at these paths, both signed by `root_ca`).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(rename = "Tls", deny_unknown_fields)]
pub struct TlsConfig {
    /// The certificate authority (PEM) that signs every machine's certificate.
    pub root_ca: String,
    /// This machine's certificate (PEM).
    pub certificate: String,
    /// This machine's private key (PEM; keep it `chmod 600`).
    pub private_key: String,
}

impl BridgeConfig {
    /// Whether the endpoint's address is this machine's loopback (`127.0.0.0/8`, `::1`,
    /// `localhost`).
    pub fn is_loopback(&self) -> bool {
        endpoint_is_loopback(&self.endpoint)
    }
}

/// A zenoh endpoint of the bridge, taken apart: `tcp` or `tls`, the host, the port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint<'e> {
    /// `tcp` or `tls`.
    pub protocol: &'e str,
    /// The host as written (brackets of an IPv6 address removed).
    pub host: &'e str,
    /// The port (never 0).
    pub port: u16,
}

impl<'e> Endpoint<'e> {
    /// Takes `tcp/HOST:PORT` or `tls/HOST:PORT` (maybe followed by `#config`) apart; what is
    /// wrong with it otherwise, and what to write.
    pub fn parse(endpoint: &'e str) -> Result<Endpoint<'e>, String> {
        let form = || {
            format!(
                "{endpoint:?} is not a zenoh TCP or TLS endpoint: write `tcp/127.0.0.1:7447` (this machine only) or `tls/HOST:7447`"
            )
        };
        let (protocol, locator) = endpoint.split_once('/').ok_or_else(form)?;
        if !matches!(protocol, "tcp" | "tls") {
            return Err(form());
        }
        let address = locator.split(['#', '?']).next().unwrap_or("");
        let (host, port) = address.rsplit_once(':').ok_or_else(form)?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        let port: u16 = port.parse().map_err(|_| form())?;
        if host.is_empty() {
            return Err(form());
        }
        if port == 0 {
            return Err(format!(
                "{endpoint:?} has port 0, which picks a free port at random that no other side can know: write a port, for example 7447"
            ));
        }
        Ok(Endpoint {
            protocol,
            host,
            port,
        })
    }

    /// Whether the host is this machine (`localhost` or a loopback address).
    pub fn is_loopback(&self) -> bool {
        self.host == "localhost"
            || self
                .host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback())
    }
}

/// Whether a zenoh endpoint (`PROTO/ADDRESS:PORT`, maybe `#config`) names a loopback address.
pub fn endpoint_is_loopback(endpoint: &str) -> bool {
    let Some((_, locator)) = endpoint.split_once('/') else {
        return false;
    };
    let address = locator.split(['#', '?']).next().unwrap_or("");
    let Some((host, _port)) = address.rsplit_once(':') else {
        return false;
    };
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// A device simulator a pipeline asks `pliant run` to start.
#[derive(Debug, Clone, Deserialize, PartialEq)]
pub enum SimulatorConfig {
    /// `pliant-netft-sim`: a Net F/T speaking RDT on `listen` (a loopback address).
    NetFt {
        /// Where it listens, e.g. "127.0.0.1:49152".
        listen: String,
        /// The scenario it feels (`${var}`s of the pipeline are replaced).
        scenario: String,
        /// More options of `pliant-netft-sim`, e.g. `["--loss", "0.1"]`.
        #[serde(default)]
        options: Vec<String>,
    },
    /// `pliant-canopen-sim`: four CiA 402 drives answering on `interface`, a virtual CAN
    /// interface (`vcan0`); the stage reaches them with `bus: SocketCan(interface: "vcan0")`.
    CanOpen {
        /// The vcan interface, brought up outside pliant.
        interface: String,
        /// The scenario whose start pose the drives stand at (`${var}`s replaced).
        scenario: String,
        /// More options of `pliant-canopen-sim`, e.g. `["--rate", "500"]`.
        #[serde(default)]
        options: Vec<String>,
    },
}

/// `text` with every `${name}` of `vars` replaced by its value.
pub fn expand_vars(text: &str, vars: &[(String, String)]) -> String {
    vars.iter().fold(text.to_string(), |t, (k, v)| {
        t.replace(&format!("${{{k}}}"), v)
    })
}

/// What an option of a simulator takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OptionValue {
    /// A number (f64).
    Number,
    /// Text (a path, a port name, a list).
    Text,
}

impl SimulatorConfig {
    /// The options a pipeline may pass to this simulator (`options:`), each `--flag value`.
    /// Options that `check` verifies from the file's own fields (`--listen`, `--interface`,
    /// `--scenario`) are not among them: `options:` cannot override them. tests/simulators.rs
    /// holds this list to the simulators' `--help`.
    pub fn allowed_options(&self) -> &'static [(&'static str, OptionValue)] {
        use OptionValue::{Number, Text};
        match self {
            SimulatorConfig::NetFt { .. } => &[
                ("--robot", Text),
                ("--joints", Text),
                ("--rate", Number),
                ("--counts-per-force", Number),
                ("--loss", Number),
                ("--reorder", Number),
                ("--delay-ms", Number),
                ("--status-error-at", Number),
                ("--status-error-for", Number),
                ("--stop-after", Number),
                ("--offset", Text),
                ("--seed", Number),
            ],
            SimulatorConfig::CanOpen { .. } => &[
                ("--robot", Text),
                ("--rate", Number),
                ("--nodes", Text),
                ("--fault", Text),
            ],
        }
    }

    /// The options that the file's own fields set (refused in `options:`), with the field.
    pub fn fixed_options(&self) -> &'static [(&'static str, &'static str)] {
        match self {
            SimulatorConfig::NetFt { .. } => &[("--listen", "listen"), ("--scenario", "scenario")],
            SimulatorConfig::CanOpen { .. } => {
                &[("--interface", "interface"), ("--scenario", "scenario")]
            }
        }
    }

    /// The `options:` as written.
    pub fn options(&self) -> &[String] {
        match self {
            SimulatorConfig::NetFt { options, .. } | SimulatorConfig::CanOpen { options, .. } => {
                options
            }
        }
    }

    /// Why `options:` cannot be passed as written (with the pipeline's variables `vars`
    /// replaced), if it cannot: each option must be one the simulator takes (not one the
    /// file's fields set), followed by its value.
    pub fn check_options(&self, vars: &[(String, String)]) -> Result<(), String> {
        let allowed = self.allowed_options();
        let names = || {
            allowed
                .iter()
                .map(|(n, _)| format!("`{n}`"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let expanded: Vec<String> = self
            .options()
            .iter()
            .map(|o| expand_vars(o, vars))
            .collect();
        let mut items = expanded.iter();
        while let Some(item) = items.next() {
            let (flag, inline) = match item.split_once('=') {
                Some((f, v)) if f.starts_with("--") => (f, Some(v.to_string())),
                _ => (item.as_str(), None),
            };
            if let Some((_, field)) = self.fixed_options().iter().find(|(f, _)| *f == flag) {
                return Err(format!(
                    "option `{flag}` overrides the simulator's `{field}:`, which check verified: set `{field}:` instead and remove `{flag}` from `options`"
                ));
            }
            let Some((_, kind)) = allowed.iter().find(|(f, _)| *f == flag) else {
                return Err(format!(
                    "`{item}` is not an option of this simulator: write `--flag value` pairs, the flags one of {}",
                    names()
                ));
            };
            let Some(value) = inline.or_else(|| items.next().cloned()) else {
                return Err(format!("option `{flag}` needs a value after it"));
            };
            if *kind == OptionValue::Number
                && !value.trim().parse::<f64>().is_ok_and(f64::is_finite)
            {
                return Err(format!(
                    "option `{flag}` takes a finite number, not {value:?}"
                ));
            }
        }
        Ok(())
    }

    /// The program and its arguments, with the pipeline's variables `vars` replaced.
    pub fn command(&self, vars: &[(String, String)]) -> (&'static str, Vec<String>) {
        let expand = |s: &str| expand_vars(s, vars);
        let (program, flag, at, scenario, options) = match self {
            SimulatorConfig::NetFt {
                listen,
                scenario,
                options,
            } => ("pliant-netft-sim", "--listen", listen, scenario, options),
            SimulatorConfig::CanOpen {
                interface,
                scenario,
                options,
            } => (
                "pliant-canopen-sim",
                "--interface",
                interface,
                scenario,
                options,
            ),
        };
        let mut args = vec![
            flag.to_string(),
            expand(at),
            "--scenario".into(),
            expand(scenario),
        ];
        args.extend(options.iter().map(|o| expand(o)));
        (program, args)
    }
}

impl PipelineConfig {
    /// The settings the file gives group `name` (`None` for `main`, whose settings are the
    /// pipeline's own, and for a group the plan made for a stage of its own).
    pub fn declared_group(&self, name: &str) -> Option<&GroupConfig> {
        (name != "main")
            .then(|| self.groups.iter().find(|g| g.name == name))
            .flatten()
    }

    /// The fields of this file that differ from `other` and that a live swap cannot apply:
    /// everything but a stage's `plugin:` and `config:` (which `--watch` swaps in). Written as
    /// a destructuring without `..`, so a field added to the file's schema does not compile
    /// until it is sorted here.
    pub fn needs_restart_against(&self, other: &PipelineConfig) -> Vec<String> {
        let PipelineConfig {
            name,
            rate_hz,
            clock,
            duration_s,
            overrun,
            wait,
            cpu,
            placement,
            fifo_priority,
            vars,
            stages,
            groups,
            deadline_periods,
            robot,
            limits,
            simulators,
            bridge,
            ros2,
        } = self;
        let mut differ = Vec::new();
        let mut field = |name: &str, same: bool| {
            if !same {
                differ.push(format!("`{name}`"));
            }
        };
        field("name", *name == other.name);
        field("rate_hz", rate_hz.to_bits() == other.rate_hz.to_bits());
        field("clock", *clock == other.clock);
        field(
            "duration_s",
            duration_s.map(f64::to_bits) == other.duration_s.map(f64::to_bits),
        );
        field("overrun", *overrun == other.overrun);
        field("wait", *wait == other.wait);
        field("cpu", *cpu == other.cpu);
        field("placement", *placement == other.placement);
        field("fifo_priority", *fifo_priority == other.fifo_priority);
        field("vars", *vars == other.vars);
        field("groups", *groups == other.groups);
        field(
            "deadline_periods",
            *deadline_periods == other.deadline_periods,
        );
        field("robot", *robot == other.robot);
        field("limits", *limits == other.limits);
        field("simulators", *simulators == other.simulators);
        field("bridge", *bridge == other.bridge);
        field("ros2", *ros2 == other.ros2);
        if stages.len() != other.stages.len() {
            differ.push("the stages (one added or removed)".into());
        } else {
            for (a, b) in stages.iter().zip(&other.stages) {
                let StageConfig {
                    name,
                    plugin: _, // swapped live
                    config: _, // swapped live (compared as expanded text by the swap)
                    inputs,
                    feedback,
                    swappable,
                    injectable,
                } = a;
                let mut stage = |what: &str, same: bool| {
                    if !same {
                        differ.push(format!("`{what}` of stage `{}`", a.name));
                    }
                };
                stage("name", *name == b.name);
                stage("inputs", *inputs == b.inputs);
                stage("feedback", *feedback == b.feedback);
                stage("swappable", *swappable == b.swappable);
                stage("injectable", *injectable == b.injectable);
            }
        }
        differ
    }

    /// What a benchmark changes: the real-time clock at `rate_hz`, and the wait strategy and
    /// CPU when given (`pliant bench` and its group processes, `latency::measure`).
    pub fn for_benchmark(&mut self, rate_hz: f64, wait: Option<WaitStrategy>, cpu: Option<usize>) {
        self.rate_hz = rate_hz;
        self.clock = Clock::RealTime;
        if let Some(w) = wait {
            self.wait = w;
        }
        if cpu.is_some() {
            self.cpu = cpu;
        }
    }
}

fn default_deadline_periods() -> u32 {
    3
}

/// A process group.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename = "Group", deny_unknown_fields)]
pub struct GroupConfig {
    /// Group name (letters, digits, `_`); names the process and its shared-memory services.
    pub name: String,
    /// The stages it runs.
    pub stages: Vec<String>,
    /// What the supervisor does when the process dies.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// How this group waits for its inputs (or, for the clock group, its period); default:
    /// the pipeline's `wait`. `Spin` saves the ~30 µs cross-core wake-up and burns a core.
    #[serde(default)]
    pub wait: Option<WaitStrategy>,
    /// Pin this group's process to a CPU (default: the pipeline's `cpu`).
    #[serde(default)]
    pub cpu: Option<usize>,
    /// The group runs on another machine (`pliant run FILE --group NAME` there), its frames
    /// carried by the pipeline's zenoh `bridge`. `None`: on this machine.
    #[serde(default)]
    pub remote: Option<RemoteConfig>,
}

/// How a group on another machine is linked.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub enum RemoteConfig {
    /// Over the pipeline's zenoh bridge.
    Zenoh {
        /// How old its newest frame may be before its consumers count it missing, and how
        /// long it waits for the robot's frames [s] (default 0.3). The loop never waits for
        /// a remote group: its outputs simply age (stale), as a dead local group's do.
        #[serde(default = "default_remote_deadline")]
        deadline_s: f64,
        /// Allows stages of the force loop (between the sensor and the drive) in this group.
        /// Off: `pliant check` refuses them, since a network link is not real-time.
        #[serde(default)]
        force_loop: bool,
    },
}

impl RemoteConfig {
    /// The link's deadline [s].
    pub fn deadline_s(&self) -> f64 {
        match self {
            RemoteConfig::Zenoh { deadline_s, .. } => *deadline_s,
        }
    }

    /// Whether force-loop stages are allowed behind it.
    pub fn allows_force_loop(&self) -> bool {
        match self {
            RemoteConfig::Zenoh { force_loop, .. } => *force_loop,
        }
    }
}

fn default_remote_deadline() -> f64 {
    0.3
}

/// What the supervisor does when a group's process dies or is killed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
pub enum RestartPolicy {
    /// Leave it dead (the rest keeps running; its consumers see stale inputs and hold).
    #[default]
    Never,
    /// Start it again after `backoff_s` (doubling each time), at most `max_restarts` times.
    OnFailure {
        /// Restarts allowed.
        max_restarts: u32,
        /// Wait before the first restart [s].
        backoff_s: f64,
    },
}

fn default_rate() -> f64 {
    1000.0
}

/// The pipeline clock.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum Clock {
    /// Ticks follow the wall clock at `rate_hz`.
    #[default]
    RealTime,
    /// Ticks run as fast as possible; tick time is `seq / rate_hz`. Bit-for-bit deterministic.
    Simulated,
}

/// What the scheduler does when a tick takes longer than its period.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum OverrunPolicy {
    /// Count it and skip the periods that were missed, so the loop stays on its grid.
    #[default]
    Skip,
    /// Count it and start the next tick at once, catching up on every missed period.
    CatchUp,
    /// Stop the pipeline with an error.
    Stop,
}

/// How the scheduler waits between ticks (real-time clock).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum WaitStrategy {
    /// Sleep until the next period: least CPU, wakes tens of µs late on a VM.
    #[default]
    Sleep,
    /// Sleep until this many µs before the period, then spin: on time, burns that much CPU.
    SleepThenSpin(u64),
    /// Spin: most precise, burns a core.
    Spin,
}

/// Where the processes of a multi-process pipeline run. A group with its own `cpu` is pinned
/// there whatever this says.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
pub enum Placement {
    /// Every group that blocks for its inputs (`wait: Sleep`) runs on one CPU: the pipeline's
    /// `cpu`, or else the last CPU the process may use. A hop down a chain is then a context
    /// switch instead of a cross-core wake-up: on a 2-vCPU VM the thesis pipeline in 10
    /// processes ran at 125 µs median sensor-to-drive this way against 284 µs spread out, at
    /// half the CPU. Spinning groups are left to the OS (they would starve the others).
    #[default]
    OneCore,
    /// Let the OS place every group that has no `cpu` of its own.
    Os,
}

/// One stage of the pipeline.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename = "Stage", deny_unknown_fields)]
pub struct StageConfig {
    /// Instance name, unique in the pipeline (ports are named `name.port`).
    pub name: String,
    /// Plugin: a name found in the plugin directory, or a path to a `.so` file.
    pub plugin: String,
    /// The stage's own configuration, handed to the plugin as RON text.
    /// (`Some` when the file gives one: its text is taken from the file, see
    /// [`PipelineFile::stage_config_text`].)
    #[serde(default, deserialize_with = "present")]
    pub config: Option<serde::de::IgnoredAny>,
    /// Input wiring of this tick: `{"input_port": "stage.output_port"}`.
    #[serde(default, deserialize_with = "wiring")]
    pub inputs: Vec<(String, String)>,
    /// Feedback wiring, read from the previous tick: `{"input_port": "stage.output_port"}`.
    #[serde(default, deserialize_with = "wiring")]
    pub feedback: Vec<(String, String)>,
    /// Whether this stage may be replaced while the pipeline runs (`pliant swap`, or an edit
    /// of its `plugin:`/`config:` under `pliant run --watch`). Off unless declared: a swap
    /// loads code into the running loop, so it opens only where the file says so.
    #[serde(default)]
    pub swappable: bool,
    /// Output ports that other processes may write (`pliant send`), e.g. `["target"]` on the
    /// stage that produces the Cartesian targets. None unless declared: an injected value is
    /// a command to the arm, so it enters only where the file says, and never past the safety
    /// stage (joint commands, wrist references and joint states cannot be declared).
    #[serde(default)]
    pub injectable: Vec<String>,
}

/// Any value, recorded as present (its text is read from the file, not from serde).
fn present<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<serde::de::IgnoredAny>, D::Error> {
    serde::de::IgnoredAny::deserialize(d).map(Some)
}

/// Reads a map keeping duplicate keys, so "two producers for one input" can be reported.
fn wiring<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<(String, String)>, D::Error> {
    struct V;
    impl<'de> serde::de::Visitor<'de> for V {
        type Value = Vec<(String, String)>;
        fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
            f.write_str("a map from input port to \"stage.port\", like {\"wrench\": \"calibration.wrench\"}")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut map: A,
        ) -> Result<Self::Value, A::Error> {
            let mut out = Vec::new();
            while let Some(entry) = map.next_entry::<String, String>()? {
                out.push(entry);
            }
            Ok(out)
        }
    }
    d.deserialize_map(V)
}

/// Every `${NAME}` in `text` (NAME: letters, digits, `_`), with its first byte offset; `//`
/// comments are skipped.
fn var_uses(text: &str) -> Vec<(String, usize)> {
    let mut out: Vec<(String, usize)> = Vec::new();
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        let code = match line.find("//") {
            // A `//` inside a string (a URL) is rare in pipeline files; a comment is common.
            Some(c) if line[..c].matches('"').count() % 2 == 0 => &line[..c],
            _ => line,
        };
        let mut from = 0;
        while let Some(k) = code[from..].find("${") {
            let start = from + k;
            let rest = &code[start + 2..];
            let end = rest
                .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                .unwrap_or(rest.len());
            if end > 0 && rest[end..].starts_with('}') {
                let name = &rest[..end];
                if !out.iter().any(|(n, _)| n == name) {
                    out.push((name.to_string(), offset + start));
                }
            }
            from = start + 2;
        }
        offset += line.len();
    }
    out
}

/// The variable that is also the pipeline's loop rate (`--var rate_hz=100`).
pub const RATE_VAR: &str = "rate_hz";

/// A pipeline file: its text, what it says, and where it says it.
#[derive(Debug, Clone)]
pub struct PipelineFile {
    /// The path as the user gave it (used in messages).
    pub path: String,
    /// The file's text.
    pub text: String,
    /// What it says.
    pub config: PipelineConfig,
    root: Option<Node>,
    /// Where the location scanner stopped, when it could not read the whole file.
    scan_stopped_at: Option<usize>,
}

impl PipelineFile {
    /// Reads and parses a file; errors are located diagnostics.
    pub fn load(path: &str) -> Result<PipelineFile, Diagnostics> {
        let bytes =
            match pliant_sdk::files::read_bytes(path, pliant_sdk::files::MAX_TEXT_FILE_BYTES) {
                Ok(b) => b,
                Err(e) => {
                    return Err(Diagnostics(vec![
                    Diagnostic::new(format!("cannot read pipeline file `{path}`: {e}")).help(
                        "give the path of a pipeline file, for example `pliant check pipeline.ron`",
                    ),
                ]));
                }
            };
        let text = String::from_utf8(bytes).map_err(|e| {
            // Located at the first bad byte, on the text read up to there.
            let at = e.utf8_error().valid_up_to();
            let good = String::from_utf8_lossy(&e.as_bytes()[..at]).into_owned();
            let shown = format!("{good}{}", String::from_utf8_lossy(&e.as_bytes()[at..]));
            Diagnostics(vec![
                Diagnostic::new(format!(
                    "pipeline file `{path}` is not UTF-8 text: byte {at} (0x{:02x}) starts no character",
                    e.as_bytes()[at]
                ))
                .at(Location::of(path, &shown, at, at + 1))
                .help("save the file as UTF-8 (any text editor can); pipeline files are plain text"),
            ])
        })?;
        Self::parse(path, text)
    }

    /// Parses text that came from `path`.
    pub fn parse(path: &str, text: String) -> Result<PipelineFile, Diagnostics> {
        match ron::Options::default().from_str::<PipelineConfig>(&text) {
            Ok(config) => {
                let (root, scan_stopped_at) = match spans::scan_or_where(&text) {
                    Ok(root) => (Some(root), None),
                    Err(at) => (None, Some(at)),
                };
                Ok(PipelineFile {
                    path: path.to_string(),
                    text,
                    config,
                    root,
                    scan_stopped_at,
                })
            }
            Err(e) => Err(Diagnostics(vec![syntax_diagnostic(path, &text, &e)])),
        }
    }

    /// Where byte range `start..end` is.
    pub fn locate(&self, start: usize, end: usize) -> Location {
        Location::of(&self.path, &self.text, start, end)
    }

    fn stage_node(&self, stage: usize) -> Option<&Node> {
        self.root
            .as_ref()?
            .field("stages")?
            .value
            .items()
            .get(stage)
    }

    /// Where the location scanner stopped, if it could not read the whole file (serde read
    /// it: the scanner met something it does not know, such as a non-ASCII name).
    pub fn scan_stopped_at(&self) -> Option<Location> {
        self.scan_stopped_at.map(|at| self.locate(at, at + 1))
    }

    /// Location of field `key` of the top-level struct.
    pub fn top_field(&self, key: &str) -> Option<Location> {
        let f = self.root.as_ref()?.field(key)?;
        Some(self.locate(f.value.start, f.value.end))
    }

    /// Location of the value of field `key` of the top-level struct field `top`.
    pub fn top_field_of(&self, top: &str, key: &str) -> Option<Location> {
        let f = self.root.as_ref()?.field(top)?.value.field(key)?;
        Some(self.locate(f.value.start, f.value.end))
    }

    /// Location of the value at `path` of nested struct fields (`["ros2", "target", "port"]`).
    pub fn root_field(&self, path: &[&str]) -> Option<Location> {
        let mut node = self.root.as_ref()?;
        for key in path {
            node = &node.field(key)?.value;
        }
        Some(self.locate(node.start, node.end))
    }

    /// Location of field `key` of item `k` of the list at nested `path` (`["ros2", "publish"]`);
    /// the item itself without `key`.
    pub fn root_item_field(&self, path: &[&str], k: usize, key: &str) -> Option<Location> {
        let mut node = self.root.as_ref()?;
        for p in path {
            node = &node.field(p)?.value;
        }
        let item = node.items().get(k)?;
        match item.field(key) {
            Some(f) => Some(self.locate(f.value.start, f.value.end)),
            None => Some(self.locate(item.start, item.end)),
        }
    }

    /// Location of the value of field `key` of item `k` of the top-level list `top` (for
    /// example the `listen` of the second of `simulators`); the item itself without `key`.
    pub fn top_item_field(&self, top: &str, k: usize, key: &str) -> Option<Location> {
        let item = self.root.as_ref()?.field(top)?.value.items().get(k)?;
        match item.field(key) {
            Some(f) => Some(self.locate(f.value.start, f.value.end)),
            None => Some(self.locate(item.start, item.end)),
        }
    }

    /// The top-level fields of stage `stage`'s `config: (…)`: each key and its byte offset.
    pub fn stage_config_fields(&self, stage: usize) -> Vec<(String, usize)> {
        let Some(config) = self.stage_node(stage).and_then(|n| n.field("config")) else {
            return Vec::new();
        };
        match &config.value.kind {
            spans::Kind::Struct(fields) => fields
                .iter()
                .map(|f| (f.key.clone(), f.key_start))
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Location of the value of field `key` of stage number `stage`.
    pub fn stage_field(&self, stage: usize, key: &str) -> Option<Location> {
        let f = self.stage_node(stage)?.field(key)?;
        Some(self.locate(f.value.start, f.value.end))
    }

    /// Location of stage number `stage` as a whole (its first line).
    pub fn stage_start(&self, stage: usize) -> Option<Location> {
        let n = self.stage_node(stage)?;
        Some(self.locate(n.start, n.start + 5))
    }

    /// Location of entry `entry` of the `inputs` or `feedback` map of stage `stage`:
    /// the key when `key` is true, else the value.
    pub fn wiring_entry(
        &self,
        stage: usize,
        map: &str,
        entry: usize,
        key: bool,
    ) -> Option<Location> {
        let (k, v) = self
            .stage_node(stage)?
            .field(map)?
            .value
            .entries()
            .get(entry)?;
        let n = if key { k } else { v };
        Some(self.locate(n.start, n.end))
    }

    /// Every `${NAME}` the file's text uses, with the byte offset of its first use.
    pub fn var_uses(&self) -> Vec<(String, usize)> {
        var_uses(&self.text)
    }

    /// Refuses variables given from outside (`--var NAME=…`) that no `${NAME}` of the file
    /// uses — a sweep over a setting the file writes as a literal gives identical rows, which
    /// reads as "this parameter has no effect" — and any `${NAME}` left without a value.
    /// [`RATE_VAR`] always has an effect; `run_name` is given to every run (by `--scenario`
    /// and `pliant sweep`) and may go unused.
    pub fn check_vars(&self, given: &[(String, String)]) -> Result<(), Diagnostics> {
        let mut uses = self.var_uses();
        for (_, v) in given {
            for (name, _) in var_uses(v) {
                if !uses.iter().any(|(u, _)| *u == name) {
                    uses.push((name, usize::MAX));
                }
            }
        }
        let used: Vec<&str> = uses.iter().map(|(n, _)| n.as_str()).collect();
        let listed = if used.is_empty() {
            "it uses none".to_string()
        } else {
            format!(
                "it uses {}",
                used.iter()
                    .map(|n| format!("`${{{n}}}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        let mut diags = Vec::new();
        for (name, _) in given {
            if name == RATE_VAR || name == "run_name" || used.contains(&name.as_str()) {
                continue;
            }
            diags.push(
                Diagnostic::new(format!(
                    "`--var {name}=…`: no `${{{name}}}` in {} uses it, so it would change nothing ({listed})",
                    self.path
                ))
                .help(format!(
                    "write `\"${{{name}}}\"` where the value belongs (a number field reads it with `number_or_text`), or give one of the variables the file uses"
                )),
            );
        }
        for (name, at) in &uses {
            let has_value = self.config.vars.iter().any(|(k, _)| k == name)
                || given.iter().any(|(k, _)| k == name);
            if has_value {
                continue;
            }
            let d = Diagnostic::new(format!("`${{{name}}}` has no value")).help(format!(
                "add `\"{name}\": \"…\"` to the pipeline's `vars: {{…}}`, or give `--var {name}=…`"
            ));
            diags.push(if *at == usize::MAX {
                d
            } else {
                d.at(self.locate(*at, at + name.len() + 3))
            });
        }
        if diags.is_empty() {
            Ok(())
        } else {
            Err(Diagnostics(diags))
        }
    }

    /// Sets (or overrides) text variable `name`. [`RATE_VAR`] (`rate_hz`) also sets the
    /// pipeline's loop rate, so `--var rate_hz=100` (or a sweep over rates) needs no edited file.
    pub fn set_var(&mut self, name: &str, value: &str) {
        if name == RATE_VAR
            && let Ok(rate) = value.trim().parse::<f64>()
        {
            self.config.rate_hz = rate;
        }
        self.config.vars.retain(|(k, _)| k != name);
        self.config.vars.push((name.to_string(), value.to_string()));
    }

    /// The stage's `config` text (`()` if absent), with `${var}`s replaced, and the byte
    /// offset where it starts in the file. Variables may refer to later variables; an
    /// expansion that grows past [`MAX_EXPANDED_CONFIG`] is refused with the chain of
    /// variables that makes it grow.
    pub fn stage_config_text(&self, stage: usize) -> Result<(String, Option<usize>), String> {
        match self.stage_node(stage).and_then(|n| n.field("config")) {
            Some(f) => {
                let mut text = self.text[f.value.start..f.value.end].to_string();
                for (k, v) in &self.config.vars {
                    let key = format!("${{{k}}}");
                    let uses = text.matches(&key).count();
                    let grown = text.len() + uses * v.len().saturating_sub(key.len());
                    if grown > MAX_EXPANDED_CONFIG {
                        let original = &self.text[f.value.start..f.value.end];
                        let first = self
                            .config
                            .vars
                            .iter()
                            .find(|(k, _)| original.contains(&format!("${{{k}}}")))
                            .map_or(k.as_str(), |(k, _)| k.as_str());
                        return Err(format!(
                            "its config would grow to {grown} bytes or more as its variables are replaced (the limit is {MAX_EXPANDED_CONFIG}): {}",
                            self.var_chain(first)
                        ));
                    }
                    text = text.replace(&key, v);
                }
                Ok((text, Some(f.value.start)))
            }
            None => Ok(("()".to_string(), None)),
        }
    }

    /// The longest chain of variables that `start` refers to through each other
    /// (`` `a` → `b` (10 times) → … ``), for messages.
    fn var_chain(&self, start: &str) -> String {
        let vars = &self.config.vars;
        let mut chain = vec![start.to_string()];
        let mut current = start.to_string();
        while chain.len() <= vars.len() {
            let pos = vars.iter().position(|(k, _)| *k == current);
            let Some((value, later)) = pos.map(|p| (&vars[p].1, &vars[p + 1..])) else {
                break;
            };
            let Some((next, n)) = later
                .iter()
                .map(|(k, _)| (k, value.matches(&format!("${{{k}}}")).count()))
                .filter(|(_, n)| *n > 0)
                .max_by_key(|(_, n)| *n)
            else {
                break;
            };
            chain.push(format!("`{next}` ({n} times)"));
            current = next.clone();
        }
        let mut text = format!("`{}`", chain[0]);
        for c in &chain[1..] {
            text.push_str(&format!(" refers to {c}"));
        }
        text
    }
}

/// The largest a stage's config text may grow when its variables are replaced [bytes].
pub const MAX_EXPANDED_CONFIG: usize = 1 << 20;

pub(crate) fn syntax_diagnostic(
    path: &str,
    text: &str,
    e: &ron::error::SpannedError,
) -> Diagnostic {
    let start = spans::offset_of(text, e.span.start.line, e.span.start.col);
    let end = spans::offset_of(text, e.span.end.line, e.span.end.col).max(start + 1);
    let help = match &e.code {
        ron::Error::NoSuchStructField {
            expected, outer, ..
        } => Some(format!(
            "{} accepts the fields: {}",
            outer.as_deref().unwrap_or("this struct"),
            expected.join(", ")
        )),
        ron::Error::MissingStructField { field, outer } => Some(format!(
            "add `{field}: …` to {}",
            outer.as_deref().unwrap_or("this struct")
        )),
        ron::Error::NoSuchEnumVariant { expected, .. } => {
            Some(format!("write one of: {}", expected.join(", ")))
        }
        ron::Error::ExpectedDifferentStructName { expected, .. } => {
            Some(format!("write `{expected}(…)` here"))
        }
        ron::Error::DuplicateStructField { field, .. } => Some(format!("give `{field}` only once")),
        _ => Some(
            "see pipeline.ron at the top of the repository for a complete, valid example".into(),
        ),
    };
    let what = match &e.code {
        // ron's own text tells the reader to raise a parser option they cannot reach.
        ron::Error::ExceededRecursionLimit => {
            "values are nested too deeply here (more than 128 levels of brackets)".to_string()
        }
        code => code.to_string(),
    };
    let help = match &e.code {
        ron::Error::ExceededRecursionLimit => Some(
            "a pipeline needs only a few levels of brackets; flatten the value that starts nesting here".to_string(),
        ),
        _ => help,
    };
    // A struct name where a field belongs (`Stage` inside a stage's config) is, nearly
    // always, a bracket left open above: say where it opened, not where the parser noticed.
    if let ron::Error::NoSuchStructField { found: field, .. } = &e.code
        && field.starts_with(|c: char| c.is_ascii_uppercase())
        && let Some(open) = innermost_open_bracket(&text[..start.min(text.len())])
    {
        let here = Location::of(path, text, start, end);
        let at = Location::of(path, text, open, open + 1);
        let mut d = Diagnostic::new(format!(
            "invalid pipeline file: the `{}` opened at line {}, column {} is not closed before `{field}` at line {}, column {}",
            &text[open..open + 1],
            at.line,
            at.column,
            here.line,
            here.column
        ))
        .at(at);
        d.help = Some(format!(
            "close it: a `{}` is missing before `{field}`",
            match &text[open..open + 1] {
                "(" => ")",
                "[" => "]",
                _ => "}",
            }
        ));
        return d;
    }
    let mut d = Diagnostic::new(format!("invalid pipeline file: {what}"))
        .at(Location::of(path, text, start, end));
    d.help = help;
    d
}

/// The offset of the innermost bracket still open at the end of `text` (strings and `//`
/// comments skipped), if one was opened on an earlier line than the end.
fn innermost_open_bracket(text: &str) -> Option<usize> {
    let mut open: Vec<usize> = Vec::new();
    let bytes = text.as_bytes();
    let mut k = 0;
    while k < bytes.len() {
        match bytes[k] {
            b'"' => {
                k += 1;
                while k < bytes.len() && bytes[k] != b'"' {
                    if bytes[k] == b'\\' {
                        k += 1;
                    }
                    k += 1;
                }
            }
            b'/' if bytes.get(k + 1) == Some(&b'/') => {
                while k < bytes.len() && bytes[k] != b'\n' {
                    k += 1;
                }
            }
            b'(' | b'[' | b'{' => open.push(k),
            b')' | b']' | b'}' => {
                open.pop();
            }
            _ => {}
        }
        k += 1;
    }
    // The bracket of the struct the parser was in is the innermost; the one left open is the
    // one before it only when the struct began on this line. Take the innermost opened on an
    // earlier line than the last.
    let last_line_start = text.rfind('\n').map_or(0, |n| n + 1);
    open.into_iter().rev().find(|&o| o < last_line_start)
}
