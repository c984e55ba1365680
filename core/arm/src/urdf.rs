//! The arm as a URDF: the kinematic chain of a [`Robot`] description as URDF joints and links,
//! the file written from it ([`urdf`]), and each joint's transform at given joint angles
//! ([`link_transforms`], what a recording's `/tf` carries).
//!
//! The RON description stays the one source: `robots/thesis_arm.urdf` is written from
//! `robots/thesis_arm.ron` by `pliant urdf robots/thesis_arm.ron --out robots/thesis_arm.urdf`,
//! and a test fails when the checked-in file is not what this module writes (it also parses the
//! file with a URDF parser and compares its forward kinematics with [`ArmGeometry::fk`]).
//!
//! The chain (FK 3.28, `Ry(θ1)·Rx(θ2)·Rz(θ3)·Tz(−L1)·Ry(θ4)·Tz(−L2)`): `base_link` →
//! `joint1` (θ1 about y) → `shoulder_1` → `joint2` (θ2 about x) → `shoulder_2` → `joint3` (θ3
//! about z) → `upper_arm` → `joint4` (θ4 about y, at the elbow, L1 below the shoulder) →
//! `forearm` → `wrist_joint` (fixed, L2 along the forearm) → `wrist` → `sensor_mount` (fixed,
//! the sensor's mounting roll-pitch-yaw) → `ft_sensor` → `tool_mount` (fixed, at the tool's
//! centre of gravity, or at the sensor without a tool) → `tool`. Joint limits and speeds are
//! the description's; `effort` (required by URDF, not in the description) is written as 0.
//!
//! [`ArmGeometry::fk`]: crate::ArmGeometry::fk

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::Robot;

/// One joint of the chain as URDF says it: `child`'s frame is `parent`'s moved by `xyz`,
/// turned by `rpy` (`Rz(yaw)·Ry(pitch)·Rx(roll)`), then turned about `axis` by the joint's angle.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainJoint {
    /// The joint's name (`joint1` … `joint4` for θ1 … θ4).
    pub name: &'static str,
    /// The parent link.
    pub parent: &'static str,
    /// The child link.
    pub child: &'static str,
    /// The joint frame's origin in the parent's [m].
    pub xyz: [f64; 3],
    /// The joint frame's roll, pitch, yaw in the parent's [rad].
    pub rpy: [f64; 3],
    /// For a revolute joint, its axis (unit, in the joint frame) and which θ (0…3) turns it;
    /// `None` for a fixed one.
    pub revolute: Option<([f64; 3], usize)>,
}

/// The base link: the shoulder, the frame every pose of pliant is in.
pub const BASE_LINK: &str = "base_link";
/// The link of the wrist force/torque sensor (its measuring frame).
pub const SENSOR_LINK: &str = "ft_sensor";
/// The last link: the tool (at its centre of gravity; at the sensor without a tool).
pub const TOOL_LINK: &str = "tool";

/// The chain of `robot`, base to tool.
pub fn chain(robot: &Robot) -> [ChainJoint; 7] {
    let g = &robot.geometry;
    let tool = robot.tool.map_or([0.0; 3], |t| t.cog);
    let j = |name, parent, child, xyz, rpy, revolute| ChainJoint {
        name,
        parent,
        child,
        xyz,
        rpy,
        revolute,
    };
    let zero = [0.0; 3];
    [
        j(
            "joint1",
            BASE_LINK,
            "shoulder_1",
            zero,
            zero,
            Some(([0.0, 1.0, 0.0], 0)),
        ),
        j(
            "joint2",
            "shoulder_1",
            "shoulder_2",
            zero,
            zero,
            Some(([1.0, 0.0, 0.0], 1)),
        ),
        j(
            "joint3",
            "shoulder_2",
            "upper_arm",
            zero,
            zero,
            Some(([0.0, 0.0, 1.0], 2)),
        ),
        j(
            "joint4",
            "upper_arm",
            "forearm",
            [0.0, 0.0, -g.upper_arm],
            zero,
            Some(([0.0, 1.0, 0.0], 3)),
        ),
        j(
            "wrist_joint",
            "forearm",
            "wrist",
            [0.0, 0.0, -g.forearm],
            zero,
            None,
        ),
        j(
            "sensor_mount",
            "wrist",
            SENSOR_LINK,
            zero,
            robot.sensor.mounting_rpy,
            None,
        ),
        j("tool_mount", SENSOR_LINK, TOOL_LINK, tool, zero, None),
    ]
}

