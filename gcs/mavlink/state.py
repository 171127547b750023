"""What the station reads of one vehicle: its telemetry, kept as the latest state.

:class:`LinkReader` owns one pymavlink connection and updates the state from every frame that
arrives, every transport through one reader, :class:`common.mavlink.reader.FrameReader` (the
compiled scanner, then pymavlink's ``decode`` for the messages wanted as objects and for signed
and MAVLink 1 frames; ArduPilot's dialect, so EKF_STATUS_REPORT too). The bytes come from the
connection's own ``recv``: on UDP (``udpin:``/``udpout:``) one datagram at a time, first
offered to the compiled reader of the lockstep answer (:func:`gcs.mavlink.wire.scan_answer`);
on a byte stream (``tcp:``, ``tcpin:``, a serial port) what has arrived, a frame cut between
two reads kept until its rest comes (:meth:`common.mavlink.reader.FrameReader.feed`). Positions
are world ENU inside, NED on the wire (:mod:`common.frames`); values are the float64 of the
float32 wire values.

**Frames.** A vehicle reports LOCAL_POSITION_NED in its own frame, from its own origin
(GPS_GLOBAL_ORIGIN; a real autopilot's EKF origin, a ``qswarm sitl`` vehicle's start). Given
the scenario's geodetic origin (``frame_origin``), the reader maps every position into the
scenario frame: ``position = offset + local``, with ``offset``
(:func:`common.origin.origin_offset`) from GPS_GLOBAL_ORIGIN, or else from HOME_POSITION
(:meth:`LinkReader.use_home_origin`); setpoints go the other way
(:mod:`gcs.mavlink.client`). Without ``frame_origin`` positions stay in the vehicle's frame.

The reader also keeps what says whether the vehicle can arm (:mod:`gcs.mavlink.readiness`),
the system ids heard that are not its vehicle's, and, once the mission runs, the in-flight
watch (:mod:`gcs.mavlink.watch`: disarm, foreign mode change, lost telemetry, reset link).
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as m

from common.frames import yaw_ned_to_enu
from common.launch import refuse_taken_port
from common.mavlink.constants import APM_NAMES, PX4_NAMES
from common.mavlink.reader import STREAM_CHUNK, FrameReader
from common.origin import home_origin_offset, origin_offset
from gcs.mavlink.exchange import LINK
from gcs.mavlink.readiness import Readiness
from gcs.mavlink.watch import RESET, LinkEvent, Watch
from gcs.mavlink.wire import ACK_FIELDS, ANSWER, HAS_ACK, HAS_ATTITUDE, HAS_LPN, scan_answer

_HEARTBEAT, _LPN, _ATTITUDE = (m.MAVLINK_MSG_ID_HEARTBEAT, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                               m.MAVLINK_MSG_ID_ATTITUDE)
_HOME, _TEXT, _ACK = (m.MAVLINK_MSG_ID_HOME_POSITION, m.MAVLINK_MSG_ID_STATUSTEXT,
                      m.MAVLINK_MSG_ID_COMMAND_ACK)
_ORIGIN, _SYS, _GPS = (m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, m.MAVLINK_MSG_ID_SYS_STATUS,
                       m.MAVLINK_MSG_ID_GPS_RAW_INT)
_EKF = ardupilotmega.MAVLINK_MSG_ID_EKF_STATUS_REPORT  # (ArduPilot's dialect)
_VERSION = m.MAVLINK_MSG_ID_AUTOPILOT_VERSION
#: The messages the link reads: the rest is stepped over.
READ_IDS = (_HEARTBEAT, _LPN, _ATTITUDE, _HOME, _TEXT, _ACK, _ORIGIN, _SYS, _GPS, _EKF,
            _VERSION)
#: FIRMWARE_VERSION_TYPE (the low byte of AUTOPILOT_VERSION.flight_sw_version) as a suffix
_VERSION_TYPES = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc"}

Vector = tuple[float, float, float]  #: x, y, z [ENU]


def version_string(sw_version: int, custom: Sequence[int]) -> str:
    """AUTOPILOT_VERSION as ``MAJOR.MINOR.PATCH[-TYPE] (HASH)``: ``flight_sw_version``'s
    bytes, ``flight_custom_version`` the git hash, ASCII (ArduPilot) or a little-endian
    binary whose first 8 hex digits are shown (PX4)."""
    major, minor, patch, kind = (sw_version >> s & 0xFF for s in (24, 16, 8, 0))
    text = f"{major}.{minor}.{patch}{_VERSION_TYPES.get(kind, '')}"
    raw = bytes(custom).rstrip(b"\0")
    if not raw:
        return text
    if all(0x20 < b < 0x7F for b in raw):
        return f"{text} ({raw.decode()})"
    git = f"{int.from_bytes(bytes(custom), 'little'):016x}"
    return f"{text} ({git[:8]})"


class Flavour(enum.StrEnum):
    """Which autopilot's conventions the vehicle follows (HEARTBEAT.autopilot)."""

    PX4 = "px4"  #: PX4 and our ``qswarm sitl``
    ARDUPILOT = "ardupilot"  #: ArduPilot Copter


