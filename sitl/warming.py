"""Warming the roles a command needs before it runs: :func:`compile_kernels` warms some roles
in this process and others in child processes (:func:`main`) so the cores compile in
parallel, shows :class:`common.jit.CompileProgress` while kernels compile and records which
roles are compiled (:func:`common.jit.mark_compiled`). The roles and their sample calls are
:mod:`sitl.warmups`'s."""

from __future__ import annotations

import contextlib
import functools
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence

from common.jit import (
    CompileProgress,
    cache_dir,
    counting_compiles,
    estimate,
    is_compiled,
    mark_compiled,
)
from sitl.warmups import warm


def compile_kernels(here: Sequence[str] = (), children: Sequence[str] = (), res=None,
                    stream=None) -> None:
    """Warm the roles a command needs (:func:`sitl.warmups.warm`): ``here`` in this process
    (compiled if this version's cache lacks them, else loaded: the command calls them next),
    with the scenario ``res`` it flies; ``children`` each in a child process (:func:`main`)
    meanwhile, only if not compiled yet (the command's own child processes load them). With
    :class:`CompileProgress` over the roles that compile; nothing is shown when every role
    is compiled. A warm-up that fails is left to the command itself (it compiles what it
    needs when it needs it and reports its own errors). The line shows at once when this
    version's cache is empty, else only when a kernel starts compiling (the cache held them
    all but the role was not recorded: nothing to say)."""
    children = [r for r in children if not is_compiled(r)]
    cold = [*children, *(r for r in here if not is_compiled(r))]
    estimates = {r: estimate(r) for r in cold}
    total = sum(n for n, _ in estimates.values())
    seconds = max(sum(estimates[r][1] for r in children),
                  sum(estimates[r][1] for r in cold if r not in children))
    counts = dict.fromkeys([*children, *here], 0)
    lock = threading.Lock()
    shown: list[CompileProgress] = []

    def started() -> None:  # the line at once for a new version, else at the first compile
        with lock:
            if not shown:
                shown.append(CompileProgress(total, seconds, stream))

    def show(role: str, n: int) -> None:
        started()
        counts[role] = n
        shown[0].update(sum(counts.values()))

    if cold and not any(cache_dir().glob("*/*.nbi")):
        started()

    procs = []
    for role in children:
        proc = subprocess.Popen([sys.executable, "-c", _CHILD, role],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                stdin=subprocess.DEVNULL)
        reader = threading.Thread(target=_read_counts, args=(proc, role, show, started),
                                  daemon=True)
        reader.start()
        procs.append((proc, reader))
    try:
        for role in here:
            start = time.perf_counter()
            with counting_compiles(functools.partial(show, role), started) as n:
                ok = _try(functools.partial(warm, role, res))
            if ok:
                mark_compiled(role, n[0], time.perf_counter() - start)
        for proc, reader in procs:
            proc.wait()
            reader.join()
    finally:
        for proc, _ in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        if shown:
            shown[0].done()


def _read_counts(proc: subprocess.Popen, role: str, show: Callable[[str, int], None],
                 started: Callable[[], None]) -> None:
    for line in proc.stdout:
        if line.strip() == "start":
            started()
        with contextlib.suppress(ValueError):
            show(role, int(line))


def _try(warm: Callable[[], object]) -> bool:
    try:
        warm()
    except Exception:  # (the command compiles and reports for itself)
        return False
    return True


_CHILD = "import sys; from sitl.warming import main; sys.exit(main(sys.argv[1:]))"


def main(argv: list[str]) -> int:
    """A warm-up child's ``ROLE``: warm the role (:func:`sitl.warmups.warm`), print ``start``
    when the first kernel starts compiling and the count of compiled kernels after each,
    record the role as compiled."""
    (role,) = argv
    start = time.perf_counter()
    first = []

    def started() -> None:
        if not first:
            first.append(True)
            print("start", flush=True)

    with counting_compiles(lambda n: print(n, flush=True), started) as n:
        warm(role)
    mark_compiled(role, n[0], time.perf_counter() - start)
    return 0
