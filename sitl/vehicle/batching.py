"""When the vehicle may run a stretch of control ticks as one kernel call: the rules of
:class:`Batching`, the part of :class:`sitl.vehicle.vehicle.Vehicle` that decides it.

A tick's Python part is needed only when it can change something; where provably nothing can,
``k`` ticks run as one :func:`sitl.model.stepping.advance` call (in Python,
:meth:`Batching._run_batch`, or in the compiled stretch runner,
:func:`sitl.mavlink.stretches.run_stretches`), with the result of ticking one by one.
"""

from __future__ import annotations

from sitl.model.dynamics import VZ, Z
from sitl.model.stepping import advance
from sitl.vehicle import kernels
from sitl.vehicle.kernels import clear_ticks
from sitl.vehicle.settings import MODE_HOLD, MODE_OFFBOARD, NEVER


class Batching:
    """The batching rules of :class:`sitl.vehicle.vehicle.Vehicle` (its state, its timers)."""

    def _batch_len(self, max_ticks: int) -> int:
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
        if not self.armed:
            if self.state.item(Z) > 0.0 or self.state.item(VZ) != 0.0:
                return 0  # falling: per-tick zero-thrust physics
            return max_ticks
        k = min(max_ticks, self.idle_end() - self.ticks)
        if k < 2 or not self.steady():
            return 0
        return clear_ticks(self.state[0], k, self.clear_params, self.geofence_breached)

    def steady(self) -> bool:
        """Armed and airborne (not on the ground, ``was_airborne``) in Hold or Offboard with a
        constant reference: batches of ticks can run up to :meth:`idle_end` wherever
        :func:`sitl.vehicle.kernels.clear_ticks` allows."""
        mode = self.mode
        return self._airborne() and (mode == MODE_HOLD
                                     or (mode == MODE_OFFBOARD and self._ob_constant))

    def _airborne(self) -> bool:
        """Armed, off the ground and past take-off (``was_airborne``), no uploaded geofence
        zones (checked every tick): the part of :meth:`steady` that does not depend on the
        mode."""
        return (self.armed and not self.on_ground and not self._ground_ticks
                and self.was_airborne and not self.fence)

    def idle_end(self) -> int:
        """Armed: the tick up to which (exclusive) the mode logic is provably idle; at most
        the current one if it ramps or integrates a reference every tick (the offboard-loss
        and failsafe-land timers end it otherwise)."""
        mode = self.mode
        if mode == MODE_OFFBOARD:
            if not self._ob_constant:
                return self.ticks  # velocity / acceleration only, or yaw rate: each tick
            # tick t0 + j checks t0 + j - last_setpoint > loss
            return self.last_setpoint_tick + self._loss_ticks + 1
        if mode == MODE_HOLD:
            if self._failsafe_hold_since >= 0:
                # tick t0 + j lands when t0 + j - since >= the land time
                return self._failsafe_hold_since + self._loss_land_ticks
            return NEVER
        return self.ticks  # takeoff / land / RTL: the reference ramps each tick

    def _reference_constant(self) -> bool:
        """Offboard: every axis position-given or unused and the yaw given or unused, so the
        setpoint row :meth:`_tick_offboard` writes is the same on every tick."""
        t = self.ob[:kernels.OB_ROW].tolist()
        for i in range(3):
            if t[i] != t[i] and (t[3 + i] == t[3 + i] or t[6 + i] == t[6 + i]):
                return False
        return not (t[9] != t[9] and t[10] == t[10])

    def _run_batch(self, k: int) -> None:
        """``k`` ticks that :meth:`_batch_len` accepted: the mode logic once (it writes the
        same setpoint every tick), one kernel call, the ground update once."""
        if not self.armed:  # resting on the ground: nothing moves
            self.ticks += k
            self._update_ground()
            return
        if self.mode == MODE_OFFBOARD:
            self._tick_offboard()
        advance(
            self.state, self.setpoint, self.air, self.gains, self.physics_dt_s,
            self.physics_per_control, k,
        )
        self.ticks += k
        self._update_ground()
        self._ground_ticks = 0

    def stretch_row(self) -> bool | None:
        """Whether :func:`sitl.mavlink.stretches.run_stretches` writes the row of :attr:`ob`
        into the setpoint at each stretch (Offboard; False in Hold), None if it cannot run
        ticks now (not :meth:`steady`, or an Offboard reference kept axis by axis)."""
        if not self.steady():
            return None
        if self.mode == MODE_OFFBOARD:
            return True if self._ob_full else None
        return False

    def grant_idle_end(self) -> int:
        """The steady-grant kernel's precondition: the :meth:`idle_end` that a grant's ticks
        have right after a whole-row offboard setpoint (:meth:`took_whole_row`) arrives now,
        -1 if they would not run in :func:`sitl.mavlink.stretches.run_stretches`."""
        mode = self.mode
        if not self._airborne():
            return -1
        if mode == MODE_OFFBOARD:
            return self.ticks + self._loss_ticks + 1
        return self.idle_end() if mode == MODE_HOLD else -1

    def stretches_ran(self, ticks: int) -> None:
        """:func:`sitl.mavlink.stretches.run_stretches` ran batches up to tick ``ticks``: what
        :meth:`_run_batch` does after its kernel call (the tick count, the ground, and in
        Offboard the reference velocity :meth:`_tick_offboard` sets)."""
        if ticks > self.ticks:
            self.ticks = ticks
            self._update_ground()
            self._ground_ticks = 0
            if self.mode == MODE_OFFBOARD:
                kernels.row_ref_vel(self.ob)
