#!/usr/bin/env python3
"""A CiA 402 drive we did not write the protocol of: python-canopen's LocalNode (its SDO
server, NMT slave and heartbeat producer) with a small CiA 402 state machine and a CSP
position model on top, on a SocketCAN bus. The joint master of vservo is tested against it
in the HIL guest (tests/hil/tests/canopen_peers.rs).

Like drives of the field it leaves out optional objects (no 0x6066), confirms a mode change
in 0x6061 only some milliseconds after 0x6060 is written, powers on far from zero, keeps
RPDO/TPDO 2-4 valid at their predefined COB-IDs until told otherwise, and honours the PDO
configuration the master writes (COB-ID, transmission type, mapping: a TPDO is packed from
whatever 0x1A00 maps). It refuses mapping changes while a PDO is valid and modes other than
CSP (8).

    cia402_drive.py --channel vcan0 --node 1 --position 40000 [--vendor 0x1234 --product 5]

It prints one JSON line on SIGTERM/SIGINT: what it saw and where it ended.
"""

import argparse
import json
import signal
import struct
import threading
import time

import canopen
from canopen import objectdictionary as od
from canopen.sdo import SdoAbortedError

INVALID = 0x8000_0000

# Statusword per state (CiA 402 table 30; bit 4 voltage enabled, bit 9 remote).
STATUSWORD = {
    "NOT READY TO SWITCH ON": 0x0000,
    "SWITCH ON DISABLED": 0x0240,
    "READY TO SWITCH ON": 0x0231,
    "SWITCHED ON": 0x0233,
    "OPERATION ENABLED": 0x0237,
    "QUICK STOP ACTIVE": 0x0217,
    "FAULT": 0x0208,
}


def next_state(state, controlword):
    """The CiA 402 device control state machine (figure 16), transitions 2-16."""
    if state == "FAULT":
        return "SWITCH ON DISABLED" if controlword & 0x80 else state
    command = controlword & 0x8F
    disable_voltage = controlword & 0x02 == 0
    quick_stop = controlword & 0x06 == 0x02
    if disable_voltage:
        return "SWITCH ON DISABLED"
    if quick_stop:
        if state == "OPERATION ENABLED":
            return "QUICK STOP ACTIVE"
        if state in ("READY TO SWITCH ON", "SWITCHED ON"):
            return "SWITCH ON DISABLED"
        return state
    if command & 0x07 == 0x06:  # Shutdown
        if state in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED"):
            return "READY TO SWITCH ON"
        return state
    if command & 0x0F == 0x07:  # Switch on / disable operation
        if state in ("READY TO SWITCH ON", "OPERATION ENABLED"):
            return "SWITCHED ON"
        return state
    if command & 0x0F == 0x0F:  # Enable operation
        if state in ("SWITCHED ON", "QUICK STOP ACTIVE"):
            return "OPERATION ENABLED"
        if state == "READY TO SWITCH ON":
            return "SWITCHED ON"
        return state
    return state


def variable(name, index, sub, data_type, access, default):
    var = od.ODVariable(name, index, sub)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    return var


def record(dictionary, name, index, members):
    rec = od.ODRecord(name, index)
    for sub, (member, data_type, access, default) in enumerate(members):
        rec.add_member(variable(member, index, sub, data_type, access, default))
    dictionary.add_object(rec)


