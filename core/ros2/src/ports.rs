//! pliant's ports in ROS 2's standard types — one mapping for `pliant record --encoding ros2`
//! (MCAP with `ros2msg` schemas and `cdr` messages, which `ros2 bag` and the MCAP ROS 2 readers
//! read) and for the bridge's live topics. A `Wrench` is a `geometry_msgs/msg/WrenchStamped` in
//! `ft_sensor` or `base_link` (its frame), a `JointState` a `sensor_msgs/msg/JointState` with
//! the URDF's joint names, a `WristReference` or `CartesianTarget` a
//! `geometry_msgs/msg/PoseStamped` in `base_link` (position only: orientation the identity);
//! a `ModeReport` a `std_msgs/msg/String` holding one JSON object ([`mode_json`]);
//! `/tf` a `tf2_msgs/msg/TFMessage`, `/robot_description` a `std_msgs/msg/String`. Stamps are
//! each message's time of validity.

use crate::messages::{
    Header, JointState, PoseStamped, Ros2Message, TfMessage, Time, TransformStamped, WrenchStamped,
};
use pliant_sdk::Message as _;

/// The ROS 2 type a port of catalog type `type_id` is recorded as, if it has one.
pub fn port_type(type_id: u64) -> Option<&'static str> {
    if type_id == pliant_sdk::Wrench::TYPE_ID {
        Some(WrenchStamped::TYPE_NAME)
    } else if type_id == pliant_sdk::JointState::TYPE_ID {
        Some(JointState::TYPE_NAME)
    } else if type_id == pliant_sdk::WristReference::TYPE_ID
        || type_id == pliant_sdk::CartesianTarget::TYPE_ID
    {
        Some(PoseStamped::TYPE_NAME)
    } else if type_id == pliant_sdk::ModeReport::TYPE_ID {
        Some(STRING)
    } else {
        None
    }
}

/// `std_msgs/msg/String`.
pub const STRING: &str = "std_msgs/msg/String";

/// The safety stage's report as one line of JSON: `mode`, `event` and `refusal` by name
/// (lower case), `target_id`, `decided_id` (the target the last target event is about),
/// `collisions`, `detours`, `peak_force_n`, `target_m`, `detour_point_m` and `stamp_ns`.
pub fn mode_json(r: &pliant_sdk::ModeReport) -> String {
    let name = |n: Option<&str>, code: u32| match n {
        Some(n) => n.to_ascii_lowercase(),
        None => code.to_string(),
    };
    let num = |v: f64| {
        if v.is_finite() {
            format!("{v}")
        } else {
            "null".into()
        }
    };
    let triple = |v: &[f64; 3]| format!("[{},{},{}]", num(v[0]), num(v[1]), num(v[2]));
    format!(
        r#"{{"mode":"{}","event":"{}","refusal":"{}","target_id":{},"decided_id":{},"collisions":{},"detours":{},"peak_force_n":{},"target_m":{},"detour_point_m":{},"stamp_ns":{}}}"#,
        name(r.mode.name(), r.mode.0),
        name(r.event.name(), r.event.0),
        name(r.refusal.name(), r.refusal.0),
        r.target_id,
        r.decided_id,
        r.collisions,
        r.detours,
        num(r.peak_force),
        triple(&r.target),
        triple(&r.detour_point),
        r.header.stamp_ns
    )
}

fn header(stamp_ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_ns(stamp_ns),
        frame_id: frame.to_string(),
    }
}

/// The CDR bytes of a port's message `bytes` of catalog type `type_id`.
pub fn port_cdr(type_id: u64, bytes: &[u8]) -> Option<Vec<u8>> {
    use pliant_arm::urdf::{BASE_LINK, JOINT_NAMES, SENSOR_LINK};
    if type_id == pliant_sdk::Wrench::TYPE_ID {
        let w: pliant_sdk::Wrench = pliant_sdk::from_bytes(bytes)?;
        let frame = if w.frame == pliant_sdk::FrameId::Base as u32 {
            BASE_LINK
        } else {
            SENSOR_LINK
        };
        return Some(
            WrenchStamped {
                header: header(w.header.stamp_ns, frame),
                force: w.force,
                torque: w.torque,
            }
            .to_cdr(),
        );
    }
    if type_id == pliant_sdk::JointState::TYPE_ID {
        let j: pliant_sdk::JointState = pliant_sdk::from_bytes(bytes)?;
        return Some(
            JointState {
                header: header(j.header.stamp_ns, ""),
                name: JOINT_NAMES.map(String::from).to_vec(),
                position: j.position.to_vec(),
                velocity: j.velocity.to_vec(),
                effort: Vec::new(),
            }
            .to_cdr(),
        );
    }
    let pose = |stamp_ns: u64, position: [f64; 3]| {
        PoseStamped {
            header: header(stamp_ns, BASE_LINK),
            position,
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
        .to_cdr()
    };
    if type_id == pliant_sdk::WristReference::TYPE_ID {
        let r: pliant_sdk::WristReference = pliant_sdk::from_bytes(bytes)?;
        return Some(pose(r.header.stamp_ns, r.position));
    }
    if type_id == pliant_sdk::CartesianTarget::TYPE_ID {
        let t: pliant_sdk::CartesianTarget = pliant_sdk::from_bytes(bytes)?;
        return Some(pose(t.header.stamp_ns, t.position));
    }
    if type_id == pliant_sdk::ModeReport::TYPE_ID {
        let r: pliant_sdk::ModeReport = pliant_sdk::from_bytes(bytes)?;
        return Some(string_cdr(&mode_json(&r)));
    }
    None
}

/// The arm's frames at joints `q` as a `tf2_msgs/msg/TFMessage`.
pub fn tf_cdr(robot: &pliant_arm::Robot, q: &[f64; 4], stamp_ns: u64) -> Vec<u8> {
    TfMessage {
        transforms: pliant_arm::urdf::link_transforms(robot, q)
            .iter()
            .map(|t| TransformStamped {
                header: header(stamp_ns, t.parent),
                child_frame_id: t.child.to_string(),
                translation: t.translation,
                rotation: t.rotation,
            })
            .collect(),
    }
    .to_cdr()
}

/// A `std_msgs/msg/String`.
pub fn string_cdr(text: &str) -> Vec<u8> {
    let mut w = crate::cdr::CdrWriter::new();
    w.string(text);
    w.finish()
}
