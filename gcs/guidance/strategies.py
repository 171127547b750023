"""The avoidance strategies of section II.D: which obstacles the formation avoids as one body
(total) or vehicle by vehicle (minimal), and the influence distance ``rho0`` of each.

Combined picks per obstacle: minimal for an obstacle smaller than a quarter of the
leader-to-first-follower distance, total otherwise. Total avoidance treats the formation as one
body: for the leader each such obstacle is inflated by the formation's extent.
"""

from __future__ import annotations

import numpy as np

from gcs.guidance.apf import OB_R, ApfConfig


def uses_total(
    strategy: str, radii: np.ndarray, leader_follower2_dist: float, cfg: ApfConfig
) -> np.ndarray:
    """(M,) bool: which obstacles the strategy avoids totally (paper-notes 7): all for total,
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
    """Influence distance ``rho0`` per obstacle (paper-notes 7) -> (M,) [m].

    total: formation extent + margin (20 m for the V); minimal: ``a * r``, but at least
    ``minimal_floor_m`` (a vehicle at cruise speed needs about 4 m to turn away: with the
    paper's 2 r = 3 m for r = 1.5 it reaches the obstacle before the field has turned it);
    combined: per obstacle as :func:`uses_total`.
    """
    radii = np.asarray(radii, dtype=np.float64)
    total = uses_total(strategy, radii, leader_follower2_dist, cfg)
    minimal = np.maximum(cfg.minimal_factor * radii, cfg.minimal_floor_m)
    return np.where(total, extent + cfg.total_margin_m, minimal)


def leader_obstacles(obstacles: np.ndarray, rho0: np.ndarray, total: np.ndarray, extent: float):
    """The leader's view of the obstacles avoided totally: the formation is one body.

    Section II.D: "the formation will be treated as one body ... so that the formation will
    avoid a safe distance for all quadcopters". The leader carries the formation (radius =
    its extent), so for it each such obstacle is inflated by the extent: ``rho`` becomes the
    distance from the formation's outline to the surface and ``rho0`` shrinks by the same
    amount (the margin), which keeps the influence region ``rho <= rho0`` of the strategy.
    Returns ``(obstacles', rho0')``; followers use the obstacles as they are.
    """
    inflated = np.array(obstacles, dtype=np.float64).reshape(-1, 4)
    body = np.where(total, extent, 0.0)
    inflated[:, OB_R] += body
    return inflated, np.asarray(rho0, dtype=np.float64) - body
