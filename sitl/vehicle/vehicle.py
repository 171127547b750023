"""One simulated Qdrone's behaviour: modes, arming, takeoff/land/RTL, offboard, failsafes.

No sockets and no wall clock: :class:`Vehicle` owns the state row ``(1, 13)`` and the
setpoint row ``(1, 10)`` (layouts in :mod:`sitl.model.dynamics` and :mod:`sitl.model.control`,
world ENU)
and advances them with :func:`sitl.model.stepping.advance` in whole control ticks. Every timeout is
counted in ticks, i.e. in sim time, so a faster-than-real-time or lockstep run behaves exactly
like a real-time one. :mod:`sitl.mavlink.commands` and :mod:`sitl.mavlink.setpoints` convert
MAVLink (NED)
to the ENU calls below.

Its modes are :class:`sitl.vehicle.settings.Mode` (Hold, also the mode on the ground,
Takeoff, Offboard, Land, RTL, Mission), its commands answer a
:class:`sitl.vehicle.settings.Result`; :mod:`sitl.mavlink.modes` maps both to MAVLink's.
docs/sitl.md lists every behaviour and default value.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20.common import MAV_LANDED_STATE_IN_AIR as LANDED_IN_AIR
from pymavlink.dialects.v20.common import MAV_LANDED_STATE_LANDING as LANDED_LANDING
from pymavlink.dialects.v20.common import MAV_LANDED_STATE_ON_GROUND as LANDED_ON_GROUND
from pymavlink.dialects.v20.common import MAV_LANDED_STATE_TAKEOFF as LANDED_TAKEOFF
from pymavlink.dialects.v20.common import MAV_SEVERITY_CRITICAL as SEV_CRITICAL
from pymavlink.dialects.v20.common import MAV_SEVERITY_INFO as SEV_INFO
from pymavlink.dialects.v20.common import MAV_SEVERITY_WARNING as SEV_WARNING

from sitl.model.control import GAIN_CRUISE, SETPOINT_SIZE
from sitl.model.dynamics import QW, QX, QY, QZ, VZ, X, Y, Z, hover_state, rk4_step
from sitl.model.params import VehicleConfig
from sitl.model.stepping import advance
from sitl.vehicle import kernels
from sitl.vehicle.batching import Batching
from sitl.vehicle.fence import Geofence
from sitl.vehicle.kernels import GROUND_Z_M
from sitl.vehicle.mission import Mission
from sitl.vehicle.modes import Modes
from sitl.vehicle.settings import GROUND_VZ_MPS, Mode, Result, Settings

ACCEPTED, DENIED = Result.ACCEPTED, Result.DENIED


class Vehicle:
    """The vehicle state machine around the physics kernel. All positions world ENU [m].

    It owns its :class:`~sitl.vehicle.modes.Modes`, :class:`~sitl.vehicle.mission.Mission`,
    :class:`~sitl.vehicle.fence.Geofence` and :class:`~sitl.vehicle.batching.Batching` (which
    runs silent stretches of ticks as one kernel call, :meth:`run`).

    Parameters
    ----------
    config : VehicleConfig
        Airframe, inner loop and rates.
    start_enu : sequence of 3 floats
        Initial position [m]; also home (HOME_POSITION, RTL, geofence centre).
    settings : Settings
        Mode, failsafe and geofence behaviour.
    yaw_enu_rad : float
        Initial heading.
    """

    def __init__(
        self,
        config: VehicleConfig,
        start_enu=(0.0, 0.0, 0.0),
        settings: Settings | None = None,
        yaw_enu_rad: float = 0.0,
    ) -> None:
        self.config = config
        self.control_hz = config.rates.control_hz
        self.state = hover_state(*[float(v) for v in start_enu])[None, :].copy()
        self.state[0, QW] = math.cos(0.5 * yaw_enu_rad)
        self.state[0, QZ] = math.sin(0.5 * yaw_enu_rad)
        self.setpoint = np.zeros((1, SETPOINT_SIZE))
        self.setpoint[0, :3] = self.state[0, :3]
        self.setpoint[0, 9] = yaw_enu_rad
        self.air = config.airframe.as_array()
        self.gains = config.inner_loop.as_array()
        self.tick_s = 1.0 / self.control_hz
        self.tick_us = 1e6 / self.control_hz
        self.physics_dt_s = config.rates.physics_dt_s
        self.physics_per_control = config.rates.physics_per_control
        self._zero_u = np.zeros(4)
        self.home_enu = self.state[0, :3].copy()
        self.ticks = 0
        self.armed = False
        self.mode = Mode.HOLD
        #: the name of each mode in the vehicle's notes (a face names them as its protocol does)
        self.mode_names = {mode: mode.name for mode in Mode}
        self.was_airborne = False
        self.on_ground = self.state[0, Z] <= GROUND_Z_M
        self.messages: list[tuple[int, str]] = []  #: (MAV_SEVERITY, text) for STATUSTEXT
        self.fence = Geofence(self)
        self.mission = Mission(self)
        self.modes = Modes(self)
        self.batching = Batching(self)
        self.ground_ticks = 0  #: ticks armed on the ground
        #: Offboard (layout ``sitl.mavlink.stretches.OB_*``): the latest setpoint in ENU (NaN =
        #: ignored,
        #: type_mask), the setpoint row it gives when it is whole (:attr:`_ob_full`), the
        #: integrated velocity reference of acceleration-only axes. One array, so that the
        #: steady-grant kernel (:func:`sitl.mavlink.fastpath.serve_standard`) keeps it too.
        self.ob = np.full(kernels.OB_SIZE, math.nan)
        self.ob[kernels.OB_REF_VEL:] = 0.0
        self.ob_constant = True  #: the setpoint row is the same on every tick (batchable)
        self.ob_full = False  #: the row in ob is the whole setpoint row (offboard_row)
        #: the parameters of sitl.vehicle.kernels.clear_ticks (layout sitl.mavlink.stretches.C_*)
        self.clear_params = np.zeros(kernels.CLEAR_SIZE)
        self.settings = settings or Settings()  # (sets clear_params)
        self.last_setpoint_tick = -1
        self.setpoints_received = 0

    # ----------------------------------------------------------------------- properties
    @property
    def settings(self) -> Settings:
        """Mode, failsafe and geofence behaviour (:class:`Settings`)."""
        return self._settings

    @settings.setter
    def settings(self, settings: Settings) -> None:
        self._settings = settings
        #: COM_OF_LOSS_T and COM_OF_LAND_T in ticks (:meth:`ticks_of`), read every tick
        self.loss_ticks = self.ticks_of(settings.offboard_loss_s)
        self.loss_land_ticks = self.ticks_of(settings.offboard_loss_land_s)
        self._set_clear_params()

    def _set_clear_params(self) -> None:
        """Refresh :attr:`clear_params` from the airframe, home and geofence settings."""
        air, st, c, x = self.config.airframe, self._settings, self.clear_params, kernels
        c[x.C_TICK_S] = self.tick_s
        c[x.C_ACC] = 2.0 * (air.thrust_max_n / air.mass_kg + air.gravity_mps2)
        c[x.C_DRAG] = air.drag
        c[x.C_HX], c[x.C_HY], c[x.C_HZ] = self.home_enu
        c[x.C_GF_R], c[x.C_GF_ALT] = st.geofence_radius_m, st.geofence_alt_m

    @property
    def time_s(self) -> float:
        """Sim time since boot [s]."""
        return self.ticks * self.tick_s

    @property
    def time_us(self) -> int:
        """Sim time since boot [us] (time_usec on the wire)."""
        return round(self.ticks * self.tick_us)

    @property
    def time_boot_ms(self) -> int:
        """Sim time since boot [ms], truncated (time_boot_ms on the wire)."""
        return round(self.ticks * self.tick_us) // 1000

    @property
    def position_enu(self) -> np.ndarray:
        return self.state[0, X : Z + 1]

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.on_ground and self.mode != Mode.TAKEOFF:
            return LANDED_ON_GROUND
        if not self.armed:
            return LANDED_ON_GROUND if self.on_ground else LANDED_IN_AIR
        if self.mode == Mode.TAKEOFF:
            return LANDED_TAKEOFF
        if self.mode == Mode.LAND or (self.mode == Mode.RTL and self.modes.rtl_phase == "land"):
            return LANDED_LANDING
        phase = self.mission.phase
        if self.mode == Mode.MISSION and phase in ("climb", "land"):
            return LANDED_TAKEOFF if phase == "climb" else LANDED_LANDING
        return LANDED_ON_GROUND if self.on_ground else LANDED_IN_AIR

    def ticks_of(self, seconds: float) -> int:
        """``seconds`` of sim time in control ticks (rounded up)."""
        return math.ceil(seconds * self.control_hz - 1e-9)

    def offboard_fresh(self) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T (sim time)."""
        return self.last_setpoint_tick >= 0 and (
            self.ticks - self.last_setpoint_tick <= self.loss_ticks
        )

    def prearm_failure(self) -> str | None:
        """Why arming would be refused now (mode-independent checks), or None if armable."""
        if not np.isfinite(self.state).all():
            return "Preflight Fail: state estimate invalid"
        if self.fence.outside():
            return "Preflight Fail: outside geofence"
        if self.settings.arm_deny:
            return "Preflight Fail: QS_ARM_DENY is set"
        if not self.armed and not self.on_ground:
            return "Preflight Fail: not landed"
        return None

    @property
    def is_armable(self) -> bool:
        return self.prearm_failure() is None

    def note(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT (severity, text of at most 50 characters)."""
        self.messages.append((severity, text[:50]))

    def yaw(self) -> float:
        """The heading of the attitude [rad; ENU]."""
        s = self.state[0]
        return math.atan2(
            2.0 * (s[QW] * s[QZ] + s[QX] * s[QY]), 1.0 - 2.0 * (s[QY] ** 2 + s[QZ] ** 2)
        )

    # ----------------------------------------------------------------------- commands
    def arm(self, force: bool = False) -> tuple[Result, str]:
        """ARM_DISARM p1 = 1. Returns (result, reason)."""
        if self.armed:
            return ACCEPTED, ""
        if not force:
            why = self.prearm_failure()
            if why is None and self.mode in (Mode.LAND, Mode.RTL):
                why = f"Arming denied: not in {self.mode_names[self.mode]}"
            if why is None and self.mode == Mode.OFFBOARD and not self.offboard_fresh():
                why = "Arming denied: no offboard setpoints"
            if why is not None:
                self.note(SEV_CRITICAL, why)
                return DENIED, why
        self.armed = True
        self.ground_ticks = 0
        self.was_airborne = not self.on_ground
        modes = self.modes
        if self.mode == Mode.TAKEOFF:
            modes.start_takeoff(modes.takeoff_target_z)
        elif self.mode == Mode.HOLD:
            modes.hold_here()
        elif self.mode == Mode.OFFBOARD:
            modes.enter_offboard()
        elif self.mode == Mode.MISSION:
            self.mission.start_step()
        self.note(SEV_INFO, "Armed")
        return ACCEPTED, ""

    def disarm(self, force: bool = False) -> tuple[Result, str]:
        """ARM_DISARM p1 = 0: on the ground, or anywhere with p2 = 21196."""
        if not self.armed:
            return ACCEPTED, ""
        if not (self.on_ground or force):
            why = "Disarming denied: not landed"
            self.note(SEV_CRITICAL, why)
            return DENIED, why
        self._disarm("Disarmed")
        return ACCEPTED, ""

    def takeoff(self, target_z_enu_m: float = math.nan) -> tuple[Result, str]:
        """NAV_TAKEOFF: climb to ``target_z`` (NaN: home + MIS_TAKEOFF_ALT), then Hold.

        A target below home + MIS_TAKEOFF_ALT is raised to it (a STATUSTEXT if by more than
        0.1 m), one below the vehicle is its altitude (no descent), as PX4 does. Accepted
        while disarmed (the climb starts when armed), as PX4 does.
        """
        minimum = self.home_enu[2] + self.settings.takeoff_alt_m
        if not math.isfinite(target_z_enu_m):
            target_z_enu_m = minimum
        elif target_z_enu_m < minimum:
            if target_z_enu_m < minimum - 0.1:
                self.note(SEV_WARNING, "Using minimum takeoff altitude: "
                           f"{self.settings.takeoff_alt_m:.2f} m")
            target_z_enu_m = minimum
        target_z_enu_m = max(target_z_enu_m, float(self.state[0, Z]))
        fence = self.settings.geofence_alt_m
        if fence > 0.0 and target_z_enu_m - self.home_enu[2] > fence:
            why = "Takeoff denied: above geofence"
            self.note(SEV_CRITICAL, why)
            return DENIED, why
        self.modes.set(Mode.TAKEOFF)
        self.modes.takeoff_target_z = target_z_enu_m
        if self.armed:
            self.modes.start_takeoff(target_z_enu_m)
        return ACCEPTED, ""

    def land(self) -> tuple[Result, str]:
        """NAV_LAND: descend at MPC_LAND_SPEED where we are, disarm after touchdown."""
        if not self.armed:
            why = "Land denied: not armed"
            self.note(SEV_WARNING, why)
            return DENIED, why
        self.modes.set(Mode.LAND)
        self.modes.start_land()
        return ACCEPTED, ""

    def rtl(self) -> tuple[Result, str]:
        """NAV_RETURN_TO_LAUNCH: climb to RTL_RETURN_ALT, fly home, land."""
        if not self.armed or self.on_ground:
            why = "RTL denied: not flying"
            self.note(SEV_WARNING, why)
            return DENIED, why
        self.modes.set(Mode.RTL)
        self.modes.start_rtl(self.mission.rtl_destination())
        return ACCEPTED, ""

    def hold(self) -> tuple[Result, str]:
        """AUTO.LOITER: stay where we are (idle thrust on the ground)."""
        self.modes.set(Mode.HOLD)
        self.modes.hold_here()
        return ACCEPTED, ""

    def reposition(self, target_enu, yaw_enu_rad: float = math.nan) -> tuple[Result, str]:
        """DO_REPOSITION: Hold at ``target_enu`` (NaN components: keep the current one)."""
        if not self.armed or self.on_ground:
            why = "Reposition denied: not flying"
            self.note(SEV_WARNING, why)
            return DENIED, why
        tgt = [float(v) for v in target_enu]
        if not all(math.isfinite(v) or math.isnan(v) for v in tgt) or math.isinf(yaw_enu_rad):
            return DENIED, "Reposition denied: invalid target"
        cur = self.state[0, :3]
        tgt = [cur[i] if math.isnan(v) else v for i, v in enumerate(tgt)]
        if self.fence.outside(tgt):
            why = "Reposition denied: outside geofence"
            self.note(SEV_CRITICAL, why)
            return DENIED, why
        self.modes.set(Mode.HOLD)
        sp = self.setpoint[0]
        sp[:3] = tgt
        sp[3:9] = 0.0
        if math.isfinite(yaw_enu_rad):
            sp[9] = yaw_enu_rad
        return ACCEPTED, ""

    def set_mode(self, mode: Mode) -> tuple[Result, str]:
        """Switch to ``mode`` as its command does (Mission: from the current step; Offboard:
        only with a fresh setpoint stream)."""
        if mode == self.mode:
            return ACCEPTED, ""
        if mode == Mode.HOLD:
            return self.hold()
        if mode == Mode.TAKEOFF:
            return self.takeoff()
        if mode == Mode.LAND:
            return self.land()
        if mode == Mode.RTL:
            return self.rtl()
        if mode == Mode.MISSION:
            return self.mission.start()
        if not self.offboard_fresh():
            why = "Offboard denied: no setpoint stream"
            self.note(SEV_WARNING, why)
            return Result.TEMPORARILY_REJECTED, why
        self.modes.set(Mode.OFFBOARD)
        self.modes.enter_offboard()
        return ACCEPTED, ""

    def offboard_setpoint(self, pos_enu, vel_enu, acc_enu, yaw_enu: float, yaw_rate_enu: float):
        """Store an offboard setpoint; ENU components set to NaN are ignored (type_mask).

        Infinite values are rejected (False, with a STATUSTEXT). The setpoint refreshes the
        stream (sim time of arrival) whatever the mode; it drives the vehicle in OFFBOARD.
        """
        t = np.array((*pos_enu, *vel_enu, *acc_enu, yaw_enu, yaw_rate_enu), np.float64)
        return self.offboard_target(t)

    def offboard_target(self, t: np.ndarray) -> bool:
        """:meth:`offboard_setpoint` of the ENU target ``t`` (x y z, vx vy vz, ax ay az, yaw,
        yaw rate; :func:`sitl.vehicle.kernels.store_offboard` keeps it in :attr:`ob`). The
        steady-grant
        kernel does the same in compiled code and then :meth:`took_whole_row`."""
        kind = kernels.store_offboard(self.ob, t)
        if kind == kernels.ROW_REJECTED:
            self.note(SEV_WARNING, "Offboard setpoint rejected: not finite")
            return False
        full = kind == kernels.ROW_FULL
        self.ob_full = full
        self.ob_constant = full or self.batching.reference_constant()
        self.last_setpoint_tick = self.ticks
        self.setpoints_received += 1
        return True

    def took_whole_row(self, tick: int, count: int = 1) -> None:
        """What :meth:`offboard_target` does besides :func:`sitl.vehicle.kernels.store_offboard` for
        ``count`` whole-row targets, the latest received at ``tick`` (the steady-grant kernel
        stored them)."""
        self.ob_full = self.ob_constant = True
        self.last_setpoint_tick = tick
        self.setpoints_received += count

    def set_config(self, config: VehicleConfig) -> None:
        """Change airframe / inner-loop values in flight (rates may not change)."""
        if config.rates != self.config.rates:
            raise ValueError("rates cannot change while running")
        self.config = config
        self.air[:] = config.airframe.as_array()
        self.gains[:] = config.inner_loop.as_array()
        self._set_clear_params()

    def set_settings(self, settings: Settings) -> None:
        self.settings = settings

    def set_cruise(self, speed_mps: float) -> None:
        """The horizontal cruise speed from now on [m/s] (DO_CHANGE_SPEED; -2: MPC_XY_CRUISE
        again); the parameter keeps its value, a PARAM_SET of it or a disarm ends this."""
        self.gains[GAIN_CRUISE] = (self.config.inner_loop.cruise_speed_mps
                                   if speed_mps == -2.0 else speed_mps)

    def set_home(self, home_enu) -> None:
        """DO_SET_HOME: home (HOME_POSITION, RTL, geofence centre, the reference of altitudes
        above home) is ``home_enu`` from now on."""
        self.home_enu[:] = [float(v) for v in home_enu]
        self._set_clear_params()

    def reboot(self) -> tuple[Result, str]:
        """PREFLIGHT_REBOOT_SHUTDOWN p1 = 1, disarmed only: the power-on state, on the ground
        where the vehicle is (also its new home), heading kept. The parameters, the stored
        mission, fence and rally points and the sim clock (tick count) stay, as PX4 keeps its
        parameters and plans in storage; the arrays are reset in place (compiled code holds
        them)."""
        if self.armed:
            why = "Reboot denied: armed"
            self.note(SEV_CRITICAL, why)
            return DENIED, why
        s = self.state[0]
        fresh = Vehicle(self.config, (s[X], s[Y], 0.0), self.settings, self.yaw())
        keep = {"ticks", "mission", "fence", "modes", "batching", "config", "mode_names"}
        for name, value in vars(fresh).items():
            if name in keep:
                continue
            mine = getattr(self, name, None)
            if isinstance(value, np.ndarray) and isinstance(mine, np.ndarray):
                mine[...] = value
            else:
                setattr(self, name, value)
        self._set_clear_params()
        self.modes = Modes(self)
        self.fence.breached = False
        self.mission.events = []
        self.mission.load(self.mission.steps)
        self.note(SEV_INFO, "Rebooted")
        return ACCEPTED, ""

    # ----------------------------------------------------------------------- stepping
    def step(self, n_ticks: int = 1) -> None:
        """Advance ``n_ticks`` control ticks (mode logic, then one kernel tick, each)."""
        done = 0
        while done < n_ticks:
            done += self.run(n_ticks - done)

    def run(self, max_ticks: int, stop_on_note: bool = False) -> int:
        """Advance up to ``max_ticks`` (>= 1) control ticks; returns how many ran.

        The result is exactly that of as many single ticks (:meth:`_tick`): ticks whose
        per-tick logic provably does nothing run as one kernel call
        (:meth:`sitl.vehicle.batching.Batching.length`), the others one by one. With
        ``stop_on_note`` it returns after the first tick that queued a note (STATUSTEXT), so
        the caller can send it at that tick's sim time.
        """
        k = self.batching.length(max_ticks) if max_ticks > 1 else 0
        if k > 1:
            self.batching.run(k)
            return k
        done = 0
        while done < max_ticks:
            self._tick()
            done += 1
            if stop_on_note and (self.messages or self.mission.events):
                break
        return done

    def _tick(self) -> None:
        s = self.state[0]
        if not self.armed:
            if s[Z] > 0.0 or s[VZ] != 0.0:  # forced disarm in flight: zero thrust, falls
                for _ in range(self.physics_per_control):
                    rk4_step(s, self._zero_u, self.air, self.physics_dt_s)
            self.ticks += 1
            self.update_ground()
            return
        mode, modes = self.mode, self.modes
        if mode == Mode.OFFBOARD:
            modes.tick_offboard()
        elif mode == Mode.TAKEOFF:
            modes.tick_takeoff()
        elif mode == Mode.LAND:
            modes.tick_land()
        elif mode == Mode.RTL:
            modes.tick_rtl()
        elif mode == Mode.MISSION:
            self.mission.tick()
        elif mode == Mode.HOLD:
            modes.tick_failsafe_hold()
        self.fence.check()
        advance(
            self.state, self.setpoint, self.air, self.gains, self.physics_dt_s,
            self.physics_per_control, 1,
        )
        self.ticks += 1
        self.update_ground()
        if self.armed and self.on_ground:
            self.ground_ticks += 1
            limit = (
                self.settings.disarm_land_s if self.was_airborne
                else self.settings.disarm_preflight_s
            )
            if self.mode != Mode.TAKEOFF and self.ground_ticks >= self.ticks_of(limit):
                self._disarm("Landing detected, disarmed" if self.was_airborne
                             else "Disarmed: no takeoff")
        else:
            self.ground_ticks = 0

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.was_airborne = False
        self.ground_ticks = 0
        self.modes.set(Mode.HOLD)
        self.modes.hold_here()
        self.set_cruise(-2.0)  # a DO_CHANGE_SPEED lasts until the disarm
        self.note(SEV_INFO, text)

    def update_ground(self) -> None:
        """On the ground (or not) from the state; lifting off while armed is being airborne."""
        z, vz = self.state.item(Z), self.state.item(VZ)
        self.on_ground = z <= GROUND_Z_M and abs(vz) <= GROUND_VZ_MPS
        if not self.on_ground and z > 2.0 * GROUND_Z_M:
            self.was_airborne = self.was_airborne or self.armed
