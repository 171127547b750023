"""The avoidance strategies of section II.D: which obstacles the formation avoids as one body
(total) or vehicle by vehicle (minimal), and the influence distance ``rho0`` of each.

Combined picks per obstacle: minimal for an obstacle smaller than a quarter of the
leader-to-first-follower distance, total otherwise. The leader turns at the evasion radius
(:func:`leader_obstacles`): for total avoidance the formation is one body.
"""

from __future__ import annotations

import numpy as np

from gcs.guidance.apf import OB_R, ApfConfig


def uses_total(
    strategy: str, radii: np.ndarray, leader_follower2_dist: float, cfg: ApfConfig
) -> np.ndarray:
    """(M,) bool: which obstacles the strategy avoids totally (section II.D): all for total,
    none for minimal; combined: those with ``r >= combined_fraction * leader_follower2_dist``
    (2.24 m for the V)."""
    radii = np.asarray(radii, dtype=np.float64)
    if strategy == "total":
        return np.ones(radii.shape, dtype=bool)
    if strategy == "minimal":
        return np.zeros(radii.shape, dtype=bool)
    if strategy == "combined":
        return radii >= cfg.combined_fraction * leader_follower2_dist
    raise ValueError(f"unknown strategy {strategy!r} (total, minimal, combined)")


def rho0_for_obstacles(
    strategy: str,
    radii: np.ndarray,
    extent: float,
    leader_follower2_dist: float,
    cfg: ApfConfig,
) -> np.ndarray:
    """Influence distance ``rho0`` per obstacle (section II.D, III) -> (M,) [m].

    total: formation extent + margin (20 m for the V); minimal: ``a * r``, but at least
    ``minimal_floor_m`` (a vehicle at cruise speed needs about 4 m to turn away: with the
    paper's 2 r = 3 m for r = 1.5 it reaches the obstacle before the field has turned it);
    combined: per obstacle as :func:`uses_total`.
    """
    radii = np.asarray(radii, dtype=np.float64)
    total = uses_total(strategy, radii, leader_follower2_dist, cfg)
    minimal = np.maximum(cfg.minimal_factor * radii, cfg.minimal_floor_m)
    return np.where(total, extent + cfg.total_margin_m, minimal)


def leader_obstacles(obstacles: np.ndarray, rho0: np.ndarray, cfg: ApfConfig):
    """The leader's view of the obstacles: ``(obstacles', rho0')``; followers use them as
    they are.

    With ``leader_turns_at_rho0`` each obstacle grows by ``rho0 - total_margin_m`` (when
    positive) and its ``rho0`` shrinks by the same amount, which keeps the influence region
    ``rho <= rho0`` of the strategy. The leader carries the formation, and section III has
    it turn at its evasion radius ("avoidance is carried out at about 20 meters from the
    outer circle" for total, "about 40 meters" for minimal around r = 20); the bare field
    of eq. 26 with the paper's gains turns a vehicle only about 3-4 m from the surface
    (repulsion ~ 1/rho^3 against an attraction of 0.3 x 450 m). For total avoidance the
    growth is the formation's extent: the formation is one body ("so that the formation
    will avoid a safe distance for all quadcopters"). Both strategies grow an obstacle alike
    when their ``rho0`` agree (case III), so they fly alike, as the paper reports. Off: the
    paper's field for the leader too.
    """
    inflated = np.array(obstacles, dtype=np.float64).reshape(-1, 4)
    rho0 = np.asarray(rho0, dtype=np.float64)
    if not cfg.leader_turns_at_rho0:
        return inflated, rho0.copy()
    body = np.maximum(rho0 - cfg.total_margin_m, 0.0)
    inflated[:, OB_R] += body
    return inflated, rho0 - body
