"""Who may command the vehicle: its own station, and whoever the operator allows.

A vehicle started for a station (``qswarm sitl --station SYSID:COMPID``; the launchers pass the
ground station's 245:190) takes what changes its state (the :data:`COMMANDING` messages, and
COMMAND_LONG / COMMAND_INT other than the :data:`READ_ONLY_COMMANDS`) only from that sender and
from the ones ``--allow-commands-from SYSID[:COMPID]`` names (``any``: everyone). Anything else
from another sender is refused and counted: a command gets a COMMAND_ACK with
MAV_RESULT_DENIED, the rest is dropped; one throttled STATUSTEXT says so. Requests that only
read (heartbeats, parameter and mission downloads, message requests, time sync) are served to
everyone, so a ground station such as QGroundControl still sees and lists every vehicle.
Without ``--station`` every sender is allowed (a plain PX4-like SITL).

**One station per vehicle.** The station's ids do not tell two stations apart (every
``qswarm gcs`` is 245:190, with the same signing key where the key is shared), their addresses
do. The vehicle's *holder* is the sender address (host, port) of the station whose command or
setpoint it obeyed last (:meth:`Admission.hold`). While it holds the vehicle, what changes the
vehicle's state and comes with the station's ids from any other address is refused and counted
(:attr:`Admission.held_refused`): a command gets MAV_RESULT_DENIED and a STATUSTEXT
``held by station SYSID:COMPID at HOST:PORT`` (:data:`common.mavlink.constants.HELD_BY`; at most
once per :data:`TELL_EVERY_S` per address), sent to that address. The hold lasts while the
holder's commands and setpoints keep coming at most ``hold_s`` apart (realtime:
:data:`HOLD_S` of wall time); a lockstep vehicle (``hold_s`` None) stays held however long
its holder is silent: its time moves only on the holder's grants, and a slow station is
waited for. A station restarted on the same port (a killed station's take-over in place) is
the same holder. Operators (``--allow-commands-from``) are not stations: their rules stay the
ones above; with ``any`` nobody is held. A TCP link's sender has no address here (None): it
is one peer, never refused for it.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.constants import HELD_BY

m = mavlink
#: Realtime: a holder whose commands and setpoints stopped this long ago lets another station
#: take the vehicle [s of wall time] (a realtime station streams setpoints at its outer rate).
HOLD_S = 3.0
#: The STATUSTEXT naming the holder goes to one refused address at most this often [s].
TELL_EVERY_S = 1.0
Address = tuple  #: a sender's socket address: (host, port) for IPv4
#: messages that change the vehicle's state (besides commands)
COMMANDING = frozenset({
    "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
    "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT", "SETUP_SIGNING", "SET_HOME_POSITION",
})
#: commands that only ask for information or change what is streamed
READ_ONLY_COMMANDS = frozenset({
    m.MAV_CMD_REQUEST_MESSAGE, m.MAV_CMD_SET_MESSAGE_INTERVAL,
    m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, m.MAV_CMD_REQUEST_PROTOCOL_VERSION,
    m.MAV_CMD_GET_HOME_POSITION,
})


def parse_sender(text: str) -> tuple[int, int] | None:
    """``SYSID[:COMPID]`` (component -1: any) or ``any`` (None); ValueError if neither."""
    if text == "any":
        return None
    sysid, _, comp = text.partition(":")
    ids = (int(sysid), int(comp) if comp else -1)
    if not 1 <= ids[0] <= 255 or not -1 <= ids[1] <= 255:
        raise ValueError(f"a sender is SYSID[:COMPID] (1..255, 0..255) or any, got {text!r}")
    return ids


class Admission:
    """The senders allowed to command the vehicle (module docstring); ``station`` None and
    no ``allowed``: everyone."""

    def __init__(self, station: tuple[int, int] | None = None,
                 allowed: list[tuple[int, int] | None] = (),
                 hold_s: float | None = HOLD_S) -> None:
        self.everyone = station is None or None in allowed
        self.station = station
        self._allowed = {s for s in [station, *allowed] if s is not None}
        self.refused = 0  #: commands and setpoints refused (another sender)
        self.refused_from: dict[tuple[int, int], int] = {}
        self.hold_s = hold_s  #: how long a silent holder keeps the vehicle [s]; None: always
        self.holder: Address | None = None  #: the holding station's address (None: nobody)
        self.holder_ids = (0, 0)  #: its system and component id
        self.heard = -math.inf  #: ``time.monotonic()`` of its latest command or setpoint
        self.held_refused = 0  #: commands and setpoints of the station's ids from elsewhere
        self._told: dict[Address, float] = {}  # address -> when it was last told the holder

    def allows(self, src: int, comp: int) -> bool:
        """Whether sender ``src``:``comp`` may command the vehicle."""
        if self.everyone:
            return True
        allowed = self._allowed
        return (src, comp) in allowed or (src, -1) in allowed

    def command_is_read_only(self, command: int) -> bool:
        return command in READ_ONLY_COMMANDS

    def is_station(self, src: int, comp: int) -> bool:
        """Whether ``src``:``comp`` are the ``--station`` ids (not an operator's)."""
        station = self.station
        return station is not None and src == station[0] and station[1] in (comp, -1)

    def holds(self, sender: Address | None, now: float) -> bool:
        """Whether ``sender`` holds the vehicle now (the compiled paths serve only it)."""
        return sender is not None and sender == self.holder and not self._lapsed(now)

    def hold(self, sender: Address | None, src: int, comp: int, now: float) -> bool:
        """The station's command or setpoint from ``sender`` at ``time.monotonic()`` ``now``:
        obeyed (True; ``sender`` holds the vehicle from now on) unless another address holds
        it (False: refuse it, :meth:`refuse_held`)."""
        if sender is None:
            return True
        if sender != self.holder and self.holder is not None and not self._lapsed(now):
            return False
        self.holder, self.holder_ids, self.heard = sender, (src, comp), now
        return True

    def _lapsed(self, now: float) -> bool:
        return self.hold_s is not None and now - self.heard > self.hold_s

    def refuse_held(self, sender: Address, now: float) -> str | None:
        """Count one refused message from ``sender`` (another address than the holder's); the
        text that names the holder if ``sender`` is to be told now, else None."""
        self.held_refused += 1
        if now - self._told.get(sender, -math.inf) < TELL_EVERY_S:
            return None
        if len(self._told) > 1024:  # (bounded: an address flood forgets the oldest)
            self._told.clear()
        self._told[sender] = now
        src, comp = self.holder_ids
        return f"{HELD_BY} {src}:{comp} at {self.holder[0]}:{self.holder[1]}"

    def refuse(self, src: int, comp: int) -> None:
        """Count one refused message of ``src``:``comp``."""
        self.refused += 1
        self.refused_from[(src, comp)] = self.refused_from.get((src, comp), 0) + 1
