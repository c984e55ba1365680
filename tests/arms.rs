//! Any serial arm from its URDF, in the pipeline: `arm.ron` (scripted targets → `chain_ik` →
//! `chain_sim_drive`, real plugins loaded by the runtime) on the UR5e and the Panda. Each
//! reachable target is reached — the flange, by pliant-arm's FK of the measured joints, within
//! 1e-5 m once the drives have settled, the IK's own command within 1e-6 m — no joint ever
//! beyond its range or faster than its URDF speed, and a target out of reach is refused, said,
//! and leaves the arm where it was.
//!
//! And `arm_thesis.ron`, the thesis's force loop on those arms (the chain_* builds of the
//! thesis stages): on each arm's detour scenario the arm meets the obstacle, stops, detours and
//! reaches its target; on the UR5e's compliance scenario it yields to the push and comes to rest.

use std::cell::RefCell;
use std::rc::Rc;

use pliant_arm::chain::Chain;
use pliant_runtime::frame::FrameLayout;
use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::scheduler::{self, TickObserver};
use pliant_sdk::{ArmJointCommand, ArmJointState, ModeReport, SafetyEvent, SafetyMode};
use pliant_tests::{IpcPrefix, assert_success, pliant, workspace_root};

#[derive(Default)]
struct Trace {
    joints: Vec<Vec<f64>>,
    commands: Vec<Vec<f64>>,
    /// The safety stage's report per tick (arm_thesis.ron).
    modes: Vec<ModeReport>,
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
        if let Some(slot) = layout.find("safety.mode") {
            t.modes.push(slot.read(frame).unwrap());
        }
    }
}

/// Runs arm.ron with `vars`; the trace and the run's events.
fn run(vars: &[(&str, &str)]) -> (Trace, Vec<String>) {
    run_file("arm.ron", vars)
}

