"""Keep the CPUs awake during a lockstep run: one idle-priority spinner per CPU (Linux).

A lockstep tick passes the turn between processes a dozen times (the station's datagram wakes
a vehicle, its answer wakes the station). When the CPU a process wakes on has gone idle, a
virtual machine has halted that virtual CPU, and waking it goes through the host: measured on
the 2-core VM this project is benchmarked on, a UDP ping-pong between two processes took
14 us on one CPU and 40-170 us across the two, but 22 us across them with a spinner on each
CPU (``qswarm bench swarm``, row ``machine/wake``). Case I in lockstep ran 2-46 % faster
with the spinners in 8 of 8 interleaved pairs on a loaded host, and no faster on a quiet one
(docs/ground-station.md).

A spinner is a ``python -m gcs.station.scheduling CPU PARENT`` child pinned to its CPU under
``SCHED_IDLE``: it runs only when nothing else on that CPU is runnable, and any other process
that wakes there preempts it at once, so it takes no CPU time from the run or from anything
else on the machine; it only keeps the CPU from halting. The price is power (and host CPU
time on a shared host), so it is for lockstep, where a run occupies the machine anyway:
``--idle-cpus spin`` (the default in lockstep) or ``halt`` (the default in realtime, where a
tick's work is small and the CPUs idle most of the time). Where there is no ``SCHED_IDLE``
(not Linux), ``spin`` starts nothing.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from contextlib import ExitStack

IDLE_CPUS = ("spin", "halt")  #: ``--idle-cpus``: what the CPUs do when the run leaves them idle
_PARENT_CHECK_LOOPS = 200_000  #: a spinner checks its parent every this many loops (~5 ms)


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
