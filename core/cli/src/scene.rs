//! The 3-D scene of a pipeline, in Foxglove's message types: made from the frames a tool
//! process already reads (the recorder, `pliant view`), never in the loop.
//!
//! - `/tf` (`foxglove.FrameTransforms`): every tick the joints are fresh, each joint of the
//!   arm's URDF chain (`pliant_arm::urdf`), base → … → `ft_sensor` → `tool`, from the joints
//!   of the first `JointState` port (the drive's in the thesis pipeline).
//! - `/scene` (`foxglove.SceneUpdate`), at most every [`SCENE_PERIOD_NS`] of pipeline time: the
//!   wrench in the sensor frame as an arrow on `ft_sensor` (the first `Wrench` port carrying a
//!   sensor-frame wrench, [`ARROW_M_PER_N`]), the target, the detour point (while the proposal
//!   is valid) and the wrist reference as spheres in `base_link`, and the obstacles of the
//!   scenario the pipeline's `scenario` variable names (spheres, boxes, and bottles as
//!   cylinders posed where the simulated sensor says they are — its `bottle_1_x_m`, …
//!   values — or where they stand at the start).
//! - `/robot_description` (`{"data": URDF}`, the form Foxglove's URDF layer reads from a
//!   topic), once.
//!
//! The schemas are Foxglove's own, published under MIT (`schemas/foxglove/`, copied from the
//! npm package `@foxglove/schemas`; a test compares them with it).

use pliant_arm::Robot;
use pliant_arm::scenario::Obstacle;
use pliant_runtime::frame::FrameLayout;
use pliant_sdk::Message as _;
use serde_json::{Value, json};

/// Foxglove's JSON schema of `foxglove.FrameTransforms` (MIT, `@foxglove/schemas` 2.1.0).
pub const FRAME_TRANSFORMS_SCHEMA: &str = include_str!("../schemas/foxglove/FrameTransforms.json");
/// Foxglove's JSON schema of `foxglove.SceneUpdate` (MIT, `@foxglove/schemas` 2.1.0).
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("../schemas/foxglove/SceneUpdate.json");
/// The schema of `/robot_description`: the URDF's text.
pub const ROBOT_DESCRIPTION_SCHEMA: &str = r#"{"title":"std_msgs/String","type":"object","properties":{"data":{"type":"string"}},"required":["data"]}"#;

/// The channels of the scene: (topic, schema name, schema text).
pub const CHANNELS: [(&str, &str, &str); 3] = [
    (
        TF_TOPIC,
        "foxglove.FrameTransforms",
        FRAME_TRANSFORMS_SCHEMA,
    ),
    (SCENE_TOPIC, "foxglove.SceneUpdate", SCENE_UPDATE_SCHEMA),
    (
        ROBOT_DESCRIPTION_TOPIC,
        "std_msgs/String",
        ROBOT_DESCRIPTION_SCHEMA,
    ),
];
/// The arm's frames.
pub const TF_TOPIC: &str = "/tf";
/// The markers.
pub const SCENE_TOPIC: &str = "/scene";
/// The URDF.
pub const ROBOT_DESCRIPTION_TOPIC: &str = "/robot_description";

/// The markers are sent at most this often, in pipeline time [ns] (50 Hz).
pub const SCENE_PERIOD_NS: u64 = 20_000_000;
/// The wrench arrow's length per newton [m/N] (20 N: 0.4 m), capped at [`ARROW_MAX_M`].
pub const ARROW_M_PER_N: f64 = 0.02;
/// The longest wrench arrow [m].
pub const ARROW_MAX_M: f64 = 0.5;

/// The arm and the world of one pipeline, as the scene draws them.
#[derive(Debug, Clone)]
pub struct World {
    /// The arm.
    pub robot: Robot,
    /// Its URDF (written from the description).
    pub urdf: String,
    /// The scenario's obstacles (none without a scenario).
    pub obstacles: Vec<Obstacle>,
}

