"""What a start-up of vehicles and a station is asked for: one frozen record, built once from
the command line (:meth:`Options.from_args`) and read by every layer below it."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

from common.flags import check_positive
from common.launch import GCS_PORT
from gcs.bus.codec import DEFAULT_SWARM
from gcs.station.watch import LOCKSTEP_LOST_AFTER_S, LOST_AFTER_S

if TYPE_CHECKING:
    import zenoh


@dataclass(frozen=True)
class Options:
    """The clock, the vehicles' processes and the station of ``qswarm run``, ``gcs`` and
    ``vehicles``; a field is named as the flag's ``dest`` that sets it."""

    clock: str = "lockstep"  #: lockstep or realtime (:data:`common.flags.CLOCKS`)
    speed: float = 1.0  #: realtime speed factor
    # -- the vehicle processes (gcs.station.launcher.start_vehicles)
    log_dir: Path | None = None  #: their tlogs and stats
    scheduling: str | None = None  #: gcs.station.scheduling (None: its default)
    idle_cpus: str | None = None
    allow_commands_from: tuple[str, ...] = ()  #: senders besides the station
    gcs_port: int = GCS_PORT  #: every vehicle's ground-control link goes there (qswarm run)
    # -- the station
    swarm: str = DEFAULT_SWARM  #: the bus key prefix
    bus_config: zenoh.Config | None = None  #: None: gcs.bus.zenoh_config()
    leader_policy: str = "continue"  #: gcs.station.membership.LEADER_POLICIES
    lost_after_s: float = LOST_AFTER_S
    lockstep_lost_after_s: float = LOCKSTEP_LOST_AFTER_S
    signing_key: str | Path | None = None  #: the swarm's key file
    signed: bool = True  #: qswarm run without a key file: one made for the run

    def __post_init__(self) -> None:
        check_positive("--speed", self.speed)
        check_positive("--lost-after", self.lost_after_s)
        check_positive("--lockstep-lost-after", self.lockstep_lost_after_s)

    @property
    def lockstep(self) -> bool:
        return self.clock == "lockstep"

    @classmethod
    def from_args(cls, args: argparse.Namespace, **more) -> Options:
        """The record of the flags ``args`` has (the others at their defaults), then
        ``more``."""
        values = {f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)}
        values["allow_commands_from"] = tuple(values.get("allow_commands_from", ()))
        if hasattr(args, "zenoh_mode"):
            from gcs.bus import zenoh_config_from_args

            values["bus_config"] = zenoh_config_from_args(args)
        return cls(**values | more)


DEFAULTS = Options()  #: every field at its default (the flags' defaults)
