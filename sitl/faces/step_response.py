"""The step response of firmware flying the Qdrone beside the paper's own inner loop.

A face's true trajectory (``--trajectory``: ``t,x,y,z``, ENU metres from the start, 50 Hz of
sim time) of a flight that took off to a height and then flew legs is set beside the same
commands given in-process to the paper's inner loop on the same airframe
(:func:`sitl.model.stepping.advance`, the kernel ``qswarm sitl`` flies with): from rest on
the ground, the take-off target at once, each later target as long after lift-off as the
firmware got it after its own lift-off. Both time axes start at lift-off (the first row more
than :data:`LIFTOFF_M` above the ground), which leaves out the firmware's arming and
spin-up. :func:`write_step_response` writes the two flights on one time grid
(``step-response.csv``), plots height and east position against time
(``step-response.png``) and returns rise time, overshoot and settling time of each step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sitl.faces.process import TRAJECTORY_HZ

LIFTOFF_M = 0.05  #: a flight has lifted off once this high above its start [m]
SETTLED = 0.05  #: settled within this fraction of the step of its target
RISE = (0.1, 0.9)  #: the rise time runs between these fractions of the step
CSV_NAME, PNG_NAME = "step-response.csv", "step-response.png"


@dataclass(frozen=True)
class StepMetrics:
    """One step of one axis as one flier flew it."""

    flier: str
    axis: str  #: "height" (z) or "east" (x)
    step_m: float  #: target minus start
    rise_s: float  #: from 10 % to 90 % of the step (NaN: never reached 90 %)
    overshoot_m: float  #: furthest past the target, along the step (0: never past it)
    settle_s: float  #: from the step until it stays within 5 % of the step (NaN: never)

    @property
    def overshoot_pct(self) -> float:
        return 100.0 * self.overshoot_m / abs(self.step_m)

    def line(self) -> str:
        return (f"{self.flier} {self.axis} step {self.step_m:g} m: rise (10-90 %) "
                f"{self.rise_s:.2f} s, overshoot {self.overshoot_m:.2f} m "
                f"({self.overshoot_pct:.1f} %), settled within 5 % after {self.settle_s:.2f} s")


def step_metrics(flier: str, axis: str, t: np.ndarray, y: np.ndarray, start: float,
                 target: float) -> StepMetrics:
    """The metrics of ``y`` (times ``t`` [s] from the step) stepping from ``start`` to
    ``target``."""
    step = target - start
    progress = (y - start) / step  # 0 at the start, 1 at the target
    crossed = [np.flatnonzero(progress >= f) for f in RISE]
    rise = (t[crossed[1][0]] - t[crossed[0][0]]) if crossed[1].size else math.nan
    overshoot = max(0.0, float(np.max(progress) - 1.0)) * abs(step)
    outside = np.flatnonzero(np.abs(progress - 1.0) > SETTLED)
    if outside.size == 0:
        settle = float(t[0])
    elif outside[-1] + 1 < len(t):
        settle = float(t[outside[-1] + 1])
    else:
        settle = math.nan
    return StepMetrics(flier, axis, step, float(rise), overshoot, settle)


def liftoff_index(z: np.ndarray) -> int:
    """The first row more than :data:`LIFTOFF_M` above the start; ValueError if none."""
    up = np.flatnonzero(z > LIFTOFF_M)
    if up.size == 0:
        raise ValueError("the flight never lifted off")
    return int(up[0])


def inner_loop_flight(cfg, commands: Sequence[tuple[float, Sequence[float]]], seconds: float,
                      heading_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The paper's inner loop flying ``cfg`` (a vehicle config) from rest on the ground at the
    origin, heading ``heading_deg`` from north, for ``seconds`` after lift-off: ``commands``
    are ``(t_s, target)`` (target ENU [m], yaw setpoint east), the first from the start, each
    other ``t_s`` after lift-off. Rows ``(t from lift-off, position)`` every
    1 / :data:`TRAJECTORY_HZ` s."""
    from sitl.model.control import SETPOINT_SIZE
    from sitl.model.dynamics import QW, QZ, Z, hover_state
    from sitl.model.stepping import advance

    rates = cfg.rates
    air, gains = cfg.airframe.as_array(), cfg.inner_loop.as_array()
    ticks = max(1, round(rates.control_hz / TRAJECTORY_HZ))
    dt = ticks / rates.control_hz
    s = hover_state()[None].copy()
    yaw = math.pi / 2.0 - math.radians(heading_deg)
    s[0, QW], s[0, QZ] = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    sp = np.zeros((1, SETPOINT_SIZE))
    sp[0, :3] = commands[0][1]
    later = sorted(commands[1:], key=lambda c: c[0])
    rows, t, liftoff = [], 0.0, None
    while liftoff is None or t - liftoff <= seconds + 1e-9:
        if liftoff is None and s[0, Z] > LIFTOFF_M:
            liftoff = t
        if liftoff is not None:
            while later and t - liftoff >= later[0][0] - 1e-9:
                sp[0, :3] = later.pop(0)[1]
            rows.append((t - liftoff, *s[0, :3]))
        if liftoff is None and t > 60.0:
            raise ValueError("the inner loop never lifted off")
        advance(s, sp, air, gains, rates.physics_dt_s, rates.physics_per_control, ticks)
        t += dt
    out = np.array(rows)
    return out[:, 0], out[:, 1:]


