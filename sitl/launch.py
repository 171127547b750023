"""Start SITL vehicle processes and pick free local ports (tests, benchmarks, launchers).

:func:`sitl_process` is a context manager over one ``python -m sitl`` child that is always
stopped on exit (SIGTERM, then SIGKILL after 3 s); ports come from the OS
(:func:`free_udp_port`, :func:`free_tcp_port`) so parallel runs never collide. The fixed PX4
convention (API port 14540 + instance, GCS port 14550, sysid instance + 1) lives in
:mod:`sitl.app`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Collection, Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    """A UDP port the OS just handed out (bind port 0, then release it)."""
    return free_udp_ports(1)[0]


def free_udp_ports(n: int, exclude: Collection[int] = ()) -> list[int]:
    """``n`` distinct UDP ports, none in ``exclude`` (released on return: see
    :func:`reserve_udp_ports` to keep them from other sockets of this host meanwhile)."""
    sockets = reserve_udp_ports(n, exclude)
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def reserve_udp_ports(n: int, exclude: Collection[int] = ()) -> list[socket.socket]:
    """``n`` bound UDP sockets on distinct ports, none in ``exclude``: hold them while child
    processes start (their own sockets could otherwise take a chosen port) and close each
    just before the port is bound for real."""
    sockets: list[socket.socket] = []
    try:
        while len(sockets) < n:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            if s.getsockname()[1] in exclude:
                s.close()
                continue
            sockets.append(s)
    except BaseException:
        for s in sockets:
            s.close()
        raise
    return sockets


def free_tcp_port() -> int:
    """A TCP port the OS just handed out (bind port 0, then release it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def sitl_process(api_port: int, gcs_port: int, *extra: str, sysid: int = 1,
                 instance: int = 0, log_dir: str | None = None,
                 env: dict | None = None) -> Iterator[subprocess.Popen]:
    """Start ``python -m sitl`` sending to the given local UDP ports; always stopped at exit.

    ``extra`` are more command-line arguments (e.g. ``"--clock", "lockstep"``).
    """
    args = ["--api-url", f"udpout:127.0.0.1:{api_port}",
            "--gcs-url", f"udpout:127.0.0.1:{gcs_port}", *extra]
    if log_dir:
        args += ["--log-dir", log_dir]
    with sitl_command(args, sysid=sysid, instance=instance, env=env) as proc:
        yield proc


@contextlib.contextmanager
def sitl_command(args: list[str], *, sysid: int = 1, instance: int = 0,
                 env: dict | None = None) -> Iterator[subprocess.Popen]:
    """Start ``python -m sitl --instance I --sysid S *args``; stopped at exit (SIGTERM, then
    SIGKILL after 3 s, then waited for), and by itself if this process dies first
    (``--exit-with-parent``)."""
    cmd = [sys.executable, "-m", "sitl", "--instance", str(instance), "--sysid", str(sysid),
           "--exit-with-parent", *args]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env or os.environ.copy(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()  # (SIGKILL always ends it; an overloaded machine may take > 3 s)
        if proc.stderr:
            proc.stderr.close()


def warm_kernels(cfg=None) -> None:
    """Compile (or load) the numba kernels once, so child processes start fast and no kernel
    is compiled or loaded at the first grant (a lockstep stall); ``cfg`` is a loaded
    :class:`sitl.model.params.VehicleConfig` (default: the default vehicle, read here). Each is
    called with the argument types of its real calls."""
    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink

    from sitl.mavlink import fastpath, framing, scan, streams, stretches
    from sitl.mavlink.commands import grant_ticks
    from sitl.mavlink.hotframes import GEO, HOT_IDS, OUT_SIZE, pack_hot
    from sitl.mavlink.setpoints import decode_target, to_enu
    from sitl.model.dynamics import hover_state
    from sitl.model.params import load_vehicle
    from sitl.model.stepping import advance
    from sitl.vehicle import kernels

    cfg = cfg or load_vehicle()
    s = hover_state()[None, :].copy()
    sp, air, gains = np.zeros((1, 10)), cfg.airframe.as_array(), cfg.inner_loop.as_array()
    advance(s, sp, air, gains, 1e-3, 2, 1)
    ids = np.array(sorted(HOT_IDS))
    geo = np.ones(1, GEO)
    pack_hot(np.empty(OUT_SIZE, np.uint8), np.empty(len(ids), np.int64), ids, len(ids), s[0],
             0, geo, 0, 0, 1, 1)
    clear = np.zeros(kernels.CLEAR_SIZE)
    kernels.clear_ticks(s[0], 2, clear, False)
    tables = np.zeros(2, streams.SCHEDULE)
    serve, run, rec, out, api_last = fastpath.buffers()
    stretches.run_stretches(s, sp, np.zeros(10), air, gains, clear, run, geo, tables, out, rec)
    stretches.stretch_end(np.inf, 0.0, 0, 1)
    streams.due_ids(tables[:1], 0.0, 1.0, np.empty(streams.CAPACITY, np.int64))
    streams.first_due_tick(0.0, 1.0)
    data = np.zeros(12, np.uint8)
    fastpath.read_standard(np.frombuffer(bytes(12), np.uint8), 1, serve)  # (a read-only one)
    ob = np.zeros(kernels.OB_SIZE)
    serve[0]["fd"] = -1  # (no socket: it returns at once)
    fastpath.serve_loop(serve, run, rec, out, api_last, ob, s, sp, air, gains, clear, geo,
                        tables)
    decode_target(0, np.zeros(11), np.zeros(11))
    to_enu(np.zeros(11))
    kernels.offboard_row(np.zeros(11), np.zeros(10))
    kernels.store_offboard(ob, np.zeros(11))
    kernels.row_ref_vel(ob)
    grant_ticks(0.0, 0.0, 0.0, 0)
    framing.install_fast_pack(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3)).pack(
        mavlink.MAVLink(None))
    framing.frame_ack(np.zeros(framing.MAX_FRAME, np.uint8), 0, 0, 0, 0, 0, 0, 0, 1, 1)
    frames = scan.frames_for(0)
    for datagram in (data, np.frombuffer(bytes(12), np.uint8)):  # (writable, read-only)
        scan.scan(datagram, scan.table(()), frames)
