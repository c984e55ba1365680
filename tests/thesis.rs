//! The thesis loop end to end in simulation: compliance, detours, faults, bad targets,
//! swapping a stage by editing the pipeline text only.

use pliant_sdk::{SafetyEvent, SafetyMode};
use pliant_tests::thesis::{assert_no_jump, assert_no_jump_at, run};

#[test]
fn compliance_the_wrist_follows_the_push_and_comes_to_rest() {
    let (t, summary) = run("scenarios/compliance_circles.ron", |s| s);
    assert_no_jump(&t);
    let r = &t.reference;
    // The push starts at 1.0 s along +x: the wrist moves in +x at about F/B.
    let dx = r[1300][0] - r[1000][0];
    assert!(
        dx > 0.01 && dx < 0.3 * (3.0 - 0.3) / 20.0 * 1.2,
        "moved {dx} m in 0.3 s"
    );
    // Three circles: back near the start after the push, and at rest at the end.
    let end = r.len() - 1;
    let still =
        ((r[end][0] - r[end - 500][0]).powi(2) + (r[end][1] - r[end - 500][1]).powi(2)).sqrt();
    assert!(still < 1e-4, "still moving at the end: {still}");
    assert!(
        t.modes
            .iter()
            .skip(500)
            .all(|m| m.mode == SafetyMode::STANDBY),
        "stays in standby"
    );
    assert!(summary.contains("path_length_m"));
}

fn reached(summary: &str) -> (u32, u32) {
    let line = summary
        .lines()
        .find(|l| l.starts_with("target 1"))
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(line.contains(": reached after"), "{line}");
    let num = |key: &str| {
        line.split(key)
            .nth(1)
            .unwrap()
            .trim()
            .split([',', ' '])
            .next()
            .unwrap()
            .parse::<u32>()
            .unwrap()
    };
    (num("collisions "), num("detours "))
}

#[test]
fn detour_scenarios_reach_their_targets_with_a_detour_after_every_contact() {
    for s in ["detour_1", "detour_2", "detour_3"] {
        let (t, summary) = run(&format!("scenarios/{s}.ron"), |s| s);
        assert_no_jump(&t);
        let (collisions, detours) = reached(&summary);
        assert!(
            (1..=12).contains(&collisions),
            "{s}: {collisions} collisions"
        );
        assert_eq!(
            collisions, detours,
            "{s}: every contact is followed by a detour"
        );
    }
}

#[test]
fn the_same_behaviour_at_every_rate_100_hz_to_4_khz() {
    // Every setting that means a duration is in seconds, so the loop rate changes the
    // discretization only: every detour target is reached and the compliance path stays
    // within 5 % of the 1 kHz run.
    let rates = [100.0, 250.0, 1000.0, 4000.0];
    let threads: Vec<_> = rates
        .iter()
        .map(|&rate| {
            std::thread::spawn(move || {
                let at_rate =
                    move |s: String| s.replace("rate_hz: 1000.0", &format!("rate_hz: {rate:?}"));
                let mut reached_all = Vec::new();
                for s in ["detour_1", "detour_2", "detour_3"] {
                    let (t, summary) = run(&format!("scenarios/{s}.ron"), at_rate);
                    assert_no_jump_at(&t, 1.0 / rate);
                    let (collisions, detours) = reached(&summary);
                    assert_eq!(collisions, detours, "{s} at {rate} Hz");
                    reached_all.push((s, collisions));
                }
                let (_, summary) = run("scenarios/compliance_circles.ron", at_rate);
                (rate, path_length(&summary), reached_all)
            })
        })
        .collect();
    let results: Vec<_> = threads.into_iter().map(|t| t.join().unwrap()).collect();
    let at_1k = results.iter().find(|r| r.0 == 1000.0).unwrap().1;
    for (rate, path, reached) in &results {
        assert!(
            (path - at_1k).abs() <= 0.05 * at_1k,
            "compliance path at {rate} Hz: {path} m against {at_1k} m at 1 kHz"
        );
        eprintln!(
            "{rate} Hz: compliance path {path:.4} m; contacts before the target: {reached:?}"
        );
    }
}

