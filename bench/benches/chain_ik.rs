//! IK of any arm from its URDF (pliant-arm's chain_ik): one tick's bounded step and a solve to
//! 1e-6 m from the arm's home, on the thesis arm's URDF, the UR5e (6 axes) and the Panda
//! (7 axes), with the position task and (6, 7 axes) the pose task; and FK + Jacobian alone.
//! And what the thesis loop on such an arm (arm_thesis.ron) solves every tick, in
//! chain_safety and in chain_reference_ik each: the wrist reference 0.17 mm (0.17 m/s at
//! 1 kHz) from the last solution, the orientation held (`ChainArm::solve`, to 1e-9).
//! `cargo bench -p pliant-bench --bench chain_ik`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pliant_arm::chain::Chain;
use pliant_arm::chain_ik::{IkSettings, IkTarget, solve, step};
use pliant_arm::{ArmJoints, ChainArm, WristKinematics};
use pliant_bench::repo_path;

fn arm(path: &str, tip: &str) -> Chain {
    let text = std::fs::read_to_string(repo_path(path)).expect("the URDF");
    Chain::from_urdf(&text, Some(tip)).expect("a chain")
}

fn chain_ik(c: &mut Criterion) {
    let mut g = c.benchmark_group("chain_ik");
    let s = IkSettings::default();
    // Each arm's start in arm_thesis.ron (the thesis arm's: its URDF's mid-range).
    for (name, path, tip, start) in [
        ("thesis", "robots/thesis_arm.urdf", "tool", None),
        (
            "ur5e",
            "robots/ur5e.urdf",
            "flange",
            Some(&[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0][..]),
        ),
        (
            "panda",
            "robots/panda.urdf",
            "flange",
            Some(&[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785][..]),
        ),
    ] {
        let chain = arm(path, tip);
        let home: Vec<f64> = chain
            .movable()
            .map(|j| 0.5 * (j.limits.0.max(-3.0) + j.limits.1.min(3.0)))
            .collect();
        // A target 2 cm from where the arm is, as a tick of the force loop sees it.
        let q: Vec<f64> = home
            .iter()
            .enumerate()
            .map(|(k, v)| v + 0.1 * (k as f64 + 1.0).sin())
            .collect();
        let tip_pose = chain.fk(&q);
        let near = tip_pose.translation.vector + nalgebra::Vector3::new(0.02, -0.01, 0.01);
        let tasks: &[bool] = if chain.dof() >= 6 {
            &[false, true]
        } else {
            &[false]
        };
        g.bench_function(format!("{name}/fk_jacobian"), |b| {
            b.iter(|| {
                (
                    black_box(chain.fk(black_box(&q))),
                    black_box(chain.jacobian(&q)),
                )
            })
        });
        let mut held = ChainArm::new(chain.clone());
        let seed = ArmJoints::of(start.unwrap_or(&home));
        held.hold(&seed);
        let tick = held.position(&seed) + nalgebra::Vector3::new(1.2e-4, -0.8e-4, 0.8e-4);
        assert!(held.solve(&tick, &seed).is_ok());
        g.bench_function(format!("{name}/tick_solve_held"), |b| {
            b.iter(|| held.solve(black_box(&tick), black_box(&seed)).is_ok())
        });
        for &pose in tasks {
            let task = if pose { "pose" } else { "position" };
            let target = IkTarget {
                position: near,
                orientation: pose.then_some(tip_pose.rotation),
            };
            g.bench_function(format!("{name}/{task}/step"), |b| {
                b.iter(|| step(&chain, black_box(&q), &target, Some(&home), 0.001, &s))
            });
            g.bench_function(format!("{name}/{task}/solve_1e-6"), |b| {
                b.iter(|| solve(&chain, black_box(&q), &target, Some(&home), 1e-6, 500, &s).is_ok())
            });
        }
    }
    g.finish();
}

criterion_group!(benches, chain_ik);
criterion_main!(benches);
