"""The traffic a station plans on one vehicle's link, each way, against the link's budget.

A telemetry radio (a 57,600-baud SiK pair carries about 5.7 kB/s each way) is narrower than
the station's loopback plan. The scenario's ``link`` section (:class:`gcs.sim.scenario.
LinkConfig`) sets the rates the station uses on every link: telemetry (LOCAL_POSITION_NED and
ATTITUDE) at ``telemetry_hz``, setpoints at ``setpoint_hz``, and a ``budget_bytes_s`` per
direction. :func:`plan` is the arithmetic of what that puts on the wire per vehicle (MAVLink 2
frames at full payload length: an upper bound, the wire trims trailing zero bytes), and
:func:`budget_line` the one line a station says at start-up when a direction exceeds the
budget. Commands, their ACKs and STATUSTEXTs come on top (start-up and events, not the
steady stream); lockstep grants are counted (one COMMAND_LONG per outer tick and its ACK).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as m

MAVLINK2_OVERHEAD = 12  #: MAVLink 2 header (10) and checksum (2) [bytes]
SIGNATURE_BYTES = 13  #: MAVLink 2 signature (link id, timestamp, signature) [bytes]
HEARTBEAT_HZ = 1.0  #: every vehicle's HEARTBEAT, and the realtime station's own [Hz]
#: the scenario overrides of a 57,600-baud radio per vehicle (docs/ground-station.md): half
#: its 5.7 kB/s planned each way (the rest: command retries, STATUSTEXTs, bursts of loss, the
#: radio's own error correction), telemetry and setpoints at 25 Hz
RADIO_57600 = ("link.budget_bytes_s=2850", "link.telemetry_hz=25", "link.setpoint_hz=25")


def frame_bytes(message: type, signed: bool = False) -> int:
    """Bytes of one MAVLink 2 frame of the message class ``message`` at full length."""
    return message.unpacker.size + MAVLINK2_OVERHEAD + (SIGNATURE_BYTES if signed else 0)


@dataclass(frozen=True)
class LinkPlan:
    """The steady traffic on one vehicle's link [bytes/s], per message, each way."""

    up: dict[str, float]  #: station -> vehicle
    down: dict[str, float]  #: vehicle -> station

    @property
    def up_bytes_s(self) -> float:
        return sum(self.up.values())

    @property
    def down_bytes_s(self) -> float:
        return sum(self.down.values())


def plan(outer_hz: float, telemetry_hz: float, setpoint_hz: float, lockstep: bool,
         signed: bool) -> LinkPlan:
    """What one vehicle's link carries per second (module docstring): setpoints at
    ``setpoint_hz``, lockstep grants at ``outer_hz`` (their ACKs back), the station's HEARTBEAT
    (realtime) up; the vehicle's HEARTBEAT, LOCAL_POSITION_NED and ATTITUDE at
    ``telemetry_hz`` down; ``signed``: every frame carries a signature."""
    def frame(message: type) -> int:
        return frame_bytes(message, signed)

    up = {"SET_POSITION_TARGET_LOCAL_NED":
          setpoint_hz * frame(m.MAVLink_set_position_target_local_ned_message)}
    down = {"HEARTBEAT": HEARTBEAT_HZ * frame(m.MAVLink_heartbeat_message),
            "LOCAL_POSITION_NED": telemetry_hz * frame(m.MAVLink_local_position_ned_message),
            "ATTITUDE": telemetry_hz * frame(m.MAVLink_attitude_message)}
    if lockstep:
        up["COMMAND_LONG (grant)"] = outer_hz * frame(m.MAVLink_command_long_message)
        down["COMMAND_ACK (grant)"] = outer_hz * frame(m.MAVLink_command_ack_message)
    else:
        up["HEARTBEAT"] = HEARTBEAT_HZ * frame(m.MAVLink_heartbeat_message)
    return LinkPlan(up, down)


def scenario_plan(scenario, lockstep: bool, signed: bool) -> LinkPlan:
    """:func:`plan` of a :class:`gcs.sim.scenario.Scenario`'s rates."""
    link = scenario.link
    return plan(scenario.outer_hz, link.rate_of("telemetry_hz", scenario.outer_hz),
                link.rate_of("setpoint_hz", scenario.outer_hz), lockstep, signed)


def budget_line(scenario, lockstep: bool, signed: bool) -> str | None:
    """One line naming the planned bytes/s, the budget and the keys to change when a
    direction of :func:`scenario_plan` exceeds ``link.budget_bytes_s``; None when it fits
    (or no budget is set)."""
    budget = scenario.link.budget_bytes_s
    if budget is None:
        return None
    p = scenario_plan(scenario, lockstep, signed)
    over = [(way, got) for way, got in (("up", p.up_bytes_s), ("down", p.down_bytes_s))
            if got > budget]
    if not over:
        return None
    ways = ", ".join(f"{way} {got:.0f} B/s" for way, got in over)
    return (f"link: the planned traffic per vehicle exceeds link.budget_bytes_s={budget:g} "
            f"({ways}); lower link.setpoint_hz (up) or link.telemetry_hz (down)")


def say_budget(scenario, lockstep: bool, signed: bool) -> None:
    """:func:`budget_line` on stderr, if there is one."""
    line = budget_line(scenario, lockstep, signed)
    if line is not None:
        print(line, file=sys.stderr, flush=True)
