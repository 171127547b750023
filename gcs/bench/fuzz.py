"""Fuzzing: MAVLink frames at a vehicle, payloads at the bus's decoder and guard; counts.

``python -m gcs.bench.fuzz [--frames N] [--bus N] [--seed S]`` (defaults: 10^6 each).

**Vehicle** (:func:`fuzz_vehicle`): one :class:`sitl.mavlink.server.MavlinkServer` in this
process on real loopback sockets (lockstep, so fuzzed grants run ticks; everyone may command
it, so every handler is reached), fed datagrams of 1-4 frames on both links and read after
each datagram, as its own loop reads them (the compiled fast path included). A frame is one of:

* a *field mutation* of a message the vehicle handles (every id of its handler tables):
  every field drawn at random (integers over their range and at their ends; floats among
  0, +-1, huge, tiny, NaN, +-inf and uniform values), addressed to the vehicle 4 times in 5,
  packed by pymavlink: a valid CRC;
* a *byte mutation*: such a frame with 1-8 payload bytes changed and its CRC recomputed
  (valid CRC, arbitrary payload);
* *garbage*: random bytes, or a valid frame cut, flipped or with a broken CRC.

Afterwards the vehicle must be sane: its state finite, and it still answers a command and
runs a granted tick. Any exception out of the server is a crash (counted, then raised).

**Bus** (:func:`fuzz_bus`): 72-byte records and other payloads through
:meth:`gcs.bus.codec.VehicleState.decode` and :class:`gcs.bus.guard.StateGuard`: random bytes,
valid records with mutated bytes, records with NaN, infinite or huge fields, most signed by
the vehicle's owner (the owner's own bugs), some sent by another session or with a copied
signature; only :class:`gcs.bus.codec.DecodeError` may come out, and the guard's last accepted
state must stay finite and physically reachable.
"""

from __future__ import annotations

import argparse
import math
import random
import socket
import struct
import sys
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

_FLOATS = (0.0, 1.0, -1.0, 1e38, -1e38, 1e-38, math.nan, math.inf, -math.inf)
_INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
               "uint16_t": (0, 65535), "int32_t": (-2**31, 2**31 - 1),
               "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
               "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _value(rng: random.Random, kind: str):
    if kind in ("float", "double"):
        return rng.choice(_FLOATS) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
    lo, hi = _INT_RANGES[kind]
    return rng.choice((lo, hi, 0, 1)) if rng.random() < 0.3 else rng.randint(lo, hi)


#: commands the vehicle knows, drawn for COMMAND_LONG / COMMAND_INT 7 times in 10
COMMANDS = (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_DO_REPOSITION,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
            mavlink.MAV_CMD_DO_SET_HOME, mavlink.MAV_CMD_MISSION_START, 31010, 31010, 31010)


def random_message(rng: random.Random, cls, sysid: int):
    """A message of class ``cls`` with random field values (module docstring)."""
    values = []
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))  # (wire order)
    for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if name == "command" and rng.random() < 0.7:
            values.append(rng.choice(COMMANDS))
        elif name == "param1" and cls.msgname == "COMMAND_LONG" and rng.random() < 0.5:
            values.append(float(rng.randint(0, 50)))  # (a grant of a few ticks, say)
        elif name == "target_system" and rng.random() < 0.8:
            values.append(sysid)
        elif name == "target_component" and rng.random() < 0.8:
            values.append(rng.choice((0, 1)))
        elif kind == "char":
            values.append(bytes(rng.randrange(32, 127) for _ in range(rng.randint(0, n or 1))))
        elif n:
            values.append([_value(rng, kind) for _ in range(n)])
        else:
            values.append(_value(rng, kind))
    return cls(*values)


def _recrc(frame: bytearray, crc_extra: int) -> bytes:
    """``frame`` (unsigned MAVLink 2) with its CRC recomputed."""
    crc = mavlink.x25crc(frame[1:-2])
    crc.accumulate(struct.pack("B", crc_extra))
    frame[-2:] = struct.pack("<H", crc.crc)
    return bytes(frame)


