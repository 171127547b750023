"""Bringing real vehicles up, and leaving them safe: what happens around the mission.

* :func:`wait_ready`: every vehicle reports that it can arm (:mod:`gcs.mavlink.readiness`:
  pre-arm checks, GPS fix, ArduPilot's EKF, its origin and position known), with one
  progress line per vehicle when its state changes (at most every :data:`SAY_EVERY_S`), and
  a one-line :class:`gcs.mavlink.errors.LinkError` naming the vehicle and the autopilot's own
  reason when it gives up;
* :func:`check_starts`: every vehicle stands where the scenario says (:func:`at_start`: within
  the scenario's ``start_tolerance_m``), in the scenario frame (its own origin mapped,
  :mod:`gcs.mavlink.state`);
* :func:`start_vehicle`: arm (retried while the autopilot refuses: its reasons said) and hand
  the vehicle to the setpoint stream, per flavour. ArduPilot: GUIDED, arm, NAV_TAKEOFF and
  wait for the climb (a position target sent earlier cancels the take-off); PX4 and ours:
  the first setpoints, arm, OFFBOARD (they take off from the ground in OFFBOARD), done only
  once the heartbeat says armed in OFFBOARD (:func:`hand_over`);
* :func:`make_safe`: on any exit, a vehicle that flew is left in a safe mode: ``hold``
  (PX4 AUTO.LOITER, ArduPilot BRAKE), ``loiter`` (PX4 AUTO.LOITER, ArduPilot LOITER) or
  ``land`` (PX4 NAV_LAND, ArduPilot LAND); it never raises, it says what it did.

The functions use a link's public surface (:class:`gcs.mavlink.client.VehicleLink`).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import sys
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np
from pymavlink.dialects.v20 import common as m

from common.mavlink.constants import APM_BRAKE, APM_GUIDED, APM_LOITER, PX4_HOLD, PX4_OFFBOARD
from gcs.mavlink.errors import CommandRejectedError, LinkError, LinkTimeoutError
from gcs.mavlink.state import Flavour

READY_TIMEOUT_S = 180.0  #: give up waiting for a vehicle that cannot arm after this [s]
ARM_TIMEOUT_S = 60.0  #: keep retrying a refused arm this long [s]
TAKEOFF_TIMEOUT_S = 60.0  #: ArduPilot: the take-off climb must end within this [s]
ARMED_WITHIN_S = 3.0  #: an accepted arm shows in the heartbeat within this [s]
#: PX4 and ours: the heartbeat says armed in OFFBOARD within this, retries included [s]
OFFBOARD_WITHIN_S = 20.0
OFFBOARD_ATTEMPT_S = 2.0  #: ... each attempt waits this long for such a heartbeat [s]
REQUEST_EVERY_S = 1.0  #: ask again for the self-report this often [s]
SAY_EVERY_S = 5.0  #: a waiting vehicle's progress line at most this often when unchanged [s]
HOME_FALLBACK_S = 3.0  #: no GPS_GLOBAL_ORIGIN this long after HOME_POSITION: use home's [s]
SAFE_MODES = ("hold", "loiter", "land")
#: the messages a waiting vehicle is asked for (ArduPilot also: EKF_STATUS_REPORT, 193)
_ASKED = (m.MAVLINK_MSG_ID_SYS_STATUS, m.MAVLINK_MSG_ID_GPS_RAW_INT)
_EKF_STATUS = 193

Say = Callable[[str], None]
KeepAlive = Callable[[], None] | None  #: called while a start-up step waits


def say_stderr(line: str) -> None:
    """The default progress output: one line on stderr."""
    print(line, file=sys.stderr, flush=True)


def name(link) -> str:
    """``vehicle N (flavour)`` for the lines said about ``link``."""
    return f"vehicle {link.sysid} ({link.flavour.value})"


def _position_known(link) -> bool:
    return all(math.isfinite(v) for v in link.kinematics()[0])


def _ask(link) -> None:
    """Ask for the messages that say whether the vehicle can arm (no ACK waited for)."""
    for msg_id in _ASKED:
        link.request(msg_id)
    if link.flavour == Flavour.ARDUPILOT:
        link.request(_EKF_STATUS)
    if not link.offset_known:
        link.request(m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
        link.request(m.MAVLINK_MSG_ID_HOME_POSITION)
    if not _position_known(link):  # (a lockstep vehicle sends it only when asked or granted)
        link.request(m.MAVLINK_MSG_ID_LOCAL_POSITION_NED)


def blockers(link) -> list[str]:
    """What keeps ``link``'s vehicle from arming now (empty: nothing)."""
    return link.readiness.blockers(origin_known=link.offset_known,
                                   position_known=_position_known(link),
                                   ardupilot=link.flavour == Flavour.ARDUPILOT)


