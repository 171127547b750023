"""The ground station's MAVLink client of one vehicle (ours, PX4 or ArduPilot Copter).

:class:`VehicleLink` talks to one vehicle over any pymavlink connection string
(``udpin:127.0.0.1:14540``, ``tcp:...``, a serial port). It is single-threaded and blocking
with timeouts: every call reads what has arrived (updating :meth:`VehicleLink.state`) while it
waits. Commands wait for their COMMAND_ACK, are resent within their timeout and raise
:class:`CommandRejectedError` or :class:`LinkTimeoutError` naming the command. Positions are
world ENU inside, NED on the wire (:mod:`sitl.model.frames`); telemetry values are the float64 of
the
float32 wire values, nothing else is rounded. ``grant`` (or ``send_grant`` /
``send_setpoint_and_grant`` to every vehicle, then :func:`finish_grants`) drives a lockstep
``qswarm sitl`` with grant protocol version 2 (end tick T, resent until answered;
docs/gcs-link.md). On UDP the link reads datagrams itself and decodes only the messages it
uses (:mod:`sitl.mavlink.reader`); setpoints and grants are pre-built messages packed by
:func:`sitl.mavlink.endpoint.fast_pack`. See docs/gcs-link.md.
"""

from __future__ import annotations

import contextlib
import enum
import math
import select
import socket
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from gcs.mavlink import exchange
from gcs.mavlink.exchange import address_of, next_answer, send_grant_datagrams, sockaddr_in
from gcs.mavlink.wire import (
    FLOATS_SIZE,
    HAS_ACK,
    HAS_ATTITUDE,
    HAS_LPN,
    HEAD_SIZE,
    INTS_SIZE,
    OUT_SIZE,
    frame_setpoint_and_grant,
    scan_answer,
)
from sitl.mavlink import libc
from sitl.mavlink.constants import (
    APM_GUIDED,
    APM_LAND,
    APM_NAMES,
    CMD_LOCKSTEP_GRANT,
    END_SPLIT,
    FORCE_MAGIC,
    MAX_GRANT_TICKS,
    PX4_NAMES,
    PX4_OFFBOARD,
    TICKS_MASK,
)
from sitl.mavlink.endpoint import install_fast_pack
from sitl.mavlink.reader import FrameReader
from sitl.mavlink.streams import API, DEFAULT_RATES_HZ
from sitl.model.control import SETPOINT_SIZE, SP_VX
from sitl.model.frames import yaw_enu_to_ned, yaw_ned_to_enu

m = mavlink
GRANT_RESEND_S = 0.25  #: lockstep: an unanswered grant is resent after this [wall s]
#: SET_POSITION_TARGET type_mask bits (set = ignore).
IGNORE_ACC = 0x1C0
IGNORE_YAW = 0x400
IGNORE_YAW_RATE = 0x800
RESULT_NAMES = {k: v.name for k, v in m.enums["MAV_RESULT"].items()}
_HEARTBEAT, _LPN, _ATTITUDE = (m.MAVLINK_MSG_ID_HEARTBEAT, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                               m.MAVLINK_MSG_ID_ATTITUDE)
_HOME, _TEXT, _ACK = (m.MAVLINK_MSG_ID_HOME_POSITION, m.MAVLINK_MSG_ID_STATUSTEXT,
                      m.MAVLINK_MSG_ID_COMMAND_ACK)
#: Streams switched off on a PX4-flavoured link (``lean_streams``): what our SITL streams on
#: its API link by default (sitl.mavlink.streams) besides the HEARTBEAT, LOCAL_POSITION_NED and
#: ATTITUDE the link reads (HOME_POSITION is requested when needed).
UNUSED_STREAMS = tuple(mid for mid, hz in DEFAULT_RATES_HZ.items()
                       if hz[API] > 0 and mid not in (_HEARTBEAT, _LPN, _ATTITUDE))
_FLOAT_MAX = 1.7976931348623157e308  # what np.nan_to_num made of an infinity (pack then fails)


Vector = tuple[float, float, float]  #: x, y, z [ENU]


class LinkError(RuntimeError):
    """Something went wrong talking to the vehicle."""


class LinkTimeoutError(LinkError, TimeoutError):
    """The vehicle did not answer within the timeout."""


class CommandRejectedError(LinkError):
    """The vehicle answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int, result: int, text: str = "") -> None:
        self.command, self.result, self.text = command, result, text
        why = f": {text}" if text else ""
        super().__init__(f"{command_name(command)} {RESULT_NAMES.get(result, result)}{why}")


class Flavour(enum.StrEnum):
    """Which autopilot's conventions the vehicle follows (HEARTBEAT.autopilot)."""

    PX4 = "px4"  #: PX4 and our ``qswarm sitl``
    ARDUPILOT = "ardupilot"  #: ArduPilot Copter


FLAVOURS = {m.MAV_AUTOPILOT_PX4: Flavour.PX4, m.MAV_AUTOPILOT_ARDUPILOTMEGA: Flavour.ARDUPILOT}


def command_name(command: int) -> str:
    """``MAV_CMD_...`` name of a command id (or the lockstep grant / the number)."""
    if command == CMD_LOCKSTEP_GRANT:
        return "LOCKSTEP_GRANT(31010)"
    entry = m.enums["MAV_CMD"].get(command)
    return f"{entry.name}({command})" if entry else f"command {command}"


@dataclass(frozen=True)
class VehicleState:
    """The latest own state from telemetry, world ENU.

    ``pos_enu``/``vel_enu`` come from LOCAL_POSITION_NED (float64 of the float32 wire values),
    ``yaw_enu`` from ATTITUDE, ``armed``/``mode`` from HEARTBEAT; ``time_boot_ms`` is the
    stamp of the LOCAL_POSITION_NED (sim time for our SITL), -1 before the first one.
    """

    pos_enu: np.ndarray  #: position [m], shape (3,)
    vel_enu: np.ndarray  #: velocity [m/s], shape (3,)
    yaw_enu: float  #: heading [rad], from east, counter-clockwise; NaN before ATTITUDE
    armed: bool
    mode: int  #: HEARTBEAT custom_mode
    mode_name: str
    time_boot_ms: int

    @property
    def time_s(self) -> float:
        """``time_boot_ms`` in seconds."""
        return self.time_boot_ms / 1000.0