def write_step_response(folder: Path, flier: str, trajectory: Path,
                        commands: Sequence[tuple[float, Sequence[float]]], end_s: float,
                        cfg, heading_deg: float = 0.0) -> list[StepMetrics]:
    """Compare the flight of ``trajectory`` (a face's ``--trajectory`` file) by ``flier``
    with the paper's inner loop (module docstring) and write :data:`CSV_NAME` and
    :data:`PNG_NAME` into ``folder``. ``commands`` are ``(t_s, target)``: the take-off
    target first (its time is the lift-off's), then each later one at the firmware's sim
    time; the comparison ends at ``end_s`` (sim time). The first is a height step, the
    second an east step; their metrics for both fliers come back, firmware first."""
    true = np.loadtxt(trajectory, delimiter=",", ndmin=2)
    lift = liftoff_index(true[:, 3])
    t0 = true[lift, 0]
    relative = [(0.0, commands[0][1])] + [(t - t0, p) for t, p in commands[1:]]
    seconds = end_s - t0
    grid = np.arange(0.0, seconds + 1e-9, 1.0 / TRAJECTORY_HZ)
    firmware = np.column_stack([np.interp(grid, true[:, 0] - t0, true[:, k]) for k in (1, 2, 3)])
    t_loop, loop = inner_loop_flight(cfg, relative, seconds, heading_deg)
    ours = np.column_stack([np.interp(grid, t_loop, loop[:, k]) for k in range(3)])
    command = np.array([next(p for t, p in reversed(relative) if t <= g + 1e-9) for g in grid])

    _write_csv(folder / CSV_NAME, grid, command, firmware, ours)
    metrics = []
    height_target, leg_t, east_target = relative[0][1][2], relative[1][0], relative[1][1][0]
    leg = grid >= leg_t - 1e-9
    for name, pos in ((flier, firmware), ("paper inner loop", ours)):
        metrics.append(step_metrics(name, "height", grid, pos[:, 2], 0.0, height_target))
        metrics.append(step_metrics(name, "east", grid[leg] - leg_t, pos[leg, 0],
                                    float(relative[0][1][0]), east_target))
    _plot(folder / PNG_NAME, flier, grid, command, firmware, ours, metrics)
    return metrics


def _write_csv(path: Path, t, command, firmware, ours) -> None:
    head = "t_s,x_cmd,y_cmd,z_cmd,x_fw,y_fw,z_fw,x_loop,y_loop,z_loop\n"
    rows = np.column_stack([t, command, firmware, ours])
    path.write_text(head + "".join(",".join(f"{v:.4f}" for v in r) + "\n" for r in rows))


def _plot(path: Path, flier: str, t, command, firmware, ours, metrics) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for ax, k, axis, label in ((axes[0], 2, "height", "height z [m]"),
                               (axes[1], 0, "east", "east x [m]")):
        fw, loop = (next(m for m in metrics if m.flier == who and m.axis == axis)
                    for who in (flier, "paper inner loop"))
        ax.step(t, command[:, k], where="post", color="grey", ls=":", label="command")
        ax.plot(t, firmware[:, k], label=f"{flier}: rise {fw.rise_s:.2f} s, "
                f"overshoot {fw.overshoot_pct:.1f} %")
        ax.plot(t, ours[:, k], ls="--", label=f"paper inner loop: rise {loop.rise_s:.2f} s, "
                f"overshoot {loop.overshoot_pct:.1f} %")
        ax.set(ylabel=label)
        ax.legend(fontsize=8)
    axes[0].set(title=f"step response of the Qdrone: {flier} and the paper's inner loop")
    axes[1].set(xlabel="t from lift-off [s]")
    fig.savefig(path, dpi=90)
    plt.close(fig)
