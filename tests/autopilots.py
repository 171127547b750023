"""Real autopilots for the tests: ArduCopter SITL and PX4 SIH instances on free ports.

The binaries are test partners, not part of qswarm: ``ARDUPILOT_SITL`` names ArduCopter's
SITL binary (its ``copter.parm`` beside it, or ``ARDUPILOT_PARM``), ``PX4_SITL_BUNDLE`` the
PX4 SIH bundle (``px4_sitl_sih.tar.gz``, unpacked into a temporary folder); their defaults
(set here in the environment, so that the product's :mod:`gcs.station.firmware` and every
``qswarm`` the tests start find them) are the shared tools folder beside the repository. A
test that needs one skips, saying which variable to set, where it is absent. Launching them
(free instance numbers and ports, working folders, the faces) is
:mod:`gcs.station.firmware`'s.
"""

from __future__ import annotations

import os

import pytest

from common.launch import REPO
from gcs.station.firmware import (  # noqa: F401 (the autopilot tests launch with these)
    ARDUPILOT_TCP_BASE,
    QDRONE_PARM,
    arducopter,
    ardupilot_instance_number,
    firmware_face,
    firmware_paths,
    log_tails,
    px4,
    px4_bundle,
    px4_instance_number,
)
from tests.waiting import wait_for, wait_until  # noqa: F401 (the autopilot tests poll with it)

os.environ.setdefault("ARDUPILOT_SITL", str(REPO / "../shared/tools/ardupilot/arducopter"))
os.environ.setdefault("PX4_SITL_BUNDLE", str(REPO / "../shared/tools/px4/px4_sitl_sih.tar.gz"))
ARDUPILOT = firmware_paths("ardupilot")
PX4 = firmware_paths("px4")

needs_ardupilot = pytest.mark.skipif(ARDUPILOT[0] is None,
                                     reason=f"ArduCopter SITL not found: {ARDUPILOT[1]}")
needs_px4 = pytest.mark.skipif(PX4[0] is None, reason=f"PX4 SIH bundle not found: {PX4[1]}")
