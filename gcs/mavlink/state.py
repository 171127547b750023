"""What the station reads of one vehicle: its telemetry, kept as the latest state.

:class:`LinkReader` owns one pymavlink connection and updates the state from every frame that
arrives: on UDP (``udpin:``/``udpout:``) it reads the datagrams itself, first offered to the
compiled reader of the lockstep answer (:func:`gcs.mavlink.wire.scan_answer`), the rest
decoded by :class:`sitl.mavlink.reader.FrameReader` (the compiled scanner, then pymavlink's
``decode`` for the messages wanted as objects and for signed and MAVLink 1 frames); other
connections through pymavlink's ``recv_msg``. Positions are world ENU inside, NED on the wire
(:mod:`sitl.model.frames`); values are the float64 of the float32 wire values.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m

from gcs.mavlink.wire import ACK_FIELDS, ANSWER, HAS_ACK, HAS_ATTITUDE, HAS_LPN, scan_answer
from sitl.mavlink.constants import APM_NAMES, PX4_NAMES
from sitl.mavlink.reader import FrameReader
from sitl.model.frames import yaw_ned_to_enu

_HEARTBEAT, _LPN, _ATTITUDE = (m.MAVLINK_MSG_ID_HEARTBEAT, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                               m.MAVLINK_MSG_ID_ATTITUDE)
_HOME, _TEXT, _ACK = (m.MAVLINK_MSG_ID_HOME_POSITION, m.MAVLINK_MSG_ID_STATUSTEXT,
                      m.MAVLINK_MSG_ID_COMMAND_ACK)
#: The messages the link reads: the rest is stepped over.
READ_IDS = (_HEARTBEAT, _LPN, _ATTITUDE, _HOME, _TEXT, _ACK)

Vector = tuple[float, float, float]  #: x, y, z [ENU]


class Flavour(enum.StrEnum):
    """Which autopilot's conventions the vehicle follows (HEARTBEAT.autopilot)."""

    PX4 = "px4"  #: PX4 and our ``qswarm sitl``
    ARDUPILOT = "ardupilot"  #: ArduPilot Copter


FLAVOURS = {m.MAV_AUTOPILOT_PX4: Flavour.PX4, m.MAV_AUTOPILOT_ARDUPILOTMEGA: Flavour.ARDUPILOT}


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
    """The fields of a COMMAND_ACK, in declaration order (what
    :meth:`gcs.mavlink.client.VehicleLink.command` returns)."""

    command: int
    result: int
    progress: int
    result_param2: int
    target_system: int
    target_component: int


class LinkReader:
    """The reading half of a vehicle link (module docstring): the connection, the state.

    ``sysid`` None (0) takes the first autopilot whose heartbeat arrives.
    """

    def __init__(self, url: str, sysid: int | None, source_system: int,
                 source_component: int) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component,
                                               dialect="common")
        self.mav = self.conn.mav
        self.own_ids = (source_system, source_component)
        self.sysid, self.compid = sysid or 0, 0
        self.autopilot = -1
        self.flavour = Flavour.PX4
        self.home_alt_m = math.nan  #: home altitude AMSL (HOME_POSITION) [m]
        nan3 = (math.nan, math.nan, math.nan)
        self._pos: Vector = nan3  # ENU, from LOCAL_POSITION_NED
        self._vel: Vector = nan3
        self._yaw = math.nan
        self._armed, self._mode, self._t_ms = False, -1, -1
        self._acks: list[tuple] = []  # COMMAND_ACK fields addressed to us, not yet consumed
        self._texts: list[str] = []  # STATUSTEXTs since the last command was sent
        self.udp = isinstance(self.conn, mavutil.mavudp)  #: reads datagrams itself
        self._fd = self.conn.port.fileno() if self.udp else None  # (a UDP socket stays)
        self._reader = FrameReader(messages=(_HEARTBEAT, _HOME, _TEXT),
                                   fields=(_LPN, _ATTITUDE, _ACK))
        if hasattr(self.mav, "signing"):  # the connection's signing rules decide
            self._reader.parser.signing = self.mav.signing
        self._answer = np.zeros(1, ANSWER)

    def fileno(self) -> int:
        """The connection's socket (-1 if it has none)."""
        if self._fd is not None:
            return self._fd
        fd = self.conn.fd
        return -1 if fd is None else fd

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()

    # ---------------------------------------------------------------- receiving
    def poll(self, timeout: float = 0.0) -> int:
        """Read every message that arrives within ``timeout`` s until none is pending.

        Returns how many were read from our vehicle (0 if nothing came). Never raises on
        silence.
        """
        end = time.monotonic() + max(timeout, 0.0)
        n = 0
        while True:
            n += self._drain()
            left = end - time.monotonic()
            if n or left <= 0:
                return n
            self.conn.select(min(left, 0.05))

    def _drain(self) -> int:
        """Read everything pending; how many messages were ours."""
        n = 0
        while (k := self.read_once()) is not None:
            n += k
        return n

    def read_once(self) -> int | None:
        """Read one datagram (UDP: pymavlink's ``recv``, one ``recvfrom`` with the
        connection's peer bookkeeping) or one message (other connections) and handle it; how
        many messages were ours, None if nothing was pending."""
        if not self.udp:
            msg = self.conn.recv_msg()
            if msg is None:
                return None
            frame = self._reader.from_message(msg)
            return 0 if frame is None else self._on_frame(*frame)
        data = self.conn.recv()
        return self.read_bytes(data) if data else None

    def read_bytes(self, data: bytes, sender: tuple[str, int] | None = None) -> int:
        """Handle the frames of one UDP datagram (``sender``: read elsewhere from that address,
        which joins the connection's peers as pymavlink's ``recv`` would make it); how many
        were ours."""
        conn = self.conn
        if sender is not None:
            conn.clients.add(sender)
            conn.clients_last_alive[sender] = time.time()
        if conn.first_byte:
            conn.auto_mavlink_version(data)
        elif self.autopilot >= 0 and self._reader.parser.signing.secret_key is None:
            found = scan_answer(np.frombuffer(data, np.uint8), self.sysid, self._answer, 0)
            if found >= 0:  # only the vehicle's telemetry and ACK (else the general reader)
                return self.take_answer(found, self._answer[0].tolist())
        n = 0
        for frame in self._reader.read(data):
            n += self._on_frame(*frame)
        return n

    def take_answer(self, found: int, answer: tuple) -> int:
        """Update the state from what :func:`gcs.mavlink.wire.scan_answer` read (``answer``:
        the values of its :data:`gcs.mavlink.wire.ANSWER` row; ``found``: its ``HAS_*`` bits);
        how many frames that was."""
        n = 0
        if found & HAS_LPN:
            self._on_lpn(answer[:7])
            n += 1
        if found & HAS_ATTITUDE:
            self._yaw = yaw_ned_to_enu(answer[7])
            n += 1
        if found & HAS_ACK:
            self._on_ack(answer[ACK_FIELDS:])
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

    def _on_frame(self, msg_id: int, src: int, comp: int, body) -> int:
        """Update the state from one frame (:class:`sitl.mavlink.reader.FrameReader`: a field
        tuple for LOCAL_POSITION_NED, ATTITUDE and COMMAND_ACK, a pymavlink message for the
        other ids used, None for the rest); 1 if it came from our vehicle."""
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

    # ---------------------------------------------------------------- the state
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