impl World {
    /// The world of `plan`: its robot description and the scenario its `scenario` variable
    /// names; `None` for a pipeline without a robot description (nothing to draw), and why.
    pub fn of_plan(plan: &pliant_runtime::graph::Plan) -> Result<World, String> {
        let described = plan.robot.as_ref().ok_or(
            "the pipeline names no robot description (`robot: Some(\"robots/….ron\")`): no 3-D scene",
        )?;
        let robot = Robot::parse(&described.text, &plan.file.config.limits)
            .map_err(|e| format!("the robot description {}: {}", described.path, e.message))?;
        let scenario = plan
            .file
            .config
            .vars
            .iter()
            .rev()
            .find(|(k, _)| k == "scenario")
            .map(|(_, v)| v.clone());
        let obstacles = match scenario {
            Some(path) => pliant_arm::scenario::Scenario::load(&path)
                .map(|s| s.obstacles)
                .unwrap_or_default(),
            None => Vec::new(),
        };
        Ok(World {
            urdf: pliant_arm::urdf::urdf(&robot),
            robot,
            obstacles,
        })
    }
}

/// Where, in one group's frame, the ports the scene reads lie (slot indices).
#[derive(Debug, Default, Clone)]
struct Ports {
    joints: Option<usize>,
    wrenches: Vec<usize>,
    target: Option<usize>,
    detour: Option<usize>,
    reference: Option<usize>,
    /// The values slot that says where the bottles are (`bottle_1_x_m`, …; the simulated
    /// sensor's).
    bottles: Option<usize>,
}

impl Ports {
    fn of(layout: &FrameLayout) -> Ports {
        let mut p = Ports::default();
        for (k, s) in layout.slots.iter().enumerate() {
            let is = |id: u64| s.type_id == id;
            if is(pliant_sdk::JointState::TYPE_ID) {
                p.joints.get_or_insert(k);
            } else if is(pliant_sdk::Wrench::TYPE_ID) {
                p.wrenches.push(k);
            } else if is(pliant_sdk::CartesianTarget::TYPE_ID) {
                p.target.get_or_insert(k);
            } else if is(pliant_sdk::DetourProposal::TYPE_ID) {
                p.detour.get_or_insert(k);
            } else if is(pliant_sdk::WristReference::TYPE_ID) {
                p.reference.get_or_insert(k);
            } else if s.type_id == pliant_runtime::frame::STAGE_VALUES_TYPE_ID
                && s.value_names.iter().any(|n| n == "bottle_1_x_m")
            {
                p.bottles.get_or_insert(k);
            }
        }
        p
    }
}

/// The latest values the markers show, from whichever group writes them.
#[derive(Debug, Default, Clone, Copy)]
struct Latest {
    wrench: Option<[f64; 3]>,
    target: Option<[f64; 3]>,
    detour: Option<Option<[f64; 3]>>,
    reference: Option<[f64; 3]>,
    /// Bottles 1 and 2: the centre and axis of each, as last said.
    bottles: [Option<([f64; 3], [f64; 3])>; 2],
}

/// Which of the scene's messages a frame should make (what nobody reads is not made).
#[derive(Debug, Clone, Copy)]
pub struct Wanted {
    /// `/tf`.
    pub tf: bool,
    /// `/scene`.
    pub scene: bool,
    /// `/robot_description` (once).
    pub robot_description: bool,
}

impl Wanted {
    /// Every message (a recording).
    pub const ALL: Wanted = Wanted {
        tf: true,
        scene: true,
        robot_description: true,
    };
}

/// What one frame adds to the scene.
#[derive(Debug, Default)]
pub struct SceneMessages {
    /// `/tf`, when the frame carried fresh joints.
    pub tf: Option<Value>,
    /// `/scene`, when its period has passed.
    pub scene: Option<Value>,
    /// `/robot_description`, with the first frame.
    pub robot_description: Option<Value>,
    /// The fresh joints [rad] the frames are made from (for another encoding of `/tf`).
    pub joints: Option<[f64; 4]>,
}

/// The scene of one pipeline, fed the frames of its groups.
#[derive(Debug)]
pub struct Scene {
    world: World,
    ports: Vec<Ports>,
    latest: Latest,
    last_scene_ns: Option<u64>,
    described: bool,
}

impl Scene {
    /// The scene of `world` over the groups of `layouts` (in the order frames are given).
    pub fn new(world: World, layouts: &[&FrameLayout]) -> Scene {
        Scene {
            world,
            ports: layouts.iter().map(|l| Ports::of(l)).collect(),
            latest: Latest::default(),
            last_scene_ns: None,
            described: false,
        }
    }

