"""Shared fixtures (the default Qdrone as kernel arrays) and the rule of the test tiers: a
test that binds or connects a socket or starts a process is marked ``integration``
(``pytest -m "not integration and not e2e"`` is the fast tier, which must never need one);
elsewhere those calls fail the test."""

from __future__ import annotations

import socket
import subprocess

import numpy as np
import pytest

from sitl.model.params import VehicleConfig, load_vehicle


@pytest.fixture(scope="session")
def qdrone() -> VehicleConfig:
    return load_vehicle()


@pytest.fixture(scope="session")
def air(qdrone: VehicleConfig) -> np.ndarray:
    return qdrone.airframe.as_array()


@pytest.fixture(scope="session")
def gains(qdrone: VehicleConfig) -> np.ndarray:
    return qdrone.inner_loop.as_array()


@pytest.fixture(scope="session", autouse=True)
def _font_cache() -> None:
    """Matplotlib builds its font cache on first use by running ``fc-list``: done once here,
    before the rule below, so a unit test that plots on a fresh machine starts no process."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.font_manager  # (builds or loads the cache)


@pytest.fixture(scope="session")
def warm_kernels() -> None:
    """Every role's kernels compiled (``qswarm warm``), as on a vehicle host or companion
    computer whose image ran it: layouts that start many processes at once, each waiting for
    the others within its own time-outs, do not share a fresh machine's first compile."""
    import sys

    subprocess.run([sys.executable, "-m", "gcs", "warm"], check=True, timeout=900)


@pytest.fixture(autouse=True)
def _sockets_and_processes_need_the_integration_marker(request, monkeypatch):
    if request.node.get_closest_marker("integration") is not None:
        return

    def refuse(what: str):
        def refused(*_args, **_kwargs):
            raise AssertionError(f"{request.node.nodeid} {what}: mark it integration")
        return refused

    for call in ("bind", "connect", "connect_ex", "sendto"):
        monkeypatch.setattr(socket.socket, call, refuse(f"calls socket.{call}"))
    monkeypatch.setattr(subprocess.Popen, "__init__", refuse("starts a process"))


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MiB tmpfs (root only) at ``tmp_path/disk``: a disk that fills up."""
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({made.stderr.strip() or 'not root'})")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)
