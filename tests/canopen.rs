//! `pliant-canopen-sim`: simulated CiA 402 drives on a virtual CAN interface, the protocol peer
//! of `canopen_drive` on SocketCAN. This machine kind has no vcan module: the test on `vcan0`
//! runs where the interface is up and says that it skipped elsewhere.

use std::process::Command;
use std::time::Duration;

use pliant_tests::processes::{reach_target, start_in_standby, stop};
use pliant_tests::{IpcPrefix, target_dir, workspace_root};

fn canopen_sim(args: &[&str]) -> std::process::Output {
    Command::new(target_dir().join("pliant-canopen-sim"))
        .args(args)
        .current_dir(workspace_root())
        .output()
        .expect("pliant-canopen-sim is built with the workspace")
}

#[test]
fn the_drive_simulator_answers_on_virtual_interfaces_only_and_says_how_to_make_one() {
    let real = canopen_sim(&["--interface", "can0"]);
    let said = String::from_utf8_lossy(&real.stderr);
    assert!(
        real.status.code() == Some(1) && said.contains("virtual interface (vcan…) only"),
        "{said}"
    );
    let missing = canopen_sim(&["--interface", "vcanpliant9"]);
    let said = String::from_utf8_lossy(&missing.stderr);
    assert!(
        missing.status.code() == Some(1)
            && said.contains("cannot open the CAN interface `vcanpliant9`")
            && said.contains("ip link add dev vcanpliant9 type vcan"),
        "{said}"
    );
    let fault = canopen_sim(&["--interface", "vcan0", "--fault", "two"]);
    assert!(
        String::from_utf8_lossy(&fault.stderr).contains("write NODE@SECONDS"),
        "{fault:?}"
    );
}

#[test]
fn devices_ron_on_vcan0_reaches_a_target_through_the_drive_simulator() {
    if !std::path::Path::new("/sys/class/net/vcan0").exists() {
        eprintln!(
            "skipped: no vcan0 on this machine (`modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0` to run it)"
        );
        return;
    }
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("devices.ron")).unwrap();
    let simulated = "bus: Simulated(scenario: Some(\"${scenario}\"))";
    assert!(
        text.contains(simulated),
        "devices.ron changed: update this test"
    );
    let sims = "simulators: [NetFt(";
    assert!(text.contains(sims), "devices.ron changed: update this test");
    let text = text.replace(simulated, "bus: SocketCan(interface: \"vcan0\")").replace(
        sims,
        "simulators: [CanOpen(interface: \"vcan0\", scenario: \"${scenario}\", options: [\"--rate\", \"500\"]), NetFt(",
    );
    let (run, file, run_name) = start_in_standby(&prefix, "vcan", &text);
    reach_target(&prefix, ["0.3", "-0.2", "-0.2"], Duration::from_secs(20));
    let log = stop(prefix, run, &file, &run_name);
    assert!(
        log.contains("stopped simulator pliant-canopen-sim"),
        "{log}"
    );
    assert!(log.contains("canopen_drive: every drive disabled"), "{log}");
}
