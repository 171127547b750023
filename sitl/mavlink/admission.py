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
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

m = mavlink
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
                 allowed: list[tuple[int, int] | None] = ()) -> None:
        self.everyone = station is None or None in allowed
        self.station = station
        self._allowed = {s for s in [station, *allowed] if s is not None}
        self.refused = 0  #: commands and setpoints refused (another sender)
        self.refused_from: dict[tuple[int, int], int] = {}

    def allows(self, src: int, comp: int) -> bool:
        """Whether sender ``src``:``comp`` may command the vehicle."""
        if self.everyone:
            return True
        allowed = self._allowed
        return (src, comp) in allowed or (src, -1) in allowed

    def command_is_read_only(self, command: int) -> bool:
        return command in READ_ONLY_COMMANDS

    def refuse(self, src: int, comp: int) -> None:
        """Count one refused message of ``src``:``comp``."""
        self.refused += 1
        self.refused_from[(src, comp)] = self.refused_from.get((src, comp), 0) + 1
