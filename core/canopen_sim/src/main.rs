//! `pliant-canopen-sim`: four simulated CiA 402 drives (`pliant_canopen::sim`) answering on a
//! virtual SocketCAN interface, as the real drives answer on the robot's bus: NMT, SDO, the
//! power state machine, RPDO1 applied and TPDO1 sent at each SYNC, heartbeats on their own clock, the speed limits
//! of the robot description and a fault on command. `canopen_drive` with
//! `bus: SocketCan(interface: "vcan0")` talks to it exactly as to the robot's drives.
//!
//! It answers on a `vcan` interface only: on a real bus it would answer for real drives.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use clap::Parser;
use pliant_arm::robot::Robot;
use pliant_arm::scenario::Scenario;
use pliant_canopen::sim::{Cia402Drive, DriveSpec};
use pliant_canopen::socketcan_bus::SocketCanBus;
use pliant_canopen::{Bus, Frame};
use pliant_sdk::MotionLimits;

/// Options.
#[derive(Parser)]
#[command(
    version,
    about = "Simulated CiA 402 drives answering on a virtual CAN interface"
)]
struct Options {
    /// The virtual CAN interface (`ip link add dev vcan0 type vcan && ip link set up vcan0`).
    #[arg(long, default_value = "vcan0")]
    interface: String,
    /// The scenario whose start pose the drives stand at.
    #[arg(long, default_value = "scenarios/compliance_circles.ron")]
    scenario: String,
    /// The robot description (speed limits, gears, encoders).
    #[arg(long, default_value = "robots/thesis_arm.ron")]
    robot: String,
    /// The loop's rate, the rate of SYNC [Hz].
    #[arg(long, default_value_t = 500.0)]
    rate: f64,
    /// Node ids of θ1…θ4.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    nodes: Vec<u8>,
    /// Make a drive fault: `NODE@SECONDS` after its first SYNC (an over-current EMCY).
    #[arg(long)]
    fault: Option<String>,
}

fn main() -> std::process::ExitCode {
    match run(&Options::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// `NODE@SECONDS`.
fn parse_fault(text: &str) -> Result<(u8, f64), String> {
    let bad = || format!("--fault {text:?}: write NODE@SECONDS, for example 2@1.5");
    let (node, at) = text.split_once('@').ok_or_else(bad)?;
    let node: u8 = node.parse().map_err(|_| bad())?;
    let at: f64 = at.parse().map_err(|_| bad())?;
    if !(at.is_finite() && at >= 0.0) {
        return Err(bad());
    }
    Ok((node, at))
}

fn run(o: &Options) -> Result<(), String> {
    if !o.interface.starts_with("vcan") {
        return Err(format!(
            "--interface {}: the simulator answers on a virtual interface (vcan…) only; on a real bus it would answer for the real drives",
            o.interface
        ));
    }
    if !(o.rate.is_finite() && (1.0..=10_000.0).contains(&o.rate)) {
        return Err(format!("--rate {}: give a rate in 1…10000 Hz", o.rate));
    }
    if o.nodes.len() != 4 || o.nodes.iter().any(|&n| !(1..=127).contains(&n)) {
        return Err("--nodes takes four node ids in 1…127, e.g. 1,2,3,4".into());
    }
    let fault = o.fault.as_deref().map(parse_fault).transpose()?;
    let scenario = Scenario::load(&o.scenario)?;
    let robot_text = std::fs::read_to_string(&o.robot)
        .map_err(|e| format!("cannot read the robot description {}: {e}", o.robot))?;
    let robot = Robot::parse(&robot_text, &MotionLimits::OUTER)
        .map_err(|e| format!("{}: {}", o.robot, e.message))?;
    let start_q = robot.joints_at(scenario.start)?;
    let period = 1.0 / o.rate;
    let mut drives: Vec<Cia402Drive> = (0..4)
        .map(|k| {
            let mut d = Cia402Drive::new(DriveSpec::for_joint(
                o.nodes[k],
                period,
                robot.drives.counts_per_rad(k),
                robot.joints.max_speed[k],
                start_q[k],
            ));
            if let Some((node, at_s)) = fault
                && node == o.nodes[k]
            {
                d.fault_after((at_s / period).round() as u64);
            }
            d
        })
        .collect();
    let mut bus = SocketCanBus::open(&o.interface, 1e6)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    eprintln!(
        "pliant-canopen-sim: 4 CiA 402 drives (nodes {:?}) on {} at {} Hz SYNC",
        o.nodes, o.interface, o.rate
    );
    let mut answers: VecDeque<Frame> = VecDeque::new();
    for d in &mut drives {
        d.boot(&mut answers);
    }
    let (mut received, mut sent) = (0u64, 0u64);
    // The drives' own clock: their heartbeats run on it, SYNC or not.
    let mut clock = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let now = std::time::Instant::now();
        let dt = now.duration_since(clock).as_secs_f64();
        clock = now;
        for d in &mut drives {
            d.elapse(dt, &mut answers);
        }
        let mut idle = true;
        while let Some(f) = bus.recv() {
            idle = false;
            received += 1;
            for d in &mut drives {
                d.handle(&f, &mut answers);
            }
        }
        while let Some(f) = answers.pop_front() {
            match bus.send(&f) {
                Ok(()) => sent += 1,
                Err(e) => eprintln!("pliant-canopen-sim: could not send {f:?}: {e}"),
            }
        }
        if idle {
            std::thread::sleep(Duration::from_micros(100));
        }
    }
    eprintln!("pliant-canopen-sim: {received} frames received, {sent} sent");
    Ok(())
}
