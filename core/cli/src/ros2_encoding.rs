//! `pliant record --encoding ros2`: the ports ROS 2 has standard types for, and the arm's
//! frames, as `ros2msg` schemas with `cdr` messages (pliant-ros2), so that `ros2 bag` and the
//! MCAP ROS 2 readers read the recording. A `Wrench` is a `geometry_msgs/msg/WrenchStamped` in
//! `ft_sensor` or `base_link` (its frame), a `JointState` a `sensor_msgs/msg/JointState` with
//! the URDF's joint names, a `WristReference` or `CartesianTarget` a
//! `geometry_msgs/msg/PoseStamped` in `base_link` (position only: orientation the identity);
//! `/tf` a `tf2_msgs/msg/TFMessage`, `/robot_description` a `std_msgs/msg/String`. Stamps are
//! each message's time of validity.

use pliant_ros2::messages::{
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
    } else {
        None
    }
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
    let mut w = pliant_ros2::cdr::CdrWriter::new();
    w.string(text);
    w.finish()
}