/// The names of the four revolute joints, θ1 … θ4 (a `JointState`'s names).
pub const JOINT_NAMES: [&str; 4] = ["joint1", "joint2", "joint3", "joint4"];

/// One joint's transform at given angles: `child`'s pose in `parent`'s frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkTransform {
    /// The parent link.
    pub parent: &'static str,
    /// The child link.
    pub child: &'static str,
    /// The child's origin in the parent's frame [m].
    pub translation: [f64; 3],
    /// The child's orientation in the parent's frame, a unit quaternion `[x, y, z, w]`.
    pub rotation: [f64; 4],
}

/// Every joint's transform at joint angles `q` [rad], base to tool (what `/tf` carries).
pub fn link_transforms(robot: &Robot, q: &[f64; 4]) -> [LinkTransform; 7] {
    chain(robot).map(|c| {
        let mut r = rpy_rotation(c.rpy);
        if let Some((axis, k)) = c.revolute {
            let axis = nalgebra::Unit::new_normalize(Vector3::from(axis));
            r *= Rotation3::from_axis_angle(&axis, q[k]).into_inner();
        }
        let quat = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        LinkTransform {
            parent: c.parent,
            child: c.child,
            translation: c.xyz,
            rotation: [quat.i, quat.j, quat.k, quat.w],
        }
    })
}

/// `Rz(yaw)·Ry(pitch)·Rx(roll)`, URDF's fixed-axis roll-pitch-yaw.
fn rpy_rotation(rpy: [f64; 3]) -> Matrix3<f64> {
    crate::kinematics::mounting_rotation(rpy)
}

/// Radius [m] of the upper arm as drawn (the description has no shapes; a view only; the
/// other shapes are sized beside it).
const LINK_RADIUS_M: f64 = 0.025;

/// The URDF of `robot`: its chain, joint limits and speeds, and plain shapes to see it by
/// (cylinders along the upper arm and forearm, spheres at the shoulder and elbow, a disc for
/// the sensor). Numbers are written as Rust prints an `f64` (the shortest text that reads back
/// to the same bits), so the file is the description's numbers exactly.
pub fn urdf(robot: &Robot) -> String {
    let g = &robot.geometry;
    let mut s = String::new();
    s.push_str("<?xml version=\"1.0\"?>\n");
    s.push_str(&format!(
        "<!-- Written by `pliant urdf` from the robot description `{}` (robots/*.ron): edit that\n     file and write this one again; a test fails when the two disagree. SI units (m, rad,\n     rad/s). `effort` is not in the description and is written as 0. -->\n",
        robot.name
    ));
    s.push_str(&format!("<robot name=\"{}\">\n", xml_escape(&robot.name)));
    s.push_str("  <material name=\"arm\"><color rgba=\"0.75 0.75 0.78 1\"/></material>\n");
    s.push_str("  <material name=\"joint\"><color rgba=\"0.2 0.2 0.25 1\"/></material>\n");
    s.push_str("  <material name=\"sensor\"><color rgba=\"0.9 0.55 0.1 1\"/></material>\n");
    let sphere = |r: f64| format!("<sphere radius=\"{}\"/>", num(r));
    let cylinder =
        |len: f64, r: f64| format!("<cylinder radius=\"{}\" length=\"{}\"/>", num(r), num(len));
    let visual = |geometry: String, z: f64, material: &str| {
        format!(
            "    <visual>\n      <origin xyz=\"0 0 {}\" rpy=\"0 0 0\"/>\n      <geometry>{geometry}</geometry>\n      <material name=\"{material}\"/>\n    </visual>\n",
            num(z)
        )
    };
    let links: [(&str, String); 8] = [
        (BASE_LINK, visual(cylinder(0.02, 0.06), 0.04, "joint")),
        ("shoulder_1", String::new()),
        ("shoulder_2", visual(sphere(0.035), 0.0, "joint")),
        (
            "upper_arm",
            visual(
                cylinder(g.upper_arm, LINK_RADIUS_M),
                -g.upper_arm / 2.0,
                "arm",
            ),
        ),
        (
            "forearm",
            visual(sphere(0.03), 0.0, "joint")
                + &visual(cylinder(g.forearm, 0.02), -g.forearm / 2.0, "arm"),
        ),
        ("wrist", String::new()),
        (SENSOR_LINK, visual(cylinder(0.02, 0.035), 0.0, "sensor")),
        (TOOL_LINK, String::new()),
    ];
    for (name, visuals) in &links {
        if visuals.is_empty() {
            s.push_str(&format!("  <link name=\"{name}\"/>\n"));
        } else {
            s.push_str(&format!("  <link name=\"{name}\">\n{visuals}  </link>\n"));
        }
    }
    for c in chain(robot) {
        let kind = if c.revolute.is_some() {
            "revolute"
        } else {
            "fixed"
        };
        s.push_str(&format!("  <joint name=\"{}\" type=\"{kind}\">\n", c.name));
        s.push_str(&format!(
            "    <parent link=\"{}\"/>\n    <child link=\"{}\"/>\n",
            c.parent, c.child
        ));
        s.push_str(&format!(
            "    <origin xyz=\"{}\" rpy=\"{}\"/>\n",
            triple(c.xyz),
            triple(c.rpy)
        ));
        if let Some((axis, k)) = c.revolute {
            s.push_str(&format!("    <axis xyz=\"{}\"/>\n", triple(axis)));
            s.push_str(&format!(
                "    <limit lower=\"{}\" upper=\"{}\" velocity=\"{}\" effort=\"0\"/>\n",
                num(robot.joints.min[k]),
                num(robot.joints.max[k]),
                num(robot.joints.max_speed[k])
            ));
        }
        s.push_str("  </joint>\n");
    }
    s.push_str("</robot>\n");
    s
}

