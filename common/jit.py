"""numba's on-disk cache keyed on content, and what a command shows while kernels compile.

**The cache.** numba files a cached kernel under a folder named from the absolute path of its
source file, so a second clone of the same commit (another path) compiles everything again.
:func:`install` (called by :mod:`common` before numba is imported) registers
:class:`ContentLocator` with numba's caching machinery: a kernel of :data:`PACKAGES` is
filed under ``NUMBA_CACHE_DIR/<module name>`` (the folder :mod:`common` names after a hash of
every kernel source file) and its freshness stamp is the SHA-256 of its source file. Any clone
of the same sources, at any path and with any mtimes, loads what another compiled. Writes to
a kernel's cache index are serialised with a file lock, so processes that compile at the same
time (a vehicle warm-up in a child while the parent compiles the station's kernels) never
hand two signatures the same data file. If numba's internals are not the ones expected, numba
caches as it always does.

**Fewer specialisations.** A kernel called from another kernel with a constant argument
(``read_frame(data, 0, ...)``) is compiled by numba for that literal value, once per distinct
constant: a case I run compiled the frame packer ``sitl.mavlink.hotframes.frame_payload`` nine
times and 81 kernels in all. For kernels of
:data:`PACKAGES` the dispatcher first types such a call with the constants' plain types
(``int64``), and uses the literal only if that does not type (60 kernels in all). The
kernel's code is the same for every value; LLVM still sees the constant where it inlines the
call.

**Reporting.** :class:`CompileProgress` tells the user what is compiling and about how long it
takes (one refreshing line on a terminal, plain lines otherwise), counting numba's
``numba:compile`` events; :func:`mark_compiled` records in the cache folder which roles are
compiled (and in ``~/.cache/qswarm`` how many kernels each took and how long: the next
version's estimate). :func:`sitl.warming.compile_kernels` warms the roles a command needs
with them.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.abc
import importlib.machinery
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

#: packages whose kernels use the content-keyed cache and the plain-typed calls (and whose
#: kernel sources key the cache folder, :mod:`common`)
PACKAGES = ("common", "sitl", "gcs")

#: compile events and seconds of a role with an empty cache on one core of the 2-core
#: development machine: the estimate shown before a role's first compile on a machine that
#: has compiled none (then its own last figure)
DEFAULT_ESTIMATES: dict[str, tuple[int, float]] = {
    "vehicle": (35, 25.0),
    "face": (12, 10.0),
    "station": (21, 16.0),
    "metrics": (4, 5.0),
    "engine": (18, 30.0),
}


# -- the content-keyed cache ---------------------------------------------------------------


def install() -> None:
    """Register the content-keyed cache and the plain-typed calls with numba: now if numba's
    caching module is imported already, else as soon as it is (an import hook)."""
    if "numba.core.caching" in sys.modules:
        _register(sys.modules["numba.core.caching"])
    elif not any(isinstance(f, _NumbaHook) for f in sys.meta_path):
        sys.meta_path.insert(0, _NumbaHook())


class _NumbaHook(importlib.abc.MetaPathFinder):
    """Runs :func:`_register` right after ``numba.core.caching`` is executed."""

    def find_spec(self, fullname, path, target=None):
        if fullname != "numba.core.caching":
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return None
        spec.loader = _RegisteringLoader(spec.loader)
        return spec


class _RegisteringLoader(importlib.abc.Loader):
    def __init__(self, loader) -> None:
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        self._loader.exec_module(module)
        _register(module)

    def __getattr__(self, name):  # get_source, get_filename, ... of the real loader
        return getattr(self._loader, name)


def _register(caching) -> bool:
    """Put :class:`ContentLocator` first in numba's locator list, lock index writes and type
    calls between our kernels with plain types; False (numba unchanged) if its internals are
    not the expected ones."""
    try:
        from numba.core import config, errors
        from numba.core import types as nbtypes
        from numba.core.types import functions

        impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl
        locators = impl._locator_classes
        index_file = caching.IndexDataCacheFile
        base = caching._CacheLocator
        dispatcher_type = functions.Dispatcher
        unliteral = nbtypes.unliteral
        numba_error = errors.NumbaError
    except (ImportError, AttributeError):
        return False
    if any(getattr(cls, "_qswarm", False) for cls in locators):
        return True
    try:
        locators.insert(0, _content_locator(base, config))
        _lock_index_writes(index_file)
        _prefer_plain_types(dispatcher_type, unliteral, numba_error)
    except Exception:  # (another numba: whatever did not apply, numba does as it always does)
        return False
    return True


def _ours(py_func) -> bool:
    module = getattr(py_func, "__module__", None) or ""
    return module.partition(".")[0] in PACKAGES


@functools.cache
def _source_digest(path: str, mtime_ns: int, size: int) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _content_locator(base: type, config) -> type:
    class ContentLocator(base):
        """numba cache locator for the kernels of :data:`PACKAGES`: the module's folder in
        the cache folder, the SHA-256 of the source file as the stamp."""

        _qswarm = True

        def __init__(self, py_func, py_file: str, root: str) -> None:
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = os.path.join(root, py_func.__module__)

        def get_cache_path(self) -> str:
            return self._cache_path

        def get_source_stamp(self) -> str:
            st = os.stat(self._py_file)
            return _source_digest(self._py_file, st.st_mtime_ns, st.st_size)

        def get_disambiguator(self) -> str:
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func, py_file):
            root = config.CACHE_DIR or os.environ.get("NUMBA_CACHE_DIR")
            if not (root and _ours(py_func) and os.path.isfile(py_file)):
                return None
            self = cls(py_func, py_file, root)
            try:
                self.ensure_cache_path()
            except OSError:
                return None
            return self

    return ContentLocator


@contextlib.contextmanager
def _file_lock(folder: str) -> Iterator[None]:
    """An exclusive lock on ``folder/.lock`` (POSIX ``flock``); nothing elsewhere."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, ".lock"), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _lock_index_writes(index_file: type) -> None:
    """numba reads a kernel's index, picks a free data file name and writes both: two
    processes doing it at once could give two signatures one data file. Serialise it."""
    save = index_file.save

    @functools.wraps(save)
    def locked_save(self, key, data):
        folder = getattr(self, "_cache_path", None)
        if folder is None:
            return save(self, key, data)
        with _file_lock(folder):
            return save(self, key, data)

    index_file.save = locked_save


