"""A command or its ACK lost on the way costs one attempt, not the caller's timeout: a
fake vehicle that ignores the first copy of every command."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from common.launch import free_udp_port
from gcs.mavlink.client import COMMAND_ATTEMPT_S, VehicleLink

pytestmark = pytest.mark.integration


def test_a_lost_command_is_sent_again_within_an_attempt_interval():
    port, stop, seen = free_udp_port(), threading.Event(), []
    mav = mavlink.MAVLink(None, srcSystem=7, srcComponent=1)
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(mav)

    def forgetful_vehicle() -> None:
        """Heartbeats; answers a command ACCEPTED from its second copy on."""
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.05)
            parser = mavlink.MAVLink(None)
            while not stop.is_set():
                s.sendto(heartbeat, ("127.0.0.1", port))
                try:
                    data = s.recv(65535)
                except TimeoutError:
                    continue
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() != "COMMAND_LONG":
                        continue
                    seen.append((msg.command, msg.confirmation))
                    if msg.confirmation > 0:
                        ack = mavlink.MAVLink_command_ack_message(
                            msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 245, 190)
                        s.sendto(ack.pack(mav), ("127.0.0.1", port))

    thread = threading.Thread(target=forgetful_vehicle, daemon=True)
    thread.start()
    try:
        t0 = time.monotonic()
        with VehicleLink(f"udpin:127.0.0.1:{port}", timeout=60.0, lean_streams=False):
            took = time.monotonic() - t0
    finally:
        stop.set()
        thread.join(2.0)
    print(f"two streams requested in {took:.2f} s with a 60 s timeout "
          f"(attempts every {COMMAND_ATTEMPT_S:g} s)")
    interval = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert seen == [(interval, 0), (interval, 1), (interval, 0), (interval, 1)]
    assert took < 60.0 / 4  # (not one evenly spread quarter of the timeout per lost ACK)
