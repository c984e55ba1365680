//! The pipeline as a ROS 2 node over zenoh, on the robot bridge's session (so on its
//! endpoint, behind its secret or TLS — no second door): the ports `ros2.publish` names as
//! topics of ROS 2's standard types on rmw_zenoh's keys, each with its sample attachment and
//! the liveliness tokens that make node and topics show in `ros2 node list` / `ros2 topic
//! list`; the arm's links on `/tf`; and the one topic whose `geometry_msgs/msg/PoseStamped`
//! become targets, injected into the declared `CartesianTarget` port and so checked as
//! `pliant send target` is (the runtime's admission, then the safety stage's ceilings and
//! reach), each decision said on stderr and on `<target topic>_result`.
//!
//! Runs in a thread of the bridge process, never the loop's: it reads frames as `pliant echo`
//! does and publishes each topic at most `max_rate_hz` of pipeline time.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pliant_ros2::keys::{self, Entity};
use pliant_ros2::messages::{PoseStamped, Ros2Message as _, TfMessage};
use pliant_ros2::{Distro, ports};
use pliant_runtime::config::{Ros2Config, Ros2Distro};
use pliant_runtime::frame::{FrameLayout, PortSlot};
use pliant_runtime::graph::Plan;
use pliant_runtime::transport::{FrameSubscriber, Injector, IpcNode};
use pliant_sdk::Message as _;
use zenoh::Wait;

use crate::say::Say;

/// The QoS a publisher announces: best effort, volatile, keep last 1 (sensor data: a late
/// sample is worth less than the next one).
const PUBLISHER_QOS: &str = "2::,1:,:,:,,";
/// The QoS of the target subscription: reliable, volatile, keep last 10.
const TARGET_QOS: &str = "1::,10:,:,:,,";
/// Targets from ROS 2: at most one per this long (the rest refused, and said).
const TARGET_EVERY: Duration = Duration::from_millis(100);
/// The largest target payload read [bytes] (a PoseStamped is under 100 with a short frame id).
const MAX_TARGET_BYTES: usize = 4096;
/// How long a target may wait for the safety stage's decision.
const DECISION_WAIT: Duration = Duration::from_secs(3);

/// One port published as a topic.
struct Topic {
    /// Absolute name, for messages.
    name: String,
    group: usize,
    slot: PortSlot,
    kind: Kind,
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    last_stamp: Option<u64>,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// The port's own message (ports::port_cdr).
    Port,
    /// The arm's links from a JointState port.
    Tf,
}

/// The target door: subscription, where the targets go, who decides.
struct TargetDoor {
    topic: String,
    rx: std::sync::mpsc::Receiver<Vec<u8>>,
    slot: PortSlot,
    layout: FrameLayout,
    /// The group and slot of the safety stage's ModeReport, if the pipeline has one.
    decider: Option<(usize, PortSlot)>,
    result: zenoh::pubsub::Publisher<'static>,
    result_gid: [u8; 16],
    result_sequence: i64,
    last_taken: Option<Instant>,
    pending: Vec<Pending>,
}

struct Pending {
    id: u32,
    position: [f64; 3],
    stamp: (i32, u32),
    since: Instant,
}

/// What runs while the bridge does: the tokens are kept alive by it.
pub struct Ros2Face {
    topics: Vec<Topic>,
    target: Option<TargetDoor>,
    groups: Vec<FrameLayout>,
    robot: Option<pliant_arm::Robot>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    said: Say,
}

fn distro(d: Ros2Distro) -> Distro {
    match d {
        Ros2Distro::Humble => Distro::Humble,
        Ros2Distro::Jazzy => Distro::Jazzy,
    }
}

/// 16 bytes nobody else has: a publisher's GID.
fn fresh_gid() -> [u8; 16] {
    let mut gid = [0u8; 16];
    if let Ok(mut f) = std::fs::File::open("/dev/urandom") {
        let _ = std::io::Read::read_exact(&mut f, &mut gid);
    }
    gid
}

/// The wall clock [ns since the epoch]: rmw_zenoh's source timestamp.
fn wall_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Where `port` lies: its group and slot.
fn find(plan: &Plan, port: &str) -> Result<(usize, PortSlot), String> {
    plan.groups
        .iter()
        .enumerate()
        .find_map(|(g, gp)| gp.layout.find(port).map(|s| (g, s.clone())))
        .ok_or_else(|| format!("ros2: no port `{port}` (pliant check says so too)"))
}