class FrameMaker:
    """Fuzzed frames for the message classes ``classes`` (module docstring)."""

    def __init__(self, classes: list, sysid: int, seed: int) -> None:
        self.rng = random.Random(seed)
        self.classes, self.sysid = classes, sysid
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.counts = {"fields": 0, "bytes": 0, "garbage": 0}

    def frame(self) -> bytes:
        rng = self.rng
        kind = rng.random()
        cls = rng.choice(self.classes)
        try:
            frame = bytearray(random_message(rng, cls, self.sysid).pack(self.mav))
        except Exception:  # (a value pymavlink cannot pack: garbage instead)
            kind = 1.0
            frame = bytearray(rng.randbytes(rng.randint(1, 80)))
        if kind < 0.45:
            self.counts["fields"] += 1
            return bytes(frame)
        if kind < 0.85 and len(frame) > 12:
            for _ in range(rng.randint(1, 8)):
                frame[10 + rng.randrange(len(frame) - 12)] = rng.randrange(256)
            self.counts["bytes"] += 1
            return _recrc(frame, cls.crc_extra)
        self.counts["garbage"] += 1
        choice = rng.randrange(4)
        if choice == 0:
            return rng.randbytes(rng.randint(1, 300))
        if choice == 1:
            return bytes(frame[:rng.randrange(1, len(frame) + 1)])
        if choice == 2:
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            return bytes(frame)
        frame[-1] ^= 0xFF
        return bytes(frame)


def handled_classes(server) -> list:
    """The pymavlink classes of every message id the vehicle's handler tables take."""
    names = set(server._handlers)
    classes = [cls for cls in mavlink.mavlink_map.values() if cls.msgname in names]
    classes += [mavlink.mavlink_map[mid] for mid in server._field_handlers]
    return sorted(set(classes), key=lambda c: c.id)


def fuzz_vehicle(frames: int, seed: int = 1, report_every: int = 0) -> dict:
    """Fuzz one vehicle with ``frames`` frames (module docstring); its counts."""
    from sitl.app import DEFAULT_HOME
    from sitl.mavlink.server import MavlinkServer
    from sitl.model.params import load_vehicle
    from sitl.vehicle.vehicle import Vehicle

    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for s in sinks:
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
    server = MavlinkServer(Vehicle(load_vehicle(), (1.0, 1.0, 0.0)), 1, DEFAULT_HOME,
                           f"udpout:127.0.0.1:{sinks[0].getsockname()[1]}",
                           f"udpout:127.0.0.1:{sinks[1].getsockname()[1]}", lockstep=True,
                           wall_epoch=False)
    fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fuzzer.bind(("127.0.0.1", 0))
    try:
        server.presence_heartbeat()
        server.flush()  # (the links' sockets get their ports)
        targets = [(ep, ep.conn.port.getsockname()) for ep in server.links]
        maker = FrameMaker(handled_classes(server), 1, seed)
        rng = random.Random(seed + 1)
        sent = datagrams = crashes = signing_setups = 0
        t0 = time.perf_counter()
        while sent < frames:
            n = min(rng.randint(1, 4), frames - sent)
            data = b"".join(maker.frame() for _ in range(n))
            ep, address = targets[rng.randrange(2)]
            fuzzer.sendto(data, address)
            sent, datagrams = sent + n, datagrams + 1
            try:
                while server.poll_one(ep) is not None:
                    pass
            except Exception:
                crashes += 1
                raise
            if server.signing_key is not None:  # a fuzzed SETUP_SIGNING took: off again
                server.set_signing(None)
                signing_setups += 1
            if datagrams % 64 == 0:
                _drain(sinks)
            if report_every and sent % report_every < n:
                print(f"  vehicle: {sent} frames, {time.perf_counter() - t0:.0f} s",
                      file=sys.stderr)
        wall = time.perf_counter() - t0
        _drain(sinks)
        sane = _sane(server, fuzzer, targets[0][1], sinks[0])
        return {"frames": sent, "datagrams": datagrams, **maker.counts,
                "received": sum(ep.received for ep in server.links),
                "bad": sum(ep.bad for ep in server.links), "ticks_run": server.v.ticks,
                "crashes": crashes, "sane_after": bool(sane), "wall_s": round(wall, 1),
                "signing_setups_taken": signing_setups,
                "handled_messages": [c.msgname for c in maker.classes]}
    finally:
        server.close()
        fuzzer.close()
        for s in sinks:
            s.close()


def _drain(sinks) -> None:
    for s in sinks:
        while True:
            try:
                s.recv(65535)
            except OSError:
                break


