"""A ROS 2 peer of pliant written from rmw_zenoh's design document, on code nobody here wrote:
the `eclipse-zenoh` package (the session, subscribers, liveliness) and `rosbags` (the Jazzy
type store: the RIHS01 hashes in the keys, CDR both ways).

    zenoh_peer.py ENDPOINT SECRET_FILE listen DOMAIN NAMESPACE COUNT
        liveliness tokens under @ros2_lv/DOMAIN, parsed as rmw_zenoh writes them; then COUNT
        samples of NAMESPACE/wrench (WrenchStamped) and NAMESPACE/joint_states (JointState),
        decoded; one JSON object on stdout.
    zenoh_peer.py ENDPOINT SECRET_FILE target DOMAIN TOPIC FRAME X Y Z
        puts one PoseStamped on TOPIC and prints the first message on TOPIC_result.
    zenoh_peer.py ENDPOINT SECRET_FILE garbage DOMAIN TOPIC
        puts bytes that are no PoseStamped on TOPIC; prints the first result.
    zenoh_peer.py ENDPOINT SECRET_FILE stranger DOMAIN NAMESPACE
        a peer with a wrong password: whether its session opened, and how many wrench
        samples it received while a session with the secret received 20.

The session authenticates as the bridge's loopback peers do (user `pliant`, the password in
SECRET_FILE, this user's only)."""

import json
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)


def key(domain, topic, type_name):
    """rmw_zenoh's data key: <domain>/<topic>/<pkg>::msg::dds_::<Name>_/<RIHS01 hash>."""
    pkg, kind, name = type_name.split("/")
    return f"{domain}/{topic.lstrip('/')}/{pkg}::{kind}::dds_::{name}_/{TS.hash_rihs01(type_name)}"


def parse_token(k):
    """A liveliness token as the design document's grammar has it, fields un-mangled
    (`%` for `/`); raises on anything else."""
    parts = k.split("/")
    assert parts[0] == "@ros2_lv", k
    domain, zid, nid, eid, kind, enclave, namespace, node = parts[1:9]
    assert kind in ("NN", "MP", "MS", "SS", "SC"), k
    assert all(c in "0123456789abcdef" for c in zid) and zid, k
    t = {
        "domain": int(domain),
        "zid": zid,
        "node_id": int(nid),
        "entity_id": int(eid),
        "kind": kind,
        "enclave": enclave.replace("%", "/"),
        "namespace": namespace.replace("%", "/"),
        "node": node,
    }
    rest = parts[9:]
    if kind == "NN":
        assert not rest, k
        assert t["entity_id"] == t["node_id"], k
    else:
        topic, type_name, type_hash, qos = rest
        t["topic"] = topic.replace("%", "/")
        t["type"] = type_name
        t["hash"] = type_hash
        q = qos.split(":")
        assert len(q) == 6, qos
        t["qos"] = {"reliability": q[0], "durability": q[1], "history": q[2]}
    return t


def session(endpoint, secret_file):
    password = open(secret_file).read().strip()
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/auth/usrpwd/user", '"pliant"')
    c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return zenoh.open(c)


def attachment(a):
    """rmw_zenoh's attachment: i64 sequence, i64 source timestamp [ns], LEB128 16, the GID."""
    b = bytes(a.to_bytes()) if a is not None else b""
    assert len(b) == 33 and b[16] == 16, b
    return {
        "sequence": int.from_bytes(b[0:8], "little", signed=True),
        "source_ns": int.from_bytes(b[8:16], "little", signed=True),
        "gid": b[17:].hex(),
    }


