//! pliant-ros2 against what nobody here wrote: the `rosbags` package's ROS 2 Jazzy type store
//! (pure Python) computes the same RIHS01 type hashes for the types pliant speaks, and its CDR
//! deserializer reads pliant's bytes back to the same values.

use std::process::Command;
use std::time::Duration;

use pliant_ros2::messages::{
    Header, JointState, PoseStamped, Ros2Message, TfMessage, Time, TransformStamped, WrenchStamped,
};
use pliant_ros2::{Distro, type_hash};

const TYPES: [&str; 6] = [
    "std_msgs/msg/String",
    "std_msgs/msg/Header",
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/PoseStamped",
    "tf2_msgs/msg/TFMessage",
    "sensor_msgs/msg/JointState",
];

/// Runs `script` with the `rosbags` package (from PyPI, into the target folder); its stdout
/// as JSON.
fn rosbags(script: &str, args: &[String]) -> serde_json::Value {
    let path = pliant_tests::python_package("python-rosbags", "rosbags==0.11.0", "rosbags");
    let out = Command::new("python3")
        .args(["-c", script])
        .args(args)
        .env("PYTHONPATH", path)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_type_hashes_are_those_rosbags_computes_for_jazzy() {
    let theirs = rosbags(
        r#"
import sys, json
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS2_JAZZY)
print(json.dumps({t: ts.hash_rihs01(t) for t in sys.argv[1:]}))
"#,
        &TYPES.map(String::from),
    );
    for t in TYPES {
        assert_eq!(
            type_hash(t, Distro::Jazzy).as_deref(),
            theirs[t].as_str(),
            "{t}: pliant's hashed JSON is {}",
            pliant_ros2::hash::hashed_json(t).unwrap()
        );
    }
}

fn header(frame: &str) -> Header {
    Header {
        stamp: Time::from_ns(12_345_678_901),
        frame_id: frame.into(),
    }
}

#[test]
fn rosbags_reads_pliants_cdr_back_to_the_same_values() {
    let wrench = WrenchStamped {
        header: header("ft_sensor"),
        force: [1.5, -2.25, 9.81],
        torque: [0.01, -0.02, 0.03],
    };
    let pose = PoseStamped {
        header: header("base_link"),
        position: [0.4, -0.1, -0.1],
        orientation: [0.0, 0.0, 0.6, 0.8],
    };
    let tf = TfMessage {
        transforms: vec![
            TransformStamped {
                header: header("base_link"),
                child_frame_id: "shoulder_1".into(),
                translation: [0.0, 0.0, 0.0],
                rotation: [0.0, 0.6, 0.0, 0.8],
            },
            TransformStamped {
                header: header("upper_arm"),
                child_frame_id: "forearm".into(),
                translation: [0.0, 0.0, -0.27],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
        ],
    };
    let joints = JointState {
        header: header(""),
        name: ["joint1", "joint2", "joint3", "joint4"]
            .map(String::from)
            .to_vec(),
        position: vec![0.1, -0.2, 0.3, -0.4],
        velocity: vec![1.0, 2.0, 3.0, 4.0],
        effort: vec![],
    };
    let hex = |b: Vec<u8>| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    let args = vec![
        WrenchStamped::TYPE_NAME.to_string(),
        hex(wrench.to_cdr()),
        PoseStamped::TYPE_NAME.to_string(),
        hex(pose.to_cdr()),
        TfMessage::TYPE_NAME.to_string(),
        hex(tf.to_cdr()),
        JointState::TYPE_NAME.to_string(),
        hex(joints.to_cdr()),
    ];
    let v = rosbags(
        r#"
import sys, json
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS2_JAZZY)
def plain(m):
    if hasattr(m, '__dataclass_fields__'):
        return {k: plain(getattr(m, k)) for k in m.__dataclass_fields__ if k != '__msgtype__'}
    if hasattr(m, 'tolist'):
        return m.tolist()
    if isinstance(m, list):
        return [plain(x) for x in m]
    return m
out = {}
args = sys.argv[1:]
for typ, data in zip(args[::2], args[1::2]):
    out[typ] = plain(ts.deserialize_cdr(bytes.fromhex(data), typ))
print(json.dumps(out))
"#,
        &args,
    );
    let stamp = serde_json::json!({"sec": 12, "nanosec": 345_678_901});
    let w = &v["geometry_msgs/msg/WrenchStamped"];
    assert_eq!(w["header"]["stamp"], stamp);
    assert_eq!(w["header"]["frame_id"], "ft_sensor");
    assert_eq!(
        w["wrench"]["force"],
        serde_json::json!({"x": 1.5, "y": -2.25, "z": 9.81})
    );
    assert_eq!(
        w["wrench"]["torque"],
        serde_json::json!({"x": 0.01, "y": -0.02, "z": 0.03})
    );
    let p = &v["geometry_msgs/msg/PoseStamped"];
    assert_eq!(
        p["pose"]["position"],
        serde_json::json!({"x": 0.4, "y": -0.1, "z": -0.1})
    );
    assert_eq!(p["pose"]["orientation"]["w"], 0.8);
    let t = &v["tf2_msgs/msg/TFMessage"]["transforms"];
    assert_eq!(t[1]["child_frame_id"], "forearm");
    assert_eq!(t[1]["header"]["frame_id"], "upper_arm");
    assert_eq!(t[1]["transform"]["translation"]["z"], -0.27);
    assert_eq!(t[0]["transform"]["rotation"]["y"], 0.6);
    let j = &v["sensor_msgs/msg/JointState"];
    assert_eq!(
        j["name"],
        serde_json::json!(["joint1", "joint2", "joint3", "joint4"])
    );
    assert_eq!(j["position"], serde_json::json!([0.1, -0.2, 0.3, -0.4]));
    assert_eq!(j["velocity"], serde_json::json!([1.0, 2.0, 3.0, 4.0]));
    assert_eq!(j["effort"], serde_json::json!([]));
}