def _sane(server, fuzzer: socket.socket, api_address, api_sink) -> bool:
    """The vehicle's state is finite and it still answers a command and runs a granted
    tick (its tick count moves)."""
    v = server.v
    if not np.isfinite(v.state).all():
        return False
    mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    ticks = v.ticks
    ask = mav.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0,
                                  0).pack(mav)
    grant = mav.command_long_encode(1, 1, 31010, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    _drain([api_sink])
    fuzzer.sendto(ask + grant, api_address)
    while server.poll_one(server.api) is not None:
        pass
    server.flush()
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    acks = []
    api_sink.setblocking(True)
    api_sink.settimeout(1.0)
    try:
        while True:
            for msg in parser.parse_buffer(api_sink.recv(65535)) or []:
                if msg.get_type() == "COMMAND_ACK":
                    acks.append(msg.command)
            if mavlink.MAV_CMD_REQUEST_MESSAGE in acks and 31010 in acks:
                break
    except OSError:
        return False
    finally:
        api_sink.setblocking(False)
    return v.ticks == ticks + 1 and np.isfinite(v.state).all()


def fuzz_bus(payloads: int, seed: int = 1) -> dict:
    """Fuzz the bus's decoder and guard with ``payloads`` payloads (module docstring)."""
    from gcs.bus.codec import STATE_SIZE, WIRE, DecodeError, StateFlags, VehicleState
    from gcs.bus.guard import ZID_SIZE, StateGuard, attachment, zid_bytes
    from gcs.bus.keys import SigningKey

    rng = random.Random(seed)
    owner = zid_bytes("1234abcd")
    key = SigningKey(b"k" * 32)
    guard = StateGuard()
    guard.token(1, owner, key.public, True)
    key_expr = "qswarm/fuzz/vehicle/1/state"
    seq, t, pos = 0, 0.0, [0.0, 0.0, 2.0]
    counts = {"decode_error": 0, "decoded": 0, "accepted": 0, "other_error": 0}
    for k in range(payloads):
        seq, t = seq + 1, t + 0.02
        pos[0] += 0.05
        good = VehicleState(1, seq, t, *pos, 2.5, 0.0, 0.0, 0.0, StateFlags.ARMED)
        kind = rng.random()
        if kind < 0.3:  # a plausible next state (accepted unless mutated later)
            data = good.encode()
        elif kind < 0.6:
            data = bytearray(good.encode())
            for _ in range(rng.randint(1, 6)):
                data[rng.randrange(STATE_SIZE)] = rng.randrange(256)
            data = bytes(data)
        elif kind < 0.8:
            fields = list(good)
            fields[rng.randrange(2, 10)] = rng.choice(_FLOATS)
            if rng.random() < 0.3:
                fields[1] = rng.randrange(2**32)
            data = WIRE.pack(1, *fields[:-1], int(fields[-1]))
        else:
            data = rng.randbytes(rng.choice((STATE_SIZE, rng.randint(0, 200))))
        try:
            state = VehicleState.decode(data)
        except DecodeError:
            counts["decode_error"] += 1
            continue
        except Exception:
            counts["other_error"] += 1
            raise
        counts["decoded"] += 1
        sender = rng.random()
        if sender < 0.8:  # the owner, signed
            attached = attachment(key_expr, data, owner, key)
        elif sender < 0.9:  # another session
            attached = rng.randbytes(ZID_SIZE) + rng.randbytes(rng.choice((0, 64)))
        else:  # the owner's id, a signature copied from another record
            attached = owner + rng.randbytes(64)
        if guard.check(state, key_expr, data, attached, k * 0.02):
            counts["accepted"] += 1
    last = guard._tracks[1].last
    assert last is None or all(math.isfinite(x) for x in last[2:10]), last
    return counts | {"dropped": dict(guard.dropped)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcs.bench.fuzz", description=__doc__.split(
        "\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="frames at the vehicle")
    parser.add_argument("--bus", type=int, default=1_000_000, help="payloads at the bus")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    from sitl.warmups import VEHICLE, warm

    warm(VEHICLE)
    if args.frames:
        vehicle = fuzz_vehicle(args.frames, args.seed, report_every=100_000)
        print("vehicle:", {k: v for k, v in vehicle.items() if k != "handled_messages"})
        print("  messages mutated:", " ".join(vehicle["handled_messages"]))
        if vehicle["crashes"] or not vehicle["sane_after"]:
            return 1
    if args.bus:
        t0 = time.perf_counter()
        bus = fuzz_bus(args.bus, args.seed)
        print(f"bus: {bus} ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
