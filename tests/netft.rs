//! The thesis loop on a Net F/T sensor over RDT/UDP: `netft_sensor` in place of the simulated
//! sensor and calibration, against `pliant-netft-sim` on loopback, in real time.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pliant_sdk::SafetyMode;
use pliant_tests::netft::{ScriptedSensor, Stream, free_port, netft_pipeline};
use pliant_tests::processes::{echo, joints, reach_target, start_in_standby, stop, wait_for};
use pliant_tests::{IpcPrefix, echoed_mode, echoed_numbers, kill, target_dir, workspace_root};

/// The real-time tests of this file run one at a time (two loops and two simulators on a
/// 2-CPU machine starve each other into faults, which is not what they test).
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The simulator on `port`, on the compliance scenario unless `extra` names another.
fn simulator(prefix: &IpcPrefix, port: u16, extra: &[&str]) -> Child {
    let scenario: &[&str] = if extra.contains(&"--scenario") {
        &[]
    } else {
        &["--scenario", "scenarios/compliance_circles.ron"]
    };
    Command::new(target_dir().join("pliant-netft-sim"))
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .args(scenario)
        .args(extra)
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("pliant-netft-sim is built with the workspace")
}

#[test]
fn the_loop_runs_on_the_net_ft_simulator_holds_when_it_dies_and_resumes_when_it_returns() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let prefix = IpcPrefix::new();
    let port = free_port();
    let mut sim = simulator(&prefix, port, &["--loss", "0.1", "--reorder", "0.1"]);
    let text = netft_pipeline(port);
    assert!(
        text.contains("netft_sensor")
            && !text.contains("sim_ft_sensor")
            && !text.contains("\"calibration\""),
        "{text}"
    );
    let (run, file, run_name) = start_in_standby(&prefix, "netft", &text);
    // The simulator's push (circles from its first second on) moves the arm in standby.
    let before = joints(&echo(&prefix, "drive.joint_state"));
    wait_for("the push to move the arm", Duration::from_secs(10), || {
        let now = joints(&echo(&prefix, "drive.joint_state"));
        before
            .iter()
            .zip(&now)
            .map(|(a, b)| (a - b).abs())
            .sum::<f64>()
            > 0.01
    });
    // The sensor dies: the wrench goes stale, the arm holds.
    kill(sim.id() as i32, 9);
    sim.wait().unwrap();
    wait_for("the fault hold", Duration::from_secs(5), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::FAULT)
    });
    let held = joints(&echo(&prefix, "drive.joint_state"));
    std::thread::sleep(Duration::from_millis(300));
    let still = joints(&echo(&prefix, "drive.joint_state"));
    assert!(
        held.iter().zip(&still).all(|(a, b)| (a - b).abs() < 1e-3),
        "the arm moved without its sensor"
    );
    // It comes back: the stage asks it to stream again, the loop resumes in standby, no jump.
    let t0 = Instant::now();
    let mut sim = simulator(&prefix, port, &[]);
    wait_for("standby again", Duration::from_secs(10), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    let resumed = joints(&echo(&prefix, "drive.joint_state"));
    assert!(
        still
            .iter()
            .zip(&resumed)
            .all(|(a, b)| (a - b).abs() < 0.05),
        "a jump on resuming: {still:?} → {resumed:?}"
    );
    eprintln!(
        "standby {} ms after the sensor came back",
        t0.elapsed().as_millis()
    );
    let log = stop(prefix, run, &file, &run_name);
    kill(sim.id() as i32, 15);
    sim.wait().unwrap();
    assert!(
        log.contains("(plugin netft_sensor): no record from the Net F/T"),
        "{log}"
    );
    assert!(log.contains("streams again"), "{log}");
    let counts = log
        .lines()
        .find(|l| l.starts_with("netft_sensor: ") && l.contains(" lost, "))
        .unwrap_or_else(|| panic!("{log}"));
    let lost: u64 = counts
        .split(" records, ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{counts}"));
    assert!(lost > 0, "10 % loss was not counted: {counts}");
}