def wait_ready(links: Sequence, timeout: float = READY_TIMEOUT_S,
               say: Say = say_stderr) -> None:
    """Wait until every vehicle of ``links`` can arm (module docstring). Raises
    :class:`LinkError` naming the first vehicle still not ready at ``timeout``."""
    start = time.monotonic()
    waiting = list(links)
    said: dict[int, tuple[str, float]] = {}
    asked = dict.fromkeys(range(len(links)), -math.inf)
    first_home: dict[int, float] = {}
    while waiting:
        now = time.monotonic()
        for link in list(waiting):
            k = links.index(link)
            if now - asked[k] >= REQUEST_EVERY_S:
                _ask(link)
                asked[k] = now
            if not link.offset_known and link.home is not None:
                first_home.setdefault(k, now)
                if now - first_home[k] >= HOME_FALLBACK_S:
                    link.use_home_origin()
            why = blockers(link)
            if not why:
                say(f"{name(link)}: ready to arm after {now - start:.1f} s")
                waiting.remove(link)
                continue
            reason = link.readiness.reason()
            line = ", ".join(why) + (f"; it says: {reason}" if reason else "")
            last = said.get(k)
            if last is None or last[0] != line or now - last[1] >= SAY_EVERY_S:
                say(f"{name(link)}: waiting ({now - start:.0f} s): {line}")
                said[k] = (line, now)
            if now - start >= timeout:
                raise LinkError(f"{name(link)} not ready to arm after {timeout:g} s: "
                                f"{reason or ', '.join(why)}")
        for link in waiting:
            link.poll(0.05 / max(1, len(waiting)))


def start_miss(link, start) -> float:
    """How far ``link``'s vehicle stands from ``start`` [m; scenario ENU] (NaN: unknown)."""
    pos = np.array(link.kinematics()[0])
    return float(np.linalg.norm(pos - np.asarray(start, np.float64)))


def at_start(link, start, tolerance_m: float) -> bool:
    """Whether ``link``'s vehicle stands within ``tolerance_m`` of ``start`` [m; scenario
    ENU]: the one rule for a vehicle on the ground (the start check, the take-over survey)."""
    return start_miss(link, start) <= tolerance_m


def check_starts(links: Sequence, starts: Sequence, tolerance_m: float) -> None:
    """Raise :class:`LinkError` naming every vehicle not :func:`at_start` ``starts[k]``
    [m; scenario ENU], with where it stands."""
    wrong = []
    for link, start in zip(links, starts, strict=True):
        if not at_start(link, start, tolerance_m):
            at = ", ".join(f"{v:.1f}" for v in link.kinematics()[0])
            want = ", ".join(f"{v:g}" for v in start)
            wrong.append(f"vehicle {link.sysid} stands at ({at}), "
                         f"{start_miss(link, start):.1f} m from its start ({want})")
    if wrong:
        raise LinkError("; ".join(wrong) + f" in the scenario frame (tolerance "
                        f"{tolerance_m:g} m): check each vehicle's home/origin (one that "
                        "landed there after a mission flies from where it stands with --rearm)")


