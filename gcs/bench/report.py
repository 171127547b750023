"""A suite measured ``--runs N`` times, summed up and shown: per row the median of every number
and its spread (min-max), printed as a table or JSON lines, or written as the suite's block of
docs/performance.md with its stamp (command, date, machine, software, load average before and
after the runs).

The runs are whole suites one after the other, so two variants a suite measures side by side
(case I with idle CPUs halted, then spinning) alternate: A B A B. A row of one run is matched
to the other runs' rows by its name (a name that repeats, by its place among the rows of that
name).
"""

from __future__ import annotations

import math
import re
import statistics
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

PERFORMANCE = Path("docs/performance.md")  #: the page of the bench blocks, in the repository
#: the stamp of a bench block, one line ``- KEY: value`` each, in this order
STAMP_KEYS = ("command", "date", "machine", "software", "load average (1, 5, 15 min)",
              "figures")
_STAMP_LINE = re.compile(r"^- ([^:\n]+): (.*)$", re.M)


def measure(run_once: Callable[[], list[dict]], runs: int,
            done: Callable[[int, float], None] = lambda _run, _s: None) -> list[list[dict]]:
    """The rows of ``runs`` calls of ``run_once``, one after the other; ``done(run, s)``
    after each (its number from 1, its wall time)."""
    measured = []
    for run in range(1, runs + 1):
        start = time.perf_counter()
        measured.append(run_once())
        done(run, time.perf_counter() - start)
    return measured


def summarise(runs: list[list[dict]]) -> list[dict]:
    """One row per row of the runs: every number the median of the runs' (NaN left out;
    whole numbers kept whole), ``spread`` ``{key: (min, max)}`` of the numbers that differ,
    any other value as it is when the runs agree, else their values joined by `` / ``;
    ``runs``: how many runs had the row, where not all did."""
    same: dict[tuple[str, int], list[dict]] = {}
    for rows in runs:
        seen: Counter[str] = Counter()
        for row in rows:
            same.setdefault((row["name"], seen[row["name"]]), []).append(row)
            seen[row["name"]] += 1
    summary = []
    for rows in same.values():
        out: dict = {}
        spread: dict[str, tuple[float, float]] = {}
        for key in dict.fromkeys(k for row in rows for k in row):
            values = [row[key] for row in rows if key in row]
            if all(_is_number(v) for v in values):
                finite = [v for v in values if not math.isnan(v)]
                out[key] = _median(finite)
                if finite and min(finite) != max(finite):
                    spread[key] = (min(finite), max(finite))
            else:
                texts = list(dict.fromkeys(_fmt(v) for v in values))
                out[key] = values[0] if len(texts) == 1 else " / ".join(texts)
        if len(rows) != len(runs):
            out["runs"] = len(rows)
        if spread:
            out["spread"] = spread
        summary.append(out)
    return summary


def _median(values: list) -> float | int:
    """The median (NaN of none); whole numbers stay whole where the median is one."""
    if not values:
        return math.nan
    median = statistics.median(values)
    whole = all(isinstance(v, int) for v in values) and float(median).is_integer()
    return int(median) if whole else median


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def cell(row: dict, key: str) -> str:
    """One value of a summary row as text: the median, then ``(min-max)`` where the runs
    differ."""
    text = _fmt(row.get(key, ""))
    if key in row.get("spread", {}):
        low, high = row["spread"][key]
        text += f" ({_fmt(low)}-{_fmt(high)})"
    return text


def _fmt(value: object) -> str:
    """A float with 4 significant digits (whole numbers from 1000 to 1e5, powers of ten
    beyond)."""
    if isinstance(value, float):
        if 1e3 <= abs(value) < 1e5:
            return f"{value:.0f}"
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.3e}"
    return str(value)


def _columns(rows: list[dict]) -> list[str]:
    return [k for k in dict.fromkeys(k for row in rows for k in row) if k != "spread"]


def print_table(rows: list[dict], machine: dict) -> None:
    """Summary rows as one plain-text table, then the machine."""
    columns = _columns(rows)
    cells = [[cell(row, c) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    for r in cells:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)))
    print(f"machine: {machine_line(machine)}, {software_line(machine)}")


def machine_line(machine: dict) -> str:
    return f"{machine['cores']} cores, {machine['cpu']}"


def software_line(machine: dict) -> str:
    return f"Python {machine['python']}, numba {machine['numba']}"


def stamp(command: str, machine: dict, load_before: tuple[float, ...],
          load_after: tuple[float, ...], runs: int, when: time.struct_time) -> dict[str, str]:
    """The stamp of a bench block (:data:`STAMP_KEYS`)."""
    loads = [" ".join(f"{x:.2f}" for x in load) for load in (load_before, load_after)]
    return dict(zip(STAMP_KEYS, (
        f"`{command}`",
        time.strftime("%Y-%m-%d %H:%M UTC", when),
        machine_line(machine),
        software_line(machine),
        f"{loads[0]} before, {loads[1]} after",
        "one run" if runs == 1 else
        f"the median of {runs} runs, (min-max) where the runs differ",
    ), strict=True))


def stamp_of(body: str) -> dict[str, str]:
    """The stamp lines of a bench block's text (those of :data:`STAMP_KEYS` it has)."""
    return {m.group(1): m.group(2) for m in _STAMP_LINE.finditer(body)
            if m.group(1) in STAMP_KEYS}


def markdown(rows: list[dict], stamp_lines: dict[str, str]) -> str:
    """The text of a bench block: its stamp, then one table per run of consecutive rows with
    the same columns."""
    lines = [f"- {key}: {stamp_lines[key]}" for key in STAMP_KEYS]
    groups: list[list[dict]] = []
    for row in rows:
        if groups and _columns(groups[-1]) == _columns([row]):
            groups[-1].append(row)
        else:
            groups.append([row])
    for group in groups:
        columns = _columns(group)
        lines += ["", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        lines += ["| " + " | ".join(_md(cell(row, c)) for c in columns) + " |" for row in group]
    return "\n".join(lines)


def _md(text: str) -> str:
    """A table cell's text: on one line, its bars escaped."""
    return " ".join(text.split()).replace("|", "\\|")
