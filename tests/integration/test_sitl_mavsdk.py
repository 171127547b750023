"""MAVSDK (mavsdk-grpc 4.0.5 and its bundled mavsdk_server) flies the SITL vehicle."""

import asyncio
import math

import pytest

from common.launch import free_tcp_port, free_udp_port, sitl_process
from sitl.warmups import VEHICLE, warm

mavsdk_grpc = pytest.importorskip("mavsdk_grpc")
from mavsdk_grpc import System  # noqa: E402
from mavsdk_grpc.offboard import PositionNedYaw  # noqa: E402

pytestmark = [
    pytest.mark.integration,
    pytest.mark.mavsdk,
    # mavsdk_grpc 4.0.5 finds its server binary with importlib.resources.path (deprecated).
    pytest.mark.filterwarnings("ignore:path is deprecated:DeprecationWarning"),
]
SPEED = "3"  # realtime x 3 keeps the flight short; MAVSDK's wall-clock timeouts still hold


async def _first(stream, cond, timeout):
    async def run():
        async for item in stream:
            if cond(item):
                return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(run(), timeout)


async def _fly(udp_port: int, grpc_port: int) -> None:
    drone = System(port=grpc_port)
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
        await _first(drone.core.connection_state(), lambda s: s.is_connected, 20)
        await _first(drone.telemetry.health_all_ok(), bool, 20)
        await drone.action.set_takeoff_altitude(10.0)
        assert await drone.action.get_takeoff_altitude() == pytest.approx(10.0)
        await drone.action.arm()
        await _first(drone.telemetry.armed(), bool, 5)
        await drone.action.takeoff()
        await _first(drone.telemetry.position(), lambda p: p.relative_altitude_m > 9.7, 20)
        await _first(drone.telemetry.in_air(), bool, 5)
        # Offboard: 20 m north of the start (yaw 90 deg NED = the vehicle's heading, east).
        target = PositionNedYaw(20.0, 0.0, -10.0, 90.0)
        await drone.offboard.set_position_ned(target)
        await drone.offboard.start()
        assert await drone.offboard.is_active()

        def reached(pv):
            p = pv.position
            return math.dist((p.north_m, p.east_m, p.down_m), (20.0, 0.0, -10.0)) < 1.0

        await _first(drone.telemetry.position_velocity_ned(), reached, 25)
        await drone.action.land()
        await _first(drone.telemetry.in_air(), lambda a: not a, 30)
        await _first(drone.telemetry.armed(), lambda a: not a, 10)
    finally:
        drone._stop_mavsdk_server()


def test_mavsdk_connect_takeoff_offboard_land():
    warm(VEHICLE)
    udp_port, gcs_port, grpc_port = free_udp_port(), free_udp_port(), free_tcp_port()
    with sitl_process(udp_port, gcs_port, "--speed", SPEED) as proc:
        asyncio.run(asyncio.wait_for(_fly(udp_port, grpc_port), 90))
        assert proc.poll() is None


def _mission_items(home_lat: float, home_lon: float):
    """Four waypoints of a 12 m square at 6 m, the second one at 3 m/s."""
    from mavsdk_grpc.mission import MissionItem

    def at(north_m: float, east_m: float, speed: float = math.nan):
        lat = home_lat + math.degrees(north_m / 6371000.0)
        lon = home_lon + math.degrees(east_m / (6371000.0 * math.cos(math.radians(home_lat))))
        return MissionItem(lat, lon, 6.0, speed, True, math.nan, math.nan,
                           MissionItem.CameraAction.NONE, math.nan, math.nan, 1.0, math.nan,
                           math.nan, MissionItem.VehicleAction.NONE)

    return [at(12.0, 0.0), at(12.0, 12.0, 3.0), at(0.0, 12.0), at(0.0, 0.0)]


async def _fly_mission(udp_port: int, grpc_port: int) -> None:
    from mavsdk_grpc.mission import MissionPlan

    drone = System(port=grpc_port)
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
        await _first(drone.core.connection_state(), lambda s: s.is_connected, 20)
        await _first(drone.telemetry.health_all_ok(), bool, 20)
        home = await _first(drone.telemetry.home(), lambda h: True, 10)
        items = _mission_items(home.latitude_deg, home.longitude_deg)
        await drone.mission.set_return_to_launch_after_mission(True)
        await drone.mission.upload_mission(MissionPlan(items))
        back = (await drone.mission.download_mission()).mission_items
        assert [(round(i.latitude_deg, 6), round(i.longitude_deg, 6)) for i in back] == [
            (round(i.latitude_deg, 6), round(i.longitude_deg, 6)) for i in items]
        await drone.action.arm()
        await drone.mission.start_mission()
        done = await _first(drone.mission.mission_progress(),
                            lambda p: p.current == p.total and p.total > 0, 60)
        assert done.total >= len(items)
        assert await drone.mission.is_mission_finished()
        await _first(drone.telemetry.in_air(), lambda a: not a, 60)  # RTL lands at home
        await _first(drone.telemetry.armed(), lambda a: not a, 10)
        pos = await _first(drone.telemetry.position_velocity_ned(), lambda p: True, 5)
        assert math.hypot(pos.position.north_m, pos.position.east_m) < 1.5
    finally:
        drone._stop_mavsdk_server()


def test_mavsdk_mission_upload_download_fly():
    warm(VEHICLE)
    udp_port, gcs_port, grpc_port = free_udp_port(), free_udp_port(), free_tcp_port()
    with sitl_process(udp_port, gcs_port, "--speed", SPEED, "--param", "RTL_RETURN_ALT=8") as p:
        asyncio.run(asyncio.wait_for(_fly_mission(udp_port, grpc_port), 120))
        assert p.poll() is None


async def _refused_params(udp_port: int, grpc_port: int) -> None:
    from mavsdk_grpc.param import ParamError, ParamResult

    drone = System(port=grpc_port)
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{udp_port}")
        await _first(drone.core.connection_state(), lambda s: s.is_connected, 20)
        await drone.param.set_param_float("MIS_TAKEOFF_ALT", 4.0)  # a known one is set
        assert await drone.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.0)
        R = ParamResult.Result
        for name, value, why in (("QS_NO_SUCH", 1.0, R.DOES_NOT_EXIST),
                                 ("QD_CTRL_HZ", 100.0, R.READ_ONLY),
                                 ("QD_MASS", -1.0, R.VALUE_OUT_OF_RANGE)):
            with pytest.raises(ParamError) as refused:
                await drone.param.set_param_float(name, value)
            assert refused.value._result.result == why, (name, refused.value._result)
        assert await drone.param.get_param_float("QD_MASS") == pytest.approx(1.0)
    finally:
        drone._stop_mavsdk_server()


def test_mavsdk_set_param_refusals_are_errors_not_timeouts():
    """An unknown, a read-only and an out-of-range PARAM_SET are answered with PARAM_ERROR,
    which MAVSDK reports as that refusal (a silent vehicle would give TIMEOUT)."""
    warm(VEHICLE)
    udp_port, gcs_port, grpc_port = free_udp_port(), free_udp_port(), free_tcp_port()
    with sitl_process(udp_port, gcs_port, "--speed", SPEED) as p:
        asyncio.run(asyncio.wait_for(_refused_params(udp_port, grpc_port), 90))
        assert p.poll() is None