class Ack(NamedTuple):
    """The fields of a COMMAND_ACK, in declaration order (what :meth:`VehicleLink.command`
    returns)."""

    command: int
    result: int
    progress: int
    result_param2: int
    target_system: int
    target_component: int


@dataclass(slots=True)
class _Grant:
    """A lockstep grant in flight (:meth:`VehicleLink.send_grant`)."""

    n_ticks: int
    end: int  #: T, the vehicle's tick count at the grant's end; 0 = none (a relative grant)
    #: the setpoint sent in the same datagram: its packed fields (:func:`_setpoint_fields`;
    #: made from :attr:`enu` when first needed)
    setpoint: tuple | None
    resendable: bool  #: a repeat runs no tick twice (T known, or n = 0)
    resend_at: float = math.inf  #: time.monotonic() of the next resend
    ack: tuple | None = None  #: the COMMAND_ACK that finished it (fields), once read
    enu: tuple | None = None  #: the setpoint as given: ``(pos_enu, vel_enu, yaw_enu)``


class VehicleLink:
    """MAVLink client of one vehicle; connects and requests streams on construction (or,
    with ``wait=False``, only opens the connection: :meth:`connect` then does the rest, so a
    launcher can bind every vehicle's port before it starts the vehicles).

    Parameters
    ----------
    url : str
        Any pymavlink connection string, e.g. ``udpin:127.0.0.1:14540``.
    sysid : int or None
        The vehicle's system id; None = the first autopilot whose heartbeat arrives.
    rate_hz : float
        Outer-loop rate: LOCAL_POSITION_NED and ATTITUDE are requested at it.
    timeout : float
        Seconds to wait for the first heartbeat (and for the stream requests).
    source_system, source_component : int
        The station's own ids (MAVSDK's 245/190 by default).
    lean_streams : bool
        PX4 flavour: also switch off the streams the link does not read
        (:data:`UNUSED_STREAMS`; a vehicle that refuses one keeps it).
    wait : bool
        Connect now (:meth:`connect` with ``timeout``); False: only open the connection.
    grant_resend_s : float
        Lockstep: resend an unanswered grant after this many wall seconds.
    """

    def __init__(self, url: str, *, sysid: int | None = None, rate_hz: float = 50.0,
                 timeout: float = 10.0, source_system: int = 245,
                 source_component: int = 190, lean_streams: bool = True,
                 grant_resend_s: float = GRANT_RESEND_S, wait: bool = True) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component,
                                               dialect="common")
        self.mav = self.conn.mav
        self.own_ids = (source_system, source_component)
        self.sysid, self.compid = sysid or 0, 0
        self.autopilot = -1
        self.flavour = Flavour.PX4
        self.home_alt_m = math.nan  #: home altitude AMSL (HOME_POSITION) [m]
        #: lockstep: the vehicle's total tick count as last acknowledged; None = unknown
        #: (before the first grant's ACK, and after a grant that timed out)
        self.ticks: int | None = None
        self.grant_resend_s = grant_resend_s
        nan3 = (math.nan, math.nan, math.nan)
        self._pos: Vector = nan3  # ENU, from LOCAL_POSITION_NED
        self._vel: Vector = nan3
        self._yaw = math.nan
        self._armed, self._mode, self._t_ms = False, -1, -1
        self._acks: list[tuple] = []  # COMMAND_ACK fields addressed to us, not yet consumed
        self._texts: list[str] = []  # STATUSTEXTs since the last command was sent
        self._last_setpoint: tuple | None = None
        self._grant: _Grant | None = None  # the grant in flight (send_grant), if any
        # Receiving: UDP datagrams are read here and stepped frame by frame (only what
        # _on_frame uses is decoded); other connections go through pymavlink's recv_msg.
        self._udp = isinstance(self.conn, mavutil.mavudp)
        self._fd = self.conn.port.fileno() if self._udp else -1
        self._reader = FrameReader(messages=(_HEARTBEAT, _HOME, _TEXT),
                                   fields=(_LPN, _ATTITUDE, _ACK))
        if hasattr(self.mav, "signing"):  # the connection's signing rules decide, as before
            self._reader.parser.signing = self.mav.signing
        # The lockstep answer and the setpoint + grant, in one compiled call each
        # (gcs.mavlink.wire).
        self._ints, self._floats = np.zeros(INTS_SIZE, np.int64), np.zeros(FLOATS_SIZE)
        self._out = np.zeros(OUT_SIZE, np.uint8)
        _load_wire_kernels(self._ints, self._floats, self._out)
        # Sending: message objects built once, packed by sitl.mavlink.endpoint.fast_pack
        # (pymavlink's
        # bytes; signed frames take pymavlink's path), sent by the connection's mav.send.
        self._fast_send = isinstance(self.mav, m.MAVLink)
        self._m_setpoint = install_fast_pack(m.MAVLink_set_position_target_local_ned_message(
            0, 0, 0, m.MAV_FRAME_LOCAL_NED, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0))
        self._m_grant = install_fast_pack(m.MAVLink_command_long_message(
            0, 0, CMD_LOCKSTEP_GRANT, 0, 0.0, 0, 0, 0, 0, 0, 0))
        self._rate_hz, self._lean_streams = rate_hz, lean_streams
        if wait:
            self.connect(timeout)

    def connect(self, timeout: float = 10.0) -> None:
        """Wait for the vehicle's heartbeat (within ``timeout`` s), request LOCAL_POSITION_NED
        and ATTITUDE at the outer-loop rate and (``lean_streams``) switch off the unused
        streams; on an error the connection is closed."""
        try:
            self._wait_heartbeat(timeout)
            for msg_id in (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_ATTITUDE):
                self.set_message_interval(msg_id, self._rate_hz, timeout=timeout)
            if self._lean_streams and self.flavour == Flavour.PX4:
                self._switch_off(UNUSED_STREAMS, timeout)
        except BaseException:
            self.conn.close()
            raise

    # ---------------------------------------------------------------- connection
    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()

    def _wait_heartbeat(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        while self.autopilot < 0:
            if not self.poll(end - time.monotonic()) and time.monotonic() >= end:
                who = f"system {self.sysid}" if self.sysid else "any vehicle"
                raise LinkTimeoutError(f"no heartbeat from {who} on {self.conn.address} "
                                  f"within {timeout:g} s")
        if self.autopilot not in FLAVOURS:
            raise LinkError(f"system {self.sysid}: autopilot {self.autopilot} is not supported "
                            "(PX4 = 12 or ArduPilot = 3)")
        self.flavour = FLAVOURS[self.autopilot]

    def _switch_off(self, msg_ids: Sequence[int], timeout: float) -> None:
        """Stop streaming ``msg_ids`` on this link; a refusal leaves that stream as it was."""
        for msg_id in msg_ids:
            with contextlib.suppress(CommandRejectedError):
                self.set_message_interval(msg_id, 0.0, timeout=timeout)

    # ---------------------------------------------------------------- receiving
    def poll(self, timeout: float = 0.0) -> int:
        """Read every message that arrives within ``timeout`` s until none is pending.

        Returns how many were read from our vehicle (0 if nothing came). Never raises on
        silence.
        """
        end = time.monotonic() + max(timeout, 0.0)
        n = 0
        while True:
            if self._udp:
                n += self._read_datagrams()
            else:
                msg = self.conn.recv_msg()
                if msg is not None:
                    n += self._handle(msg)
                    continue
            left = end - time.monotonic()
            if n or left <= 0:
                return n
            self.conn.select(min(left, 0.05))

    def _read_datagrams(self) -> int:
        """UDP: read every pending datagram and handle its frames; how many were ours."""
        n = 0
        while (k := self._read_datagram()) is not None:
            n += k
        return n

    def _read_datagram(self) -> int | None:
        """UDP: read one datagram (pymavlink's ``recv``: one ``recvfrom``, the connection's
        peer bookkeeping kept) and handle its frames; how many were ours, None if none was
        pending."""
        data = self.conn.recv()
        return self._read_bytes(data) if data else None

    def _read_bytes(self, data: bytes) -> int:
        """Handle the frames of one UDP datagram; how many were ours."""
        conn = self.conn
        if conn.first_byte:
            conn.auto_mavlink_version(data)
        elif self.autopilot >= 0 and self._reader.parser.signing.secret_key is None:
            found = scan_answer(np.frombuffer(data, np.uint8), self.sysid, self._ints,
                                self._floats)
            if found >= 0:  # only the vehicle's telemetry and ACK (else the general path)
                return self._on_answer(found, self._ints.tolist(), self._floats.tolist())
        n = 0
        for frame in self._reader.read(data):
            n += self._on_frame(*frame)
        return n

    def _on_answer(self, found: int, ints: list[int], floats: list[float]) -> int:
        """Update the state from what :func:`gcs.mavlink.wire.scan_answer` read into ``ints`` and
        ``floats`` (``found``: its ``HAS_*`` bits); how many frames that was."""
        n = 0
        if found & HAS_LPN:
            self._on_lpn((ints[0], *floats[:6]))
            n += 1
        if found & HAS_ATTITUDE:
            self._yaw = yaw_ned_to_enu(floats[6])
            n += 1
        if found & HAS_ACK:
            self._on_ack(tuple(ints[1:]))
            n += 1
        return n

    def _on_lpn(self, body: tuple) -> None:
        """LOCAL_POSITION_NED fields (time_boot_ms, x, y, z, vx, vy, vz)."""
        self._t_ms, x, y, z, vx, vy, vz = body
        self._pos = (y, x, -z)
        self._vel = (vy, vx, -vz)

    def _on_ack(self, body: tuple) -> None:
        """COMMAND_ACK fields: kept if addressed to us (or to everyone)."""
        if (body[4], body[5]) in (self.own_ids, (0, 0)):
            self._acks.append(body)

    def _handle(self, msg) -> int:
        """Update the state from one pymavlink message; 1 if it came from our vehicle."""
        frame = self._reader.from_message(msg)
        return 0 if frame is None else self._on_frame(*frame)

    def _on_frame(self, msg_id: int, src: int, comp: int, body) -> int:
        """Update the state from one frame (:class:`sitl.mavlink.reader.FrameReader`: a field tuple
        for LOCAL_POSITION_NED, ATTITUDE and COMMAND_ACK, a pymavlink message for the other ids
        used, None for the rest); 1 if it came from our vehicle."""
        if body is None:
            return int(src == self.sysid and self.autopilot >= 0)
        if (msg_id == _HEARTBEAT and self.autopilot < 0 and self.sysid in (0, src)
                and body.autopilot != m.MAV_AUTOPILOT_INVALID):
            self.sysid, self.compid, self.autopilot = src, comp, body.autopilot
        if src != self.sysid or self.autopilot < 0:
            return 0
        if msg_id == _LPN:
            self._on_lpn(body)
        elif msg_id == _ATTITUDE:
            self._yaw = yaw_ned_to_enu(body[3])
        elif msg_id == _ACK:
            self._on_ack(body)
        elif msg_id == _HEARTBEAT:
            if comp == self.compid:
                self._armed = bool(body.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                self._mode = body.custom_mode
        elif msg_id == _HOME:
            self.home_alt_m = body.altitude / 1000.0
        elif msg_id == _TEXT:
            self._texts.append(body.text)
        return 1

    def state(self) -> VehicleState:
        """The latest own state (see :class:`VehicleState`); reads nothing new."""
        return VehicleState(np.array(self._pos), np.array(self._vel), self._yaw, self._armed,
                            self._mode, self.mode_name, self._t_ms)

    def kinematics(self) -> tuple[Vector, Vector, float]:
        """``(position, velocity, yaw)`` of :meth:`state` as plain floats (NaN before the
        first telemetry): the per-tick path."""
        return self._pos, self._vel, self._yaw

    @property
    def armed(self) -> bool:
        """HEARTBEAT: the vehicle is armed."""
        return self._armed

    @property
    def mode_name(self) -> str:
        """HEARTBEAT: the flight mode's name (its number if unknown)."""
        names = PX4_NAMES if self.flavour == Flavour.PX4 else APM_NAMES
        return names.get(self._mode, str(self._mode))

    # ---------------------------------------------------------------- commands
    def command(self, command: int, *params: float, timeout: float = 3.0,
                retries: int = 3) -> Ack:
        """COMMAND_LONG to the vehicle; returns its ACCEPTED COMMAND_ACK.

        Sent up to ``1 + retries`` times, evenly spread over ``timeout`` s (an IN_PROGRESS ACK
        is skipped, it extends nothing). Raises :class:`CommandRejectedError` on any other
        result, :class:`LinkTimeoutError` when no final ACK arrived within ``timeout``.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout
        step = timeout / (retries + 1)
        self._acks.clear()
        self._texts.clear()
        for attempt in range(retries + 1):
            self.mav.command_long_send(self.sysid, self.compid, command, attempt, *p)
            ack = self._wait_ack(command, min(end, time.monotonic() + step))
            if ack is not None:
                return ack
        raise LinkTimeoutError(f"{command_name(command)}: no COMMAND_ACK from system {self.sysid} "
                          f"within {timeout:g} s ({retries + 1} attempts)")

    def _wait_ack(self, command: int, deadline: float) -> Ack | None:
        """The final ACK of ``command`` before ``deadline`` (None if none), raising if bad."""
        while True:
            for ack in self._acks:
                if ack[0] != command or ack[1] == m.MAV_RESULT_IN_PROGRESS:
                    continue
                self._acks.clear()
                self._check_result(command, ack[1])
                return Ack(*ack)
            self._acks.clear()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.poll(left)

    def _check_result(self, command: int, result: int) -> None:
        """Raise :class:`CommandRejectedError` (with the STATUSTEXTs that explain it, which
        follow the ACK) unless ``result`` is ACCEPTED."""
        if result != m.MAV_RESULT_ACCEPTED:
            self.poll(0.05)
            raise CommandRejectedError(command, result, "; ".join(self._texts))

    def set_message_interval(self, msg_id: int, rate_hz: float, timeout: float = 3.0) -> None:
        """SET_MESSAGE_INTERVAL: stream ``msg_id`` at ``rate_hz`` (<= 0: off)."""
        interval_us = 1e6 / rate_hz if rate_hz > 0 else -1.0
        self.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, timeout=timeout)

    def set_mode(self, custom_mode: int, timeout: float = 3.0) -> None:
        """DO_SET_MODE with a custom mode (PX4 custom_mode or ArduPilot mode number)."""
        if self.flavour == Flavour.PX4:
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        else:
            main, sub = custom_mode, 0
        self.command(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                     timeout=timeout)

    def arm(self, force: bool = False, timeout: float = 3.0) -> None:
        """Arm (``force``: skip the pre-arm checks)."""
        self.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC if force else 0,
                     timeout=timeout)

    def disarm(self, force: bool = False, timeout: float = 3.0) -> None:
        """Disarm (``force``: also in flight)."""
        self.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0,
                     timeout=timeout)

    def takeoff(self, alt_m: float, timeout: float = 3.0) -> None:
        """Take off to ``alt_m`` above home.

        PX4: NAV_TAKEOFF with the AMSL altitude (HOME_POSITION requested if not yet known).
        ArduPilot: GUIDED, arm if disarmed, then NAV_TAKEOFF with the relative altitude.
        """
        nan = math.nan
        if self.flavour == Flavour.ARDUPILOT:
            self.set_mode(APM_GUIDED, timeout)
            if not self._armed:
                self.arm(timeout=timeout)
            self.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, alt_m, timeout=timeout)
            return
        if not math.isfinite(self.home_alt_m):
            self.command(m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_HOME_POSITION,
                         timeout=timeout)
            end = time.monotonic() + timeout
            while not math.isfinite(self.home_alt_m) and time.monotonic() < end:
                self.poll(end - time.monotonic())
            if not math.isfinite(self.home_alt_m):
                raise LinkTimeoutError(f"no HOME_POSITION from system {self.sysid} "
                                  f"within {timeout:g} s")
        self.command(m.MAV_CMD_NAV_TAKEOFF, nan, 0, 0, nan, nan, nan,
                     self.home_alt_m + alt_m, timeout=timeout)

    def start_offboard(self, timeout: float = 3.0, primes: int = 3) -> None:
        """Hand the vehicle to the setpoint stream.

        PX4: resend the last setpoint ``primes`` times (the stream must exist before the mode
        change), then DO_SET_MODE OFFBOARD. ArduPilot: GUIDED. Send a setpoint first
        (:meth:`send_setpoint`), and keep sending them (PX4 holds after ~1 s without).
        """
        if self.flavour == Flavour.ARDUPILOT:
            self.set_mode(APM_GUIDED, timeout)
            return
        if self._last_setpoint is None:
            raise LinkError("start_offboard: send a setpoint first (send_setpoint)")
        for _ in range(primes):
            self.send_setpoint(*self._last_setpoint)
        self.set_mode(PX4_OFFBOARD, timeout)

    def land(self, timeout: float = 3.0) -> None:
        """Land where the vehicle is (PX4: NAV_LAND; ArduPilot: LAND mode)."""
        if self.flavour == Flavour.ARDUPILOT:
            self.set_mode(APM_LAND, timeout)
            return
        nan = math.nan
        self.command(m.MAV_CMD_NAV_LAND, 0, 0, 0, nan, nan, nan, nan, timeout=timeout)

    # ---------------------------------------------------------------- setpoints, time
    def send_setpoint(self, pos_enu: Sequence[float], vel_enu: Sequence[float] | None = None,
                      yaw_enu: float = math.nan) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED), world ENU in, NED on the wire.

        Position [m], velocity feed-forward [m/s] and heading [rad]; a NaN component (or
        ``vel_enu=None``, or a NaN heading) sets its type_mask ignore bit instead (PX4 then
        integrates a velocity-only axis; NaN heading = keep it). Acceleration and yaw rate are
        always ignored. The wire carries float32 values. No ACK: setpoints are a stream.
        """
        fields = _setpoint_fields(pos_enu, vel_enu, yaw_enu)
        if self._fast_send:
            self.mav.send(self._fill_setpoint(fields))
        else:  # a MAVLink 1 sender (pymavlink imported without MAVLINK20): its own messages
            self._send_setpoint_slow(fields)
        self._last_setpoint = (pos_enu, vel_enu, yaw_enu)

    def _fill_setpoint(self, fields: tuple) -> object:
        """The pre-built setpoint message, filled with ``fields`` (:func:`_setpoint_fields`)."""
        msg = self._m_setpoint
        msg.target_system, msg.target_component = self.sysid, self.compid
        msg.type_mask, (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz), msg.yaw = fields
        return msg

    def _send_setpoint_slow(self, fields: tuple) -> None:
        mask, ned, yaw_ned = fields
        self.mav.set_position_target_local_ned_send(
            0, self.sysid, self.compid, m.MAV_FRAME_LOCAL_NED, mask, *ned, 0.0, 0.0, 0.0,
            yaw_ned, 0.0)

    def grant(self, n_ticks: int, timeout: float = 10.0) -> int:
        """Lockstep: let the vehicle run ``n_ticks`` control ticks; its total tick count.

        Reads every message up to the done ACK, so :meth:`state` then holds the telemetry of
        the interval's end. The same as :meth:`send_grant` then :meth:`wait_grant`.
        """
        self.send_grant(n_ticks)
        return self.wait_grant(timeout)

    def send_grant(self, n_ticks: int) -> None:
        """Lockstep: send a grant of ``n_ticks`` control ticks without waiting for it.

        The vehicle runs while the station does something else (e.g. grants the other
        vehicles: send every grant first, then :meth:`wait_grant` each or
        :func:`finish_grants` all, and the vehicle processes compute in parallel). Once the
        link knows the vehicle's tick count (:attr:`ticks`, from any grant's ACK) the grant
        carries its end tick T (protocol version 2, docs/gcs-link.md) and is resent until it
        is answered. One grant in flight per link: collect it before the next one or any
        other command; raises :class:`LinkError` if one is still in flight.
        """
        self._start_grant(n_ticks, None)

    def send_setpoint_and_grant(self, pos_enu: Sequence[float],
                                vel_enu: Sequence[float] | None, yaw_enu: float,
                                n_ticks: int) -> None:
        """Lockstep: :meth:`send_setpoint` and :meth:`send_grant` as two frames of one UDP
        datagram (setpoint first), so the vehicle wakes once; resent together."""
        fields = _setpoint_fields(pos_enu, vel_enu, yaw_enu)
        self._start_grant(n_ticks, fields)
        self._last_setpoint = (pos_enu, vel_enu, yaw_enu)

    def _start_grant(self, n_ticks: int, setpoint: tuple | None) -> None:
        if self._grant is not None:
            raise LinkError(f"send_grant: the grant of {self._grant.n_ticks} ticks to system "
                            f"{self.sysid} is still in flight (wait_grant first)")
        end = 0  # relative: the tick count is unknown, or n is bad (the vehicle refuses it)
        if self.ticks is not None and _whole(n_ticks) and 0 <= n_ticks <= MAX_GRANT_TICKS:
            end = self.ticks + int(n_ticks)
        self._acks.clear()
        self._texts.clear()
        grant = _Grant(n_ticks, end, setpoint, resendable=end > 0 or n_ticks == 0)
        self._send_grant_datagram(grant)  # (raises before anything is sent if it cannot pack)
        self._grant = grant

    def _send_grant_datagram(self, g: _Grant) -> None:
        """Send ``g`` (with its setpoint, in one datagram) and schedule its resend."""
        p2, p3 = float(g.end % END_SPLIT), float(g.end // END_SPLIT)
        if g.setpoint is None and g.enu is not None:
            g.setpoint = _setpoint_fields(*g.enu)
        if self._fast_send:
            if g.setpoint is None or not self._send_framed(g.setpoint, float(g.n_ticks), p2,
                                                           p3):
                msg = self._m_grant
                msg.target_system, msg.target_component = self.sysid, self.compid
                msg.param1, msg.param2, msg.param3 = float(g.n_ticks), p2, p3
                if g.setpoint is None:
                    self.mav.send(msg)
                else:
                    self._send_pair(self._fill_setpoint(g.setpoint), msg)
        else:
            if g.setpoint is not None:
                self._send_setpoint_slow(g.setpoint)
            self.mav.command_long_send(self.sysid, self.compid, CMD_LOCKSTEP_GRANT, 0,
                                       float(g.n_ticks), p2, p3, 0, 0, 0, 0)
        if g.resendable:
            g.resend_at = time.monotonic() + self.grant_resend_s

    def _send_framed(self, setpoint: tuple, ticks: float, end_low: float,
                     end_high: float) -> bool:
        """Frame the setpoint and the grant in one compiled call (:mod:`gcs.mavlink.wire`) and send
        them as one datagram, with what pymavlink's ``mav.send`` keeps per message; False
        (nothing sent) on a signing link, with a send callback, or if a value does not fit
        (:meth:`_send_pair` then takes them)."""
        mav = self.mav
        if mav.signing.sign_outgoing or mav.send_callback is not None:
            return False
        mask, ned, yaw = setpoint
        n = frame_setpoint_and_grant(self._out, mav.seq, mav.srcSystem, mav.srcComponent,
                                     self.sysid, self.compid, mask, *ned, yaw,
                                     CMD_LOCKSTEP_GRANT, ticks, end_low, end_high)
        if n < 0:
            return False
        mav.seq = (mav.seq + 2) % 256
        self._write(self._out[:n].tobytes())
        mav.total_packets_sent += 2
        mav.total_bytes_sent += n
        return True

    def _batchable(self, grant: bool) -> bool:
        """Whether :meth:`LinkGroup.send` may frame this link's next setpoint (+ grant, then
        with no grant in flight and the tick count known): unsigned, no send callback."""
        mav = self.mav
        return (self._fast_send and not mav.signing.sign_outgoing
                and mav.send_callback is None
                and not (grant and (self._grant is not None or self.ticks is None)))

    def _batch_sent(self, data: bytes | None, size: int, enu: tuple, n_ticks: int | None,
                    end: int, now: float) -> None:
        """Send the datagram ``data`` that :meth:`LinkGroup.send` framed (None: already sent;
        ``size`` bytes; setpoint ``enu``, and ``n_ticks`` ending at ``end`` or None) and keep
        what :meth:`send_setpoint_and_grant` (:meth:`send_setpoint`) keeps: sequence numbers,
        counters, the grant in flight and its resend."""
        mav = self.mav
        frames = 1 if n_ticks is None else 2
        mav.seq = (mav.seq + frames) % 256
        if data is not None:
            self._write(data)
        mav.total_packets_sent += frames
        mav.total_bytes_sent += size
        self._last_setpoint = enu
        if n_ticks is None:
            return
        self._acks.clear()
        self._texts.clear()
        self._grant = _Grant(n_ticks, end, None, True, now + self.grant_resend_s, None, enu)

    def _write(self, data: bytes) -> None:
        """``mav.file.write(data)``; a UDP server link with one client (the usual ``udpin``
        of one vehicle) sends straight to it, as pymavlink's ``mavudp.write`` then does
        (errors dropped the same way), without its per-client bookkeeping."""
        conn = self.conn
        if self._udp and conn.udp_server and len(conn.clients) == 1:
            for address in conn.clients:
                try:  # noqa: SIM105 (contextlib.suppress costs more: the per-tick path)
                    conn.port.sendto(data, address)
                except OSError:
                    pass
        else:
            self.mav.file.write(data)

    def _send_pair(self, first, second) -> None:
        """Pack two messages as consecutive frames and send them as one datagram, with what
        pymavlink's ``mav.send`` keeps per message (sequence number, counters, callback)."""
        mav = self.mav
        seq = mav.seq
        head = first.pack(mav)
        mav.seq = (seq + 1) % 256
        try:
            data = head + second.pack(mav)
        except BaseException:
            mav.seq = seq
            raise
        mav.seq = (seq + 2) % 256
        self._write(data)
        mav.total_packets_sent += 2
        mav.total_bytes_sent += len(data)
        if mav.send_callback is not None:
            for msg in (first, second):
                mav.send_callback(msg, *mav.send_callback_args, **mav.send_callback_kwargs)

    def _maybe_resend(self, now: float) -> float:
        """Resend the grant in flight if :attr:`grant_resend_s` passed since it was last sent
        (only a grant whose repeat runs no tick twice); when to look again."""
        g = self._grant
        if g is None or not g.resendable:
            return math.inf
        if now >= g.resend_at:
            self._send_grant_datagram(g)
        return g.resend_at

    def _grant_answered(self) -> bool:
        """Whether the ACK that finishes the grant in flight has been read: a refusal, or
        ACCEPTED with ``result_param2 == T & 0x7FFFFFFF`` (any, for a relative grant).
        Other ACKs are dropped (e.g. the answer to an earlier grant's resend)."""
        g, acks = self._grant, self._acks
        for ack in acks:
            if ack[0] != CMD_LOCKSTEP_GRANT or ack[1] == m.MAV_RESULT_IN_PROGRESS:
                continue
            if ack[1] != m.MAV_RESULT_ACCEPTED or not g.end or ack[3] == g.end & TICKS_MASK:
                g.ack = ack
                break
        acks.clear()
        return g.ack is not None

    def _finish_grant(self) -> int:
        """Close the answered grant: the vehicle's tick count, or raise if it was refused."""
        g = self._grant
        self._grant = None
        self._check_result(CMD_LOCKSTEP_GRANT, g.ack[1])
        self.ticks = g.end or g.ack[3]
        return self.ticks

    def _abandon_grant(self) -> None:
        """Forget an unanswered grant (the link takes new grants); the vehicle may or may
        not have run it, so its tick count is unknown."""
        self._grant = None
        self.ticks = None

    def wait_grant(self, timeout: float = 10.0) -> int:
        """Lockstep: wait for the done ACK of the grant sent by :meth:`send_grant`; returns
        the vehicle's total tick count (T, or ``result_param2`` for a relative grant).

        Reads every message up to the ACK (:meth:`state` is then the interval's end),
        resending the grant as :meth:`send_grant` says. Raises :class:`CommandRejectedError`
        if the vehicle refused the grant (e.g. a bad tick count), :class:`LinkTimeoutError`
        if no ACK came within ``timeout`` s (the grant is then abandoned and :attr:`ticks`
        unknown) and :class:`LinkError` if no grant is in flight.
        """
        g = self._grant
        if g is None:
            raise LinkError(f"wait_grant: no grant to system {self.sysid} in flight "
                            "(send_grant first)")
        deadline = time.monotonic() + timeout
        try:
            while not self._grant_answered():
                now = time.monotonic()
                if now >= deadline:
                    raise LinkTimeoutError(
                        f"{command_name(CMD_LOCKSTEP_GRANT)} of {g.n_ticks} ticks: no "
                        f"COMMAND_ACK from system {self.sysid} within {timeout:g} s")
                self.poll(min(deadline, self._maybe_resend(now)) - now)
        except BaseException:
            self._abandon_grant()
            raise
        return self._finish_grant()


def _whole(x) -> bool:
    """Whether ``x`` is a finite whole number."""
    if x.__class__ is int:
        return True
    try:
        return float(x).is_integer()
    except (TypeError, ValueError, OverflowError):
        return False


def _setpoint_fields(pos_enu: Sequence[float], vel_enu: Sequence[float] | None,
                     yaw_enu: float) -> tuple[int, list[float], float]:
    """``(type_mask, [x, y, z, vx, vy, vz] NED, yaw NED)`` of a setpoint
    (:meth:`VehicleLink.send_setpoint`)."""
    ned = [float(pos_enu[1]), float(pos_enu[0]), float(-pos_enu[2])]
    if vel_enu is None:
        ned += (math.nan, math.nan, math.nan)
    else:
        ned += (float(vel_enu[1]), float(vel_enu[0]), float(-vel_enu[2]))
    mask = IGNORE_ACC | IGNORE_YAW_RATE
    if not math.isfinite(sum(ned)):  # (a finite sum: every value is finite)
        for bit in range(6):
            v = ned[bit]
            if not math.isfinite(v):  # NaN: ignored and sent as 0; +-inf: fails to pack
                if math.isnan(v):
                    mask |= 1 << bit
                    ned[bit] = 0.0
                else:
                    ned[bit] = math.copysign(_FLOAT_MAX, v)
    if math.isnan(yaw_enu):
        return mask | IGNORE_YAW, ned, 0.0
    return mask, ned, yaw_enu_to_ned(yaw_enu)


class LinkGroup:
    """Lockstep: the per-tick exchange with several vehicles in few compiled calls.

    :meth:`send` frames every link's setpoint + grant datagram and sends it in one call
    (:func:`gcs.mavlink.exchange.send_grant_datagrams`; a link that is not an IPv4 UDP server link
    with one peer sends its datagram in Python) and keeps per link what
    :meth:`VehicleLink.send_setpoint_and_grant` keeps (the same bytes, sequence numbers,
    counters, grant in flight and resends); a link it cannot frame (a grant still in flight,
    its tick count unknown, signing, a send callback, a value that is not finite or does not
    fit) gets :meth:`VehicleLink.send_setpoint_and_grant` itself, which sends or raises as
    always. :meth:`finish` is :func:`finish_grants` with one compiled call per datagram
    (:func:`gcs.mavlink.exchange.next_answer`: ``poll``, ``recvfrom`` and the scan), where every
    link
    is such a link with a grant with an end tick in flight; otherwise it is
    :func:`finish_grants` itself.
    """

    def __init__(self, links: Sequence[VehicleLink]) -> None:
        self.links = list(links)
        n = len(self.links)
        self._out = np.zeros((n, OUT_SIZE), np.uint8)
        self._sizes = np.zeros(n, np.int64)
        self._heads = np.zeros((n, HEAD_SIZE), np.int64)
        self._ends = np.zeros(n, np.int64)
        self._fds = np.array([link._fd for link in self.links], np.int32)
        self._direct = np.zeros(n, np.uint8)
        self._polls = np.zeros((n, 2), np.int32)
        self._sysids = np.zeros(n, np.int64)
        self._peers = np.zeros((n, libc.SOCKADDR_IN_SIZE), np.uint8)
        self._buf = np.zeros(exchange.BUFFER_SIZE, np.uint8)
        self._info = np.zeros(exchange.INFO_SIZE, np.int64)
        self._ints = np.zeros((n, INTS_SIZE), np.int64)
        self._floats = np.zeros((n, FLOATS_SIZE))
        self._ipv4 = [link._udp and link.conn.port.family == socket.AF_INET
                      for link in self.links]
        self._peer_of: list[tuple | None] = [None] * n  # the address _peers[j] holds

    def _one_peer(self, j: int, link: VehicleLink) -> bool:
        """Whether ``link`` is an IPv4 UDP server link with exactly one peer (the vehicle),
        whose ``sockaddr_in`` is then in ``_peers[j]``."""
        conn = link.conn
        if not (self._ipv4[j] and conn.udp_server and len(conn.clients) == 1):
            return False
        peer = next(iter(conn.clients))
        if peer != self._peer_of[j]:
            self._peers[j] = sockaddr_in(peer)
            self._peer_of[j] = peer
        return True

    def send(self, setpoints: np.ndarray, yaw_enu: float, n_ticks: int | None) -> None:
        """Row ``j`` of ``setpoints`` (position and velocity ENU, :mod:`sitl.model.control`'s
        layout) and the grant of ``n_ticks`` ticks (None: no grant, the setpoint alone as
        :meth:`VehicleLink.send_setpoint` sends it) to ``links[j]``, for every ``j``."""
        heads, ends, direct = self._heads, self._ends, self._direct
        grant = n_ticks is not None
        whole = not grant or (_whole(n_ticks) and 0 <= n_ticks <= MAX_GRANT_TICKS)
        mask, _, yaw_ned = _setpoint_fields((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw_enu)
        for j, link in enumerate(self.links):
            mav = link.mav
            heads[j] = (mav.seq, mav.srcSystem, mav.srcComponent, link.sysid, link.compid)
            batched = whole and link._batchable(grant)
            ends[j] = (link.ticks + int(n_ticks) if grant else 0) if batched else -1
            direct[j] = batched and self._one_peer(j, link)
        send_grant_datagrams(self._out, self._sizes, heads, setpoints, mask, yaw_ned,
                             CMD_LOCKSTEP_GRANT, float(n_ticks) if grant else -1.0, ends,
                             self._fds, self._peers, direct)
        now = time.monotonic()
        for link, size, end, row, data, sent in zip(
                self.links, self._sizes.tolist(), ends.tolist(), setpoints.tolist(), self._out,
                direct.tolist(), strict=True):
            enu = (row[:3], row[SP_VX:SP_VX + 3], yaw_enu)
            if size >= 0:
                link._batch_sent(None if sent else data[:size].tobytes(), size, enu, n_ticks,
                                 end, now)
            elif grant:
                link.send_setpoint_and_grant(*enu, n_ticks)
            else:
                link.send_setpoint(*enu)

    def _compiled(self) -> bool:
        """Whether :meth:`finish` can take the compiled path this tick (class docstring);
        fills the kernel's per-link arrays."""
        for j, link in enumerate(self.links):
            g = link._grant
            if (g is None or g.end <= 0 or link.autopilot < 0 or link.conn.first_byte
                    or link._reader.parser.signing.secret_key is not None
                    or not self._one_peer(j, link)):
                return False
            self._polls[j, 0] = link._fd
            self._ends[j] = g.end
            self._sysids[j] = link.sysid
        return True

    def finish(self, timeout: float = 10.0) -> Iterator[tuple[VehicleLink, int]]:
        """:func:`finish_grants` of the links (class docstring)."""
        links = self.links
        if not links or not self._compiled():
            yield from finish_grants(links, timeout)
            return
        polls, ints, floats, info = self._polls, self._ints, self._floats, self._info
        own = links[0].own_ids
        if any(link.own_ids != own for link in links):
            yield from finish_grants(links, timeout)
            return
        pending = len(links)
        deadline = time.monotonic() + timeout
        wake = min(deadline, *(link._grant.resend_at for link in links))
        try:
            while pending:
                now = time.monotonic()
                if now >= wake:
                    if now >= deadline:
                        late = sorted(link.sysid for j, link in enumerate(links)
                                      if polls[j, 0] >= 0)
                        raise LinkTimeoutError(f"{command_name(CMD_LOCKSTEP_GRANT)}: no "
                                               f"COMMAND_ACK from systems {late} within "
                                               f"{timeout:g} s")
                    wake = deadline
                    for j, link in enumerate(links):
                        if polls[j, 0] >= 0:
                            wake = min(wake, link._maybe_resend(now))
                got = next_answer(polls, self._sysids, self._ends, self._peers, *own,
                                  max(0, math.ceil((wake - now) * 1000.0)), self._buf, info,
                                  ints, floats)
                if got == exchange.NOTHING:
                    continue
                if got == exchange.FAILED:  # (a signal, say): the general path from here
                    rest = [link for j, link in enumerate(links) if polls[j, 0] >= 0]
                    polls[:, 0] = -1
                    yield from finish_grants(rest, max(deadline - time.monotonic(), 0.0))
                    return
                j, code = got >> exchange.SHIFT, got & ((1 << exchange.SHIFT) - 1)
                link = links[j]
                if code & exchange.ANSWERED:
                    link._on_answer(code & 7 & ~HAS_ACK, ints[j].tolist(), floats[j].tolist())
                    link._grant = None
                    link.ticks = int(self._ends[j])
                else:
                    data = self._buf[:info[exchange.I_SIZE]].tobytes()
                    if code == exchange.FOREIGN:
                        address = address_of(info)
                        link.conn.clients.add(address)
                        link.conn.clients_last_alive[address] = time.time()
                        link._read_bytes(data)
                    elif code:
                        link._on_answer(code, ints[j].tolist(), floats[j].tolist())
                    else:
                        link._read_bytes(data)
                    if not link._grant_answered():
                        continue
                    link._finish_grant()
                polls[j, 0] = -1
                pending -= 1
                yield link, link.ticks
        finally:
            for j, link in enumerate(links):
                if polls[j, 0] >= 0 and link._grant is not None:
                    link._abandon_grant()
            polls[:, 0] = -1


def finish_grants(links: Sequence[VehicleLink],
                  timeout: float = 10.0) -> Iterator[tuple[VehicleLink, int]]:
    """Lockstep: collect the grants in flight on ``links``, yielding ``(link, ticks)`` for
    each as soon as its ACK is read (in arrival order; :meth:`VehicleLink.wait_grant` each).

    UDP links are served by one ``select`` over all their sockets (one datagram read per
    wake-up), so a vehicle that answers early is handled while the others still run; other
    connections are waited for one by one. Unanswered grants are resent as
    :meth:`VehicleLink.send_grant` says. Raises :class:`CommandRejectedError` for a refused
    grant and :class:`LinkTimeoutError` if the grants are not all answered within
    ``timeout`` s; whatever ends the iteration early abandons the grants still in flight.
    """
    for link in links:
        if link._grant is None:
            raise LinkError(f"finish_grants: no grant to system {link.sysid} in flight")
    if not all(link._udp for link in links):
        for i, link in enumerate(links):
            try:
                ticks = link.wait_grant(timeout)
            except BaseException:
                for other in links[i + 1:]:
                    other._abandon_grant()
                raise
            yield link, ticks
        return
    pending = {link._fd: link for link in links}
    deadline = time.monotonic() + timeout
    try:
        ready = [link for link in links if link._grant_answered()]
        while True:
            for link in ready:
                del pending[link._fd]
                yield link, link._finish_grant()
            if not pending:
                return
            now = time.monotonic()
            if now >= deadline:
                late = sorted(link.sysid for link in pending.values())
                raise LinkTimeoutError(f"{command_name(CMD_LOCKSTEP_GRANT)}: no COMMAND_ACK "
                                       f"from systems {late} within {timeout:g} s")
            wake = deadline
            for link in pending.values():
                wake = min(wake, link._maybe_resend(now))
            readable = select.select(list(pending), [], [], max(wake - now, 0.0))[0]
            ready = [link for link in map(pending.__getitem__, readable)
                     if link._read_datagram() is not None and link._grant_answered()]
    finally:
        for link in pending.values():
            if link._grant is not None:
                link._abandon_grant()


def grant_all(links: Sequence[VehicleLink], n_ticks: int, timeout: float = 10.0) -> list[int]:
    """Lockstep: grant ``n_ticks`` to every vehicle at once; their total tick counts.

    Sends every grant before waiting for any ACK (:func:`finish_grants`), so the vehicles run
    in parallel. If a send or a wait raises, the grants still in flight are abandoned (their
    links take new grants) and the error propagates.
    """
    sent: list[VehicleLink] = []
    try:
        for link in links:
            link.send_grant(n_ticks)
            sent.append(link)
    except BaseException:
        for link in sent:
            link._abandon_grant()
        raise
    totals = dict(finish_grants(links, timeout))
    return [totals[link] for link in links]


def poll_all(links: Sequence[VehicleLink]) -> None:
    """Read what has arrived on every link, without waiting: UDP links by ``select`` over
    their sockets until none is readable (one datagram per readable socket per round, so no
    read finds a socket empty); other connections polled one by one."""
    udp = {link._fd: link for link in links if link._udp}
    for link in links:
        if not link._udp:
            link.poll()
    while udp:
        readable = select.select(list(udp), [], [], 0.0)[0]
        if not readable:
            return
        for fd in readable:
            udp[fd]._read_datagram()


def _load_wire_kernels(ints: np.ndarray, floats: np.ndarray, out: np.ndarray) -> None:
    """Load (or compile) the :mod:`gcs.mavlink.wire` kernels now, not at the first lockstep tick."""
    scan_answer(np.zeros(0, np.uint8), 1, ints, floats)
    frame_setpoint_and_grant(out, 0, 1, 1, 1, 1, 0, *(0.0,) * 7, CMD_LOCKSTEP_GRANT, 0.0,
                             0.0, 0.0)
    none = np.zeros(0, np.int64)
    send_grant_datagrams(np.zeros((0, OUT_SIZE), np.uint8), none,
                         np.zeros((0, HEAD_SIZE), np.int64), np.zeros((0, SETPOINT_SIZE)), 0,
                         0.0, CMD_LOCKSTEP_GRANT, 0.0, none, np.zeros(0, np.int32),
                         np.zeros((0, libc.SOCKADDR_IN_SIZE), np.uint8), np.zeros(0, np.uint8))
    next_answer(np.zeros((0, 2), np.int32), none, none,
                np.zeros((0, libc.SOCKADDR_IN_SIZE), np.uint8), 0, 0, 0,
                np.zeros(1, np.uint8), np.zeros(exchange.INFO_SIZE, np.int64),
                np.zeros((0, INTS_SIZE), np.int64), np.zeros((0, FLOATS_SIZE)))