#[test]
fn devices_ron_reaches_a_sent_target_through_the_net_ft_and_cia402_simulators() {
    // `pliant run devices.ron` starts the Net F/T simulator itself (and stops it after).
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("devices.ron")).unwrap();
    let (run, file, run_name) = start_in_standby(&prefix, "devices", &text);
    reach_target(&prefix, ["0.3", "-0.2", "-0.2"], Duration::from_secs(20));
    let (log, can_log, leftovers) =
        pliant_tests::processes::stop_keeping(prefix, run, &file, &run_name, "can.log");
    // The CAN log in candump's own format, read by python-can and checked for CiA 301/402
    // with the `canopen` package's SDO server and state machine (nobody here wrote either):
    // tests/conformance/cia402_candump.py says what it checks.
    let can_log = can_log.expect("devices.ron writes runs/RUN/can.log");
    let path = std::env::temp_dir().join(format!("pliant-can-{}.log", std::process::id()));
    std::fs::write(&path, &can_log).unwrap();
    let read = Command::new("python3")
        .arg(workspace_root().join("tests/conformance/cia402_candump.py"))
        .arg(&path)
        .env("PYTHONPATH", python_canopen())
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&read.stdout);
    assert!(
        read.status.success()
            && said.contains(&format!(
                "frames {} channels ['virtual']",
                can_log.lines().count()
            ))
            && said.contains("\nconformant"),
        "{said}{}\n(the log is kept at {})",
        String::from_utf8_lossy(&read.stderr),
        path.display()
    );
    std::fs::remove_file(&path).ok();
    assert!(
        log.contains("started simulator pliant-netft-sim")
            && log.contains("stopped simulator pliant-netft-sim"),
        "{log}"
    );
    assert!(log.contains("canopen_drive: every drive disabled"), "{log}");
    // The run and its simulator, ended, left nothing in /dev/shm or iceoryx2's folders.
    assert_eq!(leftovers, Vec::<String>::new());
}

#[test]
fn pliant_send_bias_zeroes_the_sensors_offset_and_the_arm_stops_drifting() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let prefix = IpcPrefix::new();
    let port = free_port();
    // Nothing touches the tool, but the unbiased sensor reads 1 N along its z axis.
    let mut sim = simulator(
        &prefix,
        port,
        &[
            "--scenario",
            "tests/scenarios/idle.ron",
            "--offset",
            "0,0,1",
        ],
    );
    let (run, file, run_name) = start_in_standby(&prefix, "netft_bias", &netft_pipeline(port));
    let force = || echoed_numbers(&echo(&prefix, "netft.wrench"), "force");
    let norm = |f: &[f64]| f.iter().map(|v| v * v).sum::<f64>().sqrt();
    let before = force();
    assert!(
        (norm(&before) - 1.0).abs() < 0.05,
        "not biased at start: {before:?}"
    );
    // In standby the arm yields to that phantom newton: it drifts.
    let j0 = joints(&echo(&prefix, "drive.joint_state"));
    wait_for("the drift", Duration::from_secs(5), || {
        let j = joints(&echo(&prefix, "drive.joint_state"));
        j0.iter().zip(&j).map(|(a, b)| (a - b).abs()).sum::<f64>() > 0.005
    });
    let sent = pliant_tests::pliant(&prefix, &["send", "bias"]);
    let said = String::from_utf8_lossy(&sent.stdout).into_owned();
    assert!(
        sent.status.success() && said.contains("sensor biased by `netft`"),
        "{said}{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    wait_for("a zero reading", Duration::from_secs(3), || {
        norm(&force()) < 0.02
    });
    // No phantom force: the arm comes to rest (the admittance's speed decays) and stays.
    std::thread::sleep(Duration::from_millis(500));
    let rest = joints(&echo(&prefix, "drive.joint_state"));
    std::thread::sleep(Duration::from_millis(500));
    let later = joints(&echo(&prefix, "drive.joint_state"));
    assert!(
        rest.iter().zip(&later).all(|(a, b)| (a - b).abs() < 1e-3),
        "still drifting after the bias: {rest:?} → {later:?}"
    );
    let log = stop(prefix, run, &file, &run_name);
    kill(sim.id() as i32, 15);
    let sim_log = {
        use std::io::Read;
        sim.wait().unwrap();
        let mut text = String::new();
        sim.stderr
            .take()
            .unwrap()
            .read_to_string(&mut text)
            .unwrap();
        text
    };
    assert!(
        log.contains("(plugin netft_sensor): biased the Net F/T by request #"),
        "{log}"
    );
    assert!(sim_log.contains("bias set by"), "{sim_log}");
}

