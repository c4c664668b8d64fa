#!/usr/bin/env python3
"""A second reading of a candump log, by code we did not write: python-can's reader of the
candump -L format (`can.CanutilsLogReader`) and python-canopen's tables (NMT states, SDO
command specifiers and abort codes, EMCY descriptions). It checks the exchange as CiA 301
and CiA 402 describe it, independently of vservo's own decoder (tests/hil/src/candump_log.rs):

- every frame is of the predefined connection set of `--nodes` and the master `--master`;
- between two SYNCs each node gets one RPDO1 before the SYNC and sends one TPDO1 after it;
- every SDO request is answered by the same node, none aborted;
- NMT commands, the nodes' last heartbeat states, EMCYs decoded;
- the SYNC period from candump's kernel receive times (p50, p99, max).

    decode_candump.py LOG --nodes 1,2,3 --master 127 [--between 0x7ee,0x7ef]

`--between START,END`: only the frames between the first START and the first END frame after
it count (the test harness's markers that the capture ran).

It prints one JSON line (the Rust test asserts on it) and exits 0, or 1 when the log breaks
one of the rules above (the "problems" list says which).
"""

import argparse
import json

import can
from canopen import nmt
from canopen.emcy import EmcyError
from canopen.sdo import constants as sdo

NMT_COMMANDS = {1: "START", 2: "STOP", 128: "PRE-OPERATIONAL", 129: "RESET", 130: "RESET COMMUNICATION"}


def percentile(sorted_values, q):
    """Nearest rank, as vservo's benches report it."""
    if not sorted_values:
        return None
    rank = max(1, -(-len(sorted_values) * q // 100))
    return sorted_values[int(rank) - 1]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("log")
    parser.add_argument("--nodes", required=True)
    parser.add_argument("--master", type=int, required=True)
    parser.add_argument("--between")
    args = parser.parse_args()
    start_marker, end_marker = (
        [int(v, 0) for v in args.between.split(",")] if args.between else (None, None))
    inside = start_marker is None
    nodes = sorted(int(n) for n in args.nodes.split(","))

    problems = []
    counts = {}
    nmt_commands = []
    heartbeats = {}
    emergencies = []
    sdo_pending = {}
    sdo_requests = sdo_aborts = 0
    sync_times = []
    cycles_checked = 0
    rpdos_before, tpdos_after = set(), set()

    def problem(text):
        if len(problems) < 20:
            problems.append(text)

    for message in can.CanutilsLogReader(args.log):
        if not inside:
            inside = message.arbitration_id == start_marker
            continue
        if message.arbitration_id == end_marker:
            break
        if message.is_error_frame or message.is_remote_frame or message.is_extended_id:
            problem(f"not a CANopen data frame: {message}")
            continue
        cob, data = message.arbitration_id, bytes(message.data)
        function, node = cob & 0x780, cob & 0x7F
        if cob == 0x000:
            kind = "nmt"
            nmt_commands.append([NMT_COMMANDS.get(data[0], hex(data[0])), data[1]])
        elif cob == 0x080:
            kind = "sync"
            if len(data) != 0:
                problem(f"SYNC with {len(data)} bytes")
            if sync_times:
                # The previous SYNC's cycle: every node answered it, and got its RPDO1 for
                # this one (the first SYNC's RPDOs come with the enable, before any SYNC).
                missing = [n for n in nodes if n not in tpdos_after]
                if missing:
                    problem(f"SYNC {len(sync_times)}: no TPDO1 from {missing}")
                missing = [n for n in nodes if n not in rpdos_before]
                if missing:
                    problem(f"SYNC {len(sync_times) + 1}: no RPDO1 to {missing} before it")
                cycles_checked += 1
            sync_times.append(message.timestamp)
            rpdos_before, tpdos_after = set(), set()
        elif function == 0x080 and node in nodes:
            kind = "emcy"
            code = int.from_bytes(data[0:2], "little")
            emergencies.append({"node": node, "code": code, "register": data[2],
                                "description": EmcyError(code, data[2], data[3:], 0).get_desc()})
        elif function == 0x180 and node in nodes:
            kind = "tpdo1"
            if node in tpdos_after:
                problem(f"two TPDO1 from node {node} after SYNC {len(sync_times)}")
            tpdos_after.add(node)
        elif function == 0x200 and node in nodes:
            kind = "rpdo1"
            if node in rpdos_before:
                problem(f"two RPDO1 to node {node} before SYNC {len(sync_times) + 1}")
            rpdos_before.add(node)
        elif function == 0x600 and node in nodes:
            kind = "sdo request"
            sdo_requests += 1
            if node in sdo_pending:
                problem(f"node {node}: a second SDO request before the answer")
            sdo_pending[node] = int.from_bytes(data[1:3], "little"), data[3]
        elif function == 0x580 and node in nodes:
            kind = "sdo response"
            if node not in sdo_pending:
                problem(f"node {node}: an SDO response nobody asked for")
            index, sub = sdo_pending.pop(node, (None, None))
            if data[0] == sdo.RESPONSE_ABORTED:
                sdo_aborts += 1
                code = int.from_bytes(data[4:8], "little")
                problem(f"node {node}: SDO {index:#06x}:{sub} aborted, code {code:#010x}")
        elif function == 0x700 and (node in nodes or node == args.master):
            kind = "heartbeat"
            heartbeats[node] = nmt.NMT_STATES.get(data[0] & 0x7F, hex(data[0]))
        else:
            kind = "unknown"
            problem(f"COB-ID {cob:#05x} is not of the connection set: {message}")
        counts[kind] = counts.get(kind, 0) + 1

    for node, (index, sub) in sdo_pending.items():
        problem(f"node {node}: SDO {index:#06x}:{sub} never answered")
    intervals = sorted(b - a for a, b in zip(sync_times, sync_times[1:]))
    ms = lambda s: None if s is None else round(s * 1e3, 3)
    report = {
        "counts": counts,
        "syncs": len(sync_times),
        "cycles_checked": cycles_checked,
        "sync_period_ms": {"p50": ms(percentile(intervals, 50)), "p99": ms(percentile(intervals, 99)),
                           "max": ms(intervals[-1] if intervals else None)},
        "nmt_commands": nmt_commands,
        "heartbeats": {str(node): state for node, state in sorted(heartbeats.items())},
        "sdo_requests": sdo_requests,
        "sdo_aborts": sdo_aborts,
        "emergencies": emergencies,
        "problems": problems,
    }
    print(json.dumps(report))
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
