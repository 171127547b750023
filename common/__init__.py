"""qswarm shared infrastructure: what both :mod:`sitl` and :mod:`gcs` import (errors, config
loading, the numba cache, MAVLink framing and signing, frames and geodesy, launch helpers).

This package imports neither :mod:`sitl` nor :mod:`gcs` (dependencies point one way:
``common`` < ``sitl`` < ``gcs``; ``tests/unit/test_layers.py`` checks it).

numba's on-disk cache (``cache=True``) is only invalidated when the file of the cached function
changes, not when a kernel it calls in another file does. So the cache folder is keyed by a
hash of every kernel source file (the modules that import numba, in ``common``, ``sitl`` and
``gcs``): an edited kernel gets a fresh cache, an unchanged install reuses its warm one.
``sitl`` and ``gcs`` import this package first, so the variable is set before numba is
imported. Set ``NUMBA_CACHE_DIR`` to choose the folder yourself.

Inside that folder, :mod:`common.jit` files each kernel by its module name and stamps it with
its source file's content (numba alone keys on the file's path and mtime), so another clone
of the same sources, anywhere, loads the kernels one clone compiled.
"""

import hashlib
import os
from pathlib import Path

from common import jit  # (imports neither numba nor pymavlink: both are configured below)

#: MAVLink 2 framing for pymavlink, set before anything imports it (every module of the
#: three packages comes after this one: ``sitl`` and ``gcs`` import ``common`` first).
os.environ.setdefault("MAVLINK20", "1")


def _kernel_cache_dir() -> str:
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    paths = [p for package in jit.PACKAGES for p in (root / package).rglob("*.py")]
    for path in sorted(paths):
        source = path.read_bytes()
        if b"numba" in source:
            digest.update(path.relative_to(root).as_posix().encode())
            digest.update(source)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return str(base / "qswarm" / "numba" / digest.hexdigest()[:16])


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _kernel_cache_dir()

jit.install()
