"""The neighbour-state bus over Eclipse Zenoh: the record (:mod:`gcs.bus.codec`), the Zenoh
configuration (:mod:`gcs.bus.config`), the bus itself (:mod:`gcs.bus.bus`) and a router
(:mod:`gcs.bus.router`). The names below are the public API."""

from gcs.bus.bus import HISTORY, Bus
from gcs.bus.codec import (
    KINEMATICS,
    STATE_SIZE,
    DecodeError,
    StateFlags,
    VehicleState,
    alive_key,
    state_key,
)
from gcs.bus.config import (
    add_zenoh_arguments,
    open_session,
    zenoh_config,
    zenoh_config_from_args,
    zenoh_message,
)

__all__ = [
    "HISTORY", "KINEMATICS", "STATE_SIZE", "Bus", "DecodeError", "StateFlags", "VehicleState",
    "add_zenoh_arguments", "alive_key", "open_session", "state_key", "zenoh_config",
    "zenoh_config_from_args", "zenoh_message",
]