fn path_length(summary: &str) -> f64 {
    summary
        .lines()
        .find_map(|l| l.strip_prefix("path_length_m: "))
        .unwrap_or_else(|| panic!("{summary}"))
        .trim()
        .parse()
        .unwrap()
}

#[test]
fn swapping_the_detour_rule_is_one_line_of_the_pipeline() {
    let (t, summary) = run("scenarios/detour_2.ron", |s| {
        s.replace(
            "plugin: \"detour_thesis\", config: (gain: 400.0)",
            "plugin: \"detour_slide\"",
        )
    });
    assert_no_jump(&t);
    let (collisions, _) = reached(&summary);
    assert!(collisions >= 1);
}

#[test]
fn peak_contact_force_grows_with_speed() {
    let (t, summary) = run("scenarios/bottle_speed.ron", |s| s);
    assert_no_jump(&t);
    let peak = |id: &str| -> f64 {
        let l = summary.lines().find(|l| l.starts_with(id)).unwrap();
        l.split("peak contact force ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(peak("target 3") > peak("target 1") * 1.2, "{summary}");
}

#[test]
fn every_sensor_fault_ends_in_a_hold_with_an_event_never_a_jump() {
    let (t, summary) = run("scenarios/sensor_faults.ron", |s| s);
    assert_no_jump(&t);
    assert_eq!(summary.matches("s  fault: ").count(), 4, "{summary}");
    // Each names its cause: the dropout and the stuck sensor go stale, then NaN, saturation.
    for cause in [
        "the wrench is stale",
        "the wrench is not a number",
        "the wrench is saturated",
    ] {
        assert!(
            summary.contains(&format!("fault: {cause}")),
            "{cause}: {summary}"
        );
    }
    // During each fault window the reference holds still.
    for start in [1000usize, 3700, 6400, 9100] {
        let m = &t.modes[start + 50];
        assert_eq!(
            m.mode,
            SafetyMode::FAULT,
            "fault hold at tick {}",
            start + 50
        );
        let (a, b) = (t.reference[start + 20], t.reference[start + 300]);
        assert_eq!(a, b, "the reference moved during the fault at {start}");
    }
}

#[test]
fn an_unreachable_target_is_rejected_and_the_arm_stays() {
    let (t, _) = run("tests/scenarios/unreachable.ron", |s| s);
    let rejected = t
        .modes
        .iter()
        .filter(|m| m.event == SafetyEvent::TARGET_REJECTED)
        .count();
    assert!(rejected > 0, "no rejection event");
    let (a, b) = (t.reference[400], t.reference[1900]);
    let moved = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
    assert!(
        moved < 1e-3,
        "the arm moved {moved} m after two rejected targets"
    );
    assert!(
        t.modes.iter().all(|m| m.mode != SafetyMode::MOTION),
        "never entered motion"
    );
}

#[test]
fn the_thesis_loop_reaches_its_targets_on_cia402_drives_over_canopen() {
    // The simulated drive replaced by four CiA 402 drives on a (simulated) CANopen bus: one line
    // of the pipeline; 500 Hz, since 4 joints at 1 kHz do not fit a 1 Mbit/s bus.
    let (t, summary) = run("scenarios/detour_1.ron", |s| {
        s.replace(
            r#"Stage(name: "drive", plugin: "sim_drive", config: (scenario: Some("${scenario}")),"#,
            r#"Stage(name: "drive", plugin: "canopen_drive", config: (bus: Simulated(scenario: Some("${scenario}"))),"#,
        )
        .replace("rate_hz: 1000.0", "rate_hz: 500.0")
    });
    assert_no_jump_at(&t, 1.0 / 500.0);
    let (collisions, detours) = reached(&summary);
    assert!(
        (1..=12).contains(&collisions),
        "{collisions} collisions\n{summary}"
    );
    assert_eq!(collisions, detours);
}
