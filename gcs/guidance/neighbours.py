"""Every vehicle's position reference at once (eq. 28), with a cell grid for the
vehicle-vehicle repulsion of eq. 27 (numba).

A vehicle's neighbours within ``rho_uav`` lie in the 27 cells around it, so the cost per vehicle
stays bounded as N grows; the candidates are summed in ascending vehicle index, as the
one-vehicle path (:func:`gcs.guidance.apf.position_reference`) sums them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gcs.guidance.apf import (
    APF_RHO_UAV,
    add_pair_force,
    constants,
    goal_terms,
    reference,
    row3,
)


@njit(cache=True, error_model="numpy")
def _cell_keys(positions: np.ndarray, cell: float):
    """Integer cell coordinates ``(N, 3)``, their lower corner and the grid's shape."""
    cells = np.floor(positions / cell).astype(np.int64)
    lo = np.empty(3, dtype=np.int64)
    shape = np.empty(3, dtype=np.int64)
    for a in range(3):
        lo[a] = cells[:, a].min()
        shape[a] = cells[:, a].max() - lo[a] + 1
    keys = ((cells[:, 0] - lo[0]) * shape[1] + (cells[:, 1] - lo[1])) * shape[2] + (
        cells[:, 2] - lo[2]
    )
    return cells - lo, shape, keys


@njit(cache=True, error_model="numpy")
def _grid_neighbours(
    i: int,
    cells: np.ndarray,
    shape: np.ndarray,
    order: np.ndarray,
    sorted_keys: np.ndarray,
    out: np.ndarray,
) -> int:
    """The vehicles other than ``i`` in the 27 cells around it, ascending, into ``out`` ->
    their count. For a given x and y cell the z cells are consecutive keys: one range."""
    count = 0
    z_lo, z_hi = max(cells[i, 2] - 1, 0), min(cells[i, 2] + 1, shape[2] - 1)
    for ox in range(max(cells[i, 0] - 1, 0), min(cells[i, 0] + 2, shape[0])):
        for oy in range(max(cells[i, 1] - 1, 0), min(cells[i, 1] + 2, shape[1])):
            column = (ox * shape[1] + oy) * shape[2]
            lo = np.searchsorted(sorted_keys, column + z_lo, side="left")
            hi = np.searchsorted(sorted_keys, column + z_hi, side="right")
            for k in range(lo, hi):
                j = order[k]
                if j == i:
                    continue
                at = count  # insertion sort: a handful of candidates
                while at > 0 and out[at - 1] > j:
                    out[at] = out[at - 1]
                    at -= 1
                out[at] = j
                count += 1
    return count


@njit(cache=True, error_model="numpy", inline="always")
def _reference_of(
    i: int,
    positions: np.ndarray,
    targets: np.ndarray,
    obstacles: np.ndarray,
    rho0: np.ndarray,
    scales: np.ndarray,
    params: np.ndarray | tuple,
    others: np.ndarray,
    count: int,
    out: np.ndarray,
) -> None:
    """Row ``i`` of :func:`position_references` with the neighbours ``others[:count]``."""
    x, target = row3(positions, i), row3(targets, i)
    goal = goal_terms(x, target, params)
    f_quad = (0.0, 0.0, 0.0)
    for k in range(count):
        f_quad = add_pair_force(x, target, row3(positions, others[k]), goal, params, f_quad)
    ref = reference(x, target, obstacles, rho0, f_quad, scales[i], goal, params)
    out[i, 0], out[i, 1], out[i, 2] = ref


#: up to this many vehicles, every other vehicle is a candidate (cheaper than the cell grid)
ALL_PAIRS_UP_TO = 16


@njit(cache=True, error_model="numpy")
def position_references(
    positions: np.ndarray,
    targets: np.ndarray,
    obstacles: np.ndarray,
    rho0: np.ndarray,
    scales: np.ndarray,
    params: np.ndarray,
    rows: np.ndarray,
) -> np.ndarray:
    """:func:`position_reference` of vehicles ``rows`` at once -> (N, 3), bit-identical to it
    (the other rows are left unset).

    Vehicle-vehicle repulsion uses a uniform grid of cells of size ``rho_uav`` (sorted cell
    keys, binary search): a vehicle's neighbours within ``rho_uav`` lie in the 27 cells around
    it, so the cost is about N when the density is bounded. The candidates are summed in
    ascending vehicle index, as the one-vehicle path does (up to ``ALL_PAIRS_UP_TO`` vehicles
    the candidates are simply all the others: the same pairs pass eq. 27's distance test).
    """
    n = positions.shape[0]
    out = np.empty((n, 3))
    others = np.empty(n, dtype=np.int64)
    c = constants(params)
    if n <= ALL_PAIRS_UP_TO:
        for i in rows:
            for j in range(n - 1):
                others[j] = j if j < i else j + 1
            _reference_of(i, positions, targets, obstacles, rho0, scales, c, others, n - 1, out)
        return out
    # a hair larger than rho_uav, so that rounding never puts a pair within rho_uav two cells apart
    cells, shape, keys = _cell_keys(positions, params[APF_RHO_UAV] * (1.0 + 1e-9))
    order = np.argsort(keys, kind="mergesort")
    sorted_keys = keys[order]
    for i in rows:
        count = _grid_neighbours(i, cells, shape, order, sorted_keys, others)
        _reference_of(i, positions, targets, obstacles, rho0, scales, c, others, count, out)
    return out