/// Runs pipeline `file` with `vars`; the trace and the run's events.
fn run_file(file: &str, vars: &[(&str, &str)]) -> (Trace, Vec<String>) {
    let prefix = IpcPrefix::new();
    let vars: Vec<(String, String)> = vars
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let file = workspace_root().join(file);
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

/// Every joint of `series` within its range and its URDF speed, tick to tick.
fn assert_within_limits(chain: &Chain, series: &[Vec<f64>], what: &str) {
    let limits: Vec<_> = chain
        .movable()
        .map(|j| (j.limits.0, j.limits.1, j.max_speed))
        .collect();
    for w in series.windows(2).skip(2) {
        if w[0].is_empty() || w[1].is_empty() {
            continue;
        }
        for (k, (a, b)) in w[0].iter().zip(&w[1]).enumerate() {
            let (lo, hi, speed) = limits[k];
            assert!(
                lo <= *b && *b <= hi,
                "{what}: joint {k} = {b} beyond {lo} … {hi}"
            );
            assert!(
                (b - a).abs() <= speed * 0.001 * (1.0 + 1e-9),
                "{what}: joint {k} moved {} in a tick",
                b - a
            );
        }
    }
}

/// Runs arm_thesis.ron on `urdf` from `start` on `scenario`: the trace, the run's events and
/// the arm's chain to its flange.
fn run_thesis_loop(urdf: &str, scenario: &str, start: &str) -> (Trace, Vec<String>, Chain) {
    let run_name = format!(
        "test_{}",
        scenario.trim_end_matches(".ron").replace('/', "_")
    );
    let (trace, events) = run_file(
        "arm_thesis.ron",
        &[
            ("arm", urdf),
            ("scenario", scenario),
            ("start", start),
            ("run_name", &run_name),
        ],
    );
    let chain = Chain::load(
        &workspace_root().join(urdf).display().to_string(),
        Some("flange"),
    )
    .unwrap();
    (trace, events, chain)
}

/// The thesis loop on `urdf` from `start` on detour scenario `scenario`: the target reached
/// after at least one contact and one detour, the flange there, within the limits.
fn check_detour(urdf: &str, scenario: &str, start: &str) {
    let (trace, events, chain) = run_thesis_loop(urdf, scenario, start);
    let s = pliant_arm::scenario::Scenario::load(
        &workspace_root().join(scenario).display().to_string(),
    )
    .unwrap();
    assert_within_limits(&chain, &trace.joints, urdf);
    assert_within_limits(&chain, &trace.commands, urdf);
    let happened = |e: SafetyEvent| {
        trace
            .modes
            .iter()
            .position(|m| m.event == e)
            .unwrap_or_else(|| panic!("{urdf}: no {e:?} in the run; {events:?}"))
    };
    let (contact, detour, resumed, reached) = (
        happened(SafetyEvent::CONTACT),
        happened(SafetyEvent::DETOUR),
        happened(SafetyEvent::RESUMED),
        happened(SafetyEvent::TARGET_REACHED),
    );
    assert!(
        contact < detour && detour < resumed && resumed < reached,
        "{urdf}: in that order"
    );
    let last = trace.modes.last().unwrap();
    assert!(
        last.collisions >= 1 && last.detours >= 1,
        "{urdf}: {last:?}"
    );
    assert_eq!(last.mode, SafetyMode::STANDBY, "{urdf}");
    assert!(
        last.peak_force < 20.0,
        "{urdf}: it stopped on contact: {last:?}"
    );
    let want = nalgebra::Vector3::from(s.targets[0].position);
    let at_end = chain.fk(trace.joints.last().unwrap()).translation.vector;
    assert!(
        (at_end - want).norm() < 1e-4,
        "{urdf}: the flange ends {} m off",
        (at_end - want).norm()
    );
    // The flange's orientation held: every command keeps the first measured one.
    let first = trace.joints.iter().find(|q| !q.is_empty()).unwrap();
    let held = chain.fk(first).rotation.to_rotation_matrix();
    for c in trace.commands.iter().filter(|c| !c.is_empty()) {
        let r = chain.fk(c).rotation.to_rotation_matrix();
        let turned = (r.matrix() - held.matrix()).norm();
        assert!(
            turned < 1e-7,
            "{urdf}: a command turned the flange by {turned}"
        );
    }
    // Never into the sphere beyond what its stiffness at the peak force allows.
    let Some(pliant_arm::scenario::Obstacle::Sphere {
        center,
        radius,
        stiffness,
        ..
    }) = s.obstacles.first().cloned()
    else {
        panic!("a sphere")
    };
    let deepest = trace
        .joints
        .iter()
        .filter(|q| !q.is_empty())
        .map(|q| radius - (chain.fk(q).translation.vector - nalgebra::Vector3::from(center)).norm())
        .fold(f64::MIN, f64::max);
    assert!(deepest > 0.0, "{urdf}: it touched the sphere");
    assert!(
        deepest <= last.peak_force / stiffness + 1e-3,
        "{urdf}: {deepest} m into the sphere"
    );
}

#[test]
fn on_the_ur5e_the_thesis_loop_meets_the_obstacle_detours_and_reaches_its_target() {
    check_detour(
        "robots/ur5e.urdf",
        "scenarios/ur5e_detour.ron",
        "[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]",
    );
}

#[test]
fn on_the_panda_the_thesis_loop_meets_the_obstacle_detours_and_reaches_its_target() {
    check_detour(
        "robots/panda.urdf",
        "scenarios/panda_detour.ron",
        "[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]",
    );
}

/// The thesis loop on `urdf` from `start` on compliance scenario `scenario`: standby
/// throughout, the flange yields to the push in its plane, at rest at the end.
fn check_compliance(urdf: &str, scenario: &str, start: &str) {
    let (trace, events, chain) = run_thesis_loop(urdf, scenario, start);
    assert_within_limits(&chain, &trace.joints, urdf);
    assert!(
        trace
            .modes
            .iter()
            .skip(500)
            .all(|m| m.mode == SafetyMode::STANDBY),
        "{urdf}: standby throughout: {events:?}"
    );
    let tip = |k: usize| chain.fk(&trace.joints[k]).translation.vector;
    // The push (1–6 s, 3 N around circles in x–y) moves the flange in x–y, not in z.
    let (start, pushed) = (tip(900), (1000..6000).map(tip).collect::<Vec<_>>());
    let farthest = pushed
        .iter()
        .map(|p| (p - start).xy().norm())
        .fold(0.0, f64::max);
    assert!(farthest > 0.05, "{urdf}: it yields: {farthest} m at most");
    let climbed = pushed
        .iter()
        .map(|p| (p.z - start.z).abs())
        .fold(0.0, f64::max);
    assert!(
        climbed < 0.005,
        "{urdf}: in the push's plane: {climbed} m in z"
    );
    // Let go at 6 s: at rest by the end.
    let n = trace.joints.len();
    assert!((tip(n - 1) - tip(n - 200)).norm() < 1e-5, "{urdf}: at rest");
}

#[test]
fn on_the_ur5e_the_thesis_loop_yields_to_a_push_and_comes_to_rest() {
    check_compliance(
        "robots/ur5e.urdf",
        "scenarios/ur5e_compliance.ron",
        "[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]",
    );
}

#[test]
fn on_the_panda_the_thesis_loop_yields_to_a_push_and_comes_to_rest() {
    check_compliance(
        "robots/panda.urdf",
        "scenarios/panda_compliance.ron",
        "[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]",
    );
}

/// What the thesis stages never do in the loop, they do not do on another arm either: every
/// stage of arm_thesis.ron on the UR5e, fed a recording of its detour (the target taken, the
/// contact, the detour, the arrival), makes no allocation in a step — counted by `pliant
/// bench-stage` in front of the C library's allocator, which plugins' allocations go to.
#[test]
fn on_the_ur5e_the_thesis_loops_stages_allocate_nothing_in_a_step() {
    let stages = [
        "sensor",
        "calibration",
        "frame",
        "admittance",
        "detour",
        "safety",
        "ik",
        "drive",
    ];
    assert_no_allocation(
        "arm_thesis.ron",
        &["--var", "run_name=test_arm_alloc"],
        &stages,
    );
}

/// And arm.ron's `chain_ik`, which checks a new target over ticks (target 1 arrives at
/// 0.5 s) and tracks its line, and its drive.
#[test]
fn on_the_ur5e_chain_ik_allocates_nothing_in_a_step() {
    assert_no_allocation("arm.ron", &[], &["ik", "drive"]);
}

/// Records 5 000 ticks of `file` (with `args`), then `pliant bench-stage` counts 0
/// allocations in every step of each of `stages`.
fn assert_no_allocation(file: &str, args: &[&str], stages: &[&str]) {
    let prefix = IpcPrefix::new();
    let rec = std::env::temp_dir().join(format!("pliant-alloc-{}.mcap", prefix.0));
    let mut run = vec![
        "run",
        file,
        "--ticks",
        "5000",
        "--record",
        rec.to_str().unwrap(),
    ];
    run.extend_from_slice(args);
    assert_success(&pliant(&prefix, &run));
    for &stage in stages {
        let out = pliant(
            &prefix,
            &["bench-stage", stage, rec.to_str().unwrap(), "--rounds", "1"],
        );
        assert_success(&out);
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(
            said.contains("5000 steps, 0 returned an error")
                && said.contains("allocations: 0 in 5000 steps"),
            "{stage}: {said}"
        );
    }
    std::fs::remove_file(rec).ok();
}
