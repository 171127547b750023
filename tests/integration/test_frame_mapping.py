"""A link maps its vehicle's own frame into the scenario's: a position read before the
vehicle's origin is known is mapped too once it is (the start check reads it at once); the
start check names a vehicle that stands elsewhere; one inside the start tolerance is at its
start, one beyond it flies only with ``--rearm``, from where it stands."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from common.launch import REPO, free_tcp_port, free_udp_ports, sitl_process
from common.origin import origin_offset, vehicle_origin
from gcs.bus import Bus, zenoh_config
from gcs.mavlink.client import VehicleLink
from gcs.mavlink.errors import LinkError
from gcs.mavlink.state import LinkReader
from gcs.sim.scenario import DEFAULT_ORIGIN, load_scenario
from gcs.station.takeover import bring_up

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


def _armed_within(link: VehicleLink, timeout_s: float) -> bool:
    """Whether the vehicle's heartbeat (asked for every 0.5 s: a lockstep vehicle sends it on
    its sim-time schedule only) says armed within ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while not link.armed and time.monotonic() < end:
        link.request(m.MAVLINK_MSG_ID_HEARTBEAT)
        link.poll(0.5)
    return link.armed


SOUTH = (-35.363261, 149.165230, 584.0)  #: a southern-hemisphere origin (lat, lon, alt AMSL)


@pytest.mark.parametrize(("miss_m", "rearm"), [(1.5, False), (4.0, False), (4.0, True)])
def test_the_start_tolerance_is_the_one_rule_of_the_start_up(miss_m, rearm):
    """A freshly started ``qswarm sitl`` vehicle ``miss_m`` east of its start, in its own
    frame at a southern-hemisphere origin, through the station's start-up
    (:func:`bring_up`): 1.5 m (inside the 3 m ``start_tolerance_m``) is at its start and is
    armed for the scenario's start; 4 m is refused in one line naming it and ``--rearm``,
    unarmed; with ``rearm`` it flies from where it stands."""
    res = load_scenario("case1_big_obstacle")
    res = dataclasses.replace(res, scenario=dataclasses.replace(res.scenario, origin=SOUTH))
    start = res.scenario.starts_m[0]
    stands = (start[0] + miss_m, start[1], start[2])
    (api, gcs), zport = free_udp_ports(2), free_tcp_port()
    with (
        sitl_process(api, gcs, "--clock", "lockstep", "--home=" + ",".join(map(str, SOUTH)),
                     "--start", ",".join(map(str, stands)), sysid=1, instance=0),
        VehicleLink(f"udpin:127.0.0.1:{api}", sysid=1, rate_hz=50, timeout=60,
                    frame_origin=SOUTH) as link,
        Bus(zenoh_config(listen=[f"tcp/127.0.0.1:{zport}"]), swarm="starttol", own=[1],
            time_base="sim") as bus,
    ):
        if miss_m > res.scenario.start_tolerance_m and not rearm:
            with pytest.raises(LinkError) as refused:
                bring_up(res, {1: link}, bus, lockstep=True, rearm=rearm, say=lambda _: None)
            assert str(refused.value).startswith(
                "vehicle 1 stands at (5.0, 1.0, 0.0), 4.0 m from its start (1, 1, 0)")
            assert "--rearm" in str(refused.value)
            return
        flown, (agent,) = bring_up(res, {1: link}, bus, lockstep=True, rearm=rearm,
                                   say=lambda _: None)
        assert _armed_within(link, 5.0) and not agent.taken_over
        want = stands if rearm else start
        assert np.allclose(flown.scenario.starts_m[0], want, atol=0.05), flown.scenario.starts_m
        assert np.allclose(agent.start, want, atol=0.05)
