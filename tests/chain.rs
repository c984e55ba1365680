//! pliant-arm's kinematics of any serial chain from its URDF (`chain.rs`) against an
//! independent rigid-body library: Pinocchio (PyPI `pin`, installed into the target folder), on
//! the thesis arm's URDF and on random six-joint chains of revolute and prismatic joints with
//! random origins and axes — the tip's pose and the geometric Jacobian to 1e-9.

use std::process::Command;

use pliant_arm::chain::Chain;
use pliant_tests::{target_dir, workspace_root};

/// Pinocchio's folder: `pip install --target` (its compiled parts live under a `cmeel.prefix`
/// that a `.pth` file adds, so the folder is added as a site directory).
fn pinocchio() -> std::path::PathBuf {
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _once = ONCE.lock().unwrap_or_else(|p| p.into_inner());
    let dir = target_dir().join("python-pinocchio");
    let has = || {
        Command::new("python3")
            .args([
                "-c",
                "import site, sys; site.addsitedir(sys.argv[1]); import pinocchio",
            ])
            .arg(&dir)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has() {
        let out = Command::new("python3")
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--target",
            ])
            .arg(&dir)
            .arg("pin==4.1.0")
            .output()
            .expect("python3 with pip");
        assert!(
            out.status.success() && has(),
            "cannot install pin: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    dir
}

/// Pinocchio's tip pose (`p`, `R`) and frame Jacobian (`J`, LOCAL_WORLD_ALIGNED) of frame
/// `tip` of the URDF at `urdf`, at each of `qs`: `{"names": [the joints], "at": [...]}`.
fn pinocchio_at(
    site: &std::path::Path,
    urdf: &std::path::Path,
    tip: &str,
    qs: &[Vec<f64>],
) -> serde_json::Value {
    let script = r#"
import site, sys, json
site.addsitedir(sys.argv[1])
import numpy as np
import pinocchio as pin
model = pin.buildModelFromUrdf(sys.argv[2])
data = model.createData()
fid = model.getFrameId(sys.argv[4])
out = []
for q in json.loads(sys.argv[3]):
    q = np.array(q)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    m = data.oMf[fid]
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
    out.append({'p': m.translation.tolist(), 'R': m.rotation.tolist(), 'J': J.tolist()})
print(json.dumps({'names': [model.names[i] for i in range(1, model.njoints)], 'at': out}))
"#;
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(site)
        .arg(urdf)
        .arg(serde_json::to_string(qs).unwrap())
        .arg(tip)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A URDF of six joints, revolute and prismatic, with random origins, rotations and axes.
fn random_chain(seed: u64) -> String {
    let mut state = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut r = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let mut s =
        String::from("<?xml version=\"1.0\"?>\n<robot name=\"random\">\n  <link name=\"base\"/>\n");
    for k in 1..=6 {
        s.push_str(&format!("  <link name=\"l{k}\"/>\n"));
    }
    s.push_str("  <link name=\"tool\"/>\n");
    for k in 1..=6 {
        let parent = if k == 1 {
            "base".to_string()
        } else {
            format!("l{}", k - 1)
        };
        let kind = if k == 3 || k == 5 {
            "prismatic"
        } else {
            "revolute"
        };
        s.push_str(&format!(
            "  <joint name=\"j{k}\" type=\"{kind}\">\n    <parent link=\"{parent}\"/>\n    <child link=\"l{k}\"/>\n    <origin xyz=\"{} {} {}\" rpy=\"{} {} {}\"/>\n    <axis xyz=\"{} {} {}\"/>\n    <limit lower=\"-3\" upper=\"3\" velocity=\"2\" effort=\"10\"/>\n  </joint>\n",
            0.3 * r(), 0.3 * r(), 0.3 * r(), 3.0 * r(), 1.5 * r(), 3.0 * r(), r(), r(), r() + 1.5
        ));
    }
    s.push_str("  <joint name=\"flange\" type=\"fixed\">\n    <parent link=\"l6\"/>\n    <child link=\"tool\"/>\n    <origin xyz=\"0.01 0.02 0.1\" rpy=\"0.1 0.2 0.3\"/>\n  </joint>\n</robot>\n");
    s
}

#[test]
fn fk_and_jacobian_of_any_chain_agree_with_pinocchio() {
    let thesis = std::fs::read_to_string(workspace_root().join("robots/thesis_arm.urdf")).unwrap();
    let urdfs: Vec<String> = std::iter::once(thesis)
        .chain((1..=3).map(random_chain))
        .collect();
    let dir = std::env::temp_dir().join(format!("pliant-chain-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let site = pinocchio();
    for (n, urdf) in urdfs.iter().enumerate() {
        let chain = Chain::from_urdf(urdf, Some("tool")).unwrap();
        let file = dir.join(format!("chain{n}.urdf"));
        std::fs::write(&file, urdf).unwrap();
        // Joint values within ±1 (inside every limit), 20 sets.
        let qs: Vec<Vec<f64>> = (0..20)
            .map(|k| {
                (0..chain.dof())
                    .map(|i| ((k * 7 + i * 13) as f64 * 0.37).sin())
                    .collect()
            })
            .collect();
        let v = pinocchio_at(&site, &file, "tool", &qs);
        let names: Vec<String> = chain.movable().map(|j| j.name.clone()).collect();
        assert_eq!(
            v["names"],
            serde_json::json!(names),
            "chain {n}: the same joints in order"
        );
        for (q, theirs) in qs.iter().zip(v["at"].as_array().unwrap()) {
            let tip = chain.fk(q);
            let num = |x: &serde_json::Value| x.as_f64().unwrap();
            for i in 0..3 {
                assert!(
                    (tip.translation.vector[i] - num(&theirs["p"][i])).abs() < 1e-9,
                    "chain {n} at {q:?}: position"
                );
                let r = tip.rotation.to_rotation_matrix();
                for j in 0..3 {
                    assert!(
                        (r[(i, j)] - num(&theirs["R"][i][j])).abs() < 1e-9,
                        "chain {n} at {q:?}: rotation"
                    );
                }
            }
            let jac = chain.jacobian(q);
            for i in 0..6 {
                for k in 0..chain.dof() {
                    assert!(
                        (jac[(i, k)] - num(&theirs["J"][i][k])).abs() < 1e-9,
                        "chain {n} at {q:?}: J[{i}][{k}] {} vs Pinocchio's {}",
                        jac[(i, k)],
                        theirs["J"][i][k]
                    );
                }
            }
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The two arms besides the thesis arm, from their manufacturers' DH tables, and their tips.
const ARMS: [(&str, &str); 2] = [
    ("robots/ur5e.urdf", "flange"),
    ("robots/panda.urdf", "flange"),
];

fn arm(path: &str, tip: &str) -> Chain {
    let text = std::fs::read_to_string(workspace_root().join(path)).unwrap();
    Chain::from_urdf(&text, Some(tip)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Deterministic numbers in [0, 1).
struct Uniform(u64);
impl Uniform {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Joints drawn within the chain's limits (±π for a joint without).
    fn joints(&mut self, chain: &Chain) -> Vec<f64> {
        chain
            .movable()
            .map(|j| {
                let (lo, hi) = (
                    j.limits.0.max(-std::f64::consts::PI),
                    j.limits.1.min(std::f64::consts::PI),
                );
                lo + (hi - lo) * self.next()
            })
            .collect()
    }
}

/// The manufacturers' tables, composed here with nalgebra alone: UR5e standard DH
/// (Rz(q) Tz(d) Tx(a) Rx(α) per joint), Panda modified DH (Tx(a) Rx(α) Tz(d) Rz(q), then the
/// flange's Tz(0.107)).
fn dh_tip(arm: &str, q: &[f64]) -> nalgebra::Isometry3<f64> {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use std::f64::consts::FRAC_PI_2 as H;
    let rz = |t: f64| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), t);
    let rx = |t: f64| UnitQuaternion::from_axis_angle(&Vector3::x_axis(), t);
    let tr = |x: f64, y: f64, z: f64| {
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::identity())
    };
    let rot = |r: UnitQuaternion<f64>| Isometry3::from_parts(Translation3::identity(), r);
    let mut t = Isometry3::identity();
    if arm.contains("ur5e") {
        let a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
        let d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
        let al = [H, 0.0, 0.0, H, -H, 0.0];
        for i in 0..6 {
            t = t * rot(rz(q[i])) * tr(0.0, 0.0, d[i]) * tr(a[i], 0.0, 0.0) * rot(rx(al[i]));
        }
    } else {
        let a = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088];
        let d = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0];
        let al = [0.0, -H, H, H, -H, H, H];
        for i in 0..7 {
            t = t * tr(a[i], 0.0, 0.0) * rot(rx(al[i])) * tr(0.0, 0.0, d[i]) * rot(rz(q[i]));
        }
        t *= tr(0.0, 0.0, 0.107);
    }
    t
}

#[test]
fn the_ur5e_and_panda_urdfs_are_their_manufacturers_dh_tables() {
    let mut u = Uniform(7);
    for (path, tip) in ARMS {
        let chain = arm(path, tip);
        assert_eq!(
            chain.dof(),
            if path.contains("ur5e") { 6 } else { 7 },
            "{path}"
        );
        for _ in 0..500 {
            let q = u.joints(&chain);
            let (ours, theirs) = (chain.fk(&q), dh_tip(path, &q));
            assert!(
                (ours.translation.vector - theirs.translation.vector).norm() < 1e-12,
                "{path} at {q:?}"
            );
            assert!(
                ours.rotation.angle_to(&theirs.rotation) < 1e-12,
                "{path} at {q:?}"
            );
        }
    }
    // The published limits and speeds.
    let panda = arm("robots/panda.urdf", "flange");
    let j4 = panda.movable().nth(3).unwrap();
    assert_eq!((j4.limits, j4.max_speed), ((-3.0718, -0.0698), 2.175));
    let ur = arm("robots/ur5e.urdf", "flange");
    let elbow = ur.movable().nth(2).unwrap();
    assert_eq!(elbow.limits, (-std::f64::consts::PI, std::f64::consts::PI));
}

#[test]
fn ur5e_and_panda_fk_and_jacobian_agree_with_pinocchio() {
    let site = pinocchio();
    let mut u = Uniform(11);
    for (path, tip) in ARMS {
        let chain = arm(path, tip);
        let qs: Vec<Vec<f64>> = (0..20).map(|_| u.joints(&chain)).collect();
        let v = pinocchio_at(&site, &workspace_root().join(path), tip, &qs)["at"].clone();
        let num = |x: &serde_json::Value| x.as_f64().unwrap();
        for (q, theirs) in qs.iter().zip(v.as_array().unwrap()) {
            let t = chain.fk(q);
            let r = t.rotation.to_rotation_matrix();
            let jac = chain.jacobian(q);
            for i in 0..3 {
                assert!(
                    (t.translation.vector[i] - num(&theirs["p"][i])).abs() < 1e-9,
                    "{path} {q:?}"
                );
                for j in 0..3 {
                    assert!(
                        (r[(i, j)] - num(&theirs["R"][i][j])).abs() < 1e-9,
                        "{path} {q:?}"
                    );
                }
            }
            for i in 0..6 {
                for k in 0..chain.dof() {
                    assert!(
                        (jac[(i, k)] - num(&theirs["J"][i][k])).abs() < 1e-9,
                        "{path} {q:?} J[{i}][{k}]"
                    );
                }
            }
        }
    }
}

/// IK of each arm (the thesis arm's URDF, UR5e, Panda): random reachable targets — the tip of
/// random joints within the limits — reached within 1e-6 m (position task) and 1e-6 m and rad
/// (pose task, the 6- and 7-axis arms) from the arm's home posture, every iterate within the
/// limits; a target out of reach ends within the limits, said as unreached.
#[test]
fn ik_reaches_random_reachable_targets_within_the_limits() {
    use pliant_arm::chain_ik::{IkSettings, IkTarget, solve, within_limits};
    let thesis = std::fs::read_to_string(workspace_root().join("robots/thesis_arm.urdf")).unwrap();
    let arms = [
        ("thesis", Chain::from_urdf(&thesis, Some("tool")).unwrap()),
        ("ur5e", arm(ARMS[0].0, ARMS[0].1)),
        ("panda", arm(ARMS[1].0, ARMS[1].1)),
    ];
    let s = IkSettings::default();
    let mut u = Uniform(3);
    for (name, chain) in &arms {
        // Home: the middle of each joint's range (±π clipped).
        let home: Vec<f64> = chain
            .movable()
            .map(|j| 0.5 * (j.limits.0.max(-3.0) + j.limits.1.min(3.0)))
            .collect();
        let tasks: &[bool] = if chain.dof() >= 6 {
            &[false, true]
        } else {
            &[false]
        };
        for &pose in tasks {
            let mut restarts = 0;
            for n in 0..100 {
                let q_true = u.joints(chain);
                let tip = chain.fk(&q_true);
                let target = IkTarget {
                    position: tip.translation.vector,
                    orientation: pose.then_some(tip.rotation),
                };
                // From home; a target the descent does not reach from there (a joint held at
                // its limit on the way: a local minimum) is tried from up to nine random
                // starts, as KDL's and TRAC-IK's users do; the count is reported.
                let mut found = None;
                for start in 0..10 {
                    let q0 = if start == 0 {
                        home.clone()
                    } else {
                        u.joints(chain)
                    };
                    match solve(chain, &q0, &target, Some(&home), 1e-6, 500, &s) {
                        Ok(q) => {
                            found = Some(q);
                            break;
                        }
                        Err(e) => {
                            assert!(within_limits(chain, &e.q), "{name}: {e}");
                            restarts += 1;
                        }
                    }
                }
                let q = found.unwrap_or_else(|| {
                    panic!(
                        "{name} (pose {pose}) target {n} at {:?}: not reached",
                        target.position
                    )
                });
                assert!(within_limits(chain, &q), "{name}: {q:?}");
                let got = chain.fk(&q);
                assert!(
                    (got.translation.vector - target.position).norm() <= 1e-6,
                    "{name} {n}"
                );
                if pose {
                    assert!(got.rotation.angle_to(&tip.rotation) <= 1e-6, "{name} {n}");
                }
            }
            eprintln!("{name} (pose task: {pose}): 100 targets reached, {restarts} restarts");
        }
        let far = IkTarget {
            position: nalgebra::Vector3::new(5.0, 0.0, 0.0),
            orientation: None,
        };
        let e = solve(chain, &home, &far, Some(&home), 1e-6, 200, &s).unwrap_err();
        assert!(
            within_limits(chain, &e.q) && e.position_error > 3.0,
            "{name}: {e}"
        );
        assert!(e.to_string().contains("not reached"));
    }
}

/// A tick of IK never moves a joint faster than its speed limit, nor past a limit, whatever the
/// target (near, far, out of reach, behind the base) and wherever the arm starts.
#[test]
fn an_ik_step_is_bounded_by_the_speed_limits_and_the_joint_limits() {
    use pliant_arm::chain_ik::{IkSettings, IkTarget, step, within_limits};
    let s = IkSettings::default();
    let mut u = Uniform(5);
    let dt = 0.001;
    for (path, tip) in ARMS {
        let chain = arm(path, tip);
        for _ in 0..300 {
            let mut q = u.joints(&chain);
            let target = IkTarget {
                position: nalgebra::Vector3::new(
                    4.0 * u.next() - 2.0,
                    4.0 * u.next() - 2.0,
                    4.0 * u.next() - 2.0,
                ),
                orientation: (u.next() < 0.5).then(|| {
                    nalgebra::UnitQuaternion::from_euler_angles(u.next(), u.next(), u.next())
                }),
            };
            for _ in 0..20 {
                let next = step(&chain, &q, &target, Some(&q.clone()), dt, &s);
                for (j, (a, b)) in chain.movable().zip(q.iter().zip(&next)) {
                    assert!(
                        (b - a).abs() <= j.max_speed * dt * (1.0 + 1e-12),
                        "{path}: {} moved {} in one tick",
                        j.name,
                        b - a
                    );
                    assert!(b.is_finite());
                }
                assert!(within_limits(&chain, &next), "{path}: {next:?}");
                q = next;
            }
        }
    }
}

/// Tick by tick, as the force loop would run it: from where the arm is, a target 5 cm away is
/// reached within 1e-6 m (and 1e-6 rad for a pose) by bounded steps at 1 kHz, each within the
/// speed limits, on the UR5e and the Panda.
#[test]
fn ik_steps_at_1_khz_track_a_nearby_target_to_1e_6() {
    use pliant_arm::chain_ik::{IkSettings, IkTarget, step, within_limits};
    let s = IkSettings::default();
    let mut u = Uniform(17);
    for (path, tip) in ARMS {
        let chain = arm(path, tip);
        let mut ticks_needed = Vec::new();
        for n in 0..20 {
            // A reachable target: the tip of joints a little away from the start.
            let q_start: Vec<f64> = chain
                .movable()
                .map(|j| {
                    let (lo, hi) = (j.limits.0.max(-2.5), j.limits.1.min(2.5));
                    lo + 0.2 * (hi - lo) + 0.6 * (hi - lo) * u.next()
                })
                .collect();
            let q_goal: Vec<f64> = q_start
                .iter()
                .map(|v| v + 0.08 * (u.next() - 0.5))
                .collect();
            let goal = chain.fk(&q_goal);
            let pose = n % 2 == 1;
            let target = IkTarget {
                position: goal.translation.vector,
                orientation: pose.then_some(goal.rotation),
            };
            let mut q = q_start.clone();
            let mut reached = None;
            for tick in 0..3000 {
                let next = step(&chain, &q, &target, Some(&q_start), 0.001, &s);
                for (j, (a, b)) in chain.movable().zip(q.iter().zip(&next)) {
                    assert!((b - a).abs() <= j.max_speed * 0.001 * (1.0 + 1e-12));
                }
                q = next;
                assert!(within_limits(&chain, &q));
                let t = chain.fk(&q);
                if (t.translation.vector - target.position).norm() <= 1e-6
                    && (!pose || t.rotation.angle_to(&goal.rotation) <= 1e-6)
                {
                    reached = Some(tick + 1);
                    break;
                }
            }
            ticks_needed.push(
                reached.unwrap_or_else(|| {
                    panic!("{path}: target {n} (pose {pose}) not reached in 3 s")
                }),
            );
        }
        eprintln!("{path}: ticks to 1e-6 {ticks_needed:?}");
    }
}
