//! Any serial arm from its URDF, in the pipeline: `arm.ron` (scripted targets → `chain_ik` →
//! `chain_sim_drive`, real plugins loaded by the runtime) on the UR5e and the Panda. Each
//! reachable target is reached — the flange, by pliant-arm's FK of the measured joints, within
//! 1e-5 m once the drives have settled, the IK's own command within 1e-6 m — no joint ever
//! beyond its range or faster than its URDF speed, and a target out of reach is refused, said,
//! and leaves the arm where it was.

use std::cell::RefCell;
use std::rc::Rc;

use pliant_arm::chain::Chain;
use pliant_runtime::frame::FrameLayout;
use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::scheduler::{self, TickObserver};
use pliant_sdk::{ArmJointCommand, ArmJointState};
use pliant_tests::{IpcPrefix, workspace_root};

#[derive(Default)]
struct Trace {
    joints: Vec<Vec<f64>>,
    commands: Vec<Vec<f64>>,
}

struct Obs(Rc<RefCell<Trace>>);

impl TickObserver for Obs {
    fn observe(&mut self, layout: &FrameLayout, frame: &[u8]) {
        let mut t = self.0.borrow_mut();
        let j: ArmJointState = layout
            .find("drive.joint_state")
            .unwrap()
            .read(frame)
            .unwrap();
        t.joints.push(j.positions().to_vec());
        let c: ArmJointCommand = layout.find("ik.command").unwrap().read(frame).unwrap();
        t.commands.push(c.position[..c.count as usize].to_vec());
    }
}

/// Runs arm.ron with `vars`; the trace and the run's events.
fn run(vars: &[(&str, &str)]) -> (Trace, Vec<String>) {
    let prefix = IpcPrefix::new();
    let vars: Vec<(String, String)> = vars
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let file = workspace_root().join("arm.ron");
    let (plan, stages) =
        pliant_runtime::check_with(file.to_str().unwrap(), &PluginSearch::from_env(), &vars)
            .unwrap_or_else(|d| panic!("{d}"));
    let trace = Rc::new(RefCell::new(Trace::default()));
    let mut options = prefix.run_options();
    options.observers.push(Box::new(Obs(trace.clone())));
    let summary = scheduler::run(&plan, stages, options).unwrap();
    assert!(
        summary
            .stages
            .iter()
            .all(|s| s.errors == 0 && s.panicked_at.is_none()),
        "{:?}",
        summary.events
    );
    (
        Rc::try_unwrap(trace).ok().unwrap().into_inner(),
        summary.events,
    )
}

fn check_arm(urdf: &str, scenario: &str, start: &str) {
    let (trace, events) = run(&[("arm", urdf), ("scenario", scenario), ("start", start)]);
    let chain = Chain::load(
        &workspace_root().join(urdf).display().to_string(),
        Some("flange"),
    )
    .unwrap();
    let s = pliant_arm::scenario::Scenario::load(
        &workspace_root().join(scenario).display().to_string(),
    )
    .unwrap();
    assert_eq!(trace.joints.len(), 12_000);
    let dt = 0.001;
    let limits: Vec<_> = chain
        .movable()
        .map(|j| (j.limits.0, j.limits.1, j.max_speed))
        .collect();
    for series in [&trace.joints, &trace.commands] {
        for w in series.windows(2).skip(2) {
            if w[0].is_empty() || w[1].is_empty() {
                continue;
            }
            for (k, (a, b)) in w[0].iter().zip(&w[1]).enumerate() {
                let (lo, hi, speed) = limits[k];
                assert!(
                    lo <= *b && *b <= hi,
                    "{urdf}: joint {k} = {b} beyond {lo} … {hi}"
                );
                assert!(
                    (b - a).abs() <= speed * dt * (1.0 + 1e-9),
                    "{urdf}: joint {k} moved {} in a tick",
                    b - a
                );
            }
        }
    }
    // Targets 1 and 2 reached by their next target's time; target 3 (out of reach) refused.
    let tip = |q: &[f64]| chain.fk(q).translation.vector;
    for (k, t) in s.targets.iter().take(2).enumerate() {
        // A few ticks before the next target is sent (trace index i is tick i + 1).
        let until = s
            .targets
            .get(k + 1)
            .map_or(12_000, |n| (n.at_s * 1000.0) as usize)
            - 10;
        let want = nalgebra::Vector3::from(t.position);
        let commanded = (tip(&trace.commands[until]) - want).norm();
        let measured = (tip(&trace.joints[until]) - want).norm();
        assert!(
            commanded <= 1e-6,
            "{urdf}: target {k}: the IK's command is {commanded} m off"
        );
        assert!(
            measured <= 1e-5,
            "{urdf}: target {k}: the flange is {measured} m off"
        );
        assert!(
            events
                .iter()
                .any(|e| e.contains(&format!("target #{} (", k + 1)) && e.contains("accepted")),
            "{urdf}: {events:?}"
        );
    }
    assert!(
        events
            .iter()
            .any(|e| e.contains("target #3 refused: 1.5 m from the base, beyond the arm's reach")),
        "{urdf}: {events:?}"
    );
    let at_refusal = tip(&trace.joints[(s.targets[2].at_s * 1000.0) as usize]);
    let at_end = tip(trace.joints.last().unwrap());
    assert!(
        (at_end - at_refusal).norm() < 1e-6,
        "{urdf}: the arm stayed where it was"
    );
}

#[test]
fn the_ur5e_reaches_its_targets_within_its_limits_and_refuses_one_out_of_reach() {
    check_arm(
        "robots/ur5e.urdf",
        "scenarios/ur5e_reach.ron",
        "[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]",
    );
}

#[test]
fn the_panda_reaches_its_targets_within_its_limits_and_refuses_one_out_of_reach() {
    check_arm(
        "robots/panda.urdf",
        "scenarios/panda_reach.ron",
        "[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]",
    );
}
