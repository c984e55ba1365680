//! One step of each thesis stage: the plugin library of the release build, called through the
//! runtime's own path (C ABI, panic guard, error buffer).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use pliant_arm::{ArmGeometry, JointLimits};
use pliant_bench::{Harness, repo_path};
use pliant_sdk::{
    CartesianTarget, DetourProposal, FrameId, JointCommand, JointState, ModeReport, RawCounts,
    Twist, Wrench, WristReference,
};

fn ready_joints() -> JointState {
    let q = ArmGeometry::default()
        .ik(
            &Vector3::new(0.3, -0.1, -0.1),
            &[0.0; 4],
            &JointLimits::default(),
        )
        .unwrap();
    JointState {
        position: q,
        header: pliant_sdk::Header {
            seq: 1,
            stamp_ns: 0,
        },
        ..Default::default()
    }
}

fn base_wrench() -> Wrench {
    Wrench {
        force: [0.4, -0.2, 0.1],
        frame: FrameId::Base as u32,
        header: pliant_sdk::Header {
            seq: 1,
            stamp_ns: 0,
        },
        ..Default::default()
    }
}

fn stages(c: &mut Criterion) {
    let mut g = c.benchmark_group("stage_step");

    let scenario = repo_path("scenarios/detour_2.ron");
    let mut h = Harness::new("sim_ft_sensor", &format!("(scenario: \"{scenario}\")"));
    h.set_input(0, ready_joints());
    g.bench_function("sim_ft_sensor", |b| b.iter(|| h.step()));

    let mut h = Harness::new("calibration", "(tare_s: 0.0)");
    h.set_input(
        0,
        RawCounts {
            counts: [120, -40, 900, 3, 2, 1],
            sample: 1,
            ..Default::default()
        },
    );
    g.bench_function("calibration", |b| {
        b.iter(|| {
            // A new sample each step, so the stuck-sensor check does not trip.
            let n = h.tick.seq as u32;
            h.set_input(
                0,
                RawCounts {
                    counts: [120, -40, 900, 3, 2, 1],
                    sample: n,
                    ..Default::default()
                },
            );
            h.step()
        })
    });

    let mut h = Harness::new("frame_rotation", "()");
    h.set_input(
        0,
        Wrench {
            force: [1.0, 2.0, -3.0],
            ..Default::default()
        },
    );
    h.set_input(1, ready_joints());
    g.bench_function("frame_rotation", |b| b.iter(|| h.step()));

    let mut h = Harness::new("admittance", "()");
    h.set_input(0, base_wrench());
    g.bench_function("admittance", |b| b.iter(|| h.step()));

    let mut h = Harness::new("detour_thesis", "()");
    h.set_input(0, base_wrench());
    h.set_input(1, ready_joints());
    h.set_input(2, ModeReport::default());
    g.bench_function("detour_thesis", |b| b.iter(|| h.step()));

    let mut h = Harness::new("detour_slide", "()");
    h.set_input(0, base_wrench());
    h.set_input(1, ready_joints());
    h.set_input(
        2,
        ModeReport {
            target: [0.3, -0.2, -0.2],
            ..Default::default()
        },
    );
    g.bench_function("detour_slide", |b| b.iter(|| h.step()));

    let mut h = Harness::new("safety", "()");
    h.set_input(0, base_wrench());
    h.set_input(
        1,
        Twist {
            linear: [0.01, 0.0, 0.0],
            ..Default::default()
        },
    );
    h.set_input(2, DetourProposal::default());
    h.set_input(3, CartesianTarget::default());
    h.set_input(4, ready_joints());
    g.bench_function("safety_standby", |b| b.iter(|| h.step()));

    let mut h = Harness::new("ik", "()");
    h.set_input(
        0,
        WristReference {
            position: [0.3, -0.1, -0.1],
            ..Default::default()
        },
    );
    h.set_input(1, ready_joints());
    g.bench_function("ik", |b| {
        let mut k = 0u32;
        b.iter(|| {
            k = k.wrapping_add(1);
            let x = 0.3 + 1e-5 * (k % 100) as f64;
            h.set_input(
                0,
                WristReference {
                    position: [black_box(x), -0.1, -0.1],
                    ..Default::default()
                },
            );
            h.step()
        })
    });

    // The reference as the safety stage publishes it: solved, so the IK stage only checks the
    // joints against its ranges (one solve per tick in the pipeline, in the safety stage).
    let mut h = Harness::new("ik", "()");
    h.set_input(
        0,
        WristReference {
            position: [0.3, -0.1, -0.1],
            joints: ready_joints().position,
            solved: 1,
            ..Default::default()
        },
    );
    h.set_input(1, ready_joints());
    g.bench_function("ik_reference_solved", |b| b.iter(|| h.step()));

    let mut h = Harness::new("sim_drive", "()");
    h.set_input(
        0,
        JointCommand {
            position: ready_joints().position,
            ..Default::default()
        },
    );
    g.bench_function("sim_drive", |b| b.iter(|| h.step()));

    g.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