#[test]
fn the_ros2msg_schemas_parse_in_rosbags_to_its_own_definitions_of_the_types() {
    let mut args = Vec::new();
    for t in TYPES {
        args.push(t.to_string());
        args.push(pliant_ros2::types::ros2msg_schema(t).unwrap());
    }
    // rosbags parses each schema (its `.msg` parser, as an MCAP ROS 2 reader does) and compares
    // every type it defines with its own Jazzy definition of that type.
    let v = rosbags(
        r#"
import sys, json
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
ts = get_typestore(Stores.ROS2_JAZZY)
out = {}
args = sys.argv[1:]
for typ, text in zip(args[::2], args[1::2]):
    parts = text.split('=' * 80 + '\n')
    found = get_types_from_msg(parts[0], typ)
    for p in parts[1:]:
        head, body = p.split('\n', 1)
        name = head.removeprefix('MSG: ')
        pkg, n = name.split('/')
        found.update(get_types_from_msg(body, f'{pkg}/msg/{n}'))
    out[typ] = {name: str(defn) == str(ts.fielddefs[name]) for name, defn in found.items()}
print(json.dumps(out))
"#,
        &args,
    );
    for t in TYPES {
        let checked = v[t].as_object().unwrap();
        assert!(checked.contains_key(t), "{t}: {v}");
        for (name, same) in checked {
            assert_eq!(
                same,
                &serde_json::json!(true),
                "{t}: {name} differs from rosbags' definition"
            );
        }
    }
}

