"""Distributed guidance route (section II.C, eq. 21-24): formations as data.

A formation is a tree. Vehicle 0 is the leader (guide -1, it flies to the mission target);
every other vehicle ``i`` has a guide ``g`` and an offset, and its guidance point is its guide's
**current** position plus the offset (eq. 21-24): each follower needs only its guide's state.
Offsets are world frame (ENU, metres) as in the paper; with ``rotate_with_course`` they are
rotated about the vertical by ``leader course - reference_course_deg``, so a formation written
for the paper's 45 degree route turns with the leader. docs/outer-loop.md maps
every equation to its function and lists the designer's choices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from common import config


@dataclass(frozen=True)
class Member:
    """One vehicle of the tree (its index is its position in ``FormationConfig.vehicles``)."""

    guide: int  #: index of the vehicle it follows; -1 for the leader
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  #: from the guide [m; ENU]


@dataclass(frozen=True)
class FormationConfig:
    """``configs/formations/*.yaml``: the guidance-route tree."""

    vehicles: tuple[Member, ...]
    rotate_with_course: bool = False  #: False = the paper's world-frame offsets
    reference_course_deg: float = 45.0  #: course the offsets are written for (paper's route)
    course_hold_m: float = 5.0  #: keep the previous course this close to the target [m]

    def __post_init__(self) -> None:
        if not self.vehicles or self.vehicles[0].guide != -1:
            raise ValueError("vehicles[0] must be the leader (guide: -1)")
        if any(self.vehicles[0].offset_m):
            raise ValueError("the leader's offset_m must be [0, 0, 0]")
        n = len(self.vehicles)
        for i, member in enumerate(self.vehicles[1:], start=1):
            if not 0 <= member.guide < n or member.guide == i:
                raise ValueError(f"vehicles[{i}].guide must be another vehicle's index")
        for i in range(n):  # every chain of guides must reach the leader
            j, steps = i, 0
            while j != 0:
                j, steps = self.vehicles[j].guide, steps + 1
                if steps > n:
                    raise ValueError(f"vehicles[{i}]: the guides form a cycle")
        if not self.course_hold_m >= 0.0:
            raise ValueError("course_hold_m must be >= 0")

    @property
    def size(self) -> int:
        return len(self.vehicles)

    def guides(self) -> np.ndarray:
        """``(N,)`` int64 guide indices (leader: -1), the kernel's layout."""
        return np.array([m.guide for m in self.vehicles], dtype=np.int64)

    def offsets(self) -> np.ndarray:
        """``(N, 3)`` float64 offsets from the guide [m; ENU at the reference course]."""
        return np.array([m.offset_m for m in self.vehicles], dtype=np.float64).reshape(-1, 3)


def load_formation(name: str | Path = "v5") -> FormationConfig:
    """Load ``configs/formations/NAME.yaml`` (or a path)."""
    return config.load(FormationConfig, name, "formations")


def _from_offsets(guides: list[int], offsets: list[tuple[float, float, float]]) -> FormationConfig:
    return FormationConfig(
        vehicles=tuple(
            Member(g, tuple(float(c) for c in o)) for g, o in zip(guides, offsets, strict=True)
        )
    )


def v_formation(
    l_m: float = 2.0, v_rad: float = math.pi / 4, c_near: float = 2.0, c_far: float = 6.0
) -> FormationConfig:
    """The paper's V, eq. 21-24 (v = pi/4 reproduces Table IV; the printed pi/2 gives a line).

    With ``l = l_m``, ``v = v_rad``: follower 1 (the paper's 2) = leader + (c_near l sin v,
    -c_far l cos v, 0), follower 2 (the paper's 3) = leader + (-c_far l sin v, c_near l cos v,
    0); 3 and 4 repeat them from 1 and 2.
    """
    right = (c_near * l_m * math.sin(v_rad), -c_far * l_m * math.cos(v_rad), 0.0)
    left = (-c_far * l_m * math.sin(v_rad), c_near * l_m * math.cos(v_rad), 0.0)
    return _from_offsets([-1, 0, 0, 1, 2], [(0.0, 0.0, 0.0), right, left, right, left])


def _track_to_world(back_m: float, right_m: float, course_deg: float) -> tuple[float, float, float]:
    """A point ``back_m`` behind and ``right_m`` right of a vehicle flying ``course_deg``."""
    c, s = math.cos(math.radians(course_deg)), math.sin(math.radians(course_deg))
    return (-back_m * c + right_m * s, -back_m * s - right_m * c, 0.0)


def wedge(n: int, spacing_m: float, angle_rad: float, course_deg: float = 45.0) -> FormationConfig:
    """A wedge of ``n`` vehicles trailing the leader, written for ``course_deg``.

    Odd vehicles form the right arm, even ones the left; each is ``spacing_m`` from its guide
    (the previous vehicle of its arm, the leader for 1 and 2), at ``angle_rad`` from the
    backward track direction. ``wedge(5, sqrt(80), atan(2))`` is the paper's V.
    """
    back, side = spacing_m * math.cos(angle_rad), spacing_m * math.sin(angle_rad)
    guides, offsets = [-1], [(0.0, 0.0, 0.0)]
    for i in range(1, n):
        guides.append(max(i - 2, 0))
        offsets.append(_track_to_world(back, side if i % 2 else -side, course_deg))
    return _from_offsets(guides, offsets)


def line(n: int, spacing_m: float, course_deg: float = 45.0) -> FormationConfig:
    """Line abreast: the leader in the middle, arms ``spacing_m`` apart across the track."""
    return wedge(n, spacing_m, math.pi / 2, course_deg)


def grid(n: int, spacing_m: float, course_deg: float = 45.0) -> FormationConfig:
    """Rows of ``ceil(sqrt(n))`` vehicles, the leader at the front left corner.

    The front row is a chain to the right of the leader; every vehicle behind it follows the
    vehicle in front of it (tree depth about ``2 sqrt(n)``).
    """
    cols = math.isqrt(n - 1) + 1 if n > 1 else 1
    guides, offsets = [-1], [(0.0, 0.0, 0.0)]
    for i in range(1, n):
        if i < cols:
            guides.append(i - 1)
            offsets.append(_track_to_world(0.0, spacing_m, course_deg))
        else:
            guides.append(i - cols)
            offsets.append(_track_to_world(spacing_m, 0.0, course_deg))
    return _from_offsets(guides, offsets)


@njit(cache=True)
def guidance_points(
    positions: np.ndarray, guides: np.ndarray, offsets: np.ndarray, rotation_rad: float
) -> np.ndarray:
    """Eq. 21-24: ``(N, 3)`` points the vehicles track = guide's current position + offset.

    ``positions`` (N, 3) [m; ENU] are the vehicles' current positions; offsets are rotated about
    the vertical by ``rotation_rad`` (0 for the paper's world-frame offsets, see
    :func:`formation_rotation_rad`). The leader's row (guide -1) is its own position: its
    target is the mission target, and its guidance-point error is zero by definition.
    """
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    out = np.empty_like(positions)
    for i in range(positions.shape[0]):
        g = guides[i]
        if g < 0:
            out[i] = positions[i]
            continue
        dx, dy = offsets[i, 0], offsets[i, 1]
        out[i, 0] = positions[g, 0] + c * dx - s * dy
        out[i, 1] = positions[g, 1] + s * dx + c * dy
        out[i, 2] = positions[g, 2] + offsets[i, 2]
    return out


def leader_course_rad(
    leader_m: np.ndarray, target_m: np.ndarray, previous_rad: float, hold_m: float
) -> float:
    """The leader's course: bearing from it to the mission target [rad, ENU, from east CCW].

    Within ``hold_m`` (horizontal) of the target the bearing is ill-defined: the previous value
    is kept (the caller owns that state; start it at the reference course).
    """
    dx, dy = float(target_m[0] - leader_m[0]), float(target_m[1] - leader_m[1])
    if math.hypot(dx, dy) <= hold_m:
        return previous_rad
    return math.atan2(dy, dx)


def formation_rotation_rad(cfg: FormationConfig, leader_course: float) -> float:
    """Rotation for :func:`guidance_points`: 0, or ``leader course - reference course``."""
    if not cfg.rotate_with_course:
        return 0.0
    return leader_course - math.radians(cfg.reference_course_deg)


def ideal_positions(cfg: FormationConfig) -> np.ndarray:
    """``(N, 3)`` positions in the ideal formation relative to the leader (no rotation)."""
    guides, offsets = cfg.guides(), cfg.offsets()
    out = np.zeros((cfg.size, 3))
    placed = np.zeros(cfg.size, dtype=bool)
    placed[0] = True
    for i in range(cfg.size):
        chain, j = [], i
        while not placed[j]:
            chain.append(j)
            j = guides[j]
        for k in reversed(chain):
            out[k] = out[guides[k]] + offsets[k]
            placed[k] = True
    return out


def formation_extent(cfg: FormationConfig) -> float:
    """Largest leader-to-follower distance in the ideal formation [m] (17.8885 for the V)."""
    return float(np.max(np.linalg.norm(ideal_positions(cfg), axis=1)))


def leader_to_first_follower_distance(cfg: FormationConfig) -> float:
    """Distance from the leader to its nearest direct follower [m] (the paper's leader to
    follower 2 or 3: 8.9443 for the V); 0 for a formation of one."""
    direct = [np.linalg.norm(m.offset_m) for m in cfg.vehicles[1:] if m.guide == 0]
    return float(min(direct)) if direct else 0.0


@dataclass(frozen=True)
class Survivors:
    """The formation left after some vehicles are lost (:func:`reparent`).

    ``rows[r]`` is the original index of the vehicle in row ``r``; row 0 is the (new) leader.
    ``guides`` and ``offsets`` are the tree of the rows (guide -1 for row 0), ``distances``
    each row's distance from the leader in the ideal formation.
    """

    rows: tuple[int, ...]
    guides: np.ndarray  #: (R,) int64 row of each row's guide, -1 for the leader
    offsets: np.ndarray  #: (R, 3) offset from the guide [m; ENU at the reference course]
    distances: np.ndarray  #: (R,) distance from the leader in the ideal formation [m]

    def row_of(self, index: int) -> int:
        """The row of original vehicle ``index`` (ValueError if it is lost)."""
        return self.rows.index(index)


def next_leader(guides: np.ndarray, lost: frozenset[int] | set[int]) -> int:
    """Who leads when the leader (0) and ``lost`` are gone: the first surviving vehicle in the
    tree's breadth-first order (children by index), or -1 if none survives."""
    return next((i for i in _tree_order(guides) if i not in lost), -1)


def reparent(guides: np.ndarray, offsets: np.ndarray, lost: frozenset[int] | set[int]
             ) -> Survivors:
    """The tree of the vehicles not in ``lost`` (original indices; the leader is 0).

    Each survivor takes as guide its nearest surviving ancestor, with the composed offset
    (the sum along the chain, eq. 21-24 applied through the lost vehicles), so it keeps its
    place in the formation. If the leader is lost, :func:`next_leader` leads and every
    survivor without a surviving ancestor follows it at its ideal place relative to it. Only
    the tree and the lost set decide, so every station that sees the same losses builds the
    same tree. Raises ValueError if nobody survives.
    """
    n = len(guides)
    leader = 0 if 0 not in lost else next_leader(guides, lost)
    if leader < 0:
        raise ValueError("every vehicle of the formation is lost")
    ideal = np.zeros((n, 3))  # positions relative to the leader 0 (no rotation)
    for i in _tree_order(guides):
        if guides[i] >= 0:
            ideal[i] = ideal[guides[i]] + offsets[i]
    rows = (leader, *[i for i in range(n) if i != leader and i not in lost])
    row_of = {i: r for r, i in enumerate(rows)}
    new_guides = np.full(len(rows), -1, np.int64)
    new_offsets = np.zeros((len(rows), 3))
    for r, i in enumerate(rows[1:], start=1):
        a = guides[i]
        while a >= 0 and a in lost:
            a = guides[a]
        if a >= 0:  # the chain's offsets, as eq. 21-24 places it through the lost ones
            new_offsets[r] = _chain_offset(guides, offsets, i, a)
        else:  # its chain ended at the lost leader: its ideal place from the new one
            a = leader
            new_offsets[r] = ideal[i] - ideal[leader]
        new_guides[r] = row_of[a]
    distances = np.linalg.norm(ideal[list(rows)] - ideal[leader], axis=1)
    return Survivors(rows, new_guides, new_offsets, distances)


def _tree_order(guides: np.ndarray) -> list[int]:
    """Indices with every guide before the vehicles it guides."""
    order, k = [0], 0
    while k < len(order):
        order += [j for j in range(len(guides)) if guides[j] == order[k]]
        k += 1
    return order


def _chain_offset(guides: np.ndarray, offsets: np.ndarray, i: int, ancestor: int) -> np.ndarray:
    """The sum of the offsets from ``ancestor`` down to ``i`` (``i``'s own first: the same
    sum in any order, written out so an unchanged tree keeps its offsets to the bit)."""
    total = offsets[i].copy()
    j = guides[i]
    while j != ancestor:
        total = total + offsets[j]
        j = guides[j]
    return total