    /// The world drawn.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// What the frame of group `group` (its layout `layout`, its bytes `frame`, tick `seq` at
    /// `stamp_ns`) adds: only ports written this tick count. The messages are made only where
    /// `wanted` says (the markers' values are taken from every frame).
    pub fn on_frame(
        &mut self,
        group: usize,
        layout: &FrameLayout,
        frame: &[u8],
        (seq, stamp_ns): (u64, u64),
        wanted: Wanted,
    ) -> SceneMessages {
        let Some(ports) = self.ports.get(group) else {
            return SceneMessages::default();
        };
        let fresh = |k: usize| -> Option<&[u8]> {
            let s = &layout.slots[k];
            let at = frame.get(s.offset..s.offset + s.size)?;
            (pliant_runtime::frame::message_seq(frame, s.offset) == seq).then_some(at)
        };
        let mut out = SceneMessages::default();
        if !self.described && wanted.robot_description {
            self.described = true;
            out.robot_description = Some(json!({ "data": self.world.urdf }));
        }
        for &k in &ports.wrenches {
            if let Some(w) = fresh(k).and_then(pliant_sdk::from_bytes::<pliant_sdk::Wrench>)
                && w.frame == pliant_sdk::FrameId::Sensor as u32
                && w.force.iter().all(|f| f.is_finite())
            {
                self.latest.wrench = Some(w.force);
                break;
            }
        }
        if let Some(t) = ports
            .target
            .and_then(fresh)
            .and_then(pliant_sdk::from_bytes::<pliant_sdk::CartesianTarget>)
            && t.position.iter().all(|v| v.is_finite())
        {
            self.latest.target = Some(t.position);
        }
        if let Some(d) = ports
            .detour
            .and_then(fresh)
            .and_then(pliant_sdk::from_bytes::<pliant_sdk::DetourProposal>)
        {
            let finite = d.point.iter().all(|v| v.is_finite());
            self.latest.detour = Some((d.valid != 0 && finite).then_some(d.point));
        }
        if let Some((_, values)) = ports.bottles.and_then(|k| {
            let slot = &layout.slots[k];
            slot.read_values(frame)
                .filter(|(written, _)| *written == seq)
        }) {
            let get = |name: String| {
                values
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, v)| *v)
                    .filter(|v| v.is_finite())
            };
            for (b, pose) in self.latest.bottles.iter_mut().enumerate() {
                let n = b + 1;
                let read = |w: &str| get(format!("bottle_{n}_{w}"));
                if let (Some(x), Some(y), Some(z), Some(ax), Some(ay), Some(az)) = (
                    read("x_m"),
                    read("y_m"),
                    read("z_m"),
                    read("axis_x"),
                    read("axis_y"),
                    read("axis_z"),
                ) {
                    *pose = Some(([x, y, z], [ax, ay, az]));
                }
            }
        }
        if let Some(r) = ports
            .reference
            .and_then(fresh)
            .and_then(pliant_sdk::from_bytes::<pliant_sdk::WristReference>)
            && r.position.iter().all(|v| v.is_finite())
        {
            self.latest.reference = Some(r.position);
        }
        let Some(j) = ports
            .joints
            .and_then(fresh)
            .and_then(pliant_sdk::from_bytes::<pliant_sdk::JointState>)
        else {
            return out;
        };
        // Joints that are not numbers make no frames (nor markers): the view keeps the last.
        if !j.position.iter().all(|v| v.is_finite()) {
            return out;
        }
        out.joints = Some(j.position);
        if wanted.tf {
            out.tf = Some(frame_transforms(&self.world.robot, &j.position, stamp_ns));
        }
        let due = self
            .last_scene_ns
            .is_none_or(|t| stamp_ns >= t.saturating_add(SCENE_PERIOD_NS) || stamp_ns < t);
        if due && wanted.scene {
            self.last_scene_ns = Some(stamp_ns);
            out.scene = Some(self.scene_update(stamp_ns));
        }
        out
    }

    fn scene_update(&self, stamp_ns: u64) -> Value {
        let l = &self.latest;
        let mut entities = Vec::new();
        let mut deletions = Vec::new();
        if let Some(f) = l.wrench {
            entities.push(entity(
                stamp_ns,
                pliant_arm::urdf::SENSOR_LINK,
                "wrench",
                |e| {
                    e.arrows.push(force_arrow(f));
                },
            ));
        }
        let marker = |id: &str, p: [f64; 3], diameter: f64, color: [f64; 4]| {
            entity(stamp_ns, pliant_arm::urdf::BASE_LINK, id, |e| {
                e.spheres
                    .push(shape(p, IDENTITY, [diameter; 3], color, false));
            })
        };
        if let Some(p) = l.target {
            entities.push(marker("target", p, 0.03, [0.1, 0.75, 0.2, 0.9]));
        }
        match l.detour {
            Some(Some(p)) => entities.push(marker("detour", p, 0.025, [1.0, 0.55, 0.0, 0.9])),
            Some(None) => {
                deletions.push(json!({"timestamp": stamp(stamp_ns), "type": 0, "id": "detour"}))
            }
            None => {}
        }
        if let Some(p) = l.reference {
            entities.push(marker("reference", p, 0.015, [0.2, 0.45, 1.0, 0.9]));
        }
        let mut bottle = 0;
        for (k, o) in self.world.obstacles.iter().enumerate() {
            let id = format!("obstacle {}", k + 1);
            let grey = [0.55, 0.55, 0.6, 0.6];
            entities.push(entity(
                stamp_ns,
                pliant_arm::urdf::BASE_LINK,
                &id,
                |e| match *o {
                    Obstacle::Sphere { center, radius, .. } => {
                        e.spheres
                            .push(shape(center, IDENTITY, [2.0 * radius; 3], grey, false));
                    }
                    Obstacle::Box { min, max, .. } => {
                        let c = [0, 1, 2].map(|i| (min[i] + max[i]) / 2.0);
                        let size = [0, 1, 2].map(|i| max[i] - min[i]);
                        e.cubes.push(shape(c, IDENTITY, size, grey, false));
                    }
                    Obstacle::Bottle {
                        base,
                        radius,
                        height,
                        ..
                    } => {
                        // Where the simulated sensor says it is now, else where it stood.
                        let said = l.bottles.get(bottle).copied().flatten();
                        bottle += 1;
                        let (c, orientation) = match said {
                            Some((centre, axis)) => (centre, axis_orientation(axis)),
                            None => ([base[0], base[1], base[2] + height / 2.0], IDENTITY),
                        };
                        e.cylinders.push(shape(
                            c,
                            orientation,
                            [2.0 * radius, 2.0 * radius, height],
                            [0.3, 0.6, 0.9, 0.7],
                            true,
                        ));
                    }
                },
            ));
        }
        json!({ "deletions": deletions, "entities": entities })
    }
}