#[test]
fn a_ros2_recording_reads_in_the_mcap_ros2_reader_with_the_json_recordings_values() {
    let dir = std::env::temp_dir().join(format!("pliant-ros2-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let record = |encoding: &str| {
        let file = dir.join(format!("{encoding}.mcap"));
        let run_name = format!("ros2_rec_{encoding}_{}", std::process::id());
        let prefix = pliant_tests::IpcPrefix::new();
        let out = pliant_tests::pliant(
            &prefix,
            &[
                "run",
                "--scenario",
                "detour_1",
                "--ticks",
                "3000",
                "--var",
                &format!("run_name={run_name}"),
                "--record",
                file.to_str().unwrap(),
                "--record-encoding",
                encoding,
                "--quiet",
            ],
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::remove_dir_all(pliant_tests::workspace_root().join("runs").join(run_name)).ok();
        file
    };
    let (json, ros2) = (record("json"), record("ros2"));
    let path = pliant_tests::python_package(
        "python-mcap-ros2",
        "mcap==1.6.0 mcap-ros2-support==0.5.5",
        "mcap_ros2",
    );
    // The MCAP project's ROS 2 reader decodes every message from the schema text in the file.
    let script = r#"
import sys, json
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
ros2, plain = sys.argv[1], sys.argv[2]
counts, schemas, wrench, joints, tf_tool = {}, {}, {}, {}, None
for m in read_ros2_messages(ros2):
    t = m.channel.topic
    counts[t] = counts.get(t, 0) + 1
    schemas[t] = m.schema.name
    if t == '/frame/wrench':
        f = m.ros_msg.wrench.force
        wrench[m.log_time_ns] = [f.x, f.y, f.z, m.ros_msg.header.frame_id]
    elif t == '/drive/joint_state':
        joints[m.log_time_ns] = [list(m.ros_msg.name), list(m.ros_msg.position)]
    elif t == '/tf' and tf_tool is None:
        tf_tool = [(x.header.frame_id, x.child_frame_id) for x in m.ros_msg.transforms]
same = differ = 0
with open(plain, 'rb') as f:
    for schema, ch, msg in make_reader(f).iter_messages(topics=['/frame/wrench', '/drive/joint_state']):
        v = json.loads(msg.data)
        if ch.topic == '/frame/wrench':
            got = wrench.get(msg.log_time)
            ok = got is not None and got[:3] == v['force'] and got[3] == 'base_link'
        else:
            got = joints.get(msg.log_time)
            ok = got is not None and got[1] == v['position'] and got[0] == ['joint1', 'joint2', 'joint3', 'joint4']
        same += ok
        differ += not ok
print(json.dumps({'counts': counts, 'schemas': schemas, 'same': same, 'differ': differ, 'tf': tf_tool}))
"#;
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(&ros2)
        .arg(&json)
        .env("PYTHONPATH", path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        v["schemas"]["/frame/wrench"],
        "geometry_msgs/msg/WrenchStamped"
    );
    assert_eq!(
        v["schemas"]["/drive/joint_state"],
        "sensor_msgs/msg/JointState"
    );
    assert_eq!(
        v["schemas"]["/safety/reference"],
        "geometry_msgs/msg/PoseStamped"
    );
    assert_eq!(v["schemas"]["/tf"], "tf2_msgs/msg/TFMessage");
    assert_eq!(v["counts"]["/tf"], 3000);
    assert_eq!(v["counts"]["/robot_description"], 1);
    // Every wrench and joint state of the json recording, the same values in the ROS 2 one.
    assert_eq!(v["differ"], 0, "{v}");
    assert!(v["same"].as_u64().unwrap() >= 5_998, "{v}");
    assert_eq!(v["tf"][6], serde_json::json!(["ft_sensor", "tool"]));
    std::fs::remove_dir_all(&dir).ok();
}

/// A free loopback TCP port (closed again: the bridge takes it).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The loopback secret the robot's bridge keeps for `port` (owner-only; the bridge's
/// session.rs says where).
fn secret_file(port: u16) -> std::path::PathBuf {
    let dir = match std::env::var_os("XDG_RUNTIME_DIR") {
        Some(d) if !d.is_empty() => std::path::PathBuf::from(d).join("pliant"),
        // SAFETY: geteuid has no preconditions.
        _ => std::path::PathBuf::from(format!("/tmp/pliant-{}", unsafe { libc::geteuid() })),
    };
    dir.join(format!("bridge-loopback_{port}.secret"))
}

/// eclipse-zenoh and rosbags from PyPI, in the target folder.
fn peer_packages() -> std::path::PathBuf {
    pliant_tests::python_package(
        "python-ros2-peer",
        "rosbags==0.11.0 eclipse-zenoh==1.10.0",
        "rosbags, zenoh",
    )
}

/// Runs tests/ros2/zenoh_peer.py (eclipse-zenoh and rosbags from PyPI) with `args`; its JSON.
fn zenoh_peer(args: &[String]) -> serde_json::Value {
    let path = peer_packages();
    let script = pliant_tests::workspace_root().join("tests/ros2/zenoh_peer.py");
    let out = Command::new("python3")
        .arg(script)
        .args(args)
        .env("PYTHONPATH", path)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "zenoh_peer.py {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!("{e}: {}", String::from_utf8_lossy(&out.stdout));
    })
}