def _prefer_plain_types(dispatcher_type: type, unliteral, numba_error: type) -> None:
    """A call from a kernel to one of ours with constant arguments: typed with the plain
    types first (one specialisation for every constant), with the literals if that fails."""
    get_call_type = dispatcher_type.get_call_type

    @functools.wraps(get_call_type)
    def plain_first(self, context, args, kws):
        if _ours(self.dispatcher.py_func):
            plain = tuple(unliteral(a) for a in args)
            plain_kws = {k: unliteral(v) for k, v in kws.items()}
            if plain != tuple(args) or plain_kws != kws:
                with contextlib.suppress(numba_error):
                    sig = get_call_type(self, context, plain, plain_kws)
                    if sig is not None:
                        return sig
        return get_call_type(self, context, args, kws)

    dispatcher_type.get_call_type = plain_first


# -- counting and reporting compiles -------------------------------------------------------


@contextlib.contextmanager
def counting_compiles(on_compile: Callable[[int], None] | None = None,
                      on_start: Callable[[], None] | None = None) -> Iterator[list[int]]:
    """Count the kernels of :data:`PACKAGES` numba compiles (not loads) while the context is
    open: yields a one-item list holding the count; ``on_compile(count)`` after each,
    ``on_start()`` as each starts."""
    from numba.core import event

    count = [0]

    class _Counter(event.Listener):
        def on_start(self, ev) -> None:
            dispatcher = (ev.data or {}).get("dispatcher")
            if on_start and dispatcher is not None and _ours(dispatcher.py_func):
                on_start()

        def on_end(self, ev) -> None:
            dispatcher = (ev.data or {}).get("dispatcher")
            failed = getattr(ev, "_exc_details", None) is not None  # (numba's is_failed is
            if failed or dispatcher is None or not _ours(dispatcher.py_func):  # inverted)
                return
            count[0] += 1
            if on_compile:
                on_compile(count[0])

    with event.install_listener("numba:compile", _Counter()):
        yield count


