"""What can go wrong talking to a vehicle, and the names that say so."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from common.mavlink.constants import CMD_LOCKSTEP_GRANT, HELD_BY

RESULT_NAMES = {k: v.name for k, v in mavlink.enums["MAV_RESULT"].items()}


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


class VehicleHeldError(LinkError):
    """The vehicle answers another station: a command DENIED with the STATUSTEXT that names
    the station holding it (:data:`common.mavlink.constants.HELD_BY`; docs/safety.md "One
    station per vehicle"). One line, exit 2 (:mod:`gcs.cli.main`): a second station on the
    same vehicle is a layout error, never retried."""

    @staticmethod
    def of(sysid: int, result: int, texts: list[str]) -> VehicleHeldError | None:
        """The error for a result ``result`` of vehicle ``sysid`` with the STATUSTEXTs
        ``texts`` that followed it, None if it does not say the vehicle is held."""
        if result != mavlink.MAV_RESULT_DENIED:
            return None
        held = next((t for t in texts if t.startswith(HELD_BY)), None)
        if held is None:
            return None
        return VehicleHeldError(f"vehicle {sysid} answers another station: it is {held} "
                                "(a second station on the same vehicle?)")


def command_name(command: int) -> str:
    """``MAV_CMD_...`` name of a command id (or the lockstep grant / the number)."""
    if command == CMD_LOCKSTEP_GRANT:
        return "LOCKSTEP_GRANT(31010)"
    entry = mavlink.enums["MAV_CMD"].get(command)
    return f"{entry.name}({command})" if entry else f"command {command}"