def dictionary(node, position, vendor, product):
    d = od.ObjectDictionary()
    U8, U16, U32 = od.UNSIGNED8, od.UNSIGNED16, od.UNSIGNED32
    I8, I16, I32 = od.INTEGER8, od.INTEGER16, od.INTEGER32
    for index, name, data_type, access, default in [
        (0x1000, "Device type", U32, "ro", 0x0002_0192),
        (0x1001, "Error register", U8, "ro", 0),
        (0x1006, "Communication cycle period", U32, "rw", 0),
        (0x1017, "Producer heartbeat time", U16, "rw", 0),
        (0x6040, "Controlword", U16, "rw", 0),
        (0x6041, "Statusword", U16, "ro", STATUSWORD["SWITCH ON DISABLED"]),
        (0x6060, "Modes of operation", I8, "rw", 0),
        (0x6061, "Modes of operation display", I8, "ro", 0),
        (0x6064, "Position actual value", I32, "ro", position),
        (0x606C, "Velocity actual value", I32, "ro", 0),
        (0x607A, "Target position", I32, "rw", position),
        (0x6065, "Following error window", U32, "rw", 10_000),
        (0x605A, "Quick stop option code", I16, "rw", 2),
        (0x6007, "Abort connection option code", I16, "rw", 1),
        (0x6085, "Quick stop deceleration", U32, "rw", 1_000_000),
        (0x6502, "Supported drive modes", U32, "ro", 1 << 7),
    ]:
        d.add_object(variable(name, index, 0, data_type, access, default))
    record(d, "Consumer heartbeat time", 0x1016,
           [("Number of entries", U8, "ro", 1), ("Consumer 1", U32, "rw", 0)])
    record(d, "Identity", 0x1018,
           [("Number of entries", U8, "ro", 4), ("Vendor-ID", U32, "ro", vendor),
            ("Product code", U32, "ro", product), ("Revision", U32, "ro", 0x0001_0000),
            ("Serial number", U32, "ro", node)])
    record(d, "Interpolation time period", 0x60C2,
           [("Highest sub-index", U8, "ro", 2), ("Value", U8, "rw", 1),
            ("Index", I8, "rw", -3)])
    record(d, "Software position limit", 0x607D,
           [("Highest sub-index", U8, "ro", 2), ("Min", I32, "rw", -(2**31)),
            ("Max", I32, "rw", 2**31 - 1)])
    for n, (rx_base, tx_base) in enumerate([(0x200, 0x180), (0x300, 0x280), (0x400, 0x380),
                                            (0x500, 0x480)]):
        # The predefined connection set: PDO 1 invalid until configured, 2-4 valid.
        invalid = INVALID if n == 0 else 0
        record(d, f"RPDO{n + 1} communication", 0x1400 + n,
               [("Highest sub-index", U8, "ro", 2),
                ("COB-ID", U32, "rw", invalid | (rx_base + node)),
                ("Transmission type", U8, "rw", 0xFF)])
        record(d, f"TPDO{n + 1} communication", 0x1800 + n,
               [("Highest sub-index", U8, "ro", 2),
                ("COB-ID", U32, "rw", invalid | 0x4000_0000 | (tx_base + node)),
                ("Transmission type", U8, "rw", 0xFF)])
        rx_map = [0x6040_0010, 0x607A_0020] if n == 0 else []
        tx_map = [0x6041_0010, 0x6064_0020] if n == 0 else []
        for index, mapping, name in [(0x1600 + n, rx_map, "RPDO"), (0x1A00 + n, tx_map, "TPDO")]:
            members = [("Number of entries", U8, "rw", len(mapping))]
            members += [(f"Entry {i + 1}", U32, "rw", mapping[i] if i < len(mapping) else 0)
                        for i in range(8)]
            record(d, f"{name}{n + 1} mapping", index, members)
    return d


