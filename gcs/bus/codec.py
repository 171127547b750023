"""The bus's record of one vehicle state: its fields, its 72-byte wire form and its keys.

Key layout (``<swarm>`` matches ``[A-Za-z0-9_-]{1,64}``, ``<sysid>`` is the MAVLink system
id 1..255 in decimal without leading zeros)::

    qswarm/<swarm>/vehicle/<sysid>/state   put: one encoded VehicleState (72 bytes);
                                           a queryable on the same key serves the last one
    qswarm/<swarm>/vehicle/<sysid>/alive   liveliness token, held while the vehicle's
                                           publishing session lives

Encoding (``struct``, little-endian, no padding, 72 bytes, version 1)::

    offset  type     field    unit / meaning
    0       uint8    version  PROTOCOL_VERSION (1)
    1       uint8    sysid    MAVLink system id, 1..255
    2       uint32   seq      publisher's sequence number, strictly increasing
    6       float64  t_s      sim time of the state [s]
    14      3xf64    x,y,z    position, local ENU [m]
    38      3xf64    vx,vy,vz velocity, local ENU [m/s]
    62      float64  yaw      heading, ENU (0 = East, counter-clockwise positive) [rad]
    70      uint16   flags    StateFlags bits (armed, in air, offboard, formation, lost)

Float64 throughout so that a multi-process run feeds the outer loop bit-identical inputs to
the in-process engine.
"""

from __future__ import annotations

import enum
import re
import struct
from typing import NamedTuple

PROTOCOL_VERSION = 1
WIRE = struct.Struct("<BBIddddddddH")
#: Size of one encoded state [bytes].
STATE_SIZE = WIRE.size
_SWARM_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")


class StateFlags(enum.IntFlag):
    """Status bits of a vehicle state."""

    NONE = 0
    ARMED = 1
    IN_AIR = 2
    OFFBOARD = 4
    FORMATION = 8  #: the vehicle's outer loop is past take-off (gcs.guidance.outer_loop.FORMATION)
    #: the owner declares the vehicle lost from this state's tick on (its last known state)
    LOST = 16


KNOWN_FLAGS = int(
    StateFlags.ARMED | StateFlags.IN_AIR | StateFlags.OFFBOARD | StateFlags.FORMATION
    | StateFlags.LOST
)


class DecodeError(ValueError):
    """A payload is not a valid encoded :class:`VehicleState`."""


def check_sysid(sysid: int) -> int:
    """Return ``sysid`` if it is a MAVLink system id (1..255), else raise ValueError."""
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
        raise ValueError(f"a system id is an integer 1..255, got {sysid!r}")
    return sysid


#: the swarm id when none is given (``--swarm``, :class:`gcs.bus.bus.Bus`)
DEFAULT_SWARM = "qswarm"


def check_swarm(swarm: str) -> str:
    """Return ``swarm`` if it is a valid swarm id (``[A-Za-z0-9_-]{1,64}``), else ValueError."""
    if not isinstance(swarm, str) or not _SWARM_RE.fullmatch(swarm):
        raise ValueError(f"a swarm id is 1-64 characters of A-Z a-z 0-9 _ -, got {swarm!r}")
    return swarm


def state_key(swarm: str, sysid: int) -> str:
    """Key expression of vehicle ``sysid``'s state."""
    return f"qswarm/{check_swarm(swarm)}/vehicle/{check_sysid(sysid)}/state"


def alive_key(swarm: str, sysid: int) -> str:
    """Key expression of vehicle ``sysid``'s liveliness token."""
    return f"qswarm/{check_swarm(swarm)}/vehicle/{check_sysid(sysid)}/alive"


class _StateFields(NamedTuple):
    sysid: int  #: MAVLink system id, 1..255
    seq: int  #: publisher's sequence number, 0..2**32-1, strictly increasing
    t_s: float  #: sim time [s]
    x_m: float  #: position East [m]
    y_m: float  #: position North [m]
    z_m: float  #: position Up [m]
    vx_mps: float  #: velocity East [m/s]
    vy_mps: float  #: velocity North [m/s]
    vz_mps: float  #: velocity Up [m/s]
    yaw_rad: float  #: heading, 0 = East, counter-clockwise positive [rad]
    flags: StateFlags = StateFlags.NONE  #: armed / in air / offboard


class VehicleState(_StateFields):
    """One vehicle's state as shared on the bus (local ENU frame, SI units): an immutable
    named tuple of the fields above, checked when built (a tuple, so that the station's
    per-tick path builds and reads it cheaply: :meth:`checked`, :data:`KINEMATICS`)."""

    __slots__ = ()

    def __new__(cls, sysid: int, seq: int, t_s: float, x_m: float, y_m: float, z_m: float,
                vx_mps: float, vy_mps: float, vz_mps: float, yaw_rad: float,
                flags: StateFlags = StateFlags.NONE) -> VehicleState:
        check_sysid(sysid)
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise ValueError(f"seq is an integer, got {seq!r}")
        if not 0 <= seq < 2**32:
            raise ValueError(f"seq is 0..2**32-1, got {seq}")
        if int(flags) & ~KNOWN_FLAGS:
            raise ValueError(f"unknown flag bits {int(flags):#x}")
        return tuple.__new__(cls, (sysid, seq, t_s, x_m, y_m, z_m, vx_mps, vy_mps, vz_mps,
                                   yaw_rad, flags))

    def encode(self) -> bytes:
        """The 72-byte wire form (see the module docstring)."""
        return WIRE.pack(PROTOCOL_VERSION, *self)

    @classmethod
    def checked(cls, sysid: int, seq: int, t_s: float, x_m: float, y_m: float, z_m: float,
                vx_mps: float, vy_mps: float, vz_mps: float, yaw_rad: float,
                flags: int) -> VehicleState:
        """A state of fields the caller has already checked as the constructor does
        (:meth:`Bus.publish_values`), built without checking them again."""
        return tuple.__new__(cls, (sysid, seq, t_s, x_m, y_m, z_m, vx_mps, vy_mps, vz_mps,
                                   yaw_rad, _FLAGS[flags]))

    @classmethod
    def decode(cls, data: bytes) -> VehicleState:
        """Parse the wire form; raise :class:`DecodeError` on a wrong length or version."""
        if len(data) != STATE_SIZE:
            raise DecodeError(f"state payload is {STATE_SIZE} bytes, got {len(data)}")
        version, *fields, flags = WIRE.unpack(data)
        if version != PROTOCOL_VERSION:
            raise DecodeError(
                f"state encoding version {version} (this build reads {PROTOCOL_VERSION})"
            )
        try:
            return cls(*fields, StateFlags(flags))
        except ValueError as exc:
            raise DecodeError(f"invalid state: {exc}") from None


#: The slice of a :class:`VehicleState` that holds position, velocity and heading.
KINEMATICS = slice(3, 10)
_FLAGS = {bits: StateFlags(bits) for bits in range(KNOWN_FLAGS + 1) if not bits & ~KNOWN_FLAGS}
