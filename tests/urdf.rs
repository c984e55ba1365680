//! The URDF of the thesis arm (`robots/thesis_arm.urdf`): written from the RON description by
//! `pliant urdf`, so never a second hand-kept copy; read back by an independent URDF parser
//! (`urdf-rs`), its chain composed here from the parsed origins and axes alone agrees with
//! pliant-arm's forward kinematics.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use pliant_tests::{pliant_bin, workspace_root};
use proptest::prelude::*;

const URDF: &str = "robots/thesis_arm.urdf";

#[test]
fn the_checked_in_urdf_is_what_pliant_urdf_writes_from_the_ron_description() {
    let out = std::process::Command::new(pliant_bin())
        .args(["urdf", "robots/thesis_arm.ron"])
        .current_dir(workspace_root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let written = String::from_utf8(out.stdout).unwrap();
    let path = workspace_root().join(URDF);
    if std::env::var_os("PLIANT_BLESS").is_some() {
        std::fs::write(&path, &written).unwrap();
    }
    let checked_in = std::fs::read_to_string(&path).unwrap();
    assert!(
        written == checked_in,
        "{URDF} is not what `pliant urdf robots/thesis_arm.ron` writes: run `cargo run -p pliant -- urdf robots/thesis_arm.ron --out {URDF}` (or PLIANT_BLESS=1 cargo test --test urdf)"
    );
}

#[test]
fn a_robot_description_that_does_not_check_is_located() {
    let dir = std::env::temp_dir().join(format!("pliant-urdf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let text = pliant_arm::THESIS_ARM_RON.replace("upper_arm: 0.270", "upper_arm: -0.270");
    let file = dir.join("arm.ron");
    std::fs::write(&file, &text).unwrap();
    let out = std::process::Command::new(pliant_bin())
        .args(["urdf", file.to_str().unwrap()])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let line = text
        .lines()
        .position(|l| l.contains("upper_arm: -0.270"))
        .unwrap()
        + 1;
    assert!(said.contains(&format!("arm.ron:{line}:")), "{said}");
    assert!(said.contains("upper_arm"), "{said}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The parsed robot as a chain base → tool: (origin xyz, origin rpy, axis if revolute).
fn parsed_chain() -> (urdf_rs::Robot, Vec<urdf_rs::Joint>) {
    let robot = urdf_rs::read_file(workspace_root().join(URDF)).expect("urdf-rs reads it");
    let mut chain = Vec::new();
    let mut link = "base_link".to_string();
    while let Some(j) = robot.joints.iter().find(|j| j.parent.link == link) {
        chain.push(j.clone());
        link = j.child.link.clone();
    }
    (robot, chain)
}

/// Poses of every link of the chain at joint angles `q`, from the parsed numbers only:
/// `T_child = T_parent · Trans(xyz) · RPY(r, p, y) · Rot(axis, q)`.
fn poses(chain: &[urdf_rs::Joint], q: &[f64; 4]) -> Vec<(String, Vector3<f64>, Matrix3<f64>)> {
    let (mut p, mut r) = (Vector3::zeros(), Matrix3::identity());
    let mut k = 0;
    let mut out = Vec::new();
    for j in chain {
        let xyz = Vector3::new(j.origin.xyz[0], j.origin.xyz[1], j.origin.xyz[2]);
        let rpy = j.origin.rpy;
        p += r * xyz;
        r *= Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).into_inner();
        if matches!(j.joint_type, urdf_rs::JointType::Revolute) {
            let axis =
                Unit::new_normalize(Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]));
            r *= Rotation3::from_axis_angle(&axis, q[k]).into_inner();
            k += 1;
        }
        out.push((j.child.link.clone(), p, r));
    }
    out
}

#[test]
fn the_urdf_has_the_descriptions_joints_limits_and_speeds() {
    let (robot, chain) = parsed_chain();
    let arm = pliant_arm::Robot::thesis();
    assert_eq!(robot.name, "thesis_arm");
    let revolute: Vec<&urdf_rs::Joint> = chain
        .iter()
        .filter(|j| matches!(j.joint_type, urdf_rs::JointType::Revolute))
        .collect();
    assert_eq!(revolute.len(), 4);
    for (k, j) in revolute.iter().enumerate() {
        assert_eq!(j.name, format!("joint{}", k + 1));
        assert_eq!(j.limit.lower, arm.joints.min[k]);
        assert_eq!(j.limit.upper, arm.joints.max[k]);
        assert_eq!(j.limit.velocity, arm.joints.max_speed[k]);
    }
    assert_eq!(chain.last().unwrap().child.link, "tool");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// The parsed chain's wrist, sensor and tool agree with pliant-arm's FK to 1e-9 m.
    #[test]
    fn the_urdfs_forward_kinematics_is_pliant_arms(
        q1 in -3.14f64..3.14, q2 in -0.52f64..2.0, q3 in -3.14f64..3.14, q4 in -1.83f64..1.83
    ) {
        let q = [q1, q2, q3, q4];
        let (_, chain) = parsed_chain();
        let arm = pliant_arm::Robot::thesis();
        let (wrist, orientation) = arm.geometry.wrist_pose(&q);
        let mounting = pliant_arm::kinematics::mounting_rotation(arm.sensor.mounting_rpy);
        let sensor = arm.geometry.sensor_orientation(&q, &mounting);
        let poses = poses(&chain, &q);
        let at = |name: &str| poses.iter().find(|(n, _, _)| n == name).cloned().unwrap();
        let (_, p_wrist, r_wrist) = at("wrist");
        prop_assert!((p_wrist - wrist).norm() < 1e-9, "{p_wrist} vs {wrist}");
        prop_assert!((r_wrist - orientation).norm() < 1e-9);
        let (_, p_sensor, r_sensor) = at("ft_sensor");
        prop_assert!((p_sensor - wrist).norm() < 1e-9);
        prop_assert!((r_sensor - sensor).norm() < 1e-9);
        let (_, p_elbow, _) = at("forearm");
        prop_assert!((p_elbow - arm.geometry.elbow(&q)).norm() < 1e-9);
        let (_, p_tool, _) = at("tool");
        prop_assert!((p_tool - wrist).norm() < 1e-9, "no tool: the tool frame is the sensor's");
    }
}