impl Ros2Face {
    /// Declares the node, its publishers and its target subscription on `session` (`None`
    /// when the pipeline has no `ros2`).
    pub fn declare(plan: &Plan, session: &zenoh::Session) -> Result<Option<Ros2Face>, String> {
        let Some(cfg) = plan.file.config.ros2.clone() else {
            return Ok(None);
        };
        let d = distro(cfg.distro);
        let domain = cfg.domain_id;
        let zid = session.zid().to_string();
        let mut next_entity = 10u32;
        let entity = |e: &mut u32| {
            *e += 1;
            *e
        };
        let node_entity = Entity {
            zid: &zid,
            node_id: 0,
            entity_id: 0,
            enclave: "/",
            namespace: &cfg.namespace,
            node: &cfg.node,
        };
        let mut tokens = Vec::new();
        let mut token = |key: String| -> Result<(), String> {
            tokens.push(
                session
                    .liveliness()
                    .declare_token(key.clone())
                    .wait()
                    .map_err(|e| format!("ros2: cannot declare {key}: {e}"))?,
            );
            Ok(())
        };
        token(keys::node_token(domain, &node_entity))?;
        let publisher = |topic: &str, type_name: &str| {
            let key = keys::topic_key(domain, topic, type_name, d)
                .ok_or_else(|| format!("ros2: no type hash for {type_name}"))?;
            session
                .declare_publisher(key.clone())
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .wait()
                .map_err(|e| format!("ros2: cannot publish {key}: {e}"))
        };
        let mut wanted: Vec<(String, String, Kind)> = cfg
            .publish
            .iter()
            .map(|t| (t.port.clone(), cfg.absolute(&t.topic), Kind::Port))
            .collect();
        if let Some(port) = &cfg.tf {
            wanted.push((port.clone(), "/tf".into(), Kind::Tf));
        }
        let mut topics = Vec::new();
        for (port, name, kind) in wanted {
            let (group, slot) = find(plan, &port)?;
            let type_name = match kind {
                Kind::Tf => TfMessage::TYPE_NAME,
                Kind::Port => ports::port_type(slot.type_id).ok_or_else(|| {
                    format!("ros2: `{port}` has no ROS 2 type (pliant check says so too)")
                })?,
            };
            let e = Entity {
                entity_id: entity(&mut next_entity),
                ..node_entity.clone()
            };
            token(
                keys::endpoint_token(domain, &e, true, &name, type_name, d, PUBLISHER_QOS)
                    .expect("a known type"),
            )?;
            topics.push(Topic {
                publisher: publisher(&name, type_name)?,
                name,
                group,
                slot,
                kind,
                gid: fresh_gid(),
                sequence: 0,
                last_stamp: None,
            });
        }
        let robot = match (&cfg.tf, &plan.robot) {
            (Some(_), Some(described)) => Some(
                pliant_arm::Robot::parse(&described.text, &plan.file.config.limits).map_err(
                    |e| {
                        format!(
                            "ros2: the robot description {}: {}",
                            described.path, e.message
                        )
                    },
                )?,
            ),
            _ => None,
        };
        let target = match &cfg.target {
            None => None,
            Some(t) => {
                let name = cfg.absolute(&t.topic);
                let (group, slot) = find(plan, &t.port)?;
                let key = keys::topic_key(domain, &name, PoseStamped::TYPE_NAME, d)
                    .expect("a known type");
                let e = Entity {
                    entity_id: entity(&mut next_entity),
                    ..node_entity.clone()
                };
                token(
                    keys::endpoint_token(
                        domain,
                        &e,
                        false,
                        &name,
                        PoseStamped::TYPE_NAME,
                        d,
                        TARGET_QOS,
                    )
                    .expect("a known type"),
                )?;
                let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(16);
                session
                    .declare_subscriber(key.clone())
                    .callback(move |s| {
                        let p = s.payload();
                        // A payload too large is passed on empty: refused, and said, there.
                        let bytes = if p.len() > MAX_TARGET_BYTES {
                            Vec::new()
                        } else {
                            p.to_bytes().into_owned()
                        };
                        let _ = tx.try_send(bytes);
                    })
                    .background()
                    .wait()
                    .map_err(|e| format!("ros2: cannot subscribe {key}: {e}"))?;
                let result_name = format!("{name}_result");
                let e = Entity {
                    entity_id: entity(&mut next_entity),
                    ..node_entity.clone()
                };
                token(
                    keys::endpoint_token(
                        domain,
                        &e,
                        true,
                        &result_name,
                        ports::STRING,
                        d,
                        TARGET_QOS,
                    )
                    .expect("a known type"),
                )?;
                let decider = plan.groups.iter().enumerate().find_map(|(g, gp)| {
                    gp.layout
                        .slots
                        .iter()
                        .find(|s| s.type_id == pliant_sdk::ModeReport::TYPE_ID)
                        .map(|s| (g, s.clone()))
                });
                Some(TargetDoor {
                    result: publisher(&result_name, ports::STRING)?,
                    topic: name,
                    rx,
                    slot,
                    layout: plan.groups[group].layout.clone(),
                    decider,
                    result_gid: fresh_gid(),
                    result_sequence: 0,
                    last_taken: None,
                    pending: Vec::new(),
                })
            }
        };
        eprintln!(
            "bridge: ROS 2 node {}/{} in domain {domain} ({:?}): {}{}",
            cfg.namespace.trim_end_matches('/'),
            cfg.node,
            cfg.distro,
            if topics.is_empty() {
                "publishes nothing".to_string()
            } else {
                format!(
                    "publishes {} at most {} Hz",
                    topics
                        .iter()
                        .map(|t| t.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                    cfg.max_rate_hz
                )
            },
            match &target {
                Some(t) => format!("; targets from {} into `{}`", t.topic, t.slot.qualified()),
                None => String::new(),
            }
        );
        Ok(Some(Ros2Face {
            topics,
            target,
            groups: plan.groups.iter().map(|g| g.layout.clone()).collect(),
            robot,
            _tokens: tokens,
            said: Say::default(),
        }))
    }

    /// Publishes and takes targets until `stop`.
    pub fn run(
        mut self,
        cfg: &Ros2Config,
        prefix: &str,
        stop: Arc<AtomicBool>,
    ) -> Result<(), String> {
        let node = IpcNode::new(
            prefix,
            &format!("pliant-bridge-ros2-{}", std::process::id()),
        )
        .map_err(|e| e.to_string())?;
        let period_ns = (1e9 / cfg.max_rate_hz) as u64;
        // The groups whose frames are read: the topics' and the decider's.
        let mut read: Vec<usize> = self.topics.iter().map(|t| t.group).collect();
        if let Some((g, _)) = self.target.as_ref().and_then(|t| t.decider.as_ref()) {
            read.push(*g);
        }
        if let Some(t) = &self.target {
            if let Some(g) = self.groups.iter().position(|l| l.hash == t.layout.hash) {
                read.push(g);
            }
        }
        read.sort_unstable();
        read.dedup();
        let mut subscribers: Vec<Option<FrameSubscriber>> = read.iter().map(|_| None).collect();
        // Opened in this thread: an iceoryx2 port stays in the thread that made it.
        let mut injector: Option<Injector> = None;
        let mut last_open = Instant::now() - Duration::from_secs(1);
        while !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(1));
            if last_open.elapsed() > Duration::from_millis(100) {
                last_open = Instant::now();
                for (k, &g) in read.iter().enumerate() {
                    if subscribers[k].is_none() {
                        subscribers[k] = node.frame_subscriber_buffered(&self.groups[g], 64).ok();
                    }
                }
                if let Some(t) = &self.target {
                    if injector.is_none() {
                        injector = node.injector(&t.layout).ok();
                    }
                }
            }
            for (k, &g) in read.iter().enumerate() {
                let Some(sub) = &subscribers[k] else { continue };
                while let Ok(Some(sample)) = sub.receive() {
                    let bytes = pliant_runtime::frame::words_as_bytes(sample.payload());
                    self.on_frame(g, bytes, period_ns);
                }
            }
            self.take_targets(injector.as_ref());
            self.expire_targets();
        }
        Ok(())
    }

    /// One frame of group `g`: its topics (at most one per `period_ns`), and the decisions
    /// about pending targets.
    fn on_frame(&mut self, g: usize, frame: &[u8], period_ns: u64) {
        for t in self.topics.iter_mut().filter(|t| t.group == g) {
            let Some(at) = frame.get(t.slot.offset..t.slot.offset + t.slot.size) else {
                continue;
            };
            let (Some(seq), Some(stamp_ns)) = (word(at, 0), word(at, 8)) else {
                continue;
            };
            let header = pliant_sdk::Header { seq, stamp_ns };
            // Never written yet (ticks count from 1), or too soon after the last one.
            if header.seq == 0 {
                continue;
            }
            if t.last_stamp
                .is_some_and(|last| header.stamp_ns >= last && header.stamp_ns - last < period_ns)
            {
                continue;
            }
            let cdr = match t.kind {
                Kind::Port => ports::port_cdr(t.slot.type_id, at),
                Kind::Tf => pliant_sdk::from_bytes::<pliant_sdk::JointState>(at).and_then(|j| {
                    let q = [j.position[0], j.position[1], j.position[2], j.position[3]];
                    (q.iter().all(|v| v.is_finite()))
                        .then(|| {
                            self.robot
                                .as_ref()
                                .map(|r| ports::tf_cdr(r, &q, header.stamp_ns))
                        })
                        .flatten()
                }),
            };
            let Some(cdr) = cdr else { continue };
            t.last_stamp = Some(header.stamp_ns);
            t.sequence += 1;
            let attachment = keys::attachment(t.sequence, wall_ns(), &t.gid);
            if let Err(e) = t.publisher.put(cdr).attachment(attachment.to_vec()).wait() {
                self.said
                    .say("ros2 publish", &format!("cannot publish {}: {e}", t.name));
            }
        }
        let Some(door) = &mut self.target else { return };
        let Some((dg, slot)) = &door.decider else {
            return;
        };
        if *dg != g || door.pending.is_empty() {
            return;
        }
        let Some(report) = slot.read::<pliant_sdk::ModeReport>(frame) else {
            return;
        };
        let Some(k) = door.pending.iter().position(|p| p.id == report.decided_id) else {
            return;
        };
        let p = door.pending.remove(k);
        use pliant_sdk::SafetyEvent;
        let (decision, why) = match report.event {
            SafetyEvent::TARGET_REJECTED => ("rejected", format!("{}", report.refusal)),
            SafetyEvent::TARGET_QUEUED => ("queued", "the sensor is taring".to_string()),
            _ => ("accepted", String::new()),
        };
        let by = slot.stage.clone();
        Self::decided(door, &self.said, &p, decision, &why, &by);
    }

    /// Says what became of target `p`: on stderr and on the result topic.
    fn decided(
        door: &mut TargetDoor,
        said: &Say,
        p: &Pending,
        decision: &str,
        why: &str,
        by: &str,
    ) {
        let text = format!(
            "ROS 2 target #{} ({:.3}, {:.3}, {:.3}) m from {}: {decision}{}{}",
            p.id,
            p.position[0],
            p.position[1],
            p.position[2],
            door.topic,
            if by.is_empty() {
                String::new()
            } else {
                format!(" by `{by}`")
            },
            if why.is_empty() {
                String::new()
            } else {
                format!(": {why}")
            },
        );
        let kind = match decision {
            "accepted" => "ros2 target accepted",
            "rejected" => "ros2 target rejected",
            "queued" | "sent" => "ros2 target queued",
            "not decided" => "ros2 target not decided",
            _ => "ros2 target refused",
        };
        said.say(kind, &text);
        let json = format!(
            r#"{{"target_id":{},"stamp":{{"sec":{},"nanosec":{}}},"position_m":[{},{},{}],"decision":"{decision}","by":"{by}","why":"{}"}}"#,
            p.id,
            p.stamp.0,
            p.stamp.1,
            finite_or_null(p.position[0]),
            finite_or_null(p.position[1]),
            finite_or_null(p.position[2]),
            why.replace('\\', "\\\\").replace('"', "\\\"")
        );
        door.result_sequence += 1;
        let attachment = keys::attachment(door.result_sequence, wall_ns(), &door.result_gid);
        let _ = door
            .result
            .put(ports::string_cdr(&json))
            .attachment(attachment.to_vec())
            .wait();
    }

    /// Poses that arrived on the target topic: read, checked, injected.
    fn take_targets(&mut self, injector: Option<&Injector>) {
        let Some(door) = &mut self.target else { return };
        while let Ok(payload) = door.rx.try_recv() {
            let id =
                (pliant_runtime::scheduler::monotonic_ns() % 1_000_000_000) as u32 | 0x2000_0000;
            let mut p = Pending {
                id,
                position: [f64::NAN; 3],
                stamp: (0, 0),
                since: Instant::now(),
            };
            let refused = |door: &mut TargetDoor, p: &Pending, why: String| {
                Self::decided(door, &self.said, p, "refused", &why, "");
            };
            if payload.is_empty() {
                refused(
                    door,
                    &p,
                    format!("the message is larger than {MAX_TARGET_BYTES} bytes"),
                );
                continue;
            }
            let pose = match PoseStamped::from_cdr(&payload) {
                Ok(pose) => pose,
                Err(e) => {
                    refused(
                        door,
                        &p,
                        format!("not a geometry_msgs/msg/PoseStamped: {e}"),
                    );
                    continue;
                }
            };
            p.position = pose.position;
            p.stamp = (pose.header.stamp.sec, pose.header.stamp.nanosec);
            let frame = pose.header.frame_id.as_str();
            if !(frame.is_empty() || frame == pliant_arm::urdf::BASE_LINK) {
                refused(
                    door,
                    &p,
                    format!(
                        "its frame is {frame:?}; targets are positions in {:?} (the robot's base)",
                        pliant_arm::urdf::BASE_LINK
                    ),
                );
                continue;
            }
            if !pose.position.iter().all(|v| v.is_finite()) {
                refused(
                    door,
                    &p,
                    "its position is not three finite numbers [m]".into(),
                );
                continue;
            }
            if door.last_taken.is_some_and(|t| t.elapsed() < TARGET_EVERY) {
                refused(
                    door,
                    &p,
                    format!(
                        "too soon after the last one (at most one target per {} ms)",
                        TARGET_EVERY.as_millis()
                    ),
                );
                continue;
            }
            let target = pliant_sdk::CartesianTarget {
                position: pose.position,
                speed: 0.0,
                id,
                ..Default::default()
            };
            let sent = match injector {
                Some(inj) => inj
                    .send(&door.slot, pliant_sdk::as_bytes(&target))
                    .map_err(|e| e.to_string()),
                None => Err("the pipeline is not running".into()),
            };
            match sent {
                Ok(()) => {
                    door.last_taken = Some(Instant::now());
                    if door.decider.is_none() {
                        Self::decided(
                            door,
                            &self.said,
                            &p,
                            "sent",
                            "the pipeline has no safety stage to decide",
                            "",
                        );
                    } else {
                        door.pending.push(p);
                    }
                }
                Err(e) => refused(door, &p, format!("cannot inject it: {e}")),
            }
        }
    }

    /// Targets the safety stage never decided on (the pipeline stopped, or the runtime's
    /// admission refused the value: its log says why).
    fn expire_targets(&mut self) {
        let Some(door) = &mut self.target else { return };
        while let Some(k) = door
            .pending
            .iter()
            .position(|p| p.since.elapsed() > DECISION_WAIT)
        {
            let p = door.pending.remove(k);
            Self::decided(
                door,
                &self.said,
                &p,
                "not decided",
                &format!(
                    "no decision within {} s (the pipeline's output says why, or it has stopped)",
                    DECISION_WAIT.as_secs()
                ),
                "",
            );
        }
    }
}

/// The `u64` at byte `at` of `bytes` (a frame's words, in this machine's order).
fn word(bytes: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_ne_bytes(bytes.get(at..at + 8)?.try_into().ok()?))
}

fn finite_or_null(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        "null".into()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_port_type_check_admits_has_a_ros2_type() {
        for t in pliant_runtime::graph::ros2::PUBLISHABLE {
            assert!(
                pliant_ros2::ports::port_type(t).is_some(),
                "{}",
                pliant_sdk::type_label(t)
            );
        }
    }
}
