"""Vehicle parameters: Table I (airframe) and Table II (inner loop), from YAML, as arrays.

The dataclasses mirror ``configs/vehicle/qdrone.yaml`` key for key (units in the YAML's
comments and in the field docs). The numba kernels take them as flat float64 arrays whose
layouts are the ``AIR_*`` and ``GAIN_*`` index constants below, built by :meth:`as_array`.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields
from pathlib import Path

import numpy as np

from common import config


@dataclass(frozen=True)
class Airframe:
    """Quanser Qdrone, Table I, plus actuator limits (docs/model.md)."""

    mass_kg: float = 1.0  #: m
    gravity_mps2: float = 9.81  #: g
    jxx_kgm2: float = 0.03  #: moment of inertia about body x
    jyy_kgm2: float = 0.03  #: moment of inertia about body y
    jzz_kgm2: float = 0.04  #: moment of inertia about body z
    arm_m: float = 0.2  #: l, motor distance from the centre of mass (roll/pitch torque U*l)
    drag: float = 3.13e-5  #: d, eq. 6 (yaw torque U4*d) and eq. 7 (vertical drag d*Zdot)
    thrust_max_n: float = 1000.0  #: U1 upper limit; large so the paper's scenarios never hit it
    half_height_m: float = 0.075  #: half of the 15 cm frame (height rule z - 0.075 <= h)

    def __post_init__(self) -> None:
        for name in (
            "mass_kg",
            "gravity_mps2",
            "jxx_kgm2",
            "jyy_kgm2",
            "jzz_kgm2",
            "arm_m",
            "drag",
            "thrust_max_n",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    def as_array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)


@dataclass(frozen=True)
class Fuzzy:
    """Sugeno position controller (Table III) per horizontal axis; see docs/model.md.

    Inputs: distance ``|X_ref - X|`` [m] and closing speed ``sign(e) (Xdot - Xdot_ref)`` [m/s]
    (positive when moving toward the reference). Memberships are overlapping trapezoids
    around the paper's crisp boundaries. Every rule's consequent is Table III's constant,
    except close & slow, which is first order: ``0 + kp d - kd u`` (0 at its centre, as the
    table says; without slopes the vehicle would coast through the reference with no force).
    """

    close_m: float = 6.0  #: close / middle boundary (paper: close < 6 m)
    far_m: float = 25.0  #: middle / far boundary (paper: far > 25 m)
    close_overlap_m: float = 1.0  #: half-width of the close/middle transition
    far_overlap_m: float = 3.0  #: half-width of the middle/far transition
    fast_mps: float = 4.0  #: slow / fast boundary (paper: fast > 4 m/s)
    speed_overlap_mps: float = 1.0  #: half-width of the slow/fast transition
    out_far: float = 0.5  #: Table III far (fast or slow)
    out_middle_fast: float = 0.3  #: Table III middle & fast
    out_middle_slow: float = 0.5  #: gap-fill: middle & slow is missing in the paper
    out_close_fast: float = -0.5  #: Table III close & fast (brake)
    out_close_slow: float = 0.0  #: Table III close & slow
    close_slow_kp: float = 0.1  #: gap-fill: close & slow consequent slope in distance [1/m]
    close_slow_kd: float = 0.2  #: gap-fill: close & slow consequent slope in speed [s/m]

    def __post_init__(self) -> None:
        if not 0.0 < self.close_overlap_m < self.close_m:
            raise ValueError("close_overlap_m must be in (0, close_m)")
        if self.close_m + self.close_overlap_m > self.far_m - self.far_overlap_m:
            raise ValueError("the close/middle ramp must end before the middle/far ramp starts")
        if not self.far_overlap_m > 0.0:
            raise ValueError("far_overlap_m must be > 0")
        if not 0.0 < self.speed_overlap_mps <= self.fast_mps:
            raise ValueError("speed_overlap_mps must be in (0, fast_mps]")
        if self.close_slow_kp < 0.0 or self.close_slow_kd < 0.0:
            raise ValueError("close_slow_kp and close_slow_kd must be >= 0")


@dataclass(frozen=True)
class InnerLoop:
    """Table II gains and the limits of the inner loop."""

    k1: float = 16.0  #: altitude position gain (eq. 8) [1/s^2]
    l1: float = 9.0  #: altitude velocity gain (eq. 8) [1/s]
    k2: float = 100.0  #: attitude gain of s7 (pitch, eq. 15 as docs/model.md reads it) [1/s^2]
    l2: float = 21.0  #: attitude damping of s7 [1/s]
    k3: float = 100.0  #: attitude gain of s8 (roll, eq. 19) [1/s^2]
    l3: float = 21.0  #: attitude damping of s8 [1/s]
    k4: float = 0.09  #: heading gain (eq. 10) [1/s^2]
    l4: float = 0.61  #: heading damping (eq. 10) [1/s]
    tilt_ref_max: float = 0.5  #: |s_ref| limit (Table III output, 30 deg)
    cruise_speed_mps: float = 5.0  #: horizontal ground-speed limit (docs/model.md)
    cruise_gain: float = 0.1  #: s reduction per m/s of approach to a speed limit [s/m]
    lateral_damping: float = 0.2  #: s per m/s of velocity across the error direction [s/m]
    cancel_gyroscopic: bool = True  #: cancel the (J - J) q r terms of eq. 14/16 exactly
    fuzzy: Fuzzy = Fuzzy()

    def __post_init__(self) -> None:
        if not 0.0 < self.tilt_ref_max < 1.0:
            raise ValueError("tilt_ref_max must be in (0, 1)")
        if self.lateral_damping < 0.0:
            raise ValueError("lateral_damping must be >= 0")
        for name in ("cruise_speed_mps", "cruise_gain"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")

    def as_array(self) -> np.ndarray:
        head = [float(getattr(self, f.name)) for f in fields(self) if f.name != "fuzzy"]
        return np.array(head + list(astuple(self.fuzzy)), dtype=np.float64)


@dataclass(frozen=True)
class Rates:
    """Fixed steps of the vehicle (docs/model.md justifies the defaults)."""

    physics_hz: float = 1000.0  #: RK4 integration rate
    control_hz: float = 500.0  #: inner-loop rate (U held between updates); divides physics_hz

    def __post_init__(self) -> None:
        ratio = self.physics_hz / self.control_hz if self.control_hz > 0 else math.nan
        if not (self.physics_hz > 0 and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ValueError("physics_hz must be a whole multiple of control_hz")

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def physics_per_control(self) -> int:
        return round(self.physics_hz / self.control_hz)


@dataclass(frozen=True)
class Rotors:
    """The four rotors a firmware drives (:mod:`sitl.model.rotors`; docs/firmware-faces.md).

    Each rotor's speed follows its command ``c`` in 0..1 through a first-order lag toward
    ``c * speed_max``; its thrust is ``k w^2`` and its yaw reaction torque ``k_q w^2`` with
    ``k = thrust_max / speed_max^2`` and ``k_q = torque_max / speed_max^2``.
    """

    thrust_max_n: float = 5.0  #: one rotor's thrust at full command [N]
    torque_max_nm: float = 0.08  #: one rotor's yaw reaction torque at full command [N m]
    speed_max_rad_s: float = 1100.0  #: rotor speed at full command [rad/s]
    time_constant_s: float = 0.03  #: motor time constant of the speed lag [s]

    def __post_init__(self) -> None:
        for f in fields(self):
            if not getattr(self, f.name) > 0.0:
                raise ValueError(f"{f.name} must be > 0, got {getattr(self, f.name)}")

    def as_array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)

    def hover_command(self, airframe: Airframe) -> float:
        """The command of all four rotors that holds the airframe's weight."""
        return math.sqrt(airframe.mass_kg * airframe.gravity_mps2 / (4.0 * self.thrust_max_n))


