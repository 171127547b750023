"""The vehicle state machine (sitl.vehicle.vehicle), no sockets: modes, arming, takeoff/land,
offboard, failsafes."""

import dataclasses
import math

import numpy as np
import pytest

from sitl.model.params import load_vehicle
from sitl.vehicle import vehicle as vh

NAN3 = [math.nan] * 3
HZ = 500  # control ticks per second of the default config


@pytest.fixture()
def v():
    return vh.Vehicle(load_vehicle(), (1.0, 2.0, 0.0))


def fly_to_hover(v, alt=5.0):
    assert v.arm()[0] == vh.ACCEPTED
    assert v.takeoff(alt)[0] == vh.ACCEPTED
    for _ in range(60 * HZ):
        v.step(1)
        if v.mode == vh.MODE_HOLD:
            break
    assert v.mode == vh.MODE_HOLD and abs(v.state[0, 2] - alt) < 0.25


def test_initial_state(v):
    assert not v.armed and v.mode == vh.MODE_HOLD and v.on_ground
    assert v.landed_state == vh.LANDED_ON_GROUND and v.is_armable
    before = v.state.copy()
    v.step(HZ)
    assert (v.state == before).all()  # disarmed on the ground: resting, zero thrust
    assert v.time_boot_ms == 1000 and v.time_us == 1_000_000


def test_arm_denied_when_not_armable(v):
    v.set_settings(dataclasses.replace(v.settings, arm_deny=1))
    assert not v.is_armable
    assert v.arm()[0] == vh.DENIED and not v.armed
    assert v.arm(force=True)[0] == vh.ACCEPTED  # p2 = 21196 bypasses the checks


def test_arm_denied_in_land_mode(v):
    v.mode = vh.MODE_LAND
    assert v.arm()[0] == vh.DENIED


def test_takeoff_hover_land_auto_disarm(v):
    fly_to_hover(v, 5.0)
    assert v.landed_state == vh.LANDED_IN_AIR
    assert v.disarm()[0] == vh.DENIED and v.armed  # in flight, no magic
    assert v.land()[0] == vh.ACCEPTED
    assert v.landed_state == vh.LANDED_LANDING
    for _ in range(40 * HZ):
        v.step(1)
        if not v.armed:
            break
    assert not v.armed and v.on_ground and v.state[0, 2] == 0.0


def test_takeoff_default_altitude_and_accepted_disarmed(v):
    assert v.takeoff()[0] == vh.ACCEPTED  # QGC: takeoff first, then arm
    assert v.mode == vh.MODE_TAKEOFF
    v.step(HZ)
    assert v.state[0, 2] == 0.0  # nothing happens until armed
    v.arm()
    v.step(20 * HZ)
    assert v.mode == vh.MODE_HOLD
    assert abs(v.state[0, 2] - v.settings.takeoff_alt_m) < 0.25


def test_preflight_auto_disarm(v):
    v.arm()
    v.step(round(v.settings.disarm_preflight_s * HZ) + 1)
    assert not v.armed


def test_forced_disarm_in_flight_falls(v):
    fly_to_hover(v, 3.0)
    assert v.disarm(force=True)[0] == vh.ACCEPTED
    v.step(2 * HZ)
    assert v.state[0, 2] == 0.0 and not v.armed


