"""100k random and mutated frames: the vehicle stays up, answers, and nothing changes."""

import random
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import sitl_process
from sitl.probe import Client
from sitl.warmups import VEHICLE, warm

pytestmark = pytest.mark.integration
N_FRAMES = 100_000


def _templates() -> list[bytes]:
    mav = mavlink.MAVLink(None, 245, 190)
    nan = float("nan")
    msgs = [
        mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),
        mavlink.MAVLink_command_long_message(1, 1, 22, 0, nan, 0, 0, nan, nan, nan, nan),
        mavlink.MAVLink_command_long_message(1, 1, 31010, 0, 1000, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_command_int_message(1, 1, 6, 192, 0, 0, -1, 1, 0, nan, 1, 2, 3.0),
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x9F8, 5, 5, -5, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink.MAVLink_param_set_message(1, 1, b"QD_K1", 3.0, 9),
        mavlink.MAVLink_set_mode_message(1, 1, 0x06040000),
        mavlink.MAVLink_mission_count_message(1, 1, 3, 0),
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        mavlink.MAVLink_param_request_list_message(1, 1),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def _is_valid(data: bytes) -> bool:
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    try:
        out = p.parse_buffer(data) or []
    except Exception:
        return False
    return any(m.get_type() != "BAD_DATA" for m in out)


def _junk(rng: random.Random, templates: list[bytes]) -> bytes:
    kind = rng.randrange(6)
    t = bytearray(rng.choice(templates))
    if kind == 0:  # flip bytes of a valid frame
        for _ in range(rng.randint(1, 4)):
            t[rng.randrange(len(t))] ^= 1 << rng.randrange(8)
    elif kind == 1:  # wrong CRC
        t[-1] ^= 0xFF
    elif kind == 2:  # huge / wrong length byte, truncated or padded
        t[1] = rng.randrange(256)
        t = t[: rng.randrange(1, len(t) + 1)] + bytes(rng.randrange(0, 300))
    elif kind == 3:  # random bytes, sometimes starting with a frame marker
        t = bytearray(rng.randbytes(rng.randint(1, 600)))
        if rng.random() < 0.5:
            t[0] = 0xFD
    elif kind == 4:  # a big datagram of garbage with embedded broken frames
        t = bytearray(rng.randbytes(rng.randint(1000, 8000)))
        for _ in range(5):
            i = rng.randrange(len(t))
            t[i : i + 3] = b"\xfd\xff\x00"
    else:  # two frames glued, the second one broken
        u = bytearray(rng.choice(templates))
        u[rng.randrange(len(u))] ^= 0x55
        t[-2] ^= 0x01
        t += u
    return bytes(t)


def _snapshot(api: Client):
    api.drain()
    api.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 0)
    hb = api.wait("HEARTBEAT", 2.0)
    api.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 32)
    lpn = api.wait("LOCAL_POSITION_NED", 2.0)
    api.mav.param_request_list_send(1, 1)
    params = {}
    end = time.monotonic() + 5
    while time.monotonic() < end:
        m = api.wait("PARAM_VALUE", 2.0)
        params[m.param_id] = m.param_value
        if len(params) == m.param_count:
            break
    return (
        hb.base_mode,
        hb.custom_mode,
        hb.system_status,
        (lpn.time_boot_ms, lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz),
        params,
    )


def test_fuzz_frames_do_not_crash_or_change_state():
    warm(VEHICLE)
    rng = random.Random(1234)
    templates = _templates()
    api, gcs = Client(), Client()
    with sitl_process(api.port, gcs.port, "--clock", "lockstep") as proc:
        api.wait("HEARTBEAT", 30.0)
        api.grant(250)
        before = _snapshot(api)
        sock = api.conn.port
        addr = next(iter(api.conn.clients))
        sent = 0
        while sent < N_FRAMES:
            data = _junk(rng, templates)
            if _is_valid(data):
                continue
            sock.sendto(data, addr)
            sent += 1
            if sent % 200 == 0:
                time.sleep(0.002)  # let the vehicle keep up (a full socket buffer drops)
                api.recv(0.0)
                api.drain()
        assert proc.poll() is None
        after = _snapshot(api)
        assert after == before
        assert api.grant(1).result == 0
        hb = (
            api.wait("HEARTBEAT", 3.0)
            if not [m for m in api.log[-50:] if m.get_type() == "HEARTBEAT"]
            else None
        )
        assert hb is None or hb.type == 2
    api.close()
    gcs.close()