def arm(link, timeout: float = ARM_TIMEOUT_S, say: Say = say_stderr,
        confirm: bool = False) -> None:
    """Arm, retrying once a second while the autopilot refuses (its reason said once per
    change); :class:`LinkError` with the last reason after ``timeout``. ``confirm``: also
    wait until its heartbeat says armed (what follows reads :attr:`armed`; a lockstep
    vehicle sends no heartbeat between grants, so ours are not asked to)."""
    end = time.monotonic() + timeout
    last = None
    while True:
        try:
            link.arm()
            if not confirm or _until(link, lambda: link.armed, ARMED_WITHIN_S):
                return
            reason = link.readiness.reason() or "accepted, but its heartbeat says disarmed"
        except CommandRejectedError as exc:
            reason = exc.text or link.readiness.reason() or str(exc)
        except LinkTimeoutError as exc:
            reason = str(exc)
        if time.monotonic() >= end:
            raise LinkError(f"{name(link)} could not arm within {timeout:g} s: {reason}")
        if reason != last:
            say(f"{name(link)}: arming refused ({reason}); retrying")
            last = reason
        _until(link, lambda: False, 1.0)


def _until(link, done, timeout: float) -> bool:
    """Read ``link`` until ``done()`` or ``timeout`` s (its ``on_wait`` called between
    reads, :func:`keeping_alive`); ``done()``."""
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() >= end:
            return False
        link.poll(min(0.05, max(0.0, end - time.monotonic())))
        if link.on_wait is not None:
            link.on_wait()
    return True


def take_off_ardupilot(link, climb_m: float, timeout: float = TAKEOFF_TIMEOUT_S,
                       say: Say = say_stderr) -> None:
    """ArduPilot Copter: GUIDED, arm, NAV_TAKEOFF to ``climb_m`` above home, then wait until
    it is within 10 % (at most 0.3 m) of that height; :class:`LinkError` if it disarms or does
    not get there within ``timeout``."""
    link.set_mode(APM_GUIDED)
    if not link.armed:
        arm(link, say=say, confirm=True)
    nan = math.nan
    link.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, climb_m)
    ground = link.kinematics()[0][2]
    need = climb_m - min(0.3, 0.1 * climb_m)
    end = time.monotonic() + timeout
    while True:
        height = link.kinematics()[0][2] - ground
        if height >= need:
            return
        if not link.armed:
            raise LinkError(f"{name(link)}: take-off failed, it disarmed "
                            f"({link.readiness.reason() or 'no reason given'})")
        if time.monotonic() >= end:
            raise LinkError(f"{name(link)}: take-off did not reach {climb_m:g} m within "
                            f"{timeout:g} s (at {height:.1f} m)")
        _until(link, lambda: False, 0.1)


@contextlib.contextmanager
def keeping_alive(link, keep_alive: KeepAlive) -> Iterator[None]:
    """While inside, every wait on ``link`` calls ``keep_alive`` at least every 0.1 s (it is
    the link's ``on_wait``: the waits for a command's ACK, an arm, a climb). A lost command or
    ACK costs an attempt of 0.5 s, longer than PX4's offboard loss time at a few times real
    time."""
    before = link.on_wait
    link.on_wait = keep_alive
    try:
        yield
    finally:
        link.on_wait = before


def start_vehicle(link, takeoff_enu, climb_m: float, yaw_enu: float,
                  say: Say = say_stderr, keep_alive: KeepAlive = None) -> None:
    """Arm ``link``'s vehicle and hand it to the setpoint stream aimed at its take-off point
    ``takeoff_enu`` [m; scenario ENU], ``climb_m`` above its start (module docstring);
    ``keep_alive`` is called while it waits (:func:`keeping_alive`)."""
    with keeping_alive(link, keep_alive):
        if link.flavour == Flavour.ARDUPILOT:
            take_off_ardupilot(link, climb_m, say=say)
        else:
            link.send_setpoint(takeoff_enu, np.zeros(3), yaw_enu)
            arm(link, say=say)
        link.send_setpoint(takeoff_enu, np.zeros(3), yaw_enu)
        hand_over(link, say=say)


