"""A link maps its vehicle's own frame into the scenario's: a position read before the
vehicle's origin is known is mapped too once it is (the start check reads it at once); the
start check names a vehicle that stands elsewhere."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from gcs.mavlink.state import LinkReader
from gcs.sim.scenario import DEFAULT_ORIGIN
from sitl.launch import REPO, free_tcp_port, free_udp_ports, sitl_process
from sitl.model.origin import origin_offset, vehicle_origin

pytestmark = pytest.mark.integration  # (the link binds a UDP port)


def _frames(sysid: int) -> m.MAVLink:
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.robust_parsing = True
    return mav


@pytest.mark.parametrize("origin_first", [True, False])
def test_positions_are_mapped_from_the_vehicles_origin_whenever_it_arrives(origin_first):
    start = (20.0, 25.0, 0.0)
    origin = vehicle_origin(DEFAULT_ORIGIN, start)
    offset = origin_offset(origin, DEFAULT_ORIGIN)
    link = LinkReader("udpin:127.0.0.1:0", 5, 245, 190, frame_origin=DEFAULT_ORIGIN)
    try:
        mav = _frames(5)
        heartbeat = m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4,
                                                0, 0, m.MAV_STATE_STANDBY, 3)
        lpn = m.MAVLink_local_position_ned_message(1000, 2.0, 1.0, -3.0, 0.0, 0.0, 0.0)
        gpo = m.MAVLink_gps_global_origin_message(*origin, 0)
        order = [heartbeat, gpo, lpn] if origin_first else [heartbeat, lpn, gpo]
        for msg in order:
            link.read_bytes(msg.pack(mav))
        assert link.offset_known
        pos = np.array(link.kinematics()[0])
        assert np.array_equal(pos, np.array([1.0, 2.0, 3.0]) + offset)
        assert np.abs(pos - (21.0, 27.0, 3.0)).max() < 0.01
    finally:
        link.close()


def test_gcs_names_a_vehicle_that_is_not_at_its_start_in_one_line(tmp_path):
    """``qswarm gcs`` against a ``qswarm sitl`` vehicle in its own frame, standing 40 m from
    where the scenario says: one line naming it and where it stands, exit code 3."""
    api, gcs = free_udp_ports(2)
    with sitl_process(api, gcs, "--clock", "lockstep", "--start", "41,1,0", sysid=1,
                      instance=0):
        done = subprocess.run(
            [sys.executable, "-m", "gcs", "gcs", "case1_big_obstacle", "--vehicles", "1",
             f"--connect=1=udpin:127.0.0.1:{api}", "--quiet", "--no-plots", "--out",
             str(tmp_path / "run"), "--swarm", "startcheck", "--zenoh-listen",
             f"tcp/127.0.0.1:{free_tcp_port()}"],
            cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stderr
    assert "Traceback" not in done.stderr
    (line,) = [s for s in done.stderr.splitlines() if s.startswith("qswarm: ")]
    assert "vehicle 1 stands at (41.0, 1.0, 0.0), 40.0 m from its start (1, 1, 0)" in line
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())  # (nothing lost)
    assert summary["completed"] is False and "40.0 m from its start" in summary["reason"]