class Drive:
    def __init__(self, args):
        self.lock = threading.Lock()
        self.node = canopen.LocalNode(
            args.node, dictionary(args.node, args.position, args.vendor, args.product))
        self.network = canopen.Network()
        self.network.connect(interface=args.interface, channel=args.channel)
        self.network.add_node(self.node)
        self.state = "SWITCH ON DISABLED"
        self.pending = {}  # RPDO values taken at the next SYNC (synchronous RPDO)
        self.seen = {"syncs": 0, "rpdos": 0, "tpdos": 0, "states": [self.state],
                     "max_target_step": 0, "refused_writes": []}
        self.node.add_write_callback(self.on_write)
        self.network.subscribe(0x000, self.on_nmt)
        self.network.subscribe(0x080, self.on_sync)
        for base in (0x200, 0x300, 0x400, 0x500):
            self.network.subscribe(base + args.node, self.on_rpdo)
        self.mode_delay_s = 0.03

    def get(self, index, sub=0):
        return self.node.get_data(index, sub)

    def value(self, index, sub=0):
        obj = self.node._find_object(index, sub)
        return obj.decode_raw(self.get(index, sub))

    def put(self, index, sub, value):
        obj = self.node._find_object(index, sub)
        self.node.data_store.setdefault(index, {})[sub] = obj.encode_raw(value)

    def refuse(self, index, sub, code):
        self.seen["refused_writes"].append(f"{index:#06x}:{sub}")
        raise SdoAbortedError(code)

    def on_write(self, index, subindex, od, data):
        """SDO writes: the checks a real drive makes before storing."""
        value = od.decode_raw(data)
        if index == 0x6060:
            if value != 8:
                self.refuse(index, subindex, 0x0609_0030)
            # The drive confirms the mode a while later: the master must poll 0x6061.
            threading.Timer(self.mode_delay_s, lambda: self.put(0x6061, 0, value)).start()
        mapping = 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03
        if mapping:
            comm = index - 0x1600 + 0x1400 if index < 0x1A00 else index - 0x1A00 + 0x1800
            if not self.value(comm, 1) & INVALID:
                self.refuse(index, subindex, 0x0800_0022)
            if subindex > 0 and self.value(index, 0) != 0:
                self.refuse(index, subindex, 0x0800_0022)
        if index == 0x6040:
            with self.lock:
                self.controlword(value)

    def on_nmt(self, can_id, data, timestamp):
        command, node = struct.unpack_from("BB", data)
        if node not in (0, self.node.id):
            return
        if command in (0x81, 0x82):
            # python-canopen's slave stops in INITIALISING: finish the reset as a drive does,
            # boot-up message, then pre-operational with the heartbeat running.
            if command == 0x81:
                self.reset_application()
            self.node.nmt.send_command(0x82)
            self.node.nmt.send_command(0x80)

    def reset_application(self):
        with self.lock:
            self.state = "SWITCH ON DISABLED"
            self.put(0x6041, 0, STATUSWORD[self.state])

    def controlword(self, word):
        state = next_state(self.state, word)
        if state != self.state:
            self.state = state
            self.seen["states"].append(state)
            if state == "OPERATION ENABLED":
                # Enabling never jumps: the target starts where the joint is.
                self.put(0x607A, 0, self.value(0x6064))
        self.put(0x6040, 0, word)
        self.put(0x6041, 0, STATUSWORD[self.state])

    def on_rpdo(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        for n in range(4):
            cob = self.value(0x1400 + n, 1)
            if cob & INVALID or cob & 0x7FF != can_id:
                continue
            values, offset = {}, 0
            for sub in range(1, self.value(0x1600 + n, 0) + 1):
                entry = self.value(0x1600 + n, sub)
                index, bits = entry >> 16, entry & 0xFF
                size = bits // 8
                values[index] = bytes(data[offset:offset + size])
                offset += size
            with self.lock:
                self.pending.update(values)
                self.seen["rpdos"] += 1

    def on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            self.seen["syncs"] += 1
            pending, self.pending = self.pending, {}
            if 0x6040 in pending:
                self.controlword(int.from_bytes(pending[0x6040], "little"))
            if 0x607A in pending and self.state == "OPERATION ENABLED":
                target = int.from_bytes(pending[0x607A], "little", signed=True)
                step = abs(target - self.value(0x607A))
                self.seen["max_target_step"] = max(self.seen["max_target_step"], step)
                self.put(0x607A, 0, target)
            if self.state == "OPERATION ENABLED":
                # CSP: the position loop reaches each target within the interpolation period.
                actual = self.value(0x6064)
                target = self.value(0x607A)
                self.put(0x606C, 0, target - actual)
                self.put(0x6064, 0, target)
            for n in range(4):
                self.transmit(n)

    def transmit(self, n):
        cob = self.value(0x1800 + n, 1)
        kind = self.value(0x1800 + n, 2)
        if cob & INVALID or not 1 <= kind <= 240 or self.seen["syncs"] % kind:
            return
        payload = b""
        for sub in range(1, self.value(0x1A00 + n, 0) + 1):
            entry = self.value(0x1A00 + n, sub)
            payload += self.get(entry >> 16, (entry >> 8) & 0xFF)[: (entry & 0xFF) // 8]
        self.network.send_message(cob & 0x7FF, payload)
        self.seen["tpdos"] += 1

    def report(self):
        pdos = {}
        for n in range(4):
            pdos[f"rpdo{n + 1}"] = self.value(0x1400 + n, 1)
            pdos[f"tpdo{n + 1}"] = self.value(0x1800 + n, 1)
        mapping = [self.value(0x1A00, sub) for sub in range(1, self.value(0x1A00, 0) + 1)]
        return dict(self.seen, node=self.node.id, state=self.state,
                    nmt=self.node.nmt.state, actual=self.value(0x6064),
                    target=self.value(0x607A), cob_ids=pdos, tpdo1_mapping=mapping,
                    cycle_period_us=self.value(0x1006),
                    interpolation=[self.value(0x60C2, 1), self.value(0x60C2, 2)],
                    heartbeat_ms=self.value(0x1017), consumer=self.value(0x1016, 1))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--channel", default="vcan0")
    # python-can's interface: socketcan on the bench; udp_multicast to try it on a host.
    parser.add_argument("--interface", default="socketcan")
    parser.add_argument("--node", type=int, required=True)
    parser.add_argument("--position", type=int, default=0)
    parser.add_argument("--vendor", type=lambda s: int(s, 0), default=0x0000_0ABC)
    parser.add_argument("--product", type=lambda s: int(s, 0), default=0x0000_0402)
    args = parser.parse_args()
    drive = Drive(args)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    # Power-on: boot-up, pre-operational, heartbeat from 0x1017 once written.
    drive.node.nmt.send_command(0x82)
    drive.node.nmt.send_command(0x80)
    print(json.dumps({"ready": args.node}), flush=True)
    while not stop.wait(0.1):
        pass
    with drive.lock:
        report = drive.report()
    drive.network.disconnect()
    print(json.dumps(report), flush=True)


if __name__ == "__main__":
    main()
