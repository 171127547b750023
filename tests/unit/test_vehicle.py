"""The vehicle state machine (sitl.vehicle.vehicle), no sockets: modes, arming, takeoff/land,
offboard, failsafes."""

import dataclasses
import math

import numpy as np
import pytest

from common.mavlink.constants import PX4_POSCTL
from sitl.mavlink.modes import set_custom_mode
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
        if v.mode == vh.Mode.HOLD:
            break
    assert v.mode == vh.Mode.HOLD and abs(v.state[0, 2] - alt) < 0.25


def test_initial_state(v):
    assert not v.armed and v.mode == vh.Mode.HOLD and v.on_ground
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
    v.mode = vh.Mode.LAND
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
    assert v.mode == vh.Mode.TAKEOFF
    v.step(HZ)
    assert v.state[0, 2] == 0.0  # nothing happens until armed
    v.arm()
    v.step(20 * HZ)
    assert v.mode == vh.Mode.HOLD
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
    assert v.set_mode(vh.Mode.OFFBOARD)[0] == vh.Result.TEMPORARILY_REJECTED
    v.offboard_setpoint([10.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.step(round(1.5 * HZ))  # older than COM_OF_LOSS_T
    assert v.set_mode(vh.Mode.OFFBOARD)[0] == vh.Result.TEMPORARILY_REJECTED
    v.offboard_setpoint([10.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    assert v.set_mode(vh.Mode.OFFBOARD)[0] == vh.ACCEPTED


def test_offboard_position_and_loss_failsafe(v):
    fly_to_hover(v)
    v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.set_mode(vh.Mode.OFFBOARD)
    for _ in range(30):
        v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
        v.step(HZ // 2)
    assert abs(v.state[0, 0] - 11.0) < 0.5 and v.mode == vh.Mode.OFFBOARD
    # Stop streaming: Hold after COM_OF_LOSS_T, Land after COM_OF_LAND_T more.
    loss = round(v.settings.offboard_loss_s * HZ)
    v.offboard_setpoint([11.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
    v.step(loss)
    assert v.mode == vh.Mode.OFFBOARD
    v.step(2)
    assert v.mode == vh.Mode.HOLD
    v.step(round(v.settings.offboard_loss_land_s * HZ) + 1)
    assert v.mode == vh.Mode.LAND


def test_velocity_only_setpoint_integrates_reference(v):
    fly_to_hover(v)
    x0 = v.state[0, 0]
    v.offboard_setpoint(
        [math.nan, math.nan, 5.0], [1.0, math.nan, math.nan], NAN3, math.nan, math.nan
    )
    v.set_mode(vh.Mode.OFFBOARD)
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
    v.set_mode(vh.Mode.OFFBOARD)
    for _ in range(20):
        v.offboard_setpoint([20.0, 2.0, 5.0], NAN3, NAN3, math.nan, math.nan)
        v.step(HZ // 2)
        if v.fence.breached:
            break
    assert v.fence.breached and v.mode == vh.Mode.HOLD


def test_unsupported_mode_denied(v):
    assert set_custom_mode(v, PX4_POSCTL) == (vh.DENIED, "Mode POSCTL not available")
    assert v.messages[-1][1] == "Mode POSCTL not available"
    assert v.set_mode(vh.Mode.MISSION)[0] == vh.DENIED  # no mission


def test_deterministic():
    runs = []
    for _ in range(2):
        w = vh.Vehicle(load_vehicle(), (0.0, 0.0, 0.0))
        fly_to_hover(w, 4.0)
        w.offboard_setpoint([3.0, -2.0, 6.0], NAN3, NAN3, 0.5, math.nan)
        w.set_mode(vh.Mode.OFFBOARD)
        w.step(2 * HZ)
        runs.append(w.state.copy())
    assert (runs[0] == runs[1]).all()


# ----------------------------------------------------------------------------------------------
# The vehicle's frames (common.mavlink.framing, sitl.mavlink.hotframes, sitl.mavlink.endpoint)
# against pymavlink.

def _random_values(cls, rng):
    """Constructor arguments of message class ``cls`` drawn at random."""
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
        if ftype == "char":  # a string of at most n characters
            vals.append(bytes(rng.choice(b"abcXYZ019_") for _ in range(rng.randint(0, n or 1))))
        else:
            vals.append([one(ftype) for _ in range(n)] if n else one(ftype))
    return vals


def test_fast_pack_frames_what_pymavlink_frames_for_every_message():
    """pymavlink's payload framed by common.mavlink.framing: pymavlink's own frame, which
    pymavlink decodes to the values, for every message of the dialect; signed: pymavlink's."""
    import random

    from pymavlink.dialects.v20 import common as mavlink

    from common.mavlink.framing import install_fast_pack

    rng, n = random.Random(5), 0
    mav, ref = mavlink.MAVLink(None, 7, 1), mavlink.MAVLink(None, 7, 1)
    for cls in mavlink.mavlink_map.values():
        for _ in range(5):
            mav.seq = ref.seq = rng.randrange(256)
            vals = _random_values(cls, rng)
            ours = install_fast_pack(cls(*vals)).pack(mav)
            assert ours == bytes(cls(*vals).pack(ref)), cls.msgname
            msg = mavlink.MAVLink(None).decode(bytearray(ours))  # (CRC checked)
            assert msg.get_msgId() == cls.id and msg.get_seq() == mav.seq
            n += 1
    assert n > 1000
    mav.signing.secret_key, mav.signing.sign_outgoing = bytes(range(32)), True
    frame = install_fast_pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)).pack(mav)
    assert frame[2] & 1 and len(frame) == 12 + frame[1] + 13  # signed by pymavlink


def test_sent_frames_are_queued_and_logged_as_pymavlink_reads_them(tmp_path):
    """Endpoint.send (pymavlink messages) and send_framed (our ACK frames) queue frames that
    pymavlink decodes to the values sent, one sequence number each; the tlog pymavlink reads
    holds each with its stamp."""
    import random

    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink

    from common.mavlink.framing import frame_ack
    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.streams import API, StreamSchedule
    from sitl.mavlink.telemetry import Telemetry

    ep = Endpoint("api", "udpout:127.0.0.1:9", 7, StreamSchedule(API, 2000.0), tmp_path / "t.tlog")
    ep.mav.seq = 250  # wraps
    tel = Telemetry(vh.Vehicle(load_vehicle(), (1.0, 2.0, 3.0)), 7, (47.0, 8.0, 400.0), 0)
    rng, expected, out, queued = random.Random(1), [], np.zeros(64, np.uint8), b""
    ref = mavlink.MAVLink(None, 7, 1)

    def decoded(msg) -> str:  # what pymavlink decodes of its own frame of msg
        return repr(mavlink.MAVLink(None).decode(bytearray(msg.pack(ref))).to_dict())

    for step in range(40):
        for mid in rng.sample(sorted(tel.fill), 4):
            msg = tel.message(mid, refill=True)
            expected.append((1000 * step, decoded(msg)))
            ep.send(msg, 1000 * step)
        end = frame_ack(out, 0, 31010, 0, step - 20, 245, 190, ep.mav.seq, 7, 1)
        ep.send_framed(out[:end].tobytes(), [end], 1000 * step)
        expected.append((1000 * step, decoded(mavlink.MAVLink_command_ack_message(
            31010, 0, 0, step - 20, 245, 190))))
        queued += b"".join(ep.queued)  # (one step's frames fit one datagram)
        ep.queued.clear()
        ep._out_len = 0
    ep.close()
    parser = mavlink.MAVLink(None)
    msgs = parser.parse_buffer(queued)
    assert [repr(m.to_dict()) for m in msgs] == [d for _, d in expected]
    assert [m.get_seq() for m in msgs] == [(250 + k) % 256 for k in range(len(expected))]
    log = mavutil.mavlink_connection(str(tmp_path / "t.tlog"))
    logged = [(round(log.timestamp * 1e6), repr(m.to_dict()))
              for m in iter(log.recv_msg, None)]
    log.close()
    assert logged == expected


def test_scalar_global_position_is_frames_bit_for_bit():
    import random

    from common import frames
    from sitl.mavlink.telemetry import Telemetry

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
    """The whole-row shortcut of Modes.tick_offboard writes what the per-axis rules write."""
    fly_to_hover(v, 5.0)
    v.offboard_setpoint([3.0, 4.0, 6.0], vel, acc, 0.7, math.nan)
    assert v.set_mode(vh.Mode.OFFBOARD)[0] == vh.ACCEPTED
    w = vh.Vehicle(load_vehicle(), (1.0, 2.0, 0.0))
    w.__dict__.update({k: (x.copy() if hasattr(x, "copy") else x) for k, x in v.__dict__.items()
                       if k not in ("modes", "mission", "fence", "batching")})  # (w's own)
    assert v.ob_full
    w.ob_full = False  # the per-axis rules
    v.modes.tick_offboard()
    w.modes.tick_offboard()
    assert v.setpoint.tobytes() == w.setpoint.tobytes()
    assert v.ob.tobytes() == w.ob.tobytes()  # the target, the row, the velocity reference


@pytest.mark.integration
def test_received_frames_logged_as_pymavlink_finds_them(tmp_path):
    """Every valid frame pymavlink's robust parser finds in a datagram (unknown ids, signed and
    MAVLink 1 frames too) is counted and logged, in order; bad frames are not."""
    import random
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    from sitl.mavlink.server import MavlinkServer
    from tests.waiting import wait_for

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
    def read_all() -> bool:  # (what has arrived; all of it, once every datagram is in)
        srv.poll(srv.api)
        return srv.api.received >= len(sent)

    wait_for(read_all, 5.0)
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


def _hot_reference(mid: int, s: list, t_ms: int, origin, home_z: float, armed: bool):
    """The fields of hot message ``mid`` of state row ``s`` (the MAVLink definitions, NED and
    FRD on the wire), None where one does not fit its field."""
    from common import frames

    f32 = np.float32
    w, x, y, z = frames.quat_enu_flu_to_ned_frd_fast(*s[6:10])
    yaw_ned = frames.yaw_enu_to_ned(math.atan2(2 * (s[6] * s[9] + s[7] * s[8]),
                                               1 - 2 * (s[8] ** 2 + s[9] ** 2)))
    rates = (s[10], -s[11], -s[12])
    if mid == 32:  # LOCAL_POSITION_NED: exactly float32 of the state
        vals = [t_ms, s[1], s[0], -s[2], s[4], s[3], -s[5]]
    elif mid == 30:  # ATTITUDE
        vals = [t_ms, math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
                math.asin(min(1.0, max(-1.0, 2 * (w * y - x * z)))),
                math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), *rates]
    elif mid == 31:  # ATTITUDE_QUATERNION
        vals = [t_ms, w, x, y, z, *rates]
    elif mid == 33:  # GLOBAL_POSITION_INT
        lat, lon, alt = frames.local_enu_to_global(s[:3], *origin)
        ints = [lat * 1e7, lon * 1e7, alt * 1e3, (s[2] - home_z) * 1e3]
        shorts = [s[4] * 100, s[3] * 100, -s[5] * 100]
        hdg = math.degrees(yaw_ned) * 100
        if not (0 <= t_ms < 2**32 and all(math.isfinite(v) for v in [*ints, *shorts, hdg])):
            return None
        ints = [round(v) for v in ints]
        if not all(-(2**31) <= v < 2**31 for v in ints):
            return None
        return [t_ms, *ints, *[max(-32768, min(32767, round(v))) for v in shorts],
                round(hdg) % 36000]
    else:  # VFR_HUD
        gs = math.hypot(s[3], s[4])
        hdg = math.degrees(yaw_ned)
        if not math.isfinite(hdg):
            return None
        vals = [gs, gs, origin[2] + s[2], s[5]]
        if any(math.isinf(f32(v)) and not math.isinf(v) for v in vals):
            return None
        return [*vals[:2], round(hdg) % 360, 50 if armed else 0, *vals[2:]]
    if not 0 <= t_ms < 2**32 or any(math.isinf(f32(v)) and not math.isinf(v)
                                    for v in vals[1:]):
        return None
    return vals


def _close(a, b) -> bool:
    """Equal as float32 to a few units in the last place of max(1, |a|, |b|) (libm; a
    quaternion computed another way), or both NaN."""
    if isinstance(a, int):
        return a == b or abs(a - b) <= 1  # (an integer rounded from a last-bit difference)
    a32, b32 = float(np.float32(a)), float(np.float32(b))
    return (a32 == b32 or (math.isnan(a32) and math.isnan(b32))
            or abs(a32 - b32) <= 4e-7 * max(abs(a32), abs(b32), 1.0))


def test_hot_frames_decode_in_pymavlink_to_the_state_for_random_and_special_states():
    """sitl.mavlink.hotframes (one compiled call per run of hot messages) frames what
    pymavlink decodes to the message definitions of the state (LOCAL_POSITION_NED exactly
    float32 of it); a message with a value that does not fit is dropped, and counted."""
    import random

    from pymavlink.dialects.v20 import common as mavlink

    from sitl.mavlink.hotframes import HOT_IDS
    from sitl.mavlink.telemetry import Telemetry

    v = vh.Vehicle(load_vehicle(), (1.0, 2.0, 3.0))
    origin = (47.0, 8.0, 400.0)
    tel = Telemetry(v, 7, origin, 0)
    rng = random.Random(2)
    special = [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 1e39, -1e39, 3.4028235e38,
               3.4028236e38, 1e-46, 5e-324, 1.0, -1.0]
    dropped = 0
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
        before = tel.dropped
        data, ends, sent = tel.hot_frames(ids, seq, 7, 1)
        with np.errstate(all="ignore"):
            ref = {mid: _hot_reference(mid, row, v.time_us // 1000, origin, 3.0, v.armed)
                   for mid in ids}
        assert list(sent) == [mid for mid in ids if ref[mid] is not None]
        assert tel.dropped - before == len(ids) - len(sent)
        dropped += len(ids) - len(sent)
        msgs = mavlink.MAVLink(None).parse_buffer(data) or []
        assert [m.get_msgId() for m in msgs] == list(sent)
        assert [m.get_seq() for m in msgs] == [(seq + k) % 256 for k in range(len(sent))]
        assert ends == [len(data[:e]) for e in ends] and (not ends or ends[-1] == len(data))
        for m in msgs:
            got = [getattr(m, f) for f in m.fieldnames][:len(ref[m.get_msgId()])]
            if m.get_msgId() == 32:  # exact
                assert got[1:] == [float(np.float32(x)) for x in ref[32][1:]] or any(
                    math.isnan(x) for x in got)
            assert all(_close(a, b) for a, b in zip(got, ref[m.get_msgId()], strict=True)), \
                (m, ref[m.get_msgId()])
    assert 0 < dropped < 10000  # both outcomes are exercised


def test_end_tick_of_grant_params():
    from common.mavlink.constants import END_SPLIT as END_TICK_SPLIT
    from sitl.mavlink.commands import AT_END, BAD_COUNT, BAD_END, grant_ticks

    big = 10_000_000.0
    assert grant_ticks(7.0, 0.0, 0.0, 3) == grant_ticks(7.0, -0.0, 0.0, 3) == 7  # no end tick
    assert grant_ticks(big, 5.0, 0.0, 0) == 5
    assert grant_ticks(big, 5.0, 2.0, 1) == big  # T = 5 + 2 * 2^24: n is the limit
    assert grant_ticks(big, 5.0, 2.0, 2 * END_TICK_SPLIT) == 5
    assert grant_ticks(big, END_TICK_SPLIT - 1.0, 0.0, END_TICK_SPLIT - 8) == 7
    assert grant_ticks(3.0, 5.0, 2.0, 1) == 3 and grant_ticks(3.0, 0.0, 1e30, 9) == 3
    assert grant_ticks(3.0, 5.0, 0.0, 5) == grant_ticks(0.0, 5.0, 0.0, 5) == AT_END
    assert grant_ticks(3.0, 5.0, 0.0, 6) == AT_END  # a delayed copy: past its end tick
    assert grant_ticks(0.0, 5.0, 0.0, 4) == 0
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