_UNSIGNED = np.zeros(1, LINK)  # the link row of scan_answer for a link without signing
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
                 source_component: int, frame_origin=None) -> None:
        refuse_taken_port(url)
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=source_component,
                                               dialect="common")
        self.mav = self.conn.mav
        self.own_ids = (source_system, source_component)
        self.sysid, self.compid = sysid or 0, 0
        self.autopilot = -1
        self.flavour = Flavour.PX4
        self.home_alt_m = math.nan  #: home altitude AMSL (HOME_POSITION) [m]
        #: the scenario's geodetic origin (lat, lon, alt AMSL); None: positions stay local
        self.frame_origin = None if frame_origin is None else tuple(map(float, frame_origin))
        #: the vehicle's origin as GPS_GLOBAL_ORIGIN gave it (1e-7 deg, mm), None: not yet
        self.origin: tuple[int, int, int] | None = None
        #: HOME_POSITION: (lat, lon [1e-7 deg], alt [mm]) and its local position ENU
        self.home: tuple[tuple[int, int, int], tuple[float, float, float]] | None = None
        #: where the vehicle's origin lies in the scenario frame [m; ENU] (0 until known)
        self.offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.offset_known = frame_origin is None
        self.readiness = Readiness()
        self.watch_state = Watch()
        #: the firmware's version from AUTOPILOT_VERSION (:func:`version_string`), None: not
        #: heard yet (it comes when asked: ``request(MAVLINK_MSG_ID_AUTOPILOT_VERSION)``)
        self.version: str | None = None
        #: system ids of other autopilots heard on this link (a misconfigured MAV_SYSID)
        self.others: set[int] = set()
        self.last_heard = -math.inf  #: ``time.monotonic()`` of the vehicle's latest message
        self.dead = False  #: the connection failed (reset): nothing is read any more
        #: the vehicle said another station holds it (docs/safety.md): this one leaves it be
        self.held_elsewhere = False
        self.commanded_mode = -1  #: the mode the station last set (HEARTBEAT custom_mode)
        #: send the station's own HEARTBEAT this often while reading [s] (a real autopilot's
        #: link-loss failsafe and its STATUSTEXTs want one); None: never (a lockstep vehicle)
        self.heartbeat_s: float | None = None
        self._beat_at = -math.inf
        nan3 = (math.nan, math.nan, math.nan)
        self._pos: Vector = nan3  # ENU, from LOCAL_POSITION_NED
        self._vel: Vector = nan3
        self._yaw = math.nan
        self._armed, self._mode, self._t_ms = False, -1, -1
        self._acks: list[tuple] = []  # COMMAND_ACK fields addressed to us, not yet consumed
        self._texts: list[str] = []  # STATUSTEXTs since the last command was sent
        self.udp = isinstance(self.conn, mavutil.mavudp)  #: reads datagrams itself
        self._fd = self.conn.port.fileno() if self.udp else None  # (a UDP socket stays)
        parser = ardupilotmega.MAVLink(None)  # (a superset of common: EKF_STATUS_REPORT)
        parser.robust_parsing = True
        self._reader = FrameReader(messages=(_HEARTBEAT, _HOME, _TEXT, _ORIGIN, _SYS, _GPS,
                                             _EKF, _VERSION),
                                   fields=(_LPN, _ATTITUDE, _ACK), parser=parser)
        if hasattr(self.mav, "signing"):  # the connection's signing rules decide
            self._reader.parser.signing = self.mav.signing
        self._answer = np.zeros(1, ANSWER)

    def fileno(self) -> int:
        """The connection's socket (-1 if it has none or failed)."""
        if self.dead:
            return -1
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
        self.beat()
        while not self.dead:
            n += self._drain()
            left = end - time.monotonic()
            if n or left <= 0:
                return n
            self.conn.select(min(left, 0.05))
        return n

    def beat(self, every_s: float | None = None) -> None:
        """Send the station's HEARTBEAT (a ground station's) if one is due: every
        :attr:`heartbeat_s`, or ``every_s`` if given."""
        every_s = self.heartbeat_s if every_s is None else every_s
        if every_s is None or self.dead:
            return
        now = time.monotonic()
        if now - self._beat_at >= every_s:
            self._beat_at = now
            try:
                self.mav.heartbeat_send(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0,
                                        m.MAV_STATE_ACTIVE)
            except OSError as exc:
                self._reset(exc)

    def _drain(self) -> int:
        """Read everything pending; how many messages were ours."""
        n = 0
        while (k := self.read_once()) is not None:
            n += k
        return n

    def read_once(self) -> int | None:
        """Read one datagram (UDP: pymavlink's ``recv``, one ``recvfrom`` with the
        connection's peer bookkeeping) or what a byte stream holds (up to
        :data:`common.mavlink.reader.STREAM_CHUNK` bytes) and handle it; how many messages were
        ours, None if nothing was pending."""
        try:
            data = self.conn.recv() if self.udp else self._recv_stream()
        except OSError as exc:  # (a TCP link reset or closed, a serial port gone)
            self._reset(exc)
            return None
        if not data:
            return None
        return self.read_bytes(data) if self.udp else self.read_stream(data)

    def _recv_stream(self) -> bytes:
        """The bytes a byte stream holds (b"" if none). A TCP client's connection closed by
        the vehicle raises ConnectionResetError; a TCP server's goes back to listening for
        the vehicle's next connection (as pymavlink's ``mavtcpin`` does on an error)."""
        conn = self.conn
        tcp_client = isinstance(conn, mavutil.mavtcp)
        if not tcp_client and not (isinstance(conn, mavutil.mavtcpin) and conn.port is not None):
            return conn.recv(STREAM_CHUNK) or b""  # (a serial port; a server accepts first)
        try:
            data = conn.port.recv(STREAM_CHUNK)
        except BlockingIOError:
            return b""
        if data:
            return data
        if tcp_client:
            raise ConnectionResetError(f"{conn.address}: the vehicle closed the connection")
        conn.port.close()
        conn.port, conn.fd = None, conn.listen.fileno()
        self._reader.forget()
        return b""

    def _reset(self, exc: OSError) -> None:
        """The connection failed: an event (once), and the link reads nothing more."""
        if self.watch_state.health != RESET:
            self.watch_state.add(RESET, self.sysid,
                                 f"connection lost: {exc.strerror or exc}")
            self.watch_state.health = RESET
        self.dead = True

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
            found = scan_answer(np.frombuffer(data, np.uint8), self.sysid, self._answer, 0,
                                _UNSIGNED)
            if found >= 0:  # only the vehicle's telemetry and ACK (else the general reader)
                return self.take_answer(found, self._answer[0].tolist())
        n = 0
        for frame in self._reader.read(data):
            n += self._on_frame(*frame)
        return n

    def read_stream(self, data: bytes) -> int:
        """Handle the next bytes of a byte stream (the frames they complete); how many
        messages were ours."""
        if self.conn.first_byte:
            self.conn.auto_mavlink_version(data)
        n = 0
        for frame in self._reader.feed(data):
            n += self._on_frame(*frame)
        return n

    def take_answer(self, found: int, answer: tuple) -> int:
        """Update the state from what :func:`gcs.mavlink.wire.scan_answer` read (``answer``:
        the values of its :data:`gcs.mavlink.wire.ANSWER` row; ``found``: its ``HAS_*`` bits);
        how many frames that was."""
        n = 0
        self.last_heard = time.monotonic()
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
        ox, oy, oz = self.offset
        self._pos = (y + ox, x + oy, -z + oz)
        self._vel = (vy, vx, -vz)

    def _on_ack(self, body: tuple) -> None:
        """COMMAND_ACK fields: kept if addressed to us (or to everyone)."""
        if (body[4], body[5]) in (self.own_ids, (0, 0)):
            self._acks.append(body)

    def _on_frame(self, msg_id: int, src: int, comp: int, body) -> int:
        """Update the state from one frame (:class:`common.mavlink.reader.FrameReader`: a field
        tuple for LOCAL_POSITION_NED, ATTITUDE and COMMAND_ACK, a pymavlink message for the
        other ids used, None for the rest); 1 if it came from our vehicle."""
        if body is None:
            return int(src == self.sysid and self.autopilot >= 0)
        if msg_id == _HEARTBEAT and body.autopilot != m.MAV_AUTOPILOT_INVALID:
            if self.autopilot < 0 and self.sysid in (0, src):
                self.sysid, self.compid, self.autopilot = src, comp, body.autopilot
            elif src != self.sysid:
                self.others.add(src)
        if src != self.sysid or self.autopilot < 0:
            return 0
        self.last_heard = time.monotonic()
        if msg_id == _LPN:
            self._on_lpn(body)
        elif msg_id == _ATTITUDE:
            self._yaw = yaw_ned_to_enu(body[3])
        elif msg_id == _ACK:
            self._on_ack(body)
        elif msg_id == _HEARTBEAT:
            if comp == self.compid:
                was = self._armed
                self._armed = bool(body.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                self._mode = body.custom_mode
                self.watch_state.on_heartbeat(src, self._armed, was, self._mode, self.mode_name)
        else:
            self._on_other(msg_id, body)
        return 1

    def _on_other(self, msg_id: int, body) -> None:
        """The low-rate messages: home, origin, the self-report, texts."""
        if msg_id == _HOME:
            self.home_alt_m = body.altitude / 1000.0
            self.home = ((body.latitude, body.longitude, body.altitude),
                         (float(body.y), float(body.x), -float(body.z)))
        elif msg_id == _ORIGIN:
            self._on_origin((body.latitude, body.longitude, body.altitude))
        elif msg_id == _TEXT:
            self._texts.append(body.text)
            self.readiness.on_text(body.severity, body.text)
        elif msg_id == _SYS:
            self.readiness.on_sys_status(body)
        elif msg_id == _GPS:
            self.readiness.on_gps(body)
        elif msg_id == _EKF:
            self.readiness.on_ekf(body)
        elif msg_id == _VERSION:
            self.version = version_string(body.flight_sw_version, body.flight_custom_version)

    def _on_origin(self, origin: tuple[int, int, int]) -> None:
        """GPS_GLOBAL_ORIGIN: the offset of the vehicle's frame, once (a later, different
        origin is an event: the vehicle's positions jump)."""
        if self.origin is not None:
            if origin != self.origin:
                self.watch_state.add("origin", self.sysid, f"origin moved from {self.origin} "
                                     f"to {origin} (positions kept in the first one)")
                self.origin = origin
            return
        self.origin = origin
        if self.frame_origin is not None:
            self._set_offset(origin_offset(origin, self.frame_origin))

    def _set_offset(self, offset: np.ndarray) -> None:
        """The vehicle's origin is known: ``offset`` from now on, and the position read before
        (in the vehicle's own frame) mapped too."""
        old, self.offset = self.offset, tuple(offset.tolist())
        self._pos = tuple(p - o + n for p, o, n in zip(self._pos, old, self.offset, strict=True))
        self.offset_known = True

    def use_home_origin(self) -> bool:
        """Take the vehicle's origin from HOME_POSITION (for a vehicle that sends no
        GPS_GLOBAL_ORIGIN); whether it could."""
        if self.offset_known or self.home is None or self.frame_origin is None:
            return self.offset_known
        home, local = self.home
        self._set_offset(home_origin_offset(home, local, self.frame_origin))
        return True

    # ---------------------------------------------------------------- in flight
    def watch(self, lost_after_s: float | None) -> None:
        """Watch the vehicle from now on (:mod:`gcs.mavlink.watch`) in the mode the station
        last set (else the one it is in); ``lost_after_s`` None: no telemetry timing
        (lockstep)."""
        mode = self.commanded_mode if self.commanded_mode >= 0 else self._mode
        self.watch_state.start(mode, lost_after_s)

    def mode_name_of(self, mode: int) -> str:
        """The name of flight mode ``mode`` in the vehicle's flavour."""
        names = PX4_NAMES if self.flavour == Flavour.PX4 else APM_NAMES
        return names.get(mode, str(mode))

    def events(self) -> list[LinkEvent]:
        """The in-flight events since the last call (:class:`gcs.mavlink.watch.LinkEvent`);
        also sends the station's heartbeat when due (:meth:`beat`: the flight loop calls this
        every tick)."""
        self.beat()
        return self.watch_state.take(self.sysid, self.last_heard)

    @property
    def health(self) -> str:
        """``"ok"`` or the kind of the first event (:mod:`gcs.mavlink.watch`)."""
        return self.watch_state.health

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
    def mode(self) -> int:
        """HEARTBEAT: the flight mode (custom_mode; -1 before the first heartbeat)."""
        return self._mode

    @property
    def mode_name(self) -> str:
        """HEARTBEAT: the flight mode's name (its number if unknown)."""
        names = PX4_NAMES if self.flavour == Flavour.PX4 else APM_NAMES
        return names.get(self._mode, str(self._mode))