def listen(s, domain, namespace, count):
    tokens = []
    for reply in s.liveliness().get(f"@ros2_lv/{domain}/**", timeout=3.0):
        if reply.ok is not None:
            tokens.append(parse_token(str(reply.ok.key_expr)))
    got = {"wrench": [], "joint_states": []}
    done = threading.Event()
    types = {
        "wrench": "geometry_msgs/msg/WrenchStamped",
        "joint_states": "sensor_msgs/msg/JointState",
    }

    def handler(name):
        def on(sample):
            if len(got[name]) >= count:
                return
            m = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), types[name])
            entry = {
                "stamp_ns": m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                "frame_id": m.header.frame_id,
                "attachment": attachment(sample.attachment),
            }
            if name == "wrench":
                entry["force"] = [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
                entry["torque"] = [m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
            else:
                entry["name"] = list(m.name)
                entry["position"] = [float(v) for v in m.position]
                entry["velocity"] = [float(v) for v in m.velocity]
            got[name].append(entry)
            if all(len(v) >= count for v in got.values()):
                done.set()

        return on

    subs = [
        s.declare_subscriber(key(domain, f"{namespace}/{n}", types[n]), handler(n))
        for n in got
    ]
    done.wait(timeout=20)
    for sub in subs:
        sub.undeclare()
    print(json.dumps({"tokens": tokens, "samples": got}))


def garbage(s, domain, topic):
    payload = bytes([0, 1, 0, 0]) + bytes(range(7))
    put_until_answered(s, domain, topic, payload)


def stranger(endpoint, secret_file, domain, namespace):
    """A session with a wrong password beside one with the secret, both on the wrench: how
    many samples the stranger got while the owner's session received 20."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/timeout_ms", "2000")
    c.insert_json5("transport/auth/usrpwd/user", '"pliant"')
    c.insert_json5("transport/auth/usrpwd/password", '"not-the-secret"')
    try:
        s = zenoh.open(c)
    except Exception as e:  # refused at the handshake
        print(json.dumps({"opened": False, "samples": 0, "owner_samples": None, "error": str(e)}))
        return
    wrench = key(domain, f"{namespace}/wrench", "geometry_msgs/msg/WrenchStamped")
    n = [0]
    owner_n = [0]
    owner_done = threading.Event()

    def on(_sample):
        n[0] += 1

    def on_owner(_sample):
        owner_n[0] += 1
        if owner_n[0] >= 20:
            owner_done.set()

    sub = s.declare_subscriber(wrench, on)
    owner = session(endpoint, secret_file)
    owner_sub = owner.declare_subscriber(wrench, on_owner)
    # The window is the owner's 20 samples (0.2 s at 100 Hz), at most 10 s.
    owner_done.wait(timeout=10)
    owner_sub.undeclare()
    sub.undeclare()
    owner.close()
    s.close()
    print(json.dumps({"opened": True, "samples": n[0], "owner_samples": owner_n[0]}))


def put_until_answered(s, domain, topic, payload):
    results = []
    got = threading.Event()

    def on(sample):
        m = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), "std_msgs/msg/String")
        results.append(json.loads(m.data))
        got.set()

    sub = s.declare_subscriber(key(domain, topic + "_result", "std_msgs/msg/String"), on)
    pub = s.declare_publisher(key(domain, topic, "geometry_msgs/msg/PoseStamped"))
    gid = bytes(range(16))
    # Sent until answered: a put before the bridge's subscription reached this session is lost.
    for seq in range(1, 40):
        att = seq.to_bytes(8, "little") + time.time_ns().to_bytes(8, "little") + bytes([16]) + gid
        pub.put(payload, attachment=att)
        if got.wait(timeout=0.5):
            break
    sub.undeclare()
    print(json.dumps({"results": results}))


def target(s, domain, topic, frame, xyz):
    Time = TS.types["builtin_interfaces/msg/Time"]
    Header = TS.types["std_msgs/msg/Header"]
    Pose = TS.types["geometry_msgs/msg/Pose"]
    Point = TS.types["geometry_msgs/msg/Point"]
    Quaternion = TS.types["geometry_msgs/msg/Quaternion"]
    PoseStamped = TS.types["geometry_msgs/msg/PoseStamped"]
    now = time.time_ns()
    msg = PoseStamped(
        header=Header(stamp=Time(sec=now // 10**9, nanosec=now % 10**9), frame_id=frame),
        pose=Pose(position=Point(x=xyz[0], y=xyz[1], z=xyz[2]), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
    )
    payload = bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
    put_until_answered(s, domain, topic, payload)


def main():
    endpoint, secret, mode, domain = sys.argv[1:5]
    if mode == "stranger":
        stranger(endpoint, secret, int(domain), sys.argv[5])
        return
    s = session(endpoint, secret)
    try:
        if mode == "listen":
            listen(s, int(domain), sys.argv[5], int(sys.argv[6]))
        elif mode == "garbage":
            garbage(s, int(domain), sys.argv[5])
        else:
            frame, x, y, z = sys.argv[6], *map(float, sys.argv[7:10])
            target(s, int(domain), sys.argv[5], frame, (x, y, z))
    finally:
        s.close()


if __name__ == "__main__":
    main()
