"""CiA 301/402 conformance of a CAN log, checked by implementations nobody at pliant wrote.

    python3 cia402_candump.py RUN/can.log

python-can reads the log (candump's own format); every SDO request in it is replayed into the
`canopen` package's `LocalNode` (its SDO server) holding a CiA 301/402 object dictionary, and
its answer must be the drive's answer in the log byte for byte. The power state machine is the
`canopen` package's own (`State402`'s transition table and statusword masks). Besides: the PDO
remapping procedure of CiA 301 (a mapping changes only while its PDO is invalid), the
transmission type, the CSP interpolation period against the SYNC period, the mode read back,
heartbeats on the producer time written, one TPDO per node per SYNC, no RPDO before the drive
is enabled. Prints what it found; exits non-zero, saying what broke, at the first violation.
"""

import statistics
import struct
import sys

import can
import canopen
from canopen.objectdictionary import (
    INTEGER8,
    INTEGER32,
    UNSIGNED8,
    UNSIGNED16,
    UNSIGNED32,
    ODRecord,
    ODVariable,
)
from canopen.profiles.p402 import State402
from canopen.sdo.exceptions import SdoAbortedError

NMT, SYNC = 0x000, 0x080
PDO_INVALID = 1 << 31


def variable(name, index, sub, data_type, access, default=0):
    v = ODVariable(name, index, sub)
    v.data_type, v.access_type, v.default = data_type, access, default
    return v


def record(name, index, members):
    r = ODRecord(name, index)
    for sub, (member, data_type, access, default) in enumerate(members):
        r.add_member(variable(member, index, sub, data_type, access, default))
    return r


def dictionary(node):
    """The objects a CiA 402 position drive has (CiA 301 §7.5, CiA 402 §6), their types and
    access as the standards give them; PDO defaults of the pre-defined connection set."""
    od = canopen.ObjectDictionary()
    od.add_object(variable("Producer heartbeat time", 0x1017, 0, UNSIGNED16, "rw"))
    for comm, mapping, cob_id in [(0x1400, 0x1600, 0x200), (0x1800, 0x1A00, 0x180)]:
        od.add_object(record("PDO communication", comm, [
            ("Highest sub-index", UNSIGNED8, "const", 2),
            ("COB-ID", UNSIGNED32, "rw", cob_id + node),
            ("Transmission type", UNSIGNED8, "rw", 0xFF),
        ]))
        od.add_object(record("PDO mapping", mapping,
                             [("Number of mapped objects", UNSIGNED8, "rw", 0)]
                             + [(f"Entry {k}", UNSIGNED32, "rw", 0) for k in range(1, 9)]))
    od.add_object(variable("Controlword", 0x6040, 0, UNSIGNED16, "rw"))
    od.add_object(variable("Statusword", 0x6041, 0, UNSIGNED16, "ro"))
    od.add_object(variable("Modes of operation", 0x6060, 0, INTEGER8, "rw"))
    od.add_object(variable("Modes of operation display", 0x6061, 0, INTEGER8, "ro"))
    od.add_object(variable("Position actual value", 0x6064, 0, INTEGER32, "ro"))
    od.add_object(variable("Target position", 0x607A, 0, INTEGER32, "rw"))
    od.add_object(record("Interpolation time period", 0x60C2, [
        ("Highest sub-index", UNSIGNED8, "const", 2),
        ("Interpolation time period value", UNSIGNED8, "rw", 1),
        ("Interpolation time index", INTEGER8, "rw", -3),
    ]))
    return od