def test_offboard_needs_fresh_stream(v):
    fly_to_hover(v)
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.TEMPORARILY_REJECTED
    v.offboard_setpoint([10.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.step(round(1.5 * HZ))  # older than COM_OF_LOSS_T
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.TEMPORARILY_REJECTED
    v.offboard_setpoint([10.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.ACCEPTED


def test_offboard_position_and_loss_failsafe(v):
    fly_to_hover(v)
    v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.set_mode(vh.MODE_OFFBOARD)
    for _ in range(30):
        v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
        v.step(HZ // 2)
    assert abs(v.state[0, 0] - 11.0) < 0.5 and v.mode == vh.MODE_OFFBOARD
    # Stop streaming: Hold after COM_OF_LOSS_T, Land after COM_OF_LAND_T more.
    loss = round(v.settings.offboard_loss_s * HZ)
    v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.step(loss)
    assert v.mode == vh.MODE_OFFBOARD
    v.step(2)
    assert v.mode == vh.MODE_HOLD
    v.step(round(v.settings.offboard_loss_land_s * HZ) + 1)
    assert v.mode == vh.MODE_LAND


def test_velocity_only_setpoint_integrates_reference(v):
    fly_to_hover(v)
    x0 = v.state[0, 0]
    v.offboard_setpoint(
        [math.nan, math.nan, 5.0], [1.0, math.nan, math.nan], NAN3, math.nan, math.nan
    )
    v.set_mode(vh.MODE_OFFBOARD)
    for _ in range(10):
        v.offboard_setpoint(
            [math.nan, math.nan, 5.0], [1.0, math.nan, math.nan], NAN3, math.nan, math.nan
        )
        v.step(HZ // 2)
    assert abs(v.setpoint[0, 0] - (x0 + 5.0)) < 1e-6  # 5 s at 1 m/s
    assert abs(v.state[0, 3] - 1.0) < 0.2


def test_inf_setpoint_rejected(v):
    assert not v.offboard_setpoint([math.inf, 0, 0], NAN3, NAN3, math.nan, math.nan)
    assert v.last_setpoint_tick == -1
    assert any("rejected" in t for _s, t in v.messages)


def test_rtl_returns_home_and_lands(v):
    fly_to_hover(v, 5.0)
    v.reposition((21.0, 2.0, 5.0))
    v.step(15 * HZ)
    v.set_settings(dataclasses.replace(v.settings, rtl_alt_m=8.0))
    assert v.rtl()[0] == vh.ACCEPTED
    for _ in range(120 * HZ):
        v.step(1)
        if not v.armed:
            break
    assert not v.armed
    assert math.hypot(v.state[0, 0] - 1.0, v.state[0, 1] - 2.0) < 1.5


def test_geofence_breach_holds(v):
    v.set_settings(dataclasses.replace(v.settings, geofence_alt_m=3.0))
    assert v.takeoff(10.0)[0] == vh.DENIED
    v.set_settings(dataclasses.replace(v.settings, geofence_alt_m=0.0))
    fly_to_hover(v, 5.0)
    v.set_settings(dataclasses.replace(v.settings, geofence_radius_m=5.0))
    v.offboard_setpoint([20.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.set_mode(vh.MODE_OFFBOARD)
    for _ in range(20):
        v.offboard_setpoint([20.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
        v.step(HZ // 2)
        if v.geofence_breached:
            break
    assert v.geofence_breached and v.mode == vh.MODE_HOLD


def test_unsupported_mode_denied(v):
    assert v.set_mode(vh.MODE_POSCTL)[0] == vh.DENIED
    assert v.set_mode(vh.MODE_MISSION)[0] == vh.DENIED


def test_deterministic():
    runs = []
    for _ in range(2):
        w = vh.Vehicle(load_vehicle(), (0.0, 0.0, 0.0))
        fly_to_hover(w, 4.0)
        w.offboard_setpoint([3.0, -2.0, 6.0], NAN3, NAN3, 0.5, math.nan)
        w.set_mode(vh.MODE_OFFBOARD)
        w.step(2 * HZ)
        runs.append(w.state.copy())
    assert (runs[0] == runs[1]).all()


# ----------------------------------------------------------------------------------------------
# The vehicle's MAVLink fast paths (sitl.mavlink.endpoint, sitl.mavlink.telemetry,
# sitl.mavlink.server): pymavlink's bytes.

def _random_values(cls, rng):
    """Constructor arguments of message class ``cls`` (numeric fields) drawn at random."""
    ints = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767),
            "uint16_t": (0, 65535), "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
            "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
            "uint8_t_mavlink_version": (0, 255)}

    def one(ftype):
        if ftype in ("float", "double"):
            return rng.choice([0.0, -0.0, rng.uniform(-1e6, 1e6), math.nan, 1e-40])
        lo, hi = ints[ftype]
        return rng.choice([0, lo, hi, rng.randint(lo, hi)])

    vals = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        vals.append([one(ftype) for _ in range(n)] if n else one(ftype))
    return vals


def _pymavlink_payload(msg, mav) -> bytes:
    """The payload pymavlink's generated ``pack`` hands to ``_pack``."""
    seen = []
    msg._pack = lambda _mav, _extra, payload, force_mavlink1=False: seen.append(payload) or b""
    msg.pack(mav)
    return seen[0]


def test_payload_packer_matches_pymavlink_for_every_numeric_message():
    import random

    from pymavlink.dialects.v20 import common as mavlink

    from sitl.mavlink.endpoint import payload_packer

    rng, mav, n = random.Random(5), mavlink.MAVLink(None), 0
    for cls in mavlink.mavlink_map.values():
        if "char" in cls.fieldtypes:
            with pytest.raises(ValueError):
                payload_packer(cls)
            continue
        pack = payload_packer(cls)
        for _ in range(5):
            vals = _random_values(cls, rng)
            assert pack(*vals) == _pymavlink_payload(cls(*vals), mav), cls.msgname
        n += 1
    assert n > 150


def test_send_values_queues_and_logs_pymavlinks_frames(tmp_path):
    import random

    from pymavlink.dialects.v20 import common as mavlink

    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.streams import API, StreamSchedule
    from sitl.mavlink.telemetry import Telemetry

    ep = Endpoint("api", "udpout:127.0.0.1:9", 7, StreamSchedule(API, 2000.0), tmp_path / "t.tlog")
    ref = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    ref.seq = ep.mav.seq = 250  # wraps
    tel = Telemetry(vh.Vehicle(load_vehicle(), (1.0, 2.0, 3.0)), 7, (47.0, 8.0, 400.0), 0)
    rng, expected = random.Random(1), []
    for step in range(40):
        ids = rng.sample(sorted(tel.fill), 4)
        batch = [(tel.classes[i], tel.values(i, refill=True)) for i in ids]
        batch.append((mavlink.MAVLink_command_ack_message, (31010, 0, 0, step, 245, 190)))
        ep.send_batch(batch, 1000 * step)
        for cls, vals in batch:
            frame = bytes(cls(*vals).pack(ref))
            ref.seq = (ref.seq + 1) % 256
            expected.append((1000 * step, frame))
        assert b"".join(ep.queued) == b"".join(f for _, f in expected[-len(ep.queued):])
        ep.queued.clear()
        ep._out_len = 0
    ep.close()
    data = (tmp_path / "t.tlog").read_bytes()
    assert data == b"".join(s.to_bytes(8, "big") + f for s, f in expected)


def test_scalar_global_position_is_frames_bit_for_bit():
    import random

    from sitl.mavlink.telemetry import Telemetry
    from sitl.model import frames

    rng = random.Random(3)
    cfg = load_vehicle()
    for _ in range(2000):
        origin = (rng.uniform(-89, 89), rng.uniform(-180, 180), rng.uniform(-100, 3000))
        tel = Telemetry(vh.Vehicle(cfg), 1, origin, 0)
        pos = [rng.gauss(0, 10 ** rng.uniform(-3, 4)) for _ in range(3)]
        row = pos + [0.0] * 10
        assert tel._global(row) == tuple(frames.local_enu_to_global(pos, *origin).tolist())


@pytest.mark.parametrize("vel, acc", [(NAN3, NAN3), ([0.5, -1.0, 0.25], NAN3),
                                      ([math.nan, 2.0, math.nan], [0.1, math.nan, -0.2])])
def test_offboard_whole_row_equals_axis_by_axis(v, vel, acc):
    """The whole-row shortcut of _tick_offboard writes what the per-axis rules write."""
    fly_to_hover(v, 5.0)
    v.offboard_setpoint([3.0, 4.0, 6.0], vel, acc, 0.7, math.nan)
    assert v.set_mode(vh.MODE_OFFBOARD)[0] == vh.ACCEPTED
    w = vh.Vehicle(load_vehicle(), (1.0, 2.0, 0.0))
    w.__dict__.update({k: (x.copy() if hasattr(x, "copy") else x) for k, x in v.__dict__.items()})
    assert v._ob_full
    w._ob_full = False  # the per-axis rules
    v._tick_offboard()
    w._tick_offboard()
    assert v.setpoint.tobytes() == w.setpoint.tobytes()
    assert v.ob.tobytes() == w.ob.tobytes()  # the target, the row, the velocity reference


@pytest.mark.integration
def test_received_frames_logged_as_pymavlink_finds_them(tmp_path):
    """Every valid frame pymavlink's robust parser finds in a datagram (unknown ids, signed and
    MAVLink 1 frames too) is counted and logged, in order; bad frames are not."""
    import random
    import socket
    import time

    from pymavlink.dialects.v20 import common as mavlink

    from sitl.mavlink.server import MavlinkServer

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    srv = MavlinkServer(vh.Vehicle(load_vehicle()), 1, (47.0, 8.0, 400.0),
                        f"udpout:127.0.0.1:{sock.getsockname()[1]}", "udpout:127.0.0.1:9",
                        lockstep=True, log_dir=tmp_path, wall_epoch=False)
    srv.api.conn.port.bind(("127.0.0.1", 0))  # (a udpout socket is bound by its first send)
    plain = mavlink.MAVLink(None, 245, 190)
    signed = mavlink.MAVLink(None, 245, 190)
    signed.signing.secret_key, signed.signing.sign_outgoing = bytes(range(32)), True
    msgs = [mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 9, 1, 1, 0x9F8, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.5, 0),  # other vehicle
            mavlink.MAVLink_command_long_message(9, 1, 31010, 0, 5, 0, 0, 0, 0, 0, 0)]
    rng, sent = random.Random(2), []
    for _ in range(60):
        parts = []
        for _ in range(rng.randint(1, 4)):
            kind, msg = rng.randrange(6), rng.choice(msgs)
            frame = bytearray(msg.pack(signed if kind == 1 else plain, force_mavlink1=kind == 2))
            if kind == 3:
                frame[-1] ^= 0xFF  # bad CRC
            elif kind == 4:
                frame = bytearray(b"\x00junk") + frame
            elif kind == 5:
                frame[7:10] = b"\x39\x30\x00"  # an id outside the dialect (CRC unchecked)
            parts.append(bytes(frame))
        data = b"".join(parts)
        sock.sendto(data, srv.api.conn.port.getsockname())
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        sent += [bytes(m.get_msgbuf()) for m in parser.parse_buffer(data) or []
                 if m.get_type() != "BAD_DATA"]
    time.sleep(0.05)
    srv.poll(srv.api)
    received = srv.api.received
    srv.close()
    sock.close()
    log, out, i = (tmp_path / "sitl-1-api.tlog").read_bytes(), [], 0
    p = mavlink.MAVLink(None)
    while i < len(log):
        n = (log[i + 9] + (25 if log[i + 10] & 1 else 12)) if log[i + 8] == 0xFD else log[i + 9] + 8
        out.append(log[i + 8:i + 8 + n])
        i += 8 + n
    assert out == sent and received == len(sent)
    assert all(p.decode(bytearray(f)) for f in out)


def test_hot_frames_are_pymavlinks_for_random_and_special_states():
    """sitl.mavlink.hotframes (one compiled call per run of LOCAL_POSITION_NED, ATTITUDE,
    ATTITUDE_QUATERNION, GLOBAL_POSITION_INT) frames exactly what Telemetry.values packed by
    Endpoint.send_batch (pymavlink's bytes) gives, or refuses (None) exactly when that drops a
    message or computing one raises (Python's round of a NaN or inf)."""
    import random

    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.hotframes import HOT_IDS
    from sitl.mavlink.streams import API, StreamSchedule
    from sitl.mavlink.telemetry import Telemetry

    v = vh.Vehicle(load_vehicle(), (1.0, 2.0, 3.0))
    tel = Telemetry(v, 7, (47.0, 8.0, 400.0), 0)
    ep = Endpoint("api", "udpout:127.0.0.1:9", 7, StreamSchedule(API, 2000.0))
    rng = random.Random(2)
    special = [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e39, -1e39, 3.4028235e38,
               3.4028236e38, 1e-46, 5e-324, 1.0, -1.0]
    refused = 0
    for _ in range(10000):
        row = [rng.choice(special) if rng.random() < 0.15
               else rng.gauss(0, 10 ** rng.uniform(-3, 3)) for _ in range(13)]
        if rng.random() < 0.5:  # a unit quaternion
            q = [rng.gauss(0, 1) for _ in range(4)]
            norm = math.sqrt(sum(x * x for x in q)) or 1.0
            row[6:10] = [x / norm for x in q]
        v.state[0, :] = row
        v.ticks = (rng.choice([0, 1, 2**31, 2**33 + 5]) if rng.random() < 0.1
                   else rng.randrange(10**7))
        ids, seq = rng.sample(sorted(HOT_IDS), rng.randint(1, 4)), rng.randrange(256)
        hot = tel.hot_frames(ids, seq, 7, 1)
        ep.mav.seq = seq
        for mid in ids:
            try:
                with np.errstate(all="ignore"):  # Vehicle._yaw of special states (numpy)
                    vals = tel.values(mid, refill=True)
            except (ValueError, OverflowError):  # round(NaN or inf): the rest is not sent
                break
            ep.send_batch([(tel.classes[mid], vals)], 0)
        py, ep.queued, ep._out_len = list(ep.queued), [], 0
        if hot is None:
            refused += 1
            assert len(py) < len(ids)  # pymavlink refuses one of them too
        else:
            data, ends = hot
            assert [data[a:b] for a, b in zip([0, *ends], ends, strict=False)] == py
    ep.close()
    assert 0 < refused < 7000  # both outcomes are exercised


def test_end_tick_of_grant_params():
    from sitl.mavlink.commands import AT_END, BAD_COUNT, BAD_END, END_TICK_SPLIT, grant_ticks

    big = 10_000_000.0
    assert grant_ticks(7.0, 0.0, 0.0, 3) == grant_ticks(7.0, -0.0, 0.0, 3) == 7  # no end tick
    assert grant_ticks(big, 5.0, 0.0, 0) == 5
    assert grant_ticks(big, 5.0, 2.0, 1) == big  # T = 5 + 2 * 2^24: n is the limit
    assert grant_ticks(big, 5.0, 2.0, 2 * END_TICK_SPLIT) == 5
    assert grant_ticks(big, END_TICK_SPLIT - 1.0, 0.0, END_TICK_SPLIT - 8) == 7
    assert grant_ticks(3.0, 5.0, 2.0, 1) == 3 and grant_ticks(3.0, 0.0, 1e30, 9) == 3
    assert grant_ticks(3.0, 5.0, 0.0, 5) == grant_ticks(0.0, 5.0, 0.0, 5) == AT_END
    assert grant_ticks(3.0, 5.0, 0.0, 6) == grant_ticks(0.0, 5.0, 0.0, 4) == 0
    for bad in [(END_TICK_SPLIT, 0.0), (1.5, 0.0), (-1.0, 0.0), (math.nan, 0.0), (math.inf, 0.0),
                (0.0, -1.0), (0.0, 2.5), (0.0, math.nan), (0.0, math.inf)]:
        assert grant_ticks(1.0, *bad, 0) == BAD_END, bad
    for bad in (-1.0, 0.5, big + 1.0, math.nan, math.inf):
        assert grant_ticks(bad, 0.0, 0.0, 0) == grant_ticks(bad, 1.5, 0.0, 0) == BAD_COUNT, bad


def test_stream_schedule_next_tick_is_the_first_due_tick():
    from sitl.mavlink.streams import API, StreamSchedule

    for hz in (500.0, 333.0, 250.0, 1000.0, 700.0):
        tick_us = 1e6 / hz
        s = StreamSchedule(API, tick_us)
        for us in (0.0, 0.4, 1.0, 1999.0, 2000.0, 2001.0, 20000.0, 33333.3, 1e6, 3e6 + 0.5):
            s._set_next(us)
            k = s.next_tick
            assert round(k * tick_us) >= us and (k == 0 or round((k - 1) * tick_us) < us)
