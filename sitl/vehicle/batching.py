"""When a vehicle may run a stretch of control ticks as one kernel call (:class:`Batching`).

A tick's Python part is needed only when it can change something; where provably nothing can,
``k`` ticks run as one :func:`sitl.model.stepping.advance` call (in Python,
:meth:`Batching.run`, or in the compiled stretch runner,
:func:`sitl.mavlink.stretches.run_stretches`), with the result of ticking one by one.
"""

from __future__ import annotations

from sitl.model.dynamics import VZ, Z
from sitl.model.stepping import advance
from sitl.vehicle import kernels
from sitl.vehicle.kernels import clear_ticks
from sitl.vehicle.settings import NEVER, Mode


class Batching:
    """The batching rules of a vehicle, read from its state and its timers, and the batches
    they allow."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle

    def length(self, max_ticks: int) -> int:
        """How many of the next ticks (<= ``max_ticks``) can run as one kernel call with the
        same result as one by one; 0 or 1 if the next tick must run alone.

        A tick's Python part is needed only when it can change something: the mode logic
        (takeoff/land/RTL ramps, offboard integration, the offboard-loss and failsafe-land
        timers), a geofence transition, ground contact (auto-disarm, ``was_airborne``). A
        batch is taken only where none of these can happen:

        * disarmed and resting on the ground: nothing moves (physics is skipped), only the
          tick counter advances;
        * :meth:`steady` (armed in Hold or Offboard with a constant reference, airborne) up
          to :meth:`idle_end` (the timers), and the position stays farther from the ground
          and from the geofence boundaries than it can move in the batch
          (:func:`sitl.vehicle.kernels.clear_ticks`, which bounds that distance from the airframe).
        """
        v = self.v
        if not v.armed:
            if v.state.item(Z) > 0.0 or v.state.item(VZ) != 0.0:
                return 0  # falling: per-tick zero-thrust physics
            return max_ticks
        k = min(max_ticks, self.idle_end() - v.ticks)
        if k < 2 or not self.steady():
            return 0
        return clear_ticks(v.state[0], k, v.clear_params, v.fence.breached)

    def steady(self) -> bool:
        """Armed and airborne (not on the ground, ``was_airborne``) in Hold or Offboard with a
        constant reference: batches of ticks can run up to :meth:`idle_end` wherever
        :func:`sitl.vehicle.kernels.clear_ticks` allows."""
        v = self.v
        mode = v.mode
        return self.airborne() and (mode == Mode.HOLD
                                     or (mode == Mode.OFFBOARD and v.ob_constant))

    def airborne(self) -> bool:
        """Armed, off the ground and past take-off (``was_airborne``), no uploaded geofence
        zones (checked every tick): the part of :meth:`steady` that does not depend on the
        mode."""
        v = self.v
        return (v.armed and not v.on_ground and not v.ground_ticks
                and v.was_airborne and not v.fence.zones)

    def idle_end(self) -> int:
        """Armed: the tick up to which (exclusive) the mode logic is provably idle; at most
        the current one if it ramps or integrates a reference every tick (the offboard-loss
        and failsafe-land timers end it otherwise)."""
        v = self.v
        mode = v.mode
        if mode == Mode.OFFBOARD:
            if not v.ob_constant:
                return v.ticks  # velocity / acceleration only, or yaw rate: each tick
            # tick t0 + j checks t0 + j - last_setpoint > loss
            return v.last_setpoint_tick + v.loss_ticks + 1
        if mode == Mode.HOLD:
            if v.modes.failsafe_hold_since >= 0:
                # tick t0 + j lands when t0 + j - since >= the land time
                return v.modes.failsafe_hold_since + v.loss_land_ticks
            return NEVER
        return v.ticks  # takeoff / land / RTL: the reference ramps each tick

    def reference_constant(self) -> bool:
        """Offboard: every axis position-given or unused and the yaw given or unused, so the
        setpoint row :meth:`sitl.vehicle.modes.Modes.tick_offboard` writes is the same on
        every tick."""
        v = self.v
        t = v.ob[:kernels.OB_ROW].tolist()
        for i in range(3):
            if t[i] != t[i] and (t[3 + i] == t[3 + i] or t[6 + i] == t[6 + i]):
                return False
        return not (t[9] != t[9] and t[10] == t[10])

    def run(self, k: int) -> None:
        """``k`` ticks that :meth:`length` accepted: the mode logic once (it writes the
        same setpoint every tick), one kernel call, the ground update once."""
        v = self.v
        if not v.armed:  # resting on the ground: nothing moves
            v.ticks += k
            v.update_ground()
            return
        if v.mode == Mode.OFFBOARD:
            v.modes.tick_offboard()
        advance(
            v.state, v.setpoint, v.air, v.gains, v.physics_dt_s,
            v.physics_per_control, k,
        )
        v.ticks += k
        v.update_ground()
        v.ground_ticks = 0

    def stretch_row(self) -> bool | None:
        """Whether :func:`sitl.mavlink.stretches.run_stretches` writes the row of ``Vehicle.ob``
        into the setpoint at each stretch (Offboard; False in Hold), None if it cannot run
        ticks now (not :meth:`steady`, or an Offboard reference kept axis by axis)."""
        v = self.v
        if not self.steady():
            return None
        if v.mode == Mode.OFFBOARD:
            return True if v.ob_full else None
        return False

    def grant_idle_end(self) -> int:
        """The steady-grant kernel's precondition: the :meth:`idle_end` that a grant's ticks
        have right after a whole-row offboard setpoint
        (:meth:`sitl.vehicle.vehicle.Vehicle.took_whole_row`) arrives now, -1 if they would not
        run in :func:`sitl.mavlink.stretches.run_stretches`."""
        v = self.v
        mode = v.mode
        if not self.airborne():
            return -1
        if mode == Mode.OFFBOARD:
            return v.ticks + v.loss_ticks + 1
        return self.idle_end() if mode == Mode.HOLD else -1

    def stretches_ran(self, ticks: int) -> None:
        """:func:`sitl.mavlink.stretches.run_stretches` ran batches up to tick ``ticks``: what
        :meth:`run` does after its kernel call (the tick count, the ground, and in
        Offboard the reference velocity :meth:`sitl.vehicle.modes.Modes.tick_offboard` sets)."""
        v = self.v
        if ticks > v.ticks:
            v.ticks = ticks
            v.update_ground()
            v.ground_ticks = 0
            if v.mode == Mode.OFFBOARD:
                kernels.row_ref_vel(v.ob)