def cache_dir() -> Path:
    """This version's numba cache folder (set by :mod:`common`)."""
    return Path(os.environ["NUMBA_CACHE_DIR"])


def _estimates_dir() -> Path:
    """Where the last compile of each role is recorded: beside the versions' folders."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "qswarm"


def _marker(role: str) -> Path:
    return cache_dir() / f"compiled-{role}.json"


def _numba_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("numba")
    except PackageNotFoundError:
        return "?"


def is_compiled(role: str) -> bool:
    """Whether ``role``'s kernels were all compiled into this version's cache (by this numba
    and Python)."""
    try:
        mark = json.loads(_marker(role).read_text())
    except (OSError, ValueError):
        return False
    return mark.get("numba") == _numba_version() and mark.get("python") == sys.version


def mark_compiled(role: str, compiles: int, seconds: float) -> None:
    """Record that ``role``'s kernels are in this version's cache, and how many compiled in
    how long (the estimate for the next version: a copy in ``~/.cache/qswarm``)."""
    if compiles == 0 and is_compiled(role):
        return
    mark = {"role": role, "compiles": compiles, "seconds": round(seconds, 1),
            "numba": _numba_version(), "python": sys.version}
    with contextlib.suppress(OSError):
        _marker(role).write_text(json.dumps(mark))
        if compiles:
            _estimates_dir().mkdir(parents=True, exist_ok=True)
            (_estimates_dir() / f"last-compile-{role}.json").write_text(json.dumps(mark))


def estimate(role: str) -> tuple[int, float]:
    """(compile events, seconds) ``role`` took the last time it compiled on this machine, else
    :data:`DEFAULT_ESTIMATES`."""
    try:
        last = json.loads((_estimates_dir() / f"last-compile-{role}.json").read_text())
        return int(last["compiles"]), float(last["seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return DEFAULT_ESTIMATES.get(role, (30, 30.0))


class CompileProgress:
    """``compiling kernels for this version (first run only, about 40 s): 12/31`` on stderr:
    one refreshing line on a terminal (at most 5 updates a second), else the line at the start
    and then every 10 s; :meth:`done` ends it with the count and the time taken."""

    def __init__(self, total: int, seconds: float, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.total = max(total, 1)
        self.head = f"compiling kernels for this version (first run only, about {seconds:.0f} s)"
        self.start = time.perf_counter()
        self.done_count = 0
        self.last = -1e9
        self._lock = threading.Lock()
        self._show(force=True)

    def update(self, done: int) -> None:
        with self._lock:
            self.done_count = done
            self._show()

    def _show(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self.last < (0.2 if self.tty else 10.0):
            return
        self.last = now
        done = self.done_count
        count = f"{done}/{self.total}" if done <= self.total else f"{done}"
        line = f"{self.head}: {count}"
        self.stream.write(f"\r{line} " if self.tty else line + "\n")
        self.stream.flush()

    def done(self) -> float:
        """End the line; the seconds it took."""
        took = time.perf_counter() - self.start
        with self._lock:
            self.done_count = max(self.done_count, 0)
            if self.tty:
                self.stream.write("\n")
            self.stream.write(f"compiled {self.done_count} kernels in {took:.0f} s\n")
            self.stream.flush()
        return took
