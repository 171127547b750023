"""qswarm SITL vehicle: Quanser Qdrone dynamics, inner loop and MAVLink 2 endpoint.

This package never imports :mod:`gcs` (dependencies point one way).

numba's on-disk cache (``cache=True``) is only invalidated when the file of the cached function
changes, not when a kernel it calls in another file does. So the cache folder is keyed by a
hash of every kernel source file (the modules that import numba, here and in ``gcs``): an
edited kernel gets a fresh cache, an unchanged install reuses its warm one. ``gcs`` imports
this package first, so the variable is set before numba is imported. Set
``NUMBA_CACHE_DIR`` to choose the folder yourself.

Inside that folder, :mod:`common.jit` files each kernel by its module name and stamps it with
its source file's content (numba alone keys on the file's path and mtime), so another clone
of the same sources, anywhere, loads the kernels one clone compiled.
"""

import hashlib
import os
from pathlib import Path

#: MAVLink 2 framing for pymavlink, set before anything imports it (every module of both
#: packages comes after this one: ``gcs`` imports ``sitl`` first).
os.environ.setdefault("MAVLINK20", "1")


def _kernel_cache_dir() -> str:
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted([*here.rglob("*.py"), *(here.parent / "gcs").rglob("*.py")]):
        source = path.read_bytes()
        if b"numba" in source:
            digest.update(path.relative_to(here.parent).as_posix().encode())
            digest.update(source)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return str(base / "qswarm" / "numba" / digest.hexdigest()[:16])


if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = _kernel_cache_dir()

from common import jit  # noqa: E402  (after the cache folder is chosen)

jit.install()
