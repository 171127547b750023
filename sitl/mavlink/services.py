"""What the vehicle's message services (:mod:`sitl.mavlink.commands`,
:mod:`sitl.mavlink.parameters`, :mod:`sitl.mavlink.missions`, :mod:`sitl.mavlink.ftp`) need of
the server: replies on a
link, the vehicle, its ticks. :class:`sitl.mavlink.server.MavlinkServer` provides it; the
services know only this interface.
"""

from __future__ import annotations

from typing import Protocol

from sitl.mavlink.endpoint import Endpoint
from sitl.mavlink.missions import MissionService
from sitl.mavlink.telemetry import Telemetry
from sitl.vehicle.vehicle import Vehicle


class Server(Protocol):
    """The server as the services see it."""

    v: Vehicle  #: the vehicle
    sysid: int  #: our system id
    origin: tuple[float, float, float]  #: the world ENU origin (lat, lon [deg], alt [m])
    lockstep: bool  #: time grants accepted (on :attr:`api`)
    api: Endpoint  #: the API link
    links: tuple[Endpoint, Endpoint]  #: the API and GCS links
    missions: MissionService  #: the mission protocol (uploads in progress)
    telemetry: Telemetry
    grants: int  #: lockstep grants run
    last_grant_wall: float  #: ``perf_counter()`` of the latest grant

    def send(self, ep: Endpoint, msg) -> None:
        """Queue a pymavlink message on ``ep``."""

    def send_all(self, msg) -> None:
        """Queue a pymavlink message on every link."""

    def send_ack(self, ep: Endpoint, command: int, result: int, param2: int, src: int,
                 comp: int) -> None:
        """Queue the COMMAND_ACK of ``command`` to ``src``/``comp`` on ``ep``."""

    def send_telemetry(self, ep: Endpoint, msg_id: int) -> None:
        """Queue the telemetry message ``msg_id`` of now on ``ep``."""

    def statustext(self, severity: int, text: str, throttle: bool = False) -> None:
        """A STATUSTEXT on every link."""

    def flush_vehicle_messages(self) -> None:
        """The vehicle's pending notes as STATUSTEXT, its mission events as messages."""

    def flush(self) -> None:
        """Send what the links have queued."""

    def run_ticks(self, n: int) -> None:
        """Run ``n`` control ticks with their telemetry."""

    def resend_api_telemetry(self) -> None:
        """Send the API link's telemetry of the current tick again."""
