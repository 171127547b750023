"""What ``qswarm run --autopilot px4|ardupilot`` decides before and around its firmware: the
firmware found through its variable (one line naming it otherwise), the clock it flies on,
the firmware's version read from AUTOPILOT_VERSION, and the faces' pacing."""

from __future__ import annotations

import time

import pytest

from common.errors import ConfigError
from gcs.mavlink.state import version_string
from gcs.station.firmware import ardupilot_instance_number, check_fleet, firmware_paths
from sitl.faces.process import Pace


def test_the_firmware_is_found_through_its_variable(tmp_path, monkeypatch):
    monkeypatch.delenv("PX4_SITL_BUNDLE", raising=False)
    assert firmware_paths("px4") == (None, "PX4_SITL_BUNDLE is not set: set it to a PX4 SITL "
                                     "bundle (px4_sitl_*.tar.gz)")
    monkeypatch.setenv("PX4_SITL_BUNDLE", str(tmp_path / "none.tar.gz"))
    assert "no such file" in firmware_paths("px4")[1]
    binary = tmp_path / "arducopter"
    binary.write_text("")
    monkeypatch.setenv("ARDUPILOT_SITL", str(binary))
    monkeypatch.delenv("ARDUPILOT_PARM", raising=False)
    assert "no copter.parm beside it" in firmware_paths("ardupilot")[1]
    (tmp_path / "copter.parm").write_text("")
    assert firmware_paths("ardupilot") == (binary, "")


def test_fleet_flies_through_the_station(monkeypatch):
    monkeypatch.delenv("ARDUPILOT_SITL", raising=False)
    check_fleet("qswarm", "inprocess")  # (ours: nothing to check here)
    with pytest.raises(ConfigError, match="--engine sitl"):
        check_fleet("px4", "inprocess")
    with pytest.raises(ConfigError, match="ARDUPILOT_SITL is not set"):
        check_fleet("ardupilot", "sitl")


def test_version_string_of_ardupilot_and_px4():
    assert version_string(4 << 24 | 7 << 16 | 0 << 8 | 0, b"2598e9d4") == "4.7.0-dev (2598e9d4)"
    px4_hash = bytes.fromhex("02e73e3b6f9a1c2d")[::-1]  # (PX4: the hash as a little-endian int)
    assert version_string(1 << 24 | 18 << 16 | 0, px4_hash) == "1.18.0-dev (02e73e3b)"
    assert version_string(4 << 24 | 5 << 16 | 7 << 8 | 255, bytes(8)) == "4.5.7"


def test_pace_holds_sim_time_behind_wall_time_times_speed():
    pace = Pace(4.0)
    began = time.monotonic()
    for k in range(41):  # 0.4 s of sim time at 4x: at least 0.1 s of wall time
        pace.wait(0.01 * k)
    assert time.monotonic() - began >= 0.1 - 1e-3
    free = Pace(None)
    began = time.monotonic()
    free.wait(1000.0)  # (no pacing: never waits)
    assert time.monotonic() - began < 1.0


@pytest.mark.integration  # (it binds the ports it finds free)
def test_ardupilot_instance_numbers_fit_in_its_byte():
    """ArduPilot keeps ``-I`` in a uint8: a larger one would put its JSON physics on another
    port than the face's."""
    assert all(ardupilot_instance_number() <= 255 for _ in range(100))
