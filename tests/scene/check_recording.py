"""Reads a pliant recording with the MCAP project's Python reader (`mcap`), validates every
message of its Foxglove channels with Foxglove's published JSON schemas (`jsonschema`), and
prints what tests/scene.rs compares: the tool frame composed from `/tf` at a few ticks with the
joints the drive published at those ticks, the URDF attachment and `/robot_description`, and
the entity ids `/scene` carried.

It also resolves every message path of the Foxglove layout (docs/foxglove/pliant-layout.json)
in the recording: a plot of a topic or field the recording lacks is an empty panel.

usage: check_recording.py RECORDING SCHEMA_DIR SEED LAYOUT
"""

import re

import json
import random
import sys

import jsonschema
from mcap.reader import make_reader


def compose(transforms, to):
    """The pose of frame `to` in the root: position and rotation (row-major 3x3)."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    chain = []
    frame = to
    while frame in by_child:
        t = by_child[frame]
        chain.append(t)
        frame = t["parent_frame_id"]
    p = [0.0, 0.0, 0.0]
    r = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for t in reversed(chain):
        tr = t["translation"]
        v = [tr["x"], tr["y"], tr["z"]]
        p = [p[i] + sum(r[i][k] * v[k] for k in range(3)) for i in range(3)]
        q = t["rotation"]
        x, y, z, w = q["x"], q["y"], q["z"], q["w"]
        m = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        r = [[sum(r[i][k] * m[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    return p, frame


def main():
    path, schema_dir, seed, layout_path = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    schemas = {
        name: json.load(open(f"{schema_dir}/{name.split('.')[1]}.json"))
        for name in ("foxglove.FrameTransforms", "foxglove.SceneUpdate")
    }
    validators = {n: jsonschema.Draft7Validator(s) for n, s in schemas.items()}
    tf = {}
    joints = {}
    entity_ids = set()
    validated = {}
    description = None
    attachments = {}
    first = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.topic not in first and channel.message_encoding == "json":
                first[channel.topic] = json.loads(message.data)
            if schema is not None and schema.name in validators:
                # The schema in the file is Foxglove's own.
                assert json.loads(schema.data) == schemas[schema.name], schema.name
                value = json.loads(message.data)
                validators[schema.name].validate(value)
                validated[channel.topic] = validated.get(channel.topic, 0) + 1
                if channel.topic == "/tf":
                    tf[message.log_time] = value["transforms"]
                elif channel.topic == "/scene":
                    entity_ids.update(e["id"] for e in value["entities"])
            elif channel.topic == "/drive/joint_state":
                value = json.loads(message.data)
                joints[message.log_time] = value["position"]
            elif channel.topic == "/robot_description":
                description = json.loads(message.data)["data"]
        f.seek(0)
        for a in make_reader(f).iter_attachments():
            attachments[a.name] = (a.media_type, a.data.decode())
    both = sorted(set(tf) & set(joints))
    picked = random.Random(seed).sample(both, min(5, len(both)))
    samples = []
    for t in picked:
        p, root = compose(tf[t], "tool")
        samples.append({"log_time": t, "joints": joints[t], "tool": p, "root": root})
    layout = json.load(open(layout_path))
    unresolved = []
    for panel in layout["configById"].values():
        for p in panel.get("paths", []):
            topic, _, field = p["value"].partition(".")
            value = first.get(topic)
            for part in re.findall(r"[A-Za-z_]+|\[\d+\]", field):
                if value is None:
                    break
                if part.startswith("["):
                    i = int(part[1:-1])
                    value = value[i] if isinstance(value, list) and i < len(value) else None
                else:
                    value = value.get(part) if isinstance(value, dict) else None
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                unresolved.append(p["value"])
        for layer in panel.get("layers", {}).values():
            if layer.get("sourceType") == "topic" and layer["topic"] not in first:
                unresolved.append(layer["topic"])
        for topic in panel.get("topics", {}):
            if topic not in first:
                unresolved.append(topic)
    print(json.dumps({
        "layout_unresolved": unresolved,
        "validated": validated,
        "tf_ticks": len(tf),
        "joint_ticks": len(joints),
        "samples": samples,
        "entity_ids": sorted(entity_ids),
        "robot_description": description,
        "attachments": attachments,
    }))


main()
