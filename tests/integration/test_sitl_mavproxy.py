"""A real MAVProxy 1.8.75 ground station against the SITL vehicle on local UDP sockets.

MAVProxy listens (``--master=udpin:127.0.0.1:PORT``) and the vehicle sends first on its
ground-control link, as with PX4 SITL. Commands are piped into MAVProxy's standard input
(``--cmd`` would run before it connects; ``--non-interactive`` would not read stdin at all).

Install (the core console needs only pyserial beyond this project's own dependencies)::

    pip install pyserial==3.5 && pip install --no-deps MAVProxy==1.8.75
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from common.launch import free_udp_port, sitl_process
from common.mavlink.constants import PX4_HOLD
from sitl.probe import Client
from sitl.warmups import VEHICLE, warm

pytestmark = [pytest.mark.integration, pytest.mark.mavproxy]


def _mavproxy_exe() -> str | None:
    """``mavproxy.py`` beside this interpreter (a venv's bin) first, else on PATH."""
    return shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which(
        "mavproxy.py"
    )


MAVPROXY = _mavproxy_exe()
needs_mavproxy = pytest.mark.skipif(
    MAVPROXY is None,
    reason="mavproxy.py not found: pip install pyserial==3.5 && "
    "pip install --no-deps MAVProxy==1.8.75",
)


class MavProxy:
    """A ``mavproxy.py`` child: stdin for commands, stdout collected by a reader thread."""

    def __init__(self, port: int, workdir: Path) -> None:
        env = os.environ.copy()
        # Its own HOME and cwd: no user ~/.mavproxy/mavinit.scr, no state left behind.
        env.update(HOME=str(workdir), PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--no-state"],
            cwd=workdir,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
            bufsize=1,
        )
        self._text = ""
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, name="mavproxy-stdout", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self._text += line
                self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return self._text

    def expect(self, pattern: str, timeout: float, start: int = 0) -> re.Match:
        """The first match of ``pattern`` in the output (from offset ``start``) within
        ``timeout`` s; fails with the output so far otherwise."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                m = rx.search(self._text, start)
                if m:
                    return m
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    break
                self._cond.wait(min(left, 0.5))
            text = self._text
        pytest.fail(
            f"MAVProxy printed no {pattern!r} within {timeout} s "
            f"(exit code {self.proc.poll()}); its output:\n{text}"
        )

    def send(self, line: str) -> int:
        """Type one command; returns the output offset before it, for :meth:`expect`."""
        start = len(self.output)
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return start

    def close(self) -> None:
        """Stop it whatever state it is in (SIGTERM, then SIGKILL) and release its pipes."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._reader.join(5.0)
        for pipe in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(OSError):  # stdin: the child went with data unflushed
                pipe.close()


def _vehicle_params(api: Client) -> dict:
    """Every PARAM_VALUE of a full PARAM_REQUEST_LIST, by name, with a consistent count."""
    api.mav.param_request_list_send(1, 1)
    got, total = {}, None
    end = time.monotonic() + 10.0
    while time.monotonic() < end and (total is None or len(got) < total):
        for m in api.recv(0.5):
            if m.get_type() == "PARAM_VALUE":
                total = m.param_count
                got[m.param_index] = m
    assert total and sorted(got) == list(range(total)), "incomplete list from the vehicle"
    return {m.param_id: m for m in got.values()}


@pytest.fixture(scope="module", autouse=True)
def _warm():
    warm(VEHICLE)


@needs_mavproxy
@pytest.mark.timeout(150)
def test_mavproxy_sees_vehicle_mode_and_parameters(tmp_path):
    gcs_port = free_udp_port()
    api = Client()
    mp = MavProxy(gcs_port, tmp_path)  # listening before the vehicle sends
    try:
        with sitl_process(api.port, gcs_port, "--clock", "realtime"):
            hb = api.wait("HEARTBEAT", 30.0)
            params = _vehicle_params(api)

            # (1) Heartbeat: MAVProxy detects system 1, component 1.
            mp.expect(r"Detected vehicle 1:1 on link 0", 30.0)
            # (2) Mode: the PX4 name of the vehicle's current mode (Hold = AUTO.LOITER).
            assert hb.custom_mode == PX4_HOLD
            mode = mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)
            assert mode == "LOITER"
            mp.expect(rf"\bMode {mode}\b", 10.0)
            mp.expect(rf"\b{mode}> ", 10.0)  # its prompt names the mode too
            # (3) The complete parameter list. MAVProxy tries MAVLink FTP first; the vehicle
            # answers with a NAK at once, so it falls back to PARAM_REQUEST_LIST without
            # waiting out its FTP timeouts.
            t0 = time.monotonic()
            got = mp.expect(r"Received (\d+) parameters", 60.0)
            print(f"parameters {time.monotonic() - t0:.1f} s after the mode")
            assert int(got.group(1)) == len(params)
            for name in ("MIS_TAKEOFF_ALT", "QD_K1"):
                start = mp.send(f"param show {name}")
                shown = mp.expect(rf"\b{name}\s+(\S+)", 10.0, start)
                assert float(shown.group(1)) == pytest.approx(params[name].param_value)
            assert params["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
            assert mp.proc.poll() is None, mp.output
    finally:
        mp.close()
        api.close()
    assert "Traceback" not in mp.output, mp.output


MISSION_TXT = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t488.000000\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t5.000000\t1
2\t0\t3\t16\t2\t0\t0\t0\t47.397832\t8.545594\t5.000000\t1
3\t0\t3\t16\t0\t1.5\t0\t0\t47.397832\t8.545727\t7.500000\t1
4\t0\t3\t19\t4\t0\t0\t0\t47.397742\t8.545727\t5.000000\t1
5\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""
_ITEM_LINE = (r"^(\d+) (\d+) (-?[\d.]+) (-?[\d.]+) (-?[\d.]+) p1=(-?[\d.]+) p2=(-?[\d.]+) "
              r"p3=(-?[\d.]+) p4=(-?[\d.]+) cur=\d auto=(\d)$")


def _listed(mp: MavProxy, start: int, count: int) -> list[tuple]:
    """The ``count`` items MAVProxy printed after offset ``start`` (its ``wp list`` / ``fence
    list`` lines) as (command, frame, x, y, z, p1, p2, p3, p4, autocontinue)."""
    mp.expect(rf"Requesting {count} ", 20.0, start)
    rows = []
    end = time.monotonic() + 20.0
    while len(rows) < count and time.monotonic() < end:
        rows = re.findall(_ITEM_LINE, mp.output[start:], re.MULTILINE)
        time.sleep(0.1)
    assert len(rows) == count, mp.output[start:]
    return [(int(r[0]), int(r[1]), *map(float, r[2:9]), int(r[9])) for r in rows]


@needs_mavproxy
@pytest.mark.timeout(150)
def test_mavproxy_wp_load_list_round_trip_and_fence_list(tmp_path):
    """``wp load`` uploads a QGC WPL file, ``wp list`` reads the same items back, and ``fence
    list`` shows the scenario's obstacles as exclusion circles."""
    gcs_port = free_udp_port()
    api = Client()
    (tmp_path / "mission.txt").write_text(MISSION_TXT)
    mp = MavProxy(gcs_port, tmp_path)
    try:
        with sitl_process(api.port, gcs_port, "--obstacle=20,0,10,3", "--obstacle=-5,12.5,4,1.5"):
            api.wait("HEARTBEAT", 30.0)
            mp.expect(r"Detected vehicle 1:1 on link 0", 30.0)
            mp.expect(r"Received \d+ parameters", 60.0)
            start = mp.send("wp load mission.txt")
            mp.expect(r"Sent all 6 waypoints", 20.0, start)
            start = mp.send("wp list")
            listed = _listed(mp, start, 6)
            sent = [line.split("\t") for line in MISSION_TXT.splitlines()[1:]]
            want = [(int(c[3]), int(c[2]), *map(float, c[8:11]), *map(float, c[4:8]), int(c[11]))
                    for c in sent]
            for got, exp in zip(listed, want, strict=True):
                assert got[:2] == exp[:2] and got[-1] == exp[-1]
                assert got[2:] == pytest.approx(exp[2:], abs=1e-6)
            # The vehicle has it too (API link).
            api.mav.mission_request_list_send(1, 1, 0)
            assert api.wait("MISSION_COUNT", 10.0).count == 6
            start = mp.send("fence list")
            circles = _listed(mp, start, 2)
            assert [c[0] for c in circles] == [5004, 5004]  # MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
            assert [c[5] for c in circles] == [3.0, 1.5]  # radius
            assert circles[0][2] == pytest.approx(47.397742, abs=1e-6)  # 20 m east of the origin
            assert circles[0][3] == pytest.approx(8.545594 + 20.0 / 75_320.0, abs=2e-6)
            assert mp.proc.poll() is None, mp.output
    finally:
        mp.close()
        api.close()
    assert "Traceback" not in mp.output, mp.output


LANDING_TXT = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t490.500000\t1
1\t0\t3\t17\t0\t0\t0\t0\t47.397742\t8.545594\t4.000000\t1
2\t0\t2\t189\t0\t0\t0\t0\t0\t0\t0\t1
3\t0\t3\t21\t0\t0\t0\t0\t47.397787\t8.545594\t0.000000\t1
"""


@needs_mavproxy
@pytest.mark.timeout(150)
def test_mavproxy_takeoff_10_takes_off_and_land_flies_the_landing_sequence(tmp_path):
    """``takeoff 10`` (NAV_TAKEOFF, param7 = 10 m above mean sea level, below home) climbs to
    home + MIS_TAKEOFF_ALT, as PX4 does; ``land`` (DO_LAND_START) leaves an unlimited loiter
    for the mission's landing sequence (item 2) and lands 5 m north."""
    gcs_port = free_udp_port()
    api = Client()
    (tmp_path / "landing.txt").write_text(LANDING_TXT)
    mp = MavProxy(gcs_port, tmp_path)
    try:
        with sitl_process(api.port, gcs_port, "--speed", "3"):
            api.wait("HEARTBEAT", 30.0)
            mp.expect(r"Detected vehicle 1:1 on link 0", 30.0)
            mp.expect(r"Received \d+ parameters", 60.0)
            start = mp.send("wp load landing.txt")
            mp.expect(r"Sent all 4 waypoints", 20.0, start)
            mp.send("arm throttle")
            api.wait("HEARTBEAT", 10.0, lambda h: h.base_mode & 128)
            start = mp.send("takeoff 10")
            mp.expect(r"Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED", 10.0, start)
            up = api.wait("GLOBAL_POSITION_INT", 30.0, lambda g: g.relative_alt > 2300)
            assert up.relative_alt < 3000  # home + 2.5 m, not 10 m
            # The mission (its item 0, then an unlimited loiter at item 1).
            assert api.command(mavutil.mavlink.MAV_CMD_MISSION_START, 0, 0).result == 0
            api.wait("MISSION_CURRENT", 30.0, lambda c: c.seq == 1)
            start = mp.send("land")
            mp.expect(r"Got COMMAND_ACK: DO_LAND_START: ACCEPTED", 10.0, start)
            api.wait("MISSION_ITEM_REACHED", 10.0, lambda r: r.seq == 2)
            api.wait("HEARTBEAT", 60.0, lambda h: not h.base_mode & 128)  # landed, disarmed
            pos = api.wait("LOCAL_POSITION_NED", 5.0)
            assert math.hypot(pos.x - 5.0, pos.y) < 1.0
            assert mp.proc.poll() is None, mp.output
    finally:
        mp.close()
        api.close()
    assert "Traceback" not in mp.output, mp.output
