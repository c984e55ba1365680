//! Recordings that open as a 3-D scene: `/tf` (`foxglove.FrameTransforms`), `/scene`
//! (`foxglove.SceneUpdate`) and `/robot_description` written by the recorder, read back by the
//! MCAP project's Python reader and validated with Foxglove's JSON schemas as published on npm
//! (`@foxglove/schemas`), the tool frame composed from `/tf` equal to pliant-arm's FK of the
//! recorded joints; the Foxglove layout in docs/foxglove finds every topic and field it shows.

use std::path::PathBuf;
use std::process::Command;

use pliant_tests::{IpcPrefix, pliant, target_dir, workspace_root};

const FOXGLOVE_SCHEMAS: &str = "@foxglove/schemas@2.1.0";

/// Foxglove's published JSON schemas, from the npm package (fetched once into the target
/// folder with `npm pack`, written out by node): `DIR/FrameTransforms.json`, ….
fn published_schemas() -> PathBuf {
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _once = ONCE.lock().unwrap_or_else(|p| p.into_inner());
    let dir = target_dir().join("npm-foxglove-schemas");
    let out_dir = dir.join("json");
    if out_dir.join("SceneUpdate.json").exists() {
        return out_dir;
    }
    std::fs::create_dir_all(&out_dir).unwrap();
    let packed = Command::new("npm")
        .args(["pack", FOXGLOVE_SCHEMAS, "--silent"])
        .current_dir(&dir)
        .output()
        .expect("npm (from Node.js; .ci/run installs it)");
    assert!(
        packed.status.success(),
        "npm pack {FOXGLOVE_SCHEMAS}: {}",
        String::from_utf8_lossy(&packed.stderr)
    );
    let tgz = String::from_utf8_lossy(&packed.stdout).trim().to_string();
    let untar = Command::new("tar")
        .args(["xzf", &tgz])
        .current_dir(&dir)
        .status()
        .unwrap();
    assert!(untar.success());
    let script = format!(
        "const s = require({:?}); const fs = require('fs'); for (const n of Object.keys(s)) fs.writeFileSync({:?} + '/' + n + '.json', JSON.stringify(s[n], null, 2) + '\\n');",
        dir.join("package/dist/jsonschema/index.js")
            .display()
            .to_string(),
        out_dir.display().to_string()
    );
    let node = Command::new("node")
        .args(["-e", &script])
        .output()
        .expect("node");
    assert!(
        node.status.success(),
        "{}",
        String::from_utf8_lossy(&node.stderr)
    );
    out_dir
}

#[test]
fn the_schemas_pliant_writes_are_foxgloves_published_ones() {
    let published = published_schemas();
    for name in ["FrameTransforms", "SceneUpdate"] {
        let ours = std::fs::read_to_string(
            workspace_root().join(format!("core/cli/schemas/foxglove/{name}.json")),
        )
        .unwrap();
        let theirs = std::fs::read_to_string(published.join(format!("{name}.json"))).unwrap();
        assert!(
            ours == theirs,
            "core/cli/schemas/foxglove/{name}.json is not {FOXGLOVE_SCHEMAS}'s (see its README to take it again)"
        );
    }
}

