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
        let script = r#"
import site, sys, json
site.addsitedir(sys.argv[1])
import numpy as np
import pinocchio as pin
model = pin.buildModelFromUrdf(sys.argv[2])
data = model.createData()
fid = model.getFrameId('tool')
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
            .arg(&site)
            .arg(&file)
            .arg(serde_json::to_string(&qs).unwrap())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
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