#[test]
fn a_net_ft_record_with_every_count_at_i32_min_holds_the_arm_in_fault() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let prefix = IpcPrefix::new();
    let port = free_port();
    let sensor = ScriptedSensor::start(port, 1);
    let (run, file, run_name) = start_in_standby(&prefix, "netft_garbage", &netft_pipeline(port));
    let before = joints(&echo(&prefix, "drive.joint_state"));
    sensor.set(Stream::Extreme);
    wait_for("the fault hold", Duration::from_secs(5), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::FAULT)
    });
    // Two seconds of ~2147 N on every axis: the arm does not move, the mode stays FAULT.
    std::thread::sleep(Duration::from_secs(2));
    let after = joints(&echo(&prefix, "drive.joint_state"));
    let moved = before
        .iter()
        .zip(&after)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        moved < 1e-3,
        "the joints moved {moved} rad: {before:?} → {after:?}"
    );
    assert_eq!(
        echoed_mode(&echo(&prefix, "safety.mode")),
        Some(SafetyMode::FAULT)
    );
    let log = stop(prefix, run, &file, &run_name);
    drop(sensor);
    assert!(log.contains("beyond its rated range"), "{log}");
}

/// The folder holding the `canopen` package and python-can (its candump log reader), pinned,
/// installed once from PyPI into the target folder.
fn python_canopen() -> std::path::PathBuf {
    pliant_tests::python_package(
        "python-canopen",
        "canopen==2.4.1 python-can==4.6.1",
        "canopen",
    )
}

/// The folder holding the NetFT package (an RDT client nobody here wrote).
fn python_netft() -> std::path::PathBuf {
    pliant_tests::python_package("python-netft", "NetFT==2.0.1", "NetFT")
}

/// A simulator of a sensor reading 1 N along z at rest, listening once its port is bound.
fn resting_simulator(prefix: &IpcPrefix, port: u16) -> Child {
    let sim = simulator(
        prefix,
        port,
        &[
            "--scenario",
            "tests/scenarios/idle.ron",
            "--offset",
            "0,0,1",
        ],
    );
    wait_for(
        "the simulator to bind its port",
        Duration::from_secs(10),
        || std::net::UdpSocket::bind(("127.0.0.1", port)).is_err(),
    );
    sim
}

/// Runs the NetFT `script` (Python) against a resting simulator; what it printed.
fn with_netft_package(prefix: &IpcPrefix, script: &str) -> String {
    let port = free_port();
    let mut sim = resting_simulator(prefix, port);
    let out = Command::new("python3")
        .args(["-c", script, &port.to_string()])
        .env("PYTHONPATH", python_netft())
        .output()
        .unwrap();
    kill(sim.id() as i32, 15);
    sim.wait().unwrap();
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    said
}

#[test]
fn the_netft_package_gets_one_record_per_measurement_a_fresh_stream_and_a_bias_of_the_load() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let prefix = IpcPrefix::new();
    // At rest the unbiased sensor reads 1 N along its z axis (10⁶ counts).
    let said = with_netft_package(
        &prefix,
        r#"
import sys, socket, struct
from NetFT import Sensor
s = Sensor('127.0.0.1')
s.sock.connect(('127.0.0.1', int(sys.argv[1])))
s.sock.settimeout(2.0)
def quiet():
    s.sock.settimeout(0.3)
    try:
        s.sock.recv(1024)
        return False
    except socket.timeout:
        return True
    finally:
        s.sock.settimeout(2.0)
m = s.getMeasurement()
print('measurement', m[2], 'then quiet', quiet())
s.getMeasurements(1)
raw = s.sock.recv(1024)
print('new stream starts at', struct.unpack('!III', raw[:12])[0], 'then quiet', quiet())
mean = s.tare(n=10)
print('tare of 10', round(mean[2]), 'then quiet', quiet())
s.send(0x0042)
s.zero()
print('after bias', s.getMeasurement()[2])
"#,
    );
    for expected in [
        "measurement 1000000 then quiet True",
        "new stream starts at 1 then quiet True",
        "tare of 10 1000000 then quiet True",
        "after bias 0",
    ] {
        assert!(said.contains(expected), "{expected}: {said}");
    }
    // A bias before any stream has run zeroes the present load too, not a reading of zeros.
    let said = with_netft_package(
        &prefix,
        r#"
import sys
from NetFT import Sensor
s = Sensor('127.0.0.1')
s.sock.connect(('127.0.0.1', int(sys.argv[1])))
s.sock.settimeout(2.0)
s.send(0x0042)
print('biased first', s.getMeasurement()[2])
"#,
    );
    assert!(said.contains("biased first 0"), "{said}");
}
