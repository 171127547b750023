"""Whether a vehicle can arm, and why not, from what it says about itself.

A real autopilot comes up unarmable: ArduCopter needs tens of seconds of EKF and GPS
convergence ("Arm: Need Alt Estimate", "AHRS: waiting for home"), PX4 a few seconds of
pre-arm checks. :class:`Readiness` keeps the messages that tell (SYS_STATUS with its
MAV_SYS_STATUS_PREARM_CHECK health bit, GPS_RAW_INT's fix, ArduPilot's EKF_STATUS_REPORT
flags, the STATUSTEXTs) and :meth:`Readiness.blockers` says what still stands in the way, in
words a user can act on. The start-up (:mod:`gcs.mavlink.startup`) waits until nothing does.
"""

from __future__ import annotations

import collections

from pymavlink.dialects.v20 import common as m

PREARM = m.MAV_SYS_STATUS_PREARM_CHECK
#: EKF_STATUS_REPORT flags (ArduPilot's EKF_STATUS_FLAGS): attitude, horizontal and vertical
#: absolute position estimates, and the states that mean "not yet"
EKF_ATTITUDE, EKF_POS_HORIZ_ABS, EKF_POS_VERT_ABS = 1, 16, 32
EKF_CONST_POS_MODE, EKF_UNINITIALIZED = 128, 1024
EKF_NEEDED = EKF_ATTITUDE | EKF_POS_HORIZ_ABS | EKF_POS_VERT_ABS
#: STATUSTEXT severities kept as reasons (EMERGENCY .. WARNING) and how many are kept
REASON_SEVERITY = m.MAV_SEVERITY_WARNING
KEPT_TEXTS = 8


class Readiness:
    """The latest self-report of one vehicle (module docstring)."""

    def __init__(self) -> None:
        self.sys_status: tuple[int, int] | None = None  #: (present, health) sensor bits
        self.gps_fix = -1  #: GPS_RAW_INT fix_type, -1 before one arrived
        self.ekf_flags = -1  #: EKF_STATUS_REPORT flags, -1 before one arrived (ArduPilot)
        #: recent warnings and errors the vehicle sent (STATUSTEXT, newest last)
        self.texts: collections.deque[str] = collections.deque(maxlen=KEPT_TEXTS)

    def on_sys_status(self, msg) -> None:
        """SYS_STATUS: the sensor bits present or enabled (PX4 sets the pre-arm bit only in
        ``enabled``), and their health."""
        self.sys_status = (msg.onboard_control_sensors_present
                           | msg.onboard_control_sensors_enabled,
                           msg.onboard_control_sensors_health)

    def on_gps(self, msg) -> None:
        self.gps_fix = msg.fix_type

    def on_ekf(self, msg) -> None:
        self.ekf_flags = msg.flags

    def on_text(self, severity: int, text: str) -> None:
        if severity <= REASON_SEVERITY and text and (not self.texts or self.texts[-1] != text):
            self.texts.append(text)

    def reason(self) -> str:
        """The vehicle's own latest word on why it cannot arm ("" if it said none)."""
        for text in reversed(self.texts):
            if text.lower().startswith(("prearm", "arm:", "ahrs", "ekf", "gps", "preflight",
                                        "fail")):
                return text
        return self.texts[-1] if self.texts else ""

    def blockers(self, *, origin_known: bool, position_known: bool,
                 ardupilot: bool) -> list[str]:
        """What keeps the vehicle from arming, as short phrases (empty: it can arm)."""
        out = []
        if self.sys_status is None:
            out.append("no SYS_STATUS yet")
        else:
            present, health = self.sys_status
            if present & PREARM and not health & PREARM:
                out.append("pre-arm checks failing")
        if self.gps_fix >= 0 and self.gps_fix < m.GPS_FIX_TYPE_3D_FIX:
            out.append(f"GPS fix {self.gps_fix} (3D fix needed)")
        if ardupilot:
            flags = self.ekf_flags
            if flags < 0:
                out.append("no EKF_STATUS_REPORT yet")
            elif flags & (EKF_CONST_POS_MODE | EKF_UNINITIALIZED) or \
                    flags & EKF_NEEDED != EKF_NEEDED:
                out.append("EKF has no absolute position yet")
        if not origin_known:
            out.append("no origin yet (GPS_GLOBAL_ORIGIN / HOME_POSITION)")
        if not position_known:
            out.append("no LOCAL_POSITION_NED yet")
        return out