fn num(x: f64) -> String {
    // `-0` reads back as 0 and means the same here.
    if x == 0.0 { "0".into() } else { format!("{x}") }
}

fn triple(v: [f64; 3]) -> String {
    format!("{} {} {}", num(v[0]), num(v[1]), num(v[2]))
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Composes [`link_transforms`] base to `link`.
    fn pose_of(robot: &Robot, q: &[f64; 4], link: &str) -> (Vector3<f64>, Matrix3<f64>) {
        let (mut p, mut r) = (Vector3::zeros(), Matrix3::identity());
        for t in link_transforms(robot, q) {
            let [x, y, z, w] = t.rotation;
            let rot = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
            p += r * Vector3::from(t.translation);
            r *= rot.to_rotation_matrix().into_inner();
            if t.child == link {
                break;
            }
        }
        (p, r)
    }

    #[test]
    fn the_transforms_compose_to_the_wrist_and_sensor_of_the_arms_kinematics() {
        let mut robot = Robot::thesis();
        robot.sensor.mounting_rpy = [0.1, -0.2, 0.3];
        robot.tool = Some(crate::Tool {
            mass_kg: 0.5,
            cog: [0.01, 0.02, 0.05],
        });
        let mounting = crate::kinematics::mounting_rotation(robot.sensor.mounting_rpy);
        for q in [[0.0; 4], [0.3, -0.2, 1.1, 0.7], [-2.0, 1.5, -3.0, -1.2]] {
            let (p, r) = pose_of(&robot, &q, "wrist");
            let (p_ref, r_ref) = robot.geometry.wrist_pose(&q);
            assert!((p - p_ref).norm() < 1e-12, "{q:?}: {p} vs {p_ref}");
            assert!((r - r_ref).norm() < 1e-12);
            let (ps, rs) = pose_of(&robot, &q, SENSOR_LINK);
            assert!((ps - p_ref).norm() < 1e-12);
            assert!((rs - robot.geometry.sensor_orientation(&q, &mounting)).norm() < 1e-12);
            let (pt, _) = pose_of(&robot, &q, TOOL_LINK);
            assert!((pt - (p_ref + rs * Vector3::new(0.01, 0.02, 0.05))).norm() < 1e-12);
        }
    }

    #[test]
    fn the_urdf_carries_the_descriptions_numbers_exactly() {
        let robot = Robot::thesis();
        let text = urdf(&robot);
        assert!(
            text.contains("<origin xyz=\"0 0 -0.27\" rpy=\"0 0 0\"/>"),
            "{text}"
        );
        assert!(text.contains(&format!(
            "<limit lower=\"{}\" upper=\"{}\" velocity=\"{}\" effort=\"0\"/>",
            robot.joints.min[1], robot.joints.max[1], robot.joints.max_speed[1]
        )));
        assert_eq!(text.matches("type=\"revolute\"").count(), 4);
        assert_eq!(text.matches("type=\"fixed\"").count(), 3);
    }
}
