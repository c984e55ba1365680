//! pliant-ros2 against what nobody here wrote: the `rosbags` package's ROS 2 Jazzy type store
//! (pure Python) computes the same RIHS01 type hashes for the types pliant speaks, and its CDR
//! deserializer reads pliant's bytes back to the same values.

use std::process::Command;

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