class Drive:
    """A `LocalNode` with the dictionary above: the power state machine of `State402`, the
    mode display following the mode, CiA 301's rule that a mapping changes only while its PDO
    is invalid (abort 0x08000022)."""

    def __init__(self, node):
        self.node = node
        self.state = "SWITCH ON DISABLED"
        self.states = [self.state]
        self.answers = []
        self.local = canopen.LocalNode(node, dictionary(node))
        # On python-can's virtual bus: the LocalNode's own heartbeat producer (started by the
        # 0x1017 write) runs there; its SDO answers are taken here, to compare with the log's.
        network = canopen.Network()
        network.connect(interface="virtual", channel=f"pliant-conformance-{node}")
        self.network = network
        network.add_node(self.local)
        network.send_message = lambda can_id, data, remote=False: self.answers.append(
            (can_id, bytes(data)))
        self.local.add_write_callback(self.on_write)
        self.local.add_read_callback(self.on_read)
        self.writes = []

    def value(self, index, sub):
        obj = self.local.object_dictionary[index]
        if isinstance(obj, ODRecord):
            obj = obj[sub]
        return obj.decode_raw(self.local.get_data(index, sub))

    def on_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        if index in (0x1600, 0x1A00) and self.value(index - 0x200, 1) & PDO_INVALID == 0:
            raise SdoAbortedError(0x08000022)
        if index == 0x6040:
            # The transition this controlword commands from the present state, by canopen's table.
            for (start, end), command in State402.TRANSITIONTABLE.items():
                if start == self.state and command == value:
                    self.state = end
                    self.states.append(end)
                    break
        self.writes.append((index, subindex, value))

    def on_read(self, index, subindex, od):
        if index == 0x6041:
            return State402.SW_MASK[self.state][1]
        if index == 0x6061:
            return self.value(0x6060, 0)
        return None

    def request(self, data):
        self.answers.clear()
        self.local.sdo.on_request(0x600 + self.node, bytearray(data), 0.0)
        assert len(self.answers) == 1, f"node {self.node}: {len(self.answers)} answers"
        return self.answers[0][1]


def state_of(statusword):
    for name, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return name
    return None


def fail(why):
    print("NOT CONFORMANT:", why)
    sys.exit(1)