const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

/// The orientation that turns a cylinder's z axis onto `axis`, as `[x, y, z, w]`.
fn axis_orientation(axis: [f64; 3]) -> [f64; 4] {
    let a = nalgebra::Vector3::from(axis);
    let q = nalgebra::UnitQuaternion::rotation_between(&nalgebra::Vector3::z(), &a).unwrap_or_else(
        || {
            nalgebra::UnitQuaternion::from_axis_angle(
                &nalgebra::Vector3::x_axis(),
                core::f64::consts::PI,
            )
        },
    );
    [q.i, q.j, q.k, q.w]
}

/// A `foxglove.Time`.
fn stamp(ns: u64) -> Value {
    json!({ "sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000 })
}

fn vec3(v: [f64; 3]) -> Value {
    json!({ "x": v[0], "y": v[1], "z": v[2] })
}

fn quat(q: [f64; 4]) -> Value {
    json!({ "x": q[0], "y": q[1], "z": q[2], "w": q[3] })
}

fn rgba(c: [f64; 4]) -> Value {
    json!({ "r": c[0], "g": c[1], "b": c[2], "a": c[3] })
}

/// The arm's transforms at joints `q` as one `foxglove.FrameTransforms`.
pub fn frame_transforms(robot: &Robot, q: &[f64; 4], stamp_ns: u64) -> Value {
    let transforms: Vec<Value> = pliant_arm::urdf::link_transforms(robot, q)
        .iter()
        .map(|t| {
            json!({
                "timestamp": stamp(stamp_ns),
                "parent_frame_id": t.parent,
                "child_frame_id": t.child,
                "translation": vec3(t.translation),
                "rotation": quat(t.rotation),
            })
        })
        .collect();
    json!({ "transforms": transforms })
}

/// A `foxglove.SceneEntity`'s primitives, filled by the caller.
#[derive(Default)]
struct Primitives {
    arrows: Vec<Value>,
    cubes: Vec<Value>,
    spheres: Vec<Value>,
    cylinders: Vec<Value>,
}

/// A `foxglove.SceneEntity` in `frame`, forever (until replaced by the next of its `id`).
fn entity(stamp_ns: u64, frame: &str, id: &str, fill: impl FnOnce(&mut Primitives)) -> Value {
    let mut p = Primitives::default();
    fill(&mut p);
    json!({
        "timestamp": stamp(stamp_ns),
        "frame_id": frame,
        "id": id,
        "lifetime": { "sec": 0, "nsec": 0 },
        "frame_locked": true,
        "metadata": [],
        "arrows": p.arrows,
        "cubes": p.cubes,
        "spheres": p.spheres,
        "cylinders": p.cylinders,
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    })
}

/// A sphere or cube primitive, or (`cylinder`) a cylinder's.
fn shape(
    position: [f64; 3],
    orientation: [f64; 4],
    size: [f64; 3],
    color: [f64; 4],
    cylinder: bool,
) -> Value {
    let mut v = json!({
        "pose": { "position": vec3(position), "orientation": quat(orientation) },
        "size": vec3(size),
        "color": rgba(color),
    });
    if cylinder {
        v["bottom_scale"] = json!(1.0);
        v["top_scale"] = json!(1.0);
    }
    v
}

/// The force `f` [N] as an arrow from the sensor's origin (an arrow points along its pose's x).
fn force_arrow(f: [f64; 3]) -> Value {
    let force = nalgebra::Vector3::from(f);
    let n = force.norm();
    let length = (n * ARROW_M_PER_N).min(ARROW_MAX_M);
    let q = if n < 1e-9 {
        nalgebra::UnitQuaternion::identity()
    } else {
        nalgebra::UnitQuaternion::rotation_between(&nalgebra::Vector3::x(), &force).unwrap_or_else(
            || {
                nalgebra::UnitQuaternion::from_axis_angle(
                    &nalgebra::Vector3::z_axis(),
                    core::f64::consts::PI,
                )
            },
        )
    };
    let head = (0.25 * length).min(0.04);
    json!({
        "pose": { "position": vec3([0.0; 3]), "orientation": quat([q.i, q.j, q.k, q.w]) },
        "shaft_length": (length - head).max(0.0),
        "shaft_diameter": 0.008,
        "head_length": head,
        "head_diameter": 0.02,
        "color": rgba([0.9, 0.1, 0.1, 1.0]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_force_arrow_points_along_the_force_and_grows_with_it() {
        let a = force_arrow([0.0, 0.0, -10.0]);
        let q = &a["pose"]["orientation"];
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q["w"].as_f64().unwrap(),
            q["x"].as_f64().unwrap(),
            q["y"].as_f64().unwrap(),
            q["z"].as_f64().unwrap(),
        ));
        let along = q * nalgebra::Vector3::x();
        assert!((along - nalgebra::Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        let total = a["shaft_length"].as_f64().unwrap() + a["head_length"].as_f64().unwrap();
        assert!((total - 10.0 * ARROW_M_PER_N).abs() < 1e-12);
        let opposite = force_arrow([-3.0, 0.0, 0.0]);
        assert!(opposite["pose"]["orientation"]["z"].as_f64().unwrap().abs() > 0.99);
    }

    /// A frame of one group with the ports the scene reads: tick `seq` at `stamp_ns`.
    struct Frame {
        layout: FrameLayout,
        bytes: Vec<u8>,
    }

    impl Frame {
        fn new() -> Frame {
            fn slot<T: pliant_sdk::Message>(
                stage: &str,
                port: &str,
            ) -> pliant_runtime::frame::PortSlot {
                pliant_runtime::frame::PortSlot {
                    stage: stage.into(),
                    port: port.into(),
                    type_id: T::TYPE_ID,
                    type_name: T::TYPE_NAME.into(),
                    offset: 0,
                    size: core::mem::size_of::<T>(),
                    injectable: false,
                    value_names: Vec::new(),
                }
            }
            let layout = FrameLayout::new(
                "t",
                "main",
                vec![
                    slot::<pliant_sdk::JointState>("drive", "joint_state"),
                    slot::<pliant_sdk::Wrench>("calibration", "wrench"),
                    slot::<pliant_sdk::CartesianTarget>("targets", "target"),
                    slot::<pliant_sdk::DetourProposal>("detour", "proposal"),
                    slot::<pliant_sdk::WristReference>("safety", "reference"),
                ],
            );
            let bytes = vec![0u8; layout.words * 8];
            Frame { layout, bytes }
        }

        fn put<T: pliant_sdk::Message>(&mut self, k: usize, value: T) {
            let at = self.layout.slots[k].offset;
            let b = pliant_sdk::as_bytes(&value);
            self.bytes[at..at + b.len()].copy_from_slice(b);
        }

        /// Every port written at tick `seq`, finite or with NaN in each (`nan`).
        fn tick(&mut self, seq: u64, nan: bool) {
            let header = pliant_sdk::Header {
                seq,
                stamp_ns: seq * 30_000_000,
            };
            let x = |v: f64| if nan { f64::NAN } else { v };
            self.put(
                0,
                pliant_sdk::JointState {
                    header,
                    position: [0.1, x(0.2), 0.3, 0.4],
                    ..Default::default()
                },
            );
            self.put(
                1,
                pliant_sdk::Wrench {
                    header,
                    force: [x(1.0), 2.0, 3.0],
                    frame: pliant_sdk::FrameId::Sensor as u32,
                    ..Default::default()
                },
            );
            self.put(
                2,
                pliant_sdk::CartesianTarget {
                    header,
                    position: [x(0.3), -0.1, -0.2],
                    id: 1,
                    ..Default::default()
                },
            );
            self.put(
                3,
                pliant_sdk::DetourProposal {
                    header,
                    point: [x(0.2), 0.0, -0.3],
                    valid: 1,
                    ..Default::default()
                },
            );
            self.put(
                4,
                pliant_sdk::WristReference {
                    header,
                    position: [x(0.25), -0.05, -0.25],
                    ..Default::default()
                },
            );
        }
    }

    fn entity<'v>(scene: &'v Value, id: &str) -> Option<&'v Value> {
        scene["entities"].as_array()?.iter().find(|e| e["id"] == id)
    }

    /// A port that is not finite is not drawn: the last good value stays (the detour point,
    /// when not finite, is deleted), and joints that are not finite make no `/tf`.
    #[test]
    fn values_that_are_not_finite_are_never_drawn_and_the_last_good_ones_stay() {
        let robot = Robot::thesis();
        let world = World {
            urdf: pliant_arm::urdf::urdf(&robot),
            robot,
            obstacles: Vec::new(),
        };
        let mut f = Frame::new();
        let mut scene = Scene::new(world, &[&f.layout]);
        f.tick(1, false);
        let good = scene.on_frame(0, &f.layout, &f.bytes, (1, 30_000_000), Wanted::ALL);
        assert!(good.tf.is_some());
        let s = good.scene.expect("the first scene");
        for id in ["wrench", "target", "detour", "reference"] {
            assert!(entity(&s, id).is_some(), "{id} drawn: {s}");
        }
        f.tick(2, true);
        let bad = scene.on_frame(0, &f.layout, &f.bytes, (2, 60_000_000), Wanted::ALL);
        assert!(
            bad.tf.is_none() && bad.joints.is_none() && bad.scene.is_none(),
            "NaN joints: no frames"
        );
        // Good joints again, every marker NaN this tick: the last good markers are drawn.
        f.tick(3, true);
        f.put(
            0,
            pliant_sdk::JointState {
                header: pliant_sdk::Header {
                    seq: 3,
                    stamp_ns: 90_000_000,
                },
                position: [0.1, 0.2, 0.3, 0.4],
                ..Default::default()
            },
        );
        let kept = scene.on_frame(0, &f.layout, &f.bytes, (3, 90_000_000), Wanted::ALL);
        let s = kept.scene.expect("a scene");
        let text = s.to_string();
        assert!(!text.contains("NaN") && !text.contains("null"), "{text}");
        let at = |id: &str| {
            entity(&s, id).map(|e| e["spheres"][0]["pose"]["position"]["x"].as_f64().unwrap())
        };
        assert_eq!(at("target"), Some(0.3));
        assert_eq!(at("reference"), Some(0.25));
        assert!(
            entity(&s, "detour").is_none(),
            "a detour point that is not finite is not drawn"
        );
        assert!(
            s["deletions"]
                .as_array()
                .unwrap()
                .iter()
                .any(|d| d["id"] == "detour"),
            "{s}"
        );
        let arrow = &entity(&s, "wrench").expect("the last good wrench")["arrows"][0];
        assert!(arrow["shaft_length"].as_f64().unwrap().is_finite());
    }
}