def hand_over(link, timeout: float = OFFBOARD_WITHIN_S, say: Say = say_stderr) -> None:
    """Hand ``link``'s vehicle to the setpoint stream (:meth:`start_offboard`; send a setpoint
    first). ArduPilot: GUIDED. PX4 and ours: done only once a heartbeat says armed in OFFBOARD
    (custom_mode main mode 6; asked for every :data:`REQUEST_EVERY_S` / 2, a lockstep vehicle
    sends it on its sim-time schedule only). An ACCEPTED mode change is not enough: a PX4
    whose arm was refused at first and went through late can be found in AUTO.LOITER. While
    no such heartbeat comes within :data:`OFFBOARD_ATTEMPT_S` of a mode change (or the mode
    change is refused), the vehicle is armed again if its heartbeat says disarmed and switched
    to OFFBOARD again, its last setpoint streaming all the while (the link's ``on_wait``,
    :func:`keeping_alive`: PX4 takes OFFBOARD only with a live stream); :class:`LinkError`
    naming the last reason after ``timeout``."""
    if link.flavour == Flavour.ARDUPILOT:
        link.start_offboard()
        return
    end = time.monotonic() + timeout
    said = None
    for attempt in itertools.count():
        try:
            if attempt and not link.armed:
                link.arm()
            link.start_offboard()
        except (CommandRejectedError, LinkTimeoutError) as exc:
            why = str(exc)
            _until(link, lambda: False, min(1.0, max(0.0, end - time.monotonic())))
        else:
            if _offboard_within(link, min(end, time.monotonic() + OFFBOARD_ATTEMPT_S)):
                return
            why = (f"its heartbeat says {'armed' if link.armed else 'disarmed'} in "
                   f"{link.mode_name}")
        if time.monotonic() >= end:
            raise LinkError(f"{name(link)} not armed in OFFBOARD within {timeout:g} s: {why}")
        if why != said:
            say(f"{name(link)}: not armed in OFFBOARD ({why}); retrying")
            said = why


def _offboard_within(link, deadline: float) -> bool:
    """Ask for heartbeats until one says armed in OFFBOARD or ``deadline``; whether one did."""
    while True:
        link.request(m.MAVLINK_MSG_ID_HEARTBEAT)
        left = deadline - time.monotonic()
        if _until(link, lambda: link.armed and link.mode == PX4_OFFBOARD,
                  min(REQUEST_EVERY_S / 2, max(0.0, left))):
            return True
        if left <= REQUEST_EVERY_S / 2:
            return False


def make_safe(link, mode: str = "hold", timeout: float = 2.0) -> str:
    """Leave ``link``'s vehicle in the safe ``mode`` (:data:`SAFE_MODES`) if it is armed;
    returns what was done, in words (never raises)."""
    link.watch_state.stop()  # (the station's own mode change is no foreign one)
    if mode not in SAFE_MODES:
        return f"unknown safe mode {mode!r}: left as it is"
    if link.dead:
        return "connection lost: left to its own failsafe"
    if link.held_elsewhere:
        return "held by another station: left to it"
    if not link.armed:
        return "disarmed: nothing to do"
    ardupilot = link.flavour == Flavour.ARDUPILOT
    try:
        if mode == "land":
            link.land(timeout=timeout)
        elif ardupilot:
            link.set_mode(APM_BRAKE if mode == "hold" else APM_LOITER, timeout=timeout)
        else:
            link.set_mode(PX4_HOLD, timeout=timeout)
    except LinkError as exc:
        return f"could not switch it to {mode}: {exc}"
    if mode == "land":
        return "landing"
    return f"left in {mode} ({link.mode_name_of(link.commanded_mode)})"


def leave_safe(links: Sequence, mode: str = "hold", say: Say = say_stderr) -> dict[int, str]:
    """:func:`make_safe` of every link, one line said each; ``{sysid: what was done}``."""
    done = {}
    for link in links:
        done[link.sysid] = make_safe(link, mode)
        say(f"{name(link)}: {done[link.sysid]}")
    return done

