"""The ground station's MAVLink client of one vehicle (ours, PX4 or ArduPilot Copter).

:class:`VehicleLink` talks to one vehicle over any pymavlink connection string; single-threaded
and blocking with timeouts, every call reads what has arrived (:class:`gcs.mavlink.state.
LinkReader`). Commands are sent again at least every :data:`COMMAND_ATTEMPT_S` within their
timeout and raise :class:`CommandRejectedError` or :class:`LinkTimeoutError` naming the command.
With the scenario's geodetic origin (``frame_origin``) positions and setpoints are in the
scenario frame, mapped from and into the vehicle's own. Start-up of real vehicles and leaving
them safe: :mod:`gcs.mavlink.startup`. Lockstep grants (protocol v2) go through the station's
exchange, :class:`gcs.mavlink.group.LinkGroup`, of which one link is a group of one
(docs/gcs-link.md).
"""

from __future__ import annotations

import contextlib
import math
import secrets
import socket
import time
from collections.abc import Callable, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.constants import (
    APM_GUIDED,
    APM_LAND,
    CMD_LOCKSTEP_GRANT,
    END_SPLIT,
    FORCE_MAGIC,
    PX4_OFFBOARD,
    TICKS_MASK,
)
from common.mavlink.framing import install_fast_pack
from common.mavlink.signing import LinkSigning, sign_link
from gcs.mavlink.errors import (
    CommandRejectedError,
    LinkError,
    LinkTimeoutError,
    VehicleHeldError,
    command_name,
)
from gcs.mavlink.group import (
    GRANT_RESEND_S,
    Grant,
    LinkGroup,
    finish_grants,
    grant_all,
    heading_ned,
    poll_all,
)
from gcs.mavlink.state import (
    FLAVOURS,
    Ack,
    Flavour,
    LinkReader,
    Vector,
    VehicleState,
)
from gcs.mavlink.wire import ned_row, setpoint_ned
from sitl.mavlink.streams import API, DEFAULT_RATES_HZ

m = mavlink
#: Streams switched off on a PX4-flavoured link (``lean_streams``): our SITL's default API
#: streams besides the HEARTBEAT, LOCAL_POSITION_NED and ATTITUDE the link reads.
UNUSED_STREAMS = tuple(mid for mid, hz in DEFAULT_RATES_HZ.items() if hz[API] > 0 and mid not in (
    m.MAVLINK_MSG_ID_HEARTBEAT, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_ATTITUDE))
#: ArduPilot: copies of the unanswered request that stops its stream groups (a lossy link)
STOP_COPIES = 3
#: A command unanswered this long is sent again, whatever its timeout [wall s].
COMMAND_ATTEMPT_S = 0.5
#: A ``udpout:`` link waiting for its vehicle's first heartbeat sends its own this often [s].
HELLO_S = 1.0
#: This station's signing link id, drawn once per process (1-255): two stations that share a
#: key sign different streams, so a second station (refused by a vehicle its first holds,
#: docs/safety.md "One station per vehicle") cannot make the first one's frames look like
#: replays. Its timestamps follow the wall clock too, so even on the same id the first one's
#: frames are current again as soon as the second stops.
STATION_LINK_ID = secrets.randbelow(255) + 1

__all__ = ["COMMAND_ATTEMPT_S", "GRANT_RESEND_S", "UNUSED_STREAMS", "Ack", "CommandRejectedError",
           "Flavour", "LinkError", "LinkGroup", "LinkTimeoutError", "Vector", "VehicleLink",
           "VehicleState", "command_name", "finish_grants", "grant_all", "poll_all"]