#[test]
fn a_recording_of_the_thesis_loop_opens_as_a_scene_foxglove_and_the_mcap_reader_accept() {
    let dir = std::env::temp_dir().join(format!("pliant-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("detour_1.mcap");
    let run_name = format!("scene_{}", std::process::id());
    let prefix = IpcPrefix::new();
    let out = pliant(
        &prefix,
        &[
            "run",
            "--scenario",
            "detour_1",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            file.to_str().unwrap(),
            "--quiet",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
    let python = pliant_tests::python_package(
        "python-scene",
        "mcap==1.6.0 jsonschema==4.23.0",
        "mcap, jsonschema",
    );
    let seed = std::process::id() as u64;
    let checked = Command::new("python3")
        .arg(workspace_root().join("tests/scene/check_recording.py"))
        .arg(&file)
        .arg(published_schemas())
        .arg(seed.to_string())
        .arg(workspace_root().join("docs/foxglove/pliant-layout.json"))
        .env("PYTHONPATH", &python)
        .output()
        .expect("python3");
    assert!(
        checked.status.success(),
        "{}",
        String::from_utf8_lossy(&checked.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&checked.stdout).unwrap();
    // Every tick's joints have their frames; every message of both channels is valid.
    let ticks = v["joint_ticks"].as_u64().unwrap();
    assert!(ticks >= 19_000, "{v}");
    assert_eq!(v["tf_ticks"].as_u64(), Some(ticks));
    assert_eq!(v["validated"]["/tf"].as_u64(), Some(ticks));
    let scenes = v["validated"]["/scene"].as_u64().unwrap();
    assert!(
        scenes >= ticks / 25 && scenes <= ticks / 15,
        "50 Hz of pipeline time: {scenes} for {ticks} ticks"
    );
    // The tool frame from /tf is pliant-arm's FK of the recorded joints.
    let arm = pliant_arm::Robot::thesis();
    let samples = v["samples"].as_array().unwrap();
    assert_eq!(samples.len(), 5);
    for s in samples {
        let q: Vec<f64> = s["joints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let fk = arm.geometry.fk(&[q[0], q[1], q[2], q[3]]);
        let tool: Vec<f64> = s["tool"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let err =
            ((tool[0] - fk.x).powi(2) + (tool[1] - fk.y).powi(2) + (tool[2] - fk.z).powi(2)).sqrt();
        assert!(
            err < 1e-9,
            "at {}: /tf gives {tool:?}, FK {fk}",
            s["log_time"]
        );
        assert_eq!(s["root"], "base_link");
    }
    let ids: Vec<&str> = v["entity_ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_str().unwrap())
        .collect();
    for id in [
        "wrench",
        "target",
        "reference",
        "detour",
        "obstacle 1",
        "obstacle 2",
    ] {
        assert!(ids.contains(&id), "{id} not in {ids:?}");
    }
    // The URDF rides along, as a topic Foxglove's URDF layer reads and as an attachment.
    let urdf = std::fs::read_to_string(workspace_root().join("robots/thesis_arm.urdf")).unwrap();
    assert_eq!(v["robot_description"].as_str(), Some(urdf.as_str()));
    assert_eq!(v["attachments"]["thesis_arm.urdf"][0], "application/xml");
    assert_eq!(
        v["attachments"]["thesis_arm.urdf"][1].as_str(),
        Some(urdf.as_str())
    );
    // The layout's panels find their topics and fields in the recording.
    assert_eq!(
        v["layout_unresolved"],
        serde_json::json!([]),
        "docs/foxglove/pliant-layout.json"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A port on loopback nobody listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_client_written_from_the_protocol_spec_sees_the_live_arm_at_the_documented_rate() {
    use pliant_tests::processes::{start_in_standby, stop};
    use std::io::{Read, Write};
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let prefix = IpcPrefix::new();
    let (run, file, run_name) = start_in_standby(&prefix, "view", &text);
    let port = free_port();
    let listen = format!("127.0.0.1:{port}");
    let mut view = Command::new(pliant_tests::pliant_bin())
        .args([
            "view",
            "--file",
            file.to_str().unwrap(),
            "--listen",
            &listen,
            "--duration",
            "60",
        ])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while std::net::TcpStream::connect(&listen).is_err() {
        assert!(
            t0.elapsed().as_secs() < 20,
            "pliant view did not listen on {listen}"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    // It keeps off the CPU the loop's groups share (the last one), where there is another.
    let status = std::fs::read_to_string(format!("/proc/{}/status", view.id())).unwrap();
    let allowed = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_string();
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    if cpus > 1 {
        let last = (cpus - 1).to_string();
        assert!(
            !allowed.split([',', '-']).any(|c| c == last),
            "pliant view may run on CPU {last}, the loop's: {allowed}"
        );
    }
    // A client that asks for no subprotocol of the protocol is refused at the handshake.
    let mut raw = std::net::TcpStream::connect(&listen).unwrap();
    write!(raw, "GET / HTTP/1.1\r\nHost: {listen}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: chat\r\n\r\n").unwrap();
    let mut answer = [0u8; 64];
    let n = raw.read(&mut answer).unwrap();
    assert!(
        String::from_utf8_lossy(&answer[..n]).starts_with("HTTP/1.1 400"),
        "{}",
        String::from_utf8_lossy(&answer[..n])
    );
    let python =
        pliant_tests::python_package("python-websockets", "websockets==13.1", "websockets");
    let urdf = std::fs::read_to_string(workspace_root().join("robots/thesis_arm.urdf")).unwrap();
    // The specification's subprotocol, and the one Foxglove's own SDK speaks.
    for subprotocol in ["foxglove.websocket.v1", "foxglove.sdk.v1"] {
        let out = Command::new("python3")
            .arg(workspace_root().join("tests/scene/foxglove_client.py"))
            .args([&format!("ws://{listen}"), subprotocol, "3"])
            .args(["/tf", "/frame/wrench", "/robot_description", "/scene"])
            .env("PYTHONPATH", &python)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v["name"].as_str().unwrap().contains("thesis"), "{v}");
        assert_eq!(
            v["capabilities"],
            serde_json::json!([]),
            "read-only: no capability"
        );
        assert_eq!(v["schemas"]["/tf"], "foxglove.FrameTransforms");
        let got = &v["got"];
        // `--max-rate` 100 Hz by default (pipeline time; the loop runs at 1 kHz): 3 s give
        // about 300 of each; the markers at 50 Hz.
        for (topic, lo, hi) in [
            ("/tf", 200, 320),
            ("/frame/wrench", 200, 320),
            ("/scene", 100, 160),
        ] {
            let n = got[topic]["count"].as_u64().unwrap();
            assert!(
                (lo..=hi).contains(&n),
                "{subprotocol}: {n} messages on {topic} in 3 s"
            );
        }
        assert_eq!(
            got["/tf"]["first"]["transforms"].as_array().unwrap().len(),
            7
        );
        let span =
            got["/tf"]["last_ns"].as_u64().unwrap() - got["/tf"]["first_ns"].as_u64().unwrap();
        assert!(
            (2_000_000_000..3_200_000_000).contains(&span),
            "receive times span {span} ns"
        );
        // The URDF reaches a client that subscribes after the start, once.
        assert_eq!(got["/robot_description"]["count"], 1);
        assert_eq!(
            got["/robot_description"]["first"]["data"].as_str(),
            Some(urdf.as_str())
        );
    }
    let _ = Command::new("kill")
        .args(["-TERM", &view.id().to_string()])
        .status();
    let status = view.wait().unwrap();
    let mut said = String::new();
    view.stderr
        .take()
        .unwrap()
        .read_to_string(&mut said)
        .unwrap();
    assert!(status.success(), "{said}");
    assert!(
        // Told to stop, or the 30 s idle run ended first on a busy machine: either way it
        // ends cleanly.
        (said.contains("stopped by a signal") || said.contains("the pipeline ended"))
            && said.contains("connected"),
        "{said}"
    );
    stop(prefix, run, &file, &run_name);
}

#[test]
fn a_pushed_bottle_moves_in_the_recorded_scene_as_the_simulated_sensor_says() {
    let dir = std::env::temp_dir().join(format!("pliant-scene-bottle-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("bottle.mcap");
    let run_name = format!("scene_bottle_{}", std::process::id());
    let prefix = IpcPrefix::new();
    let out = pliant(
        &prefix,
        &[
            "run",
            "--var",
            "scenario=tests/scenarios/bottle_tips.ron",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            file.to_str().unwrap(),
            "--quiet",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stderr).into_owned();
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
    let python = pliant_tests::python_package("python-mcap", "mcap==1.6.0", "mcap");
    // Every /scene message's bottle: centre and orientation.
    let script = r#"
import sys, json
from mcap.reader import make_reader
with open(sys.argv[1], 'rb') as f:
    for schema, ch, msg in make_reader(f).iter_messages(topics=['/scene']):
        for e in json.loads(msg.data)['entities']:
            if e['id'] == 'obstacle 1':
                p = e['cylinders'][0]['pose']
                print(json.dumps([p['position'][k] for k in 'xyz'] + [p['orientation'][k] for k in 'xyzw']))
"#;
    let read = Command::new("python3")
        .args(["-c", script])
        .arg(&file)
        .env("PYTHONPATH", &python)
        .output()
        .unwrap();
    assert!(
        read.status.success(),
        "{}",
        String::from_utf8_lossy(&read.stderr)
    );
    let poses: Vec<Vec<f64>> = String::from_utf8_lossy(&read.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert!(poses.len() > 100, "{} poses", poses.len());
    // It starts where the scenario stands it (base (0.30, −0.05, −0.60), 0.4 m tall) …
    let first = &poses[0];
    for (got, want) in first.iter().zip([0.30, -0.05, -0.40, 0.0, 0.0, 0.0, 1.0]) {
        assert!((got - want).abs() < 1e-9, "first pose {first:?}");
    }
    // … rocks (its axis leaves the vertical) and ends where it slid, as the sensor said.
    let tilt = |p: &Vec<f64>| 2.0 * (p[3] * p[3] + p[4] * p[4]).sqrt().atan2(p[6]);
    let most = poses.iter().map(tilt).fold(0.0, f64::max);
    assert!(
        most > 0.5f64.to_radians(),
        "largest tilt {:.2}°",
        most.to_degrees()
    );
    // Its base's centre: the cylinder's centre less half its height along its axis.
    let last = poses.last().unwrap();
    let (x, y, z, w) = (last[3], last[4], last[5], last[6]);
    let axis = [
        2.0 * (x * z + y * w),
        2.0 * (y * z - x * w),
        1.0 - 2.0 * (x * x + y * y),
    ];
    let base = [last[0] - 0.2 * axis[0], last[1] - 0.2 * axis[1]];
    let moved = ((base[0] - 0.30).powi(2) + (base[1] + 0.05).powi(2)).sqrt();
    let slid_mm: f64 = said
        .split("slid ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("the sensor says how far the bottle slid: {said}"));
    assert!(slid_mm > 1.0, "it slid {slid_mm} mm");
    assert!(
        (moved * 1e3 - slid_mm).abs() < 1.5,
        "the scene's bottle moved {:.2} mm, the sensor says {slid_mm} mm",
        moved * 1e3
    );
    std::fs::remove_dir_all(&dir).ok();
}