/// `pliant echo --json PORT` of every tick from now until [`EchoUntil::stop`]: the values of
/// a window that holds whatever a peer received meanwhile, however late that peer started (a
/// Python interpreter importing zenoh took over 4 s on a busy CI machine once).
struct EchoUntil {
    child: std::process::Child,
    reader: std::thread::JoinHandle<String>,
}

fn echo_until(prefix: &pliant_tests::IpcPrefix, port: &'static str) -> EchoUntil {
    let mut child = Command::new(pliant_tests::pliant_bin())
        .args(["echo", port, "--every-ms", "0", "--timeout", "10", "--json"])
        .current_dir(pliant_tests::workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("pliant echo");
    let mut stdout = child.stdout.take().expect("piped");
    // Read as it comes: a full pipe would stall the echo.
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut text);
        text
    });
    EchoUntil { child, reader }
}

impl EchoUntil {
    /// Ends the echo (SIGTERM: it closes its subscriber and exits); the values it printed.
    fn stop(mut self) -> Vec<serde_json::Value> {
        pliant_tests::kill(self.child.id() as i32, 15);
        let _ = self.child.wait();
        let text = self.reader.join().expect("echo reader");
        pliant_tests::echoed_values(&text)
            .into_iter()
            .map(|e| e.value)
            .collect()
    }
}

fn numbers(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("numbers: {v}"))
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

fn same(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1.0))
}