@dataclass(frozen=True)
class VehicleConfig:
    """``configs/vehicle/*.yaml``: everything one simulated vehicle needs."""

    airframe: Airframe = Airframe()
    inner_loop: InnerLoop = InnerLoop()
    rates: Rates = Rates()
    rotors: Rotors = Rotors()


# Array layouts of the numba kernels (order = dataclass field order, checked by a test).
(AIR_M, AIR_G, AIR_JXX, AIR_JYY, AIR_JZZ, AIR_L, AIR_D, AIR_THRUST_MAX, AIR_HALF_HEIGHT) = range(9)
(ROT_THRUST_MAX, ROT_TORQUE_MAX, ROT_SPEED_MAX, ROT_TIME_CONSTANT) = range(4)
(
    GAIN_K1,
    GAIN_L1,
    GAIN_K2,
    GAIN_L2,
    GAIN_K3,
    GAIN_L3,
    GAIN_K4,
    GAIN_L4,
    GAIN_TILT_MAX,
    GAIN_CRUISE,
    GAIN_CRUISE_GAIN,
    GAIN_LATERAL_DAMPING,
    GAIN_CANCEL_GYRO,
    FZ_CLOSE,
    FZ_FAR,
    FZ_CLOSE_OVERLAP,
    FZ_FAR_OVERLAP,
    FZ_FAST,
    FZ_SPEED_OVERLAP,
    FZ_OUT_FAR,
    FZ_OUT_MIDDLE_FAST,
    FZ_OUT_MIDDLE_SLOW,
    FZ_OUT_CLOSE_FAST,
    FZ_OUT_CLOSE_SLOW,
    FZ_CLOSE_SLOW_KP,
    FZ_CLOSE_SLOW_KD,
) = range(26)


def load_vehicle(name: str | Path = "qdrone") -> VehicleConfig:
    """Load a vehicle config by name (``configs/vehicle/NAME.yaml``) or path."""
    return config.load(VehicleConfig, name, "vehicle")