def main(path):
    msgs = list(can.LogReader(path))
    stamps = [m.timestamp for m in msgs]
    if not all(a <= b for a, b in zip(stamps, stamps[1:])):
        fail("the log's clock runs backwards")
    print("frames", len(msgs), "channels", sorted({m.channel for m in msgs}))
    nodes = sorted({m.arbitration_id - 0x600 for m in msgs if 0x601 <= m.arbitration_id <= 0x67F})
    if not nodes:
        fail("no SDO request in the log")
    drives = {n: Drive(n) for n in nodes}
    started = None  # index of NMT start
    enabled_at = {}
    syncs_after_start, tpdos = 0, {n: 0 for n in nodes}
    heartbeats = {n: [] for n in nodes}
    pending = {}  # node -> the answer the LocalNode gave, awaiting the log's
    compared = 0
    for i, m in enumerate(msgs):
        cob, data = m.arbitration_id, bytes(m.data)
        function, node = cob & 0x780, cob & 0x7F
        if cob == NMT:
            if len(data) != 2:
                fail(f"NMT frame of {len(data)} bytes")
            if data[0] == 0x01 and started is None:
                started = i
        elif cob == SYNC:
            if started is not None:
                syncs_after_start += 1
        elif function == 0x600 and node in drives:
            if node in pending:
                fail(f"node {node}: a second SDO request before the answer to the first")
            pending[node] = drives[node].request(data)
        elif function == 0x580 and node in drives:
            want = pending.pop(node, None)
            if want is None:
                fail(f"node {node}: an SDO answer no request asked for: {data.hex()}")
            if data != want:
                fail(f"node {node}: answered {data.hex()} where canopen's LocalNode answers "
                     f"{want.hex()} (request {i})")
            compared += 1
            if drives[node].state == "OPERATION ENABLED" and node not in enabled_at:
                enabled_at[node] = i
        elif function == 0x700 and node in drives:
            if len(data) != 1 or data[0] not in (0x00, 0x04, 0x05, 0x7F):
                fail(f"node {node}: a heartbeat {data.hex()} is no NMT state")
            heartbeats[node].append((m.timestamp, data[0]))
        elif function == 0x200 and node in drives:
            if node not in enabled_at or started is None or i < started:
                fail(f"node {node}: an RPDO before the drive was operational and enabled")
            if len(data) != 4:
                fail(f"node {node}: an RPDO of {len(data)} bytes for one INTEGER32")
        elif function == 0x180 and node in drives:
            tpdos[node] += 1
            if len(data) != 6:
                fail(f"node {node}: a TPDO of {len(data)} bytes for UNSIGNED16 + INTEGER32")
            sw = struct.unpack_from("<H", data)[0]
            if state_of(sw) is None:
                fail(f"node {node}: TPDO statusword {sw:#06x} is no CiA 402 state")
    if pending:
        fail(f"SDO requests left unanswered: {sorted(pending)}")
    print("sdo answers identical to canopen's LocalNode", compared)
    if started is None:
        fail("no NMT start")
    for n, d in drives.items():
        # CiA 301's remapping, PDO by PDO: invalidate, count 0, entries, count, type, valid.
        for comm, mapping in [(0x1400, 0x1600), (0x1800, 0x1A00)]:
            kinds = []
            for is_map, sub, v in [(ix == mapping, s, v) for (ix, s, v) in d.writes
                                   if ix in (comm, mapping)]:
                if not is_map and sub == 1:
                    kinds.append("invalidate" if v & PDO_INVALID else "validate")
                elif not is_map and sub == 2:
                    kinds.append(f"type {v}")
                elif is_map and sub == 0:
                    kinds.append(f"count {v}")
                else:
                    kinds.append("entry")
            entries = kinds.count("entry")
            want = (["invalidate", "count 0"] + ["entry"] * entries
                    + [f"count {entries}", "type 1", "validate"])
            if kinds != want or entries == 0:
                fail(f"node {n}: PDO {comm:#06x} written as {kinds}, not CiA 301's {want}")
        tpdo_map = [d.value(0x1A00, k) for k in range(1, d.value(0x1A00, 0) + 1)]
        rpdo_map = [d.value(0x1600, k) for k in range(1, d.value(0x1600, 0) + 1)]
        if tpdo_map != [0x60410010, 0x60640020] or rpdo_map != [0x607A0020]:
            fail(f"node {n}: TPDO1 maps {[hex(e) for e in tpdo_map]}, "
                 f"RPDO1 {[hex(e) for e in rpdo_map]}")
        if d.value(0x1800, 1) != 0x180 + n or d.value(0x1400, 1) != 0x200 + n:
            fail(f"node {n}: PDOs left at COB-IDs {d.value(0x1400, 1):#x}, {d.value(0x1800, 1):#x}")
        path_402 = d.states
        if path_402[:4] != ["SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON",
                            "OPERATION ENABLED"]:
            fail(f"node {n}: the 402 states went {path_402}")
        if path_402[-1] != "SWITCH ON DISABLED":
            fail(f"node {n}: left in {path_402[-1]} at the end, not disabled")
        # Heartbeats: boot-up, then the producer time written to 0x1017.
        beats = heartbeats[n]
        if not beats or beats[0][1] != 0x00:
            fail(f"node {n}: no boot-up message first")
        period = d.value(0x1017, 0) * 1e-3
        gaps = [b[0] - a[0] for a, b in zip(beats[1:], beats[2:])]
        if period <= 0 or len(gaps) < 3 or not 0.8 * period <= statistics.median(gaps) <= 1.2 * period:
            fail(f"node {n}: heartbeats every {statistics.median(gaps) if gaps else None} s, "
                 f"the producer time is {period} s")
        if 0x05 not in [b[1] for b in beats]:
            fail(f"node {n}: no heartbeat says operational")
        if d.value(0x6060, 0) == 8:
            value, exponent = d.value(0x60C2, 1), d.value(0x60C2, 2)
            sync_times = [m.timestamp for m in msgs[started:] if m.arbitration_id == SYNC]
            sync_period = statistics.median(b - a for a, b in zip(sync_times, sync_times[1:]))
            if not 0.7 <= value * 10.0 ** exponent / sync_period <= 1.3:
                fail(f"node {n}: CSP interpolation period {value}e{exponent} s, SYNC every "
                     f"{sync_period} s")
        if abs(tpdos[n] - syncs_after_start) > 1:
            fail(f"node {n}: {tpdos[n]} TPDOs for {syncs_after_start} SYNCs at type 1")
        print(f"node {n}: remapped by CiA 301, states {' -> '.join(path_402)}, "
              f"heartbeat {period} s, {tpdos[n]} TPDOs for {syncs_after_start} SYNCs")
    for d in drives.values():
        d.network.disconnect()
    print("conformant")


if __name__ == "__main__":
    main(sys.argv[1])
