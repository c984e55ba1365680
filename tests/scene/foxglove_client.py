"""A Foxglove WebSocket client written from the protocol's specification
(github.com/foxglove/ws-protocol, docs/spec.md), with the `websockets` package: connects with
the subprotocol it names, reads Server Info and Advertise, subscribes to TOPICS, and decodes
Message Data (opcode 0x01, uint32 subscription id, uint64 receive time [ns], payload; little-
endian) for SECONDS of wall time.

usage: foxglove_client.py URL SUBPROTOCOL SECONDS TOPIC...   (`*`: every advertised topic)
prints one JSON object: the server's name and capabilities, the advertised topics, and per
subscribed topic the number of messages, their first payload, and the first and last receive
times.
"""

import json
import struct
import sys
import time

from websockets.sync.client import connect


def main():
    url, subprotocol, seconds, topics = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4:]
    with connect(url, subprotocols=[subprotocol], open_timeout=5, max_size=None) as ws:
        assert ws.subprotocol == subprotocol, ws.subprotocol
        info = json.loads(ws.recv(timeout=5))
        assert info["op"] == "serverInfo", info
        channels = {}
        while not channels or not all(t in channels for t in topics if t != "*"):
            m = json.loads(ws.recv(timeout=5))
            if m["op"] == "advertise":
                for c in m["channels"]:
                    channels[c["topic"]] = c
        if topics == ["*"]:
            topics = sorted(channels)
        subscriptions = [{"id": k, "channelId": channels[t]["id"]} for k, t in enumerate(topics)]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
        got = {t: {"count": 0, "first": None, "first_ns": None, "last_ns": None} for t in topics}
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                m = ws.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(m, str):
                continue
            op, sub, stamp = struct.unpack_from("<BIQ", m, 0)
            assert op == 1, op
            g = got[topics[sub]]
            g["count"] += 1
            if g["first"] is None:
                g["first"] = json.loads(m[13:])
                g["first_ns"] = stamp
            g["last_ns"] = stamp
        print(json.dumps({
            "name": info["name"],
            "capabilities": info["capabilities"],
            "advertised": sorted(channels),
            "schemas": {t: channels[t]["schemaName"] for t in topics},
            "got": got,
        }))


main()
