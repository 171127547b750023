"""A study's results at a glance: a table per strategy and PNG plots.

From the records of :func:`gcs.sim.runner.run_points`, per strategy: the points, how many
failed (no summary: a bad value or an exception), and of the flown ones the share that
*succeeded* (reached the target with no collision), that reached it, that had a collision,
and the percentiles of the formation index (eq. 33, mean over the ``after_form_up`` window;
runs that never formed up have none). Plots: ``study.png`` (success and collision rates,
the index distribution) and, for a sweep over two keys, ``heatmap_STRATEGY.png`` (the
index over the two values).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

PERCENTILES = (5, 25, 50, 75, 95)
#: the index a study reports: eq. 33 averaged from form-up to the end
INDEX_WINDOW = "after_form_up"


def index_of(summary: dict) -> float | None:
    """The study's index of one run (None: never formed up)."""
    return (summary["index_windows"].get(INDEX_WINDOW) or {}).get("mean")


def succeeded(summary: dict) -> bool:
    return bool(summary["reached_target"]) and summary["collisions"] == 0


def strategy_rows(records: Sequence[dict]) -> list[dict]:
    """One row per strategy (in order of appearance): module docstring."""
    groups: dict[str, list[dict]] = {}
    for rec in records:
        groups.setdefault(rec["params"].get("strategy", "-"), []).append(rec)
    rows = []
    for strategy, recs in groups.items():
        flown = [r["summary"] for r in recs if r["error"] is None]
        index = np.array([v for v in map(index_of, flown) if v is not None], float)
        def share(n: int, of: int = len(flown)) -> float:
            return 100.0 * n / of if of else float("nan")

        row = {
            "strategy": strategy,
            "points": len(recs),
            "failed": len(recs) - len(flown),
            "success_pct": share(sum(map(succeeded, flown))),
            "reached_pct": share(sum(bool(s["reached_target"]) for s in flown)),
            "collision_pct": share(sum(s["collisions"] > 0 for s in flown)),
            "formed_up": int(index.size),
        }
        for p in PERCENTILES:
            row[f"index_p{p}"] = float(np.percentile(index, p)) if index.size else None
        rows.append(row)
    return rows


def format_rows(rows: Sequence[dict]) -> str:
    """:func:`strategy_rows` as an aligned text table."""
    head = (f"{'strategy':10}{'points':>8}{'failed':>8}{'success':>9}{'reached':>9}"
            f"{'collided':>10}  index after form-up p5 / p25 / p50 / p75 / p95 [m]")
    lines = [head]
    for r in rows:
        pcts = " / ".join("-" if r[f"index_p{p}"] is None else f"{r[f'index_p{p}']:.3f}"
                          for p in PERCENTILES)
        lines.append(f"{r['strategy']:10}{r['points']:8d}{r['failed']:8d}"
                     f"{r['success_pct']:8.1f}%{r['reached_pct']:8.1f}%"
                     f"{r['collision_pct']:9.1f}%  {pcts}")
    return "\n".join(lines)


def write_plots(folder: Path, records: Sequence[dict], title: str,
                grid_keys: Sequence[str] = ()) -> list[Path]:
    """``study.png`` and, with two ``grid_keys``, a heat map per strategy; the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = strategy_rows(records)
    names = [r["strategy"] for r in rows]
    fig, (rates, dist) = plt.subplots(1, 2, figsize=(11, 4.5))
    x = np.arange(len(rows))
    rates.bar(x - 0.2, [r["success_pct"] for r in rows], 0.4, label="success")
    rates.bar(x + 0.2, [r["collision_pct"] for r in rows], 0.4, label="collision")
    rates.set(xticks=x, xticklabels=names, ylabel="share of flown points [%]", ylim=(0, 100))
    rates.legend()
    values = {name: [v for r in records
                     if r["error"] is None and r["params"].get("strategy", "-") == name
                     and (v := index_of(r["summary"])) is not None] for name in names}
    everything = [v for vs in values.values() for v in vs]
    if everything:
        edges = np.histogram_bin_edges(everything, bins=40)
        for name, vs in values.items():
            if vs:
                dist.hist(vs, bins=edges, alpha=0.5, label=name)
    dist.set(xlabel=f"formation index, eq. 33, {INDEX_WINDOW} [m]", ylabel="points")
    dist.legend()
    fig.suptitle(title)
    out = [folder / "study.png"]
    fig.savefig(out[0], dpi=90)
    plt.close(fig)
    if len(grid_keys) == 2:
        for name in names:
            out.append(_heatmap(folder / f"heatmap_{name}.png", records, name, grid_keys, title))
    return out


def _heatmap(path: Path, records: Sequence[dict], strategy: str, keys: Sequence[str],
             title: str) -> Path:
    import matplotlib.pyplot as plt

    mine = [r for r in records if r["params"].get("strategy", "-") == strategy]
    xs = sorted({r["params"][keys[0]] for r in mine}, key=_order)
    ys = sorted({r["params"][keys[1]] for r in mine}, key=_order)
    grid = np.full((len(ys), len(xs)), np.nan)
    for r in mine:
        value = None if r["error"] is not None else index_of(r["summary"])
        if value is not None:
            grid[ys.index(r["params"][keys[1]]), xs.index(r["params"][keys[0]])] = value
    fig, ax = plt.subplots(figsize=(1.2 * len(xs) + 3, 0.8 * len(ys) + 2.5))
    image = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
    for (j, i), value in np.ndenumerate(grid):
        ax.text(i, j, "-" if np.isnan(value) else f"{value:.3f}", ha="center", va="center",
                color="w", fontsize=8)
    ax.set(xticks=range(len(xs)), xticklabels=[str(v) for v in xs], xlabel=keys[0],
           yticks=range(len(ys)), yticklabels=[str(v) for v in ys], ylabel=keys[1],
           title=f"{title}: {strategy}, index {INDEX_WINDOW} [m]")
    fig.colorbar(image, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _order(value) -> tuple:
    """Numbers by value before anything else by text."""
    return (0, float(value), "") if isinstance(value, int | float) else (1, 0.0, str(value))
