#!/usr/bin/env python3
"""A CiA 402 master we did not write: python-canopen's BaseNode402 (its NMT master, SDO
client, PDO configuration and 402 state machine) bringing up one drive on a SocketCAN bus
and moving it in cyclic synchronous position mode. vservo's simulated drive is tested
against it in the HIL guest (tests/hil/tests/canopen_peers.rs).

Strict as CiA 301 asks: it reads the mandatory identity object 0x1018 and the device type
0x1000 (profile 402) before anything else, and refuses a drive without them.

    cia402_master.py --channel vcan0 --node 1 --move 20000 --steps 100

It prints one JSON line: the identity, the states it walked through, the positions.
"""

import argparse
import json
import time

import canopen
from canopen import objectdictionary as od


def variable(name, index, sub, data_type, access):
    var = od.ODVariable(name, index, sub)
    var.data_type = data_type
    var.access_type = access
    return var


def record(dictionary, name, index, members):
    rec = od.ODRecord(name, index)
    for sub, (member, data_type, access) in enumerate(members):
        rec.add_member(variable(member, index, sub, data_type, access))
    dictionary.add_object(rec)


def dictionary():
    """What the master knows of a CSP drive: CiA 301 communication, CiA 402 objects."""
    d = od.ObjectDictionary()
    U8, U16, U32, I8, I32 = od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32, od.INTEGER8, od.INTEGER32
    for index, name, data_type, access in [
        (0x1000, "Device type", U32, "ro"),
        (0x1017, "Producer heartbeat time", U16, "rw"),
        (0x6040, "Controlword", U16, "rw"),
        (0x6041, "Statusword", U16, "ro"),
        (0x6060, "Modes of operation", I8, "rw"),
        (0x6061, "Modes of operation display", I8, "ro"),
        (0x6064, "Position actual value", I32, "ro"),
        (0x607A, "Target position", I32, "rw"),
        (0x6502, "Supported drive modes", U32, "ro"),
    ]:
        d.add_object(variable(name, index, 0, data_type, access))
    record(d, "Identity", 0x1018,
           [("Number of entries", U8, "ro"), ("Vendor-ID", U32, "ro"),
            ("Product code", U32, "ro"), ("Revision", U32, "ro"), ("Serial number", U32, "ro")])
    record(d, "Interpolation time period", 0x60C2,
           [("Highest sub-index", U8, "ro"), ("Value", U8, "rw"), ("Index", I8, "rw")])
    for comm, mapping, name in [(0x1400, 0x1600, "RPDO1"), (0x1800, 0x1A00, "TPDO1")]:
        record(d, f"{name} communication", comm,
               [("Highest sub-index", U8, "ro"), ("COB-ID", U32, "rw"),
                ("Transmission type", U8, "rw")])
        record(d, f"{name} mapping", mapping,
               [("Number of entries", U8, "rw"), ("Entry 1", U32, "rw"), ("Entry 2", U32, "rw")])
    return d


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--node", type=int, required=True)
    parser.add_argument("--move", type=int, default=20_000, help="counts")
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--period", type=float, default=0.01, help="SYNC period (s)")
    args = parser.parse_args()

    network = canopen.Network()
    network.connect(interface="socketcan", channel=args.channel)
    node = canopen.BaseNode402(args.node, dictionary())
    # A slow guest: python-canopen's state-machine time-outs are tuned for real drives.
    node.TIMEOUT_SWITCH_STATE_SINGLE = 3.0
    node.TIMEOUT_SWITCH_STATE_FINAL = 10.0
    node.TIMEOUT_SWITCH_OP_MODE = 3.0
    node.TIMEOUT_CHECK_TPDO = 2.0
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 2.0
    report = {"states": []}
    try:
        node.nmt.state = "RESET COMMUNICATION"
        node.nmt.wait_for_bootup(10)
        # CiA 301: 0x1000 and 0x1018:1 are mandatory; a strict master checks them first.
        report["device_type"] = node.sdo[0x1000].raw
        report["vendor"] = node.sdo[0x1018][1].raw
        report["product"] = node.sdo[0x1018][2].raw
        if report["device_type"] & 0xFFFF != 402:
            raise RuntimeError(f"not a CiA 402 device: {report['device_type']:#x}")
        node.sdo[0x60C2][1].raw = round(args.period * 1000)
        node.sdo[0x1017].raw = 100
        # PDOs as python-canopen configures them: TPDO1 statusword + actual on every SYNC,
        # RPDO1 controlword + target taken at the next SYNC.
        node.tpdo.read()
        node.rpdo.read()
        node.tpdo[1].clear()
        node.tpdo[1].add_variable(0x6041)
        node.tpdo[1].add_variable(0x6064)
        node.tpdo[1].trans_type = 1
        node.tpdo[1].enabled = True
        node.rpdo[1].clear()
        node.rpdo[1].add_variable(0x6040)
        node.rpdo[1].add_variable(0x607A)
        node.rpdo[1].trans_type = 1
        node.rpdo[1].enabled = True
        node.tpdo.save()
        node.rpdo.save()
        node.setup_402_state_machine(read_pdos=False)
        node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
        report["op_mode"] = node.op_mode
        start = node.sdo[0x6064].raw
        report["start"] = start
        node.rpdo[1]["Target position"].raw = start
        node.nmt.state = "OPERATIONAL"
        network.sync.start(args.period)
        node.rpdo[1].start(args.period)
        for state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
            node.state = state
            report["states"].append(node.state)
        for step in range(1, args.steps + 1):
            node.rpdo[1]["Target position"].raw = start + args.move * step // args.steps
            node.rpdo[1].update()
            time.sleep(args.period)
        time.sleep(20 * args.period)
        report["actual"] = node.tpdo[1]["Position actual value"].raw
        report["statusword"] = node.statusword
        node.state = "SWITCH ON DISABLED"
        report["states"].append(node.state)
    except Exception as error:  # reported, not raised: the test reads the line
        report["error"] = f"{type(error).__name__}: {error}"
    finally:
        network.sync.stop()
        node.rpdo[1].stop()
        network.disconnect()
    print(json.dumps(report), flush=True)


if __name__ == "__main__":
    main()
