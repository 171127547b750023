"""COMMAND_LONG / COMMAND_INT (and legacy SET_MODE): dispatch, vehicle calls, COMMAND_ACK.

Every command is answered with a COMMAND_ACK addressed to its sender; unknown commands with
UNSUPPORTED, never silence (MAVSDK retries otherwise). NaN parameters mean "unset". The
lockstep time grant (MAV_CMD_USER_1, docs/sitl.md) is one of these commands.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink

from common import frames
from common.mavlink.constants import (
    CMD_LOCKSTEP_GRANT,
    END_SPLIT,
    FORCE_MAGIC,
    MAX_GRANT_TICKS,
    TICKS_MASK,
)
from sitl.mavlink.modes import MAV_RESULT, set_custom_mode
from sitl.mavlink.setpoints import alt_to_z
from sitl.vehicle import vehicle as vh

if TYPE_CHECKING:
    from sitl.mavlink.endpoint import Endpoint
    from sitl.mavlink.services import Server

#: Messages that are sent on request only, never streamed.
ON_REQUEST_ONLY = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   mavlink.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
_INT32_MAX = 2**31 - 1
_CHANGE_MODE = mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


@dataclass(slots=True)
class Command:
    """One command, whichever message carried it."""

    ep: Endpoint  #: the link it came on (the ACK goes back there)
    src: int  #: sender's system id (the ACK's target)
    comp: int  #: sender's component id
    id: int  #: MAV_CMD (or 11 for SET_MODE)
    p: tuple  #: param1 .. param7 (COMMAND_INT: x, y are in lat_deg/lon_deg, param5/6 NaN)
    lat_deg: float  #: NaN when unset
    lon_deg: float  #: NaN when unset
    alt_m: float  #: in ``frame`` (AMSL for COMMAND_LONG)
    frame: int  #: MAV_FRAME


#: What :func:`grant_ticks` returns besides a tick count: a bad param1, a bad end tick, no
#: ticks to run because the vehicle is at or past the end tick (a repeated or delayed grant).
BAD_COUNT, BAD_END, AT_END = -1, -2, -3
_FAR_HI = float(1 << 38)  # param3 from here on: T >= 2^62, beyond any tick count + grant


@njit(cache=True, error_model="numpy")
def grant_ticks(n: float, param2: float, param3: float, ticks: int) -> int:
    """The ticks ``k`` a grant of ``n`` ticks (param1) with end tick ``T`` (param2 =
    ``T mod 2^24``, param3 = ``T // 2^24``; 0: none) runs at tick count ``ticks``: ``n``
    without an end tick, else ``min(n, T - ticks)``; :data:`AT_END` instead when
    ``T <= ticks``. :data:`BAD_COUNT` unless ``n`` is a whole number in 0 ..
    :data:`MAX_GRANT_TICKS`; :data:`BAD_END` unless param2 and param3 are whole numbers >= 0
    and param2 < 2^24 (NaN fails every test). The lockstep fast path
    (:func:`sitl.mavlink.fastpath.serve_standard`) and :meth:`CommandService.grant` both use it."""
    if not (0.0 <= n <= MAX_GRANT_TICKS and n == np.floor(n)):
        return BAD_COUNT
    if not (0.0 <= param2 < END_SPLIT and 0.0 <= param3 < math.inf):
        return BAD_END
    if param2 != np.floor(param2) or param3 != np.floor(param3):
        return BAD_END
    if param2 == 0.0 and param3 == 0.0:
        return int(n)
    if param3 >= _FAR_HI:
        return int(n)
    left = int(param3) * END_SPLIT + int(param2) - ticks
    if left <= 0:
        return AT_END
    return min(int(n), left)


class CommandService:
    """Command handlers for a server (:class:`sitl.mavlink.services.Server`)."""

    def __init__(self, server: Server) -> None:
        self.server = server
        m = mavlink
        v = server.v
        self._table: dict[int, Callable[[Command], None]] = {
            CMD_LOCKSTEP_GRANT: lambda c: self.grant(c.ep, c.src, c.comp, *c.p[:3]),
            m.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            m.MAV_CMD_NAV_TAKEOFF: lambda c: self._reply(c, v.takeoff(self._z(c))),
            m.MAV_CMD_NAV_LAND: lambda c: self._reply(c, v.land()),
            m.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c: self._reply(c, v.rtl()),
            m.MAV_CMD_NAV_LOITER_UNLIM: lambda c: self._reply(c, v.hold()),
            m.MAV_CMD_DO_REPOSITION: self._reposition,
            m.MAV_CMD_DO_SET_MODE: self._set_mode,
            m.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            m.MAV_CMD_MISSION_START: self._mission_start,
            m.MAV_CMD_DO_LAND_START: lambda c: self._reply(c, v.mission.land_start()),
            m.MAV_CMD_DO_SET_HOME: self._set_home,
            m.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self._reboot,
            m.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_mission_current,
            m.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            m.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            m.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda c: self._accept_and_send(c, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            m.MAV_CMD_GET_HOME_POSITION:
                lambda c: self._accept_and_send(c, m.MAVLINK_MSG_ID_HOME_POSITION),
        }

    def handlers(self) -> dict:
        """Message type -> handler(ep, msg) (pymavlink messages)."""
        return {
            "COMMAND_INT": self.on_command_int,
            "SET_MODE": self.on_set_mode,
        }

    # ------------------------------------------------------------------ messages
    def on_command_long(self, ep: Endpoint, src: int, comp: int, f: tuple) -> None:
        """COMMAND_LONG as its field values (``target_system, target_component, command,
        confirmation, param1 .. param7``; :class:`common.mavlink.reader.FrameReader`); the lockstep
        grant of every outer tick goes straight to :meth:`grant`."""
        if f[2] == CMD_LOCKSTEP_GRANT:
            self.grant(ep, src, comp, f[4], f[5], f[6])
            return
        p = f[4:11]
        self._run(Command(ep, src, comp, f[2], p, p[4], p[5], p[6], mavlink.MAV_FRAME_GLOBAL))

    def on_command_int(self, ep: Endpoint, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, math.nan, math.nan, msg.z)
        lat = msg.x / 1e7 if msg.x not in (0, _INT32_MAX) else math.nan
        lon = msg.y / 1e7 if msg.y not in (0, _INT32_MAX) else math.nan
        self._run(Command(ep, msg.get_srcSystem(), msg.get_srcComponent(), msg.command, p, lat,
                          lon, msg.z, msg.frame))

    def on_set_mode(self, ep: Endpoint, msg) -> None:
        """Legacy SET_MODE: acknowledged with command id 11."""
        cmd = Command(ep, msg.get_srcSystem(), msg.get_srcComponent(),
                      mavlink.MAVLINK_MSG_ID_SET_MODE, (), math.nan, math.nan, math.nan, 0)
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        self._reply(cmd, set_custom_mode(self.server.v, msg.custom_mode & 0xFFFF0000))

    def _run(self, c: Command) -> None:
        handler = self._table.get(c.id)
        if handler is None:
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
        else:
            handler(c)

    # ------------------------------------------------------------------ replies
    def _ack(self, c: Command, result: int, param2: int = 0) -> None:
        self.server.send_ack(c.ep, c.id, result, param2, c.src, c.comp)

    def _reply(self, c: Command, result_reason: tuple[vh.Result, str]) -> None:
        """ACK a vehicle call's result, then its STATUSTEXTs."""
        self._ack(c, MAV_RESULT[result_reason[0]])
        self.server.flush_vehicle_messages()

    def _accept_and_send(self, c: Command, msg_id: int) -> None:
        self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        self.server.send_telemetry(c.ep, msg_id)

    def _z(self, c: Command) -> float:
        srv = self.server
        return alt_to_z(c.alt_m, c.frame, srv.v.home_enu[2], srv.origin[2])

    # ------------------------------------------------------------------ commands
    def grant(self, ep: Endpoint, src: int, comp: int, n: float, param2: float,
              param3: float) -> None:
        """The lockstep time grant from ``src``/``comp`` on ``ep``, protocol version 2
        (docs/sitl.md "Lockstep protocol"): ``n`` ticks, or with an end tick ``T`` only up to
        ``T`` (a repeated or delayed grant runs none and re-sends the API link's telemetry of
        the current tick); then the ACK."""
        srv = self.server
        k = grant_ticks(n, param2, param3, srv.v.ticks)
        if not srv.lockstep or ep is not srv.api:
            why = "not lockstep API link"
        elif k == BAD_COUNT:
            why = "bad tick count"
        elif k == BAD_END:
            why = "bad end tick"
        else:
            if k > 0:
                srv.run_ticks(k)
            elif k == AT_END:
                srv.resend_api_telemetry()
            self.granted(ep, src, comp)
            return
        srv.send_ack(ep, CMD_LOCKSTEP_GRANT, mavlink.MAV_RESULT_DENIED, 0, src, comp)
        srv.statustext(vh.SEV_WARNING, f"Time grant refused: {why}", throttle=True)

    def granted(self, ep: Endpoint, src: int, comp: int) -> None:
        """A grant's ticks ran: count it, ACK it (ACCEPTED, result_param2 = the tick count)."""
        srv = self.server
        srv.grants += 1
        srv.last_grant_wall = time.perf_counter()
        srv.send_ack(ep, CMD_LOCKSTEP_GRANT, mavlink.MAV_RESULT_ACCEPTED,
                     srv.v.ticks & TICKS_MASK, src, comp)

    def _arm_disarm(self, c: Command) -> None:
        v, force = self.server.v, c.p[1] == FORCE_MAGIC
        if c.p[0] == 1.0:
            self._reply(c, v.arm(force))
        elif c.p[0] == 0.0:
            self._reply(c, v.disarm(force))
        else:
            self._ack(c, mavlink.MAV_RESULT_DENIED)

    def _set_mode(self, c: Command) -> None:
        base_mode, main_mode, sub_mode = c.p[0], c.p[1], c.p[2]
        if not all(math.isfinite(x) and 0 <= x < 256 for x in (base_mode, main_mode, sub_mode)):
            self._ack(c, mavlink.MAV_RESULT_DENIED)
            return
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.server.statustext(vh.SEV_WARNING, "Mode change needs a PX4 custom mode")
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        custom = (int(main_mode) << 16) | (int(sub_mode) << 24)
        self._reply(c, set_custom_mode(self.server.v, custom))

    def _reposition(self, c: Command) -> None:
        """DO_REPOSITION: p1 ground speed (-1 or NaN: unchanged), p2 flags
        (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: switch to Hold and go; without it only a vehicle
        in Hold goes), p4 yaw (NaN: keep), lat/lon/alt (NaN: keep)."""
        srv, v = self.server, self.server.v
        z = self._z(c)
        x = y = math.nan
        lat, lon = c.lat_deg, c.lon_deg
        if math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0):
            if abs(lat) > 90.0 or abs(lon) > 180.0:
                self._ack(c, mavlink.MAV_RESULT_DENIED)
                return
            e = frames.global_to_local_enu(lat, lon, 0.0, *srv.origin)
            x, y = float(e[0]), float(e[1])
        speed, flags = c.p[0], c.p[1]
        if not (math.isnan(speed) or speed == -1.0 or (math.isfinite(speed) and speed > 0.0)):
            self._ack(c, mavlink.MAV_RESULT_DENIED)
            return
        change_mode = math.isfinite(flags) and int(flags) & _CHANGE_MODE
        if not change_mode and v.mode != vh.Mode.HOLD:  # PX4: only Hold takes it then
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
            return
        yaw = frames.yaw_ned_to_enu(c.p[3]) if math.isfinite(c.p[3]) else math.nan
        result = v.reposition((x, y, z), yaw)
        if result[0] == vh.ACCEPTED and speed > 0.0:
            v.set_cruise(speed)
        self._reply(c, result)

    def _set_home(self, c: Command) -> None:
        """DO_SET_HOME: p1 = 1 the vehicle's position, else latitude, longitude, altitude
        (all three needed, else DENIED); then HOME_POSITION on every link."""
        srv, v = self.server, self.server.v
        if c.p[0] > 0.5:
            home = v.state[0, :3].copy()
        else:
            lat, lon, alt = c.lat_deg, c.lon_deg, c.alt_m
            if not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt)
                    and abs(lat) <= 90.0 and abs(lon) <= 180.0):
                self._ack(c, mavlink.MAV_RESULT_DENIED)
                return
            home = frames.global_to_local_enu(lat, lon, 0.0, *srv.origin)
            home[2] = self._z(c)
        v.set_home(home)
        self._home_moved(c, vh.ACCEPTED)

    def _home_moved(self, c: Command, result: vh.Result) -> None:
        """ACK ``c``, then the vehicle's new home as HOME_POSITION on every link."""
        srv = self.server
        srv.telemetry.home_moved()
        self._reply(c, (result, ""))
        for ep in srv.links:
            srv.send_telemetry(ep, mavlink.MAVLINK_MSG_ID_HOME_POSITION)

    def _reboot(self, c: Command) -> None:
        """PREFLIGHT_REBOOT_SHUTDOWN: p1 = 0 nothing (ACCEPTED), 1 reboot (disarmed only:
        :meth:`sitl.vehicle.vehicle.Vehicle.reboot`; uploads in progress end, streams at their
        default rates again), anything else DENIED (no shutdown or bootloader here)."""
        srv, what = self.server, c.p[0]
        if what == 0.0:
            self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
            return
        if what != 1.0:
            self._ack(c, mavlink.MAV_RESULT_DENIED)
            return
        result = srv.v.reboot()
        if result[0] != vh.ACCEPTED:
            self._reply(c, result)
            return
        srv.missions.cancel_uploads()
        for ep in srv.links:
            ep.streams.restore_defaults(srv.v.time_us)
        self._home_moved(c, result[0])

    def _change_speed(self, c: Command) -> None:
        """DO_CHANGE_SPEED: p1 speed type (0 airspeed, 1 ground speed: both set the
        horizontal cruise speed), p2 the speed (-1: unchanged, -2: MPC_XY_CRUISE again)."""
        kind, speed = c.p[0], c.p[1]
        if kind not in (0.0, 1.0):
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        if not (speed in (-1.0, -2.0) or (math.isfinite(speed) and speed > 0.0)):
            self.server.statustext(vh.SEV_WARNING, "Speed change denied: invalid speed")
            self._ack(c, mavlink.MAV_RESULT_DENIED)
            return
        if speed != -1.0:
            self.server.v.set_cruise(float(speed))
        self._ack(c, mavlink.MAV_RESULT_ACCEPTED)

    def _mission_start(self, c: Command) -> None:
        """MISSION_START: p1 the first item (NaN or 0 ... : from there), p2 the last (all)."""
        first = c.p[0]
        start = int(first) if math.isfinite(first) and first >= 0 else None
        self._reply(c, self.server.v.mission.start(start))

    def _set_mission_current(self, c: Command) -> None:
        """DO_SET_MISSION_CURRENT: p1 the item (-1: unchanged), p2 = 1 resets the mission to
        its start (not flown yet)."""
        v, seq, reset = self.server.v, c.p[0], c.p[1]
        if reset == 1.0:
            seq = 0.0
        ok = seq == -1.0 or (math.isfinite(seq) and v.mission.set_current(int(seq)))
        if ok and reset == 1.0:
            v.mission.started = False
        self._ack(c, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED)
        self.server.flush_vehicle_messages()

    # ------------------------------------------------------------------ streams
    def _known(self, msg_id: float) -> int | None:
        """``msg_id`` as an int if we can send that message, else None."""
        if not math.isfinite(msg_id) or int(msg_id) not in self.server.telemetry.ids:
            return None
        return int(msg_id)

    def _set_interval(self, c: Command) -> None:
        mid, interval_us = self._known(c.p[0]), c.p[1]
        if not math.isfinite(c.p[0]) or not math.isfinite(interval_us):
            self._ack(c, mavlink.MAV_RESULT_DENIED)
            return
        if mid is None or mid in ON_REQUEST_ONLY:
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        streams = c.ep.streams
        if interval_us == 0:  # default rate
            interval_us = streams.default_of(mid)
        streams.set_interval(mid, interval_us, self.server.v.time_us)
        self._ack(c, mavlink.MAV_RESULT_ACCEPTED)

    def _get_interval(self, c: Command) -> None:
        mid = self._known(c.p[0])
        if mid is None:
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        self._ack(c, mavlink.MAV_RESULT_ACCEPTED)
        iv = c.ep.streams.interval_of(mid)
        self.server.send(c.ep, mavlink.MAVLink_message_interval_message(mid, int(iv)))

    def _request_message(self, c: Command) -> None:
        mid = self._known(c.p[0])
        if mid is None:
            self._ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        self._accept_and_send(c, mid)