/// The ROS 2 face of `ros2.ron`, seen by a peer written from rmw_zenoh's design document on
/// eclipse-zenoh and rosbags: the node and its topics by their liveliness tokens, the wrench
/// and the joints on their documented keys with the values `pliant echo` shows for the same
/// ticks, and a PoseStamped on the target topic that moves the arm — one out of reach, or in
/// another frame, refused and said.
#[test]
fn a_running_pipeline_is_a_ros2_node_to_an_eclipse_zenoh_peer() {
    use pliant_tests::processes::{echo, spawn, wait_for, write};
    // Installed first: the echoes below cover the peer's seconds, not pip's.
    peer_packages();
    let prefix = pliant_tests::IpcPrefix::new();
    let port = free_port();
    let text = std::fs::read_to_string(pliant_tests::workspace_root().join("ros2.ron")).unwrap();
    assert!(text.contains("\"tcp/127.0.0.1:7447\""));
    let text = text.replace(
        "\"tcp/127.0.0.1:7447\"",
        &format!("\"tcp/127.0.0.1:{port}\""),
    );
    let file = write(&prefix, "ros2.ron", &text);
    let run_name = format!("test_ros2_{}", prefix.0);
    let run = spawn(
        &prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--var",
            "scenario=tests/scenarios/idle.ron",
            "--var",
            &format!("run_name={run_name}"),
        ],
    );
    wait_for("the arm in standby", Duration::from_secs(60), || {
        pliant_tests::echoed_mode(&echo(&prefix, "safety.mode"))
            == Some(pliant_sdk::SafetyMode::STANDBY)
    });
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let secret = secret_file(port).display().to_string();
    let wrench = echo_until(&prefix, "frame.wrench");
    let joints = echo_until(&prefix, "drive.joint_state");
    let seen = zenoh_peer(&[
        endpoint.clone(),
        secret.clone(),
        "listen".into(),
        "0".into(),
        "/pliant".into(),
        "20".into(),
    ]);
    let (wrench, joints) = (wrench.stop(), joints.stop());

    // The node and its topics, as `ros2 node list` / `ros2 topic list` would find them.
    let tokens = seen["tokens"].as_array().unwrap();
    let node = tokens
        .iter()
        .find(|t| t["kind"] == "NN")
        .unwrap_or_else(|| panic!("no node token in {tokens:?}"));
    assert_eq!(
        (node["namespace"].as_str(), node["node"].as_str()),
        (Some("/pliant"), Some("pliant"))
    );
    let endpoint_of = |kind: &str, topic: &str| {
        tokens
            .iter()
            .find(|t| t["kind"] == kind && t["topic"] == topic)
            .unwrap_or_else(|| panic!("no {kind} token for {topic} in {tokens:?}"))
    };
    for (topic, ty) in [
        ("/pliant/wrench", "geometry_msgs/msg/WrenchStamped"),
        ("/pliant/joint_states", "sensor_msgs/msg/JointState"),
        ("/pliant/reference", "geometry_msgs/msg/PoseStamped"),
        ("/pliant/target_current", "geometry_msgs/msg/PoseStamped"),
        ("/pliant/safety", "std_msgs/msg/String"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/pliant/target_result", "std_msgs/msg/String"),
    ] {
        let t = endpoint_of("MP", topic);
        assert_eq!(t["zid"], node["zid"], "{topic}: the node's session");
        let dds = {
            let mut p = ty.split('/');
            let (pkg, kind, name) = (p.next().unwrap(), p.next().unwrap(), p.next().unwrap());
            format!("{pkg}::{kind}::dds_::{name}_")
        };
        assert_eq!(t["type"], dds.as_str(), "{topic}");
        assert_eq!(
            t["hash"],
            type_hash(ty, Distro::Jazzy).unwrap().as_str(),
            "{topic}"
        );
    }
    let sub = endpoint_of("MS", "/pliant/target");
    assert_eq!(sub["type"], "geometry_msgs::msg::dds_::PoseStamped_");

    // The samples: decoded by rosbags, equal to what echo printed for the same tick.
    let by_stamp = |echoed: &[serde_json::Value]| {
        echoed
            .iter()
            .map(|v| (v["header"]["stamp_ns"].as_u64().unwrap(), v.clone()))
            .collect::<std::collections::HashMap<u64, serde_json::Value>>()
    };
    let (wrench, joints) = (by_stamp(&wrench), by_stamp(&joints));
    let check_sequence = |samples: &[serde_json::Value], what: &str| {
        let seqs: Vec<i64> = samples
            .iter()
            .map(|s| s["attachment"]["sequence"].as_i64().unwrap())
            .collect();
        assert!(
            seqs.windows(2).all(|w| w[1] > w[0]),
            "{what}: sequence numbers {seqs:?}"
        );
        let gid = &samples[0]["attachment"]["gid"];
        assert!(
            samples.iter().all(|s| &s["attachment"]["gid"] == gid),
            "{what}: one GID"
        );
        let stamps: Vec<u64> = samples
            .iter()
            .map(|s| s["stamp_ns"].as_u64().unwrap())
            .collect();
        assert!(
            stamps.windows(2).all(|w| w[1] >= w[0] + 9_000_000),
            "{what}: at most 100 Hz of pipeline time: {stamps:?}"
        );
    };
    let ws = seen["samples"]["wrench"].as_array().unwrap();
    assert_eq!(ws.len(), 20, "{seen}");
    check_sequence(ws, "wrench");
    let mut matched = 0;
    for s in ws {
        assert_eq!(
            s["frame_id"], "base_link",
            "frame.wrench is in the base frame"
        );
        if let Some(e) = wrench.get(&s["stamp_ns"].as_u64().unwrap()) {
            assert!(
                same(&numbers(&s["force"]), &numbers(&e["force"])),
                "{s} vs {e}"
            );
            assert!(
                same(&numbers(&s["torque"]), &numbers(&e["torque"])),
                "{s} vs {e}"
            );
            matched += 1;
        }
    }
    assert!(
        matched >= 5,
        "only {matched} of 20 wrench samples had an echoed tick: theirs {:?}, echoed {} from {:?} to {:?}",
        ws.iter()
            .map(|s| s["stamp_ns"].as_u64().unwrap())
            .collect::<Vec<_>>(),
        wrench.len(),
        wrench.keys().min(),
        wrench.keys().max()
    );
    let js = seen["samples"]["joint_states"].as_array().unwrap();
    assert_eq!(js.len(), 20, "{seen}");
    check_sequence(js, "joint_states");
    let mut matched = 0;
    for s in js {
        assert_eq!(
            s["name"],
            serde_json::json!(["joint1", "joint2", "joint3", "joint4"])
        );
        if let Some(e) = joints.get(&s["stamp_ns"].as_u64().unwrap()) {
            assert!(
                same(&numbers(&s["position"]), &numbers(&e["position"])),
                "{s} vs {e}"
            );
            assert!(
                same(&numbers(&s["velocity"]), &numbers(&e["velocity"])),
                "{s} vs {e}"
            );
            matched += 1;
        }
    }
    assert!(
        matched >= 5,
        "only {matched} of 20 joint samples had an echoed tick"
    );

    // A target from ROS 2 moves the arm; one out of reach, or in another frame, does not.
    let target = |frame: &str, xyz: [&str; 3]| {
        let mut args = vec![
            endpoint.clone(),
            secret.clone(),
            "target".into(),
            "0".into(),
        ];
        args.extend(["/pliant/target", frame, xyz[0], xyz[1], xyz[2]].map(String::from));
        let v = zenoh_peer(&args);
        v["results"][0].clone()
    };
    let before = pliant_tests::processes::joints(&echo(&prefix, "drive.joint_state"));
    let far = target("base_link", ["3.0", "0.0", "0.0"]);
    assert_eq!(far["decision"], "rejected", "{far}");
    assert_eq!(far["by"], "safety", "{far}");
    let elsewhere = target("camera", ["0.3", "-0.2", "-0.2"]);
    assert_eq!(elsewhere["decision"], "refused", "{elsewhere}");
    assert!(
        elsewhere["why"].as_str().unwrap().contains("base_link"),
        "{elsewhere}"
    );
    let mut args = vec![
        endpoint.clone(),
        secret.clone(),
        "garbage".into(),
        "0".into(),
    ];
    args.push("/pliant/target".into());
    let junk = zenoh_peer(&args)["results"][0].clone();
    assert_eq!(junk["decision"], "refused", "{junk}");
    assert!(
        junk["why"]
            .as_str()
            .unwrap()
            .contains("not a geometry_msgs/msg/PoseStamped"),
        "{junk}"
    );
    // Without this user's secret, nothing: no session (or one that receives nothing).
    let stranger = zenoh_peer(&[
        endpoint.clone(),
        secret.clone(),
        "stranger".into(),
        "0".into(),
        "/pliant".into(),
    ]);
    assert_eq!(stranger["samples"], 0, "{stranger}");
    assert!(
        stranger["owner_samples"].is_null() || stranger["owner_samples"].as_u64() >= Some(20),
        "the window the stranger was watched: {stranger}"
    );
    let near = target("base_link", ["0.3", "-0.2", "-0.2"]);
    assert_eq!(near["decision"], "accepted", "{near}");
    wait_for("the target reached", Duration::from_secs(30), || {
        pliant_tests::echoed_event(&echo(&prefix, "safety.mode"))
            == Some(pliant_sdk::SafetyEvent::TARGET_REACHED)
    });
    let after = pliant_tests::processes::joints(&echo(&prefix, "drive.joint_state"));
    assert!(
        before.iter().zip(&after).any(|(a, b)| (a - b).abs() > 1e-3),
        "the arm moved: {before:?} → {after:?}"
    );
    let out = run.finish();
    let err = String::from_utf8_lossy(&out.stderr);
    for said in [
        "ROS 2 node /pliant/pliant in domain 0",
        "from /pliant/target: rejected by `safety`",
        "from /pliant/target: refused: its frame is \"camera\"",
        "from /pliant/target: accepted by `safety`",
    ] {
        assert!(err.contains(said), "the run says {said:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(pliant_tests::workspace_root().join("runs").join(run_name));
}