class VehicleLink(LinkReader):
    """MAVLink client of one vehicle; connects and requests streams on construction (with
    ``wait=False`` it only opens the connection, :meth:`connect` does the rest: a launcher
    binds every vehicle's port before it starts them).

    Parameters
    ----------
    url : str
        Any pymavlink connection string, e.g. ``udpin:127.0.0.1:14540``.
    sysid : int or None
        The vehicle's system id; None = the first autopilot whose heartbeat arrives.
    rate_hz : float
        LOCAL_POSITION_NED and ATTITUDE are requested at this rate (the station's: the
        scenario's ``link.telemetry_hz``, :class:`gcs.sim.scenario.LinkConfig`).
    timeout : float
        Seconds to wait for the first heartbeat (and for the stream requests).
    source_system, source_component : int
        The station's own ids (MAVSDK's 245/190 by default).
    lean_streams : bool
        Also switch off the streams the link does not read: PX4 flavour
        :data:`UNUSED_STREAMS` (a vehicle that refuses one keeps it), ArduPilot its stream
        groups (the SRx_ rates of the port; :meth:`_stop_stream_groups`).
    wait : bool
        Connect now (:meth:`connect` with ``timeout``); False: only open the connection.
    grant_resend_s : float
        Lockstep: resend an unanswered grant after this many wall seconds.
    signing_key : bytes or None
        MAVLink 2 signing (:mod:`common.mavlink.signing`): all sent signed, only signed read.
    frame_origin : (lat, lon, alt) or None
        The scenario's geodetic origin (module docstring); None: the vehicle's own frame.
    heartbeat_s : float or None
        Send the station's HEARTBEAT this often while reading [s]; None: never.
    """

    def __init__(self, url: str, *, sysid: int | None = None, rate_hz: float = 50.0,
                 timeout: float = 10.0, source_system: int = 245,
                 source_component: int = 190, lean_streams: bool = True,
                 grant_resend_s: float = GRANT_RESEND_S, wait: bool = True,
                 signing_key: bytes | None = None, frame_origin=None,
                 heartbeat_s: float | None = None) -> None:
        super().__init__(url, sysid, source_system, source_component, frame_origin)
        self.heartbeat_s = heartbeat_s
        if signing_key is not None:
            sign_link(self.conn, self._reader.parser, signing_key, STATION_LINK_ID,
                      follow_clock=True)
        #: lockstep: the vehicle's total tick count as last acknowledged; None = unknown
        #: (before the first grant's ACK, and after a grant that timed out)
        self.ticks: int | None = None
        self.grant_resend_s = grant_resend_s
        self.pending: Grant | None = None  #: the grant in flight (send_grant), if any
        self.last_setpoint: tuple | None = None  #: ``(pos_enu, vel_enu, yaw_enu)`` last sent
        self._solo = LinkGroup([self])  # this link's own lockstep exchange
        # Sending: message objects built once, packed by pymavlink's generated code and framed
        # by common.mavlink.framing (signed frames: pymavlink's own), sent by mav.send.
        self._v2 = isinstance(self.mav, m.MAVLink)
        self._m_setpoint = install_fast_pack(m.MAVLink_set_position_target_local_ned_message(
            0, 0, 0, m.MAV_FRAME_LOCAL_NED, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0))
        self._m_grant = install_fast_pack(m.MAVLink_command_long_message(
            0, 0, CMD_LOCKSTEP_GRANT, 0, 0.0, 0, 0, 0, 0, 0, 0))
        self._ned = np.zeros(7)  # setpoint_ned's fields
        conn = self.conn  # an IPv4 UDP server link: its peers (peer())
        self._clients = (conn.clients if self.udp and conn.udp_server
                         and conn.port.family == socket.AF_INET else None)
        self._rate_hz, self._lean_streams = rate_hz, lean_streams
        #: called about every 0.1 s while a command waits for its ACK (e.g. to keep other
        #: vehicles' setpoint streams alive during a start-up)
        self.on_wait: Callable[[], None] | None = None
        if wait:
            self.connect(timeout)

    def connect(self, timeout: float = 10.0) -> None:
        """Wait for the vehicle's heartbeat (within ``timeout`` s), request LOCAL_POSITION_NED
        and ATTITUDE at ``rate_hz``, (``lean_streams``) switch off the unused streams (PX4:
        :data:`UNUSED_STREAMS`; ArduPilot: its stream groups, first) and, with a
        ``frame_origin``, ask for the vehicle's origin (GPS_GLOBAL_ORIGIN, the answer read as
        it comes); on an error the connection is closed."""
        try:
            self._wait_heartbeat(timeout)
            if self._lean_streams and self.flavour == Flavour.ARDUPILOT:
                self._stop_stream_groups()
            for msg_id in (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_ATTITUDE):
                self.set_message_interval(msg_id, self._rate_hz, timeout=timeout)
            if self._lean_streams and self.flavour == Flavour.PX4:
                self._switch_off(UNUSED_STREAMS, timeout)
            if self.frame_origin is not None:
                self.request(m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        except BaseException:
            self.conn.close()
            raise

    # ---------------------------------------------------------------- connection
    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _wait_heartbeat(self, timeout: float) -> None:
        """Wait for the vehicle's first heartbeat. A UDP client link (``udpout:``) sends the
        station's HEARTBEAT every :data:`HELLO_S` meanwhile: a vehicle serving ``udpin:``
        learns where the station is only from what it receives."""
        end = time.monotonic() + timeout
        hello = HELLO_S if self.udp and not self.conn.udp_server else math.inf
        while self.autopilot < 0:
            if hello < math.inf:
                self.beat(hello)
            left = end - time.monotonic()
            if not self.poll(min(left, hello)) and time.monotonic() >= end:
                who = f"system {self.sysid}" if self.sysid else "any vehicle"
                ids = ", ".join(map(str, sorted(self.others)))
                heard = (f"; heard system {ids} there instead (set the vehicle's system id: "
                         "MAV_SYSID on ArduPilot, MAV_SYS_ID on PX4)") if self.others else ""
                raise LinkTimeoutError(f"no heartbeat from {who} on {self.conn.address} "
                                       f"within {timeout:g} s{heard}")
        if self.autopilot not in FLAVOURS:
            raise LinkError(f"system {self.sysid}: autopilot {self.autopilot} is not supported "
                            "(PX4 = 12 or ArduPilot = 3)")
        self.flavour = FLAVOURS[self.autopilot]

    def _stop_stream_groups(self) -> None:
        """ArduPilot: REQUEST_DATA_STREAM of every stream group at 0 Hz, stop, sent
        :data:`STOP_COPIES` times (it has no ACK): the streams the SRx_ parameters of this
        link's port set go off. It also ends the message intervals set before it, so it goes
        before them."""
        for _ in range(STOP_COPIES):
            self.mav.request_data_stream_send(self.sysid, self.compid, m.MAV_DATA_STREAM_ALL,
                                              0, 0)

    def _switch_off(self, msg_ids: Sequence[int], timeout: float) -> None:
        """Stop streaming ``msg_ids`` on this link; a refusal leaves that stream as it was."""
        for msg_id in msg_ids:
            with contextlib.suppress(CommandRejectedError):
                self.set_message_interval(msg_id, 0.0, timeout=timeout)

    # ---------------------------------------------------------------- commands
    def command(self, command: int, *params: float, timeout: float = 3.0,
                retries: int = 3) -> Ack:
        """COMMAND_LONG to the vehicle; returns its ACCEPTED COMMAND_ACK.

        Sent at least ``1 + retries`` times, evenly spread over ``timeout`` s and at least
        every :data:`COMMAND_ATTEMPT_S` (a lost command or ACK costs one attempt, not a long
        timeout; an IN_PROGRESS ACK is skipped, it extends nothing). Raises
        :class:`CommandRejectedError` on any other result, :class:`LinkTimeoutError` when no
        final ACK arrived within ``timeout``.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        end = time.monotonic() + timeout
        attempts = max(retries + 1, math.ceil(timeout / COMMAND_ATTEMPT_S))
        step = timeout / attempts
        self._acks.clear()
        self._texts.clear()
        for attempt in range(attempts):
            self.mav.command_long_send(self.sysid, self.compid, command, min(attempt, 255), *p)
            ack = self._wait_ack(command, min(end, time.monotonic() + step))
            if ack is not None:
                return ack
        raise LinkTimeoutError(f"{command_name(command)}: no COMMAND_ACK from system {self.sysid} "
                          f"within {timeout:g} s ({attempts} attempts)")

    def request(self, msg_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE ``msg_id`` without waiting for anything (the message and
        the ACK are read whenever they come; the ACK is dropped)."""
        self.mav.command_long_send(self.sysid, self.compid, m.MAV_CMD_REQUEST_MESSAGE, 0,
                                   float(msg_id), 0, 0, 0, 0, 0, 0)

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
            self.poll(min(left, 0.1))
            if self.on_wait is not None:
                self.on_wait()

    def _check_result(self, command: int, result: int) -> None:
        """Raise :class:`CommandRejectedError` (with the STATUSTEXTs that explain it, which
        follow the ACK) unless ``result`` is ACCEPTED; :class:`VehicleHeldError` if they say
        another station holds the vehicle."""
        if result != m.MAV_RESULT_ACCEPTED:
            self.poll(0.05)
            held = VehicleHeldError.of(self.sysid, result, self._texts)
            if held is not None:
                self.held_elsewhere = True
                raise held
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
        self.commanded_mode = custom_mode
        self.watch_state.mode = custom_mode  # (the station's own change is no event)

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
        ArduPilot: :func:`gcs.mavlink.startup.take_off_ardupilot` (GUIDED, arm, NAV_TAKEOFF
        with the relative altitude, then it waits for the climb).
        """
        nan = math.nan
        if self.flavour == Flavour.ARDUPILOT:
            from gcs.mavlink.startup import take_off_ardupilot

            take_off_ardupilot(self, alt_m)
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
        if self.last_setpoint is None:
            raise LinkError("start_offboard: send a setpoint first (send_setpoint)")
        for _ in range(primes):
            self.send_setpoint(*self.last_setpoint)
        self.set_mode(PX4_OFFBOARD, timeout)

    def land(self, timeout: float = 3.0) -> None:
        """Land where the vehicle is (PX4: NAV_LAND; ArduPilot: LAND mode). The in-flight
        watch stops: the landing ends in a disarm and PX4 changes its mode by itself."""
        self.watch_state.stop()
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
        always ignored (:func:`gcs.mavlink.wire.setpoint_ned`). The wire carries float32
        values. No ACK: setpoints are a stream.
        """
        row = np.array(ned_row(pos_enu, vel_enu, self.offset))
        self.mav.send(self._setpoint_message(row, heading_ned(float(yaw_enu))))
        self.last_setpoint = (pos_enu, vel_enu, yaw_enu)

    def _setpoint_message(self, row: np.ndarray, yaw_ned: float):
        """The setpoint message of ``row`` (position and velocity NED) and ``yaw_ned``;
        OverflowError for a value that cannot go out as float32."""
        mask = setpoint_ned(row, yaw_ned, self._ned)
        if mask < 0:
            raise OverflowError("setpoint: an infinite value cannot go out as float32")
        msg = self._m_setpoint if self._v2 else self.mav.set_position_target_local_ned_encode(
            0, 0, 0, m.MAV_FRAME_LOCAL_NED, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        msg.target_system, msg.target_component, msg.type_mask = self.sysid, self.compid, mask
        msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw = self._ned.tolist()
        return msg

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
        self._acks.clear()
        self._texts.clear()
        self._solo.send_one(0, None, n_ticks)

    def send_setpoint_and_grant(self, pos_enu: Sequence[float],
                                vel_enu: Sequence[float] | None, yaw_enu: float,
                                n_ticks: int) -> None:
        """Lockstep: :meth:`send_setpoint` and :meth:`send_grant` as two frames of one UDP
        datagram (setpoint first), so the vehicle wakes once; resent together."""
        self._acks.clear()
        self._texts.clear()
        self._solo.send_one(0, (pos_enu, vel_enu, yaw_enu), n_ticks)

    def wait_grant(self, timeout: float = 10.0) -> int:
        """Lockstep: wait for the done ACK of the grant sent by :meth:`send_grant`; returns
        the vehicle's total tick count (T, or ``result_param2`` for a relative grant).

        Reads every message up to the ACK (:meth:`state` is then the interval's end),
        resending the grant as :meth:`send_grant` says. Raises :class:`CommandRejectedError`
        if the vehicle refused the grant (e.g. a bad tick count), :class:`LinkTimeoutError`
        if no ACK came within ``timeout`` s (the grant is then abandoned and :attr:`ticks`
        unknown) and :class:`LinkError` if no grant is in flight.
        """
        g = self.pending
        if g is None:
            raise LinkError(f"wait_grant: no grant to system {self.sysid} in flight "
                            "(send_grant first)")
        try:
            ((_, ticks),) = self._solo.finish(timeout)
        except LinkTimeoutError:
            raise LinkTimeoutError(f"{command_name(CMD_LOCKSTEP_GRANT)} of {g.n_ticks} ticks: "
                                   f"no COMMAND_ACK from system {self.sysid} within "
                                   f"{timeout:g} s") from None
        return ticks

    # ---------------------------------------------------------------- the exchange's surface
    def peer(self) -> tuple[str, int] | None:
        """The vehicle's address if this is an IPv4 UDP server link with exactly one peer
        (the compiled exchange then sends to it and reads from it), else None."""
        clients = self._clients
        return next(iter(clients)) if clients is not None and len(clients) == 1 else None

    def framed(self) -> bool:
        """Whether the compiled exchange may frame this link's datagrams: MAVLink 2, signing
        both ways (set up by :func:`common.mavlink.signing.sign_link`, whose state the compiled
        code shares; signing set up through pymavlink alone stays with pymavlink) or not at
        all, no send callback
        (each message must then go through pymavlink's send)."""
        mav = self.mav
        s = mav.signing
        return (self._v2 and s.sign_outgoing == (s.secret_key is not None)
                and (s.secret_key is None or isinstance(s, LinkSigning))
                and mav.send_callback is None)

    def scanned(self) -> bool:
        """Whether the compiled exchange may read this link's answers: the vehicle known, the
        MAVLink version settled, the reader's signing the connection's (the compiled check
        of signed answers keeps its state, :mod:`common.mavlink.signing`)."""
        s = self.mav.signing
        return (self.autopilot >= 0 and not self.conn.first_byte
                and self._reader.parser.signing is s
                and (s.secret_key is None or isinstance(s, LinkSigning)))

    def counted(self, frames: int, size: int, data: bytes | None) -> None:
        """``frames`` frames of ``size`` bytes framed by the compiled exchange: what ``mav.send``
        keeps (sequence, counters); ``data``: still to be written (None: sent already)."""
        mav = self.mav
        mav.seq = (mav.seq + frames) % 256
        if data is not None:
            self._write(data)
        mav.total_packets_sent += frames
        mav.total_bytes_sent += size

    def send_packed(self, row, yaw_ned: float, grant: Grant | None) -> None:
        """The general send route: the setpoint ``row`` (None: none) and ``grant`` (None: none)
        packed by pymavlink (signed on a signing link), written as one datagram, with what
        ``mav.send`` keeps per message (sequence number, counters, callback); raises before
        anything is sent what pymavlink cannot pack."""
        mav = self.mav
        msgs = [] if row is None else [self._setpoint_message(np.asarray(row), yaw_ned)]
        if grant is not None:
            msg = self._m_grant if self._v2 else self.mav.command_long_encode(
                0, 0, CMD_LOCKSTEP_GRANT, 0, 0, 0, 0, 0, 0, 0, 0)
            msg.target_system, msg.target_component = self.sysid, self.compid
            msg.param1 = float(grant.n_ticks)
            msg.param2, msg.param3 = float(grant.end % END_SPLIT), float(grant.end // END_SPLIT)
            msgs.append(msg)
        seq, data = mav.seq, b""
        try:
            for k, msg in enumerate(msgs):
                mav.seq = (seq + k) % 256
                data += msg.pack(mav)
        finally:
            mav.seq = seq
        mav.seq = (seq + len(msgs)) % 256
        self._write(data)
        mav.total_packets_sent += len(msgs)
        mav.total_bytes_sent += len(data)
        if mav.send_callback is not None:
            for msg in msgs:
                mav.send_callback(msg, *mav.send_callback_args, **mav.send_callback_kwargs)

    def _write(self, data: bytes) -> None:
        """``mav.file.write(data)``; a UDP server link with one client (the usual ``udpin``
        of one vehicle) sends straight to it, as pymavlink's ``mavudp.write`` then does
        (errors dropped the same way), without its per-client bookkeeping."""
        conn = self.conn
        if self.udp and conn.udp_server and len(conn.clients) == 1:
            for address in conn.clients:
                with contextlib.suppress(OSError):
                    conn.port.sendto(data, address)
        else:
            self.mav.file.write(data)

    def grant_answered(self) -> bool:
        """Whether the ACK that finishes the grant in flight has been read: a refusal, or
        ACCEPTED with ``result_param2 == T & 0x7FFFFFFF`` (any, for a relative grant).
        Other ACKs are dropped (e.g. the answer to an earlier grant's resend)."""
        g, acks = self.pending, self._acks
        for ack in acks:
            if ack[0] != CMD_LOCKSTEP_GRANT or ack[1] == m.MAV_RESULT_IN_PROGRESS:
                continue
            if ack[1] != m.MAV_RESULT_ACCEPTED or not g.end or ack[3] == g.end & TICKS_MASK:
                g.ack = ack
                break
        acks.clear()
        return g.ack is not None

    def finish_grant(self) -> int:
        """Close the answered grant: the vehicle's tick count, or raise if it was refused."""
        g = self.pending
        self.pending = None
        self._check_result(CMD_LOCKSTEP_GRANT, g.ack[1])
        self.ticks = g.end or g.ack[3]
        return self.ticks

    def abandon_grant(self) -> None:
        """Forget an unanswered grant (the link takes new grants); the vehicle may or may
        not have run it, so its tick count is unknown."""
        self.pending = None
        self.ticks = None
