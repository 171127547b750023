"""How a run's processes are scheduled (Linux): the vehicles' policy and what idle CPUs do.

**Vehicles** (``--vehicle-scheduling``, :data:`VEHICLE_SCHEDULING`): ``batch`` runs each
vehicle process as ``SCHED_BATCH``, so a vehicle woken by its grant does not preempt the
ground station that sent it; ``normal`` (the default) leaves them as started. On a 2-core
machine shared with other jobs, batch vehicles also wait behind those jobs after every grant
and lockstep ran slower with them (docs/ground-station.md), so :data:`BATCH_IN_LOCKSTEP` is
off. A lower priority needs no privilege; where the OS has no such policy nothing changes.

**Idle CPUs** (``--idle-cpus``, :data:`IDLE_CPUS`): ``halt`` (the default everywhere) leaves
them to the OS. ``spin`` starts one spinner per CPU while the run lasts: a
``python -m gcs.station.scheduling CPU PARENT`` child pinned to its CPU under ``SCHED_IDLE``.
It runs only when nothing else on that CPU is runnable and any other process that wakes there
preempts it at once, so it takes no CPU time from the run; it only keeps the CPU from halting.
On a virtual machine a halted virtual CPU is woken through the host, and a lockstep tick
hands the turn between processes a dozen times (``qswarm bench swarm``, row ``machine/wake``:
a ping-pong between two CPUs with and without spinners). The price is that every core shows
100 % busy, burns power and, on a shared host, takes host CPU time from other machines, so it
is an option for a dedicated VM, never the default (docs/ground-station.md has the measured
effect). Where there is no ``SCHED_IDLE`` (not Linux), ``spin`` starts nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from contextlib import ExitStack

VEHICLE_SCHEDULING = ("normal", "batch")  #: ``--vehicle-scheduling``
IDLE_CPUS = ("halt", "spin")  #: ``--idle-cpus``: what the CPUs do when the run leaves them idle
#: whether lockstep vehicles default to ``batch`` (realtime ones are always ``normal`` by
#: default: there each vehicle's own wake-up latency counts)
BATCH_IN_LOCKSTEP = False
_PARENT_CHECK_LOOPS = 200_000  #: a spinner checks its parent every this many loops (~5 ms)


def schedule_run(stack: ExitStack, lockstep: bool, scheduling: str | None = None,
                 idle_cpus: str | None = None) -> Callable[[int], None]:
    """Start what ``idle_cpus`` asks for (default ``halt``: nothing; ``spin``:
    :func:`keep_awake` until ``stack`` closes); return the function that schedules one
    vehicle process (by pid) as ``scheduling`` says (None: ``batch`` in lockstep if
    :data:`BATCH_IN_LOCKSTEP`, else ``normal``)."""
    if (idle_cpus or "halt") == "spin":
        keep_awake(stack)
    if scheduling is None:
        scheduling = "batch" if lockstep and BATCH_IN_LOCKSTEP else "normal"
    if scheduling == "batch":
        return schedule_batch
    return lambda pid: None


def schedule_batch(pid: int) -> None:
    """SCHED_BATCH for process ``pid`` where the OS has it; elsewhere nothing."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(pid, os.SCHED_BATCH, os.sched_param(0))


def keep_awake(stack: ExitStack) -> list[subprocess.Popen]:
    """Start one spinner per CPU this process may run on, each stopped when ``stack`` closes
    (and by itself when this process dies); none without ``SCHED_IDLE``."""
    if not hasattr(os, "SCHED_IDLE"):
        return []
    spinners = []
    for cpu in sorted(os.sched_getaffinity(0)):
        proc = subprocess.Popen([sys.executable, "-m", "gcs.station.scheduling", str(cpu),
                                 str(os.getpid())],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
        stack.callback(_stop, proc)
        spinners.append(proc)
    return spinners


def _stop(proc: subprocess.Popen) -> None:
    proc.kill()  # (it holds nothing: no state to save)
    proc.wait()


def spin(cpu: int, parent: int) -> None:
    """Be a spinner on ``cpu`` until process ``parent`` is gone."""
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    while os.getppid() == parent:
        for _ in range(_PARENT_CHECK_LOOPS):
            pass


def main(argv: list[str]) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the parent's to handle
    spin(int(argv[0]), int(argv[1]))


if __name__ == "__main__":
    main(sys.argv[1:])
