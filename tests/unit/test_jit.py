"""common.jit: calls between our kernels with constant arguments compile one specialisation
(the literal one only where the plain types do not type), and the progress line."""

from __future__ import annotations

import io

import numba
import numpy as np

from common import jit

_KERNELS = '''
def callee(data, start, n):
    total = 0
    for i in range(start, start + n):
        total += data[i]
    return total

def caller(data):
    return callee(data, 0, 2) + callee(data, 1, 3) + callee(data, 2, 1)

def pick(values, i):
    return values[i]

def picker(x):
    return pick((1, 2.5, x), 1) + pick((1, 2.5, x), 2)
'''


def _kernels(module: str) -> dict:
    """The functions of :data:`_KERNELS` as kernels of ``module`` (not cached)."""
    space: dict = {"__name__": module}
    exec(_KERNELS, space)
    names = [k for k, v in space.items() if callable(v) and not k.startswith("__")]
    space.update({k: numba.njit(space[k]) for k in names})  # (the callers see the kernels)
    return {k: space[k] for k in names}


def test_constant_arguments_compile_one_specialisation_in_our_packages():
    ours = _kernels("gcs.test_fake")
    data = np.arange(10, dtype=np.int64)
    assert ours["caller"](data) == (0 + 1) + (1 + 2 + 3) + 2
    assert len(ours["callee"].signatures) == 1
    theirs = _kernels("elsewhere.test_fake")  # numba's own rule: one per constant
    assert theirs["caller"](data) == ours["caller"](data)
    assert len(theirs["callee"].signatures) == 3


def test_a_call_that_needs_its_literal_still_gets_it():
    ours = _kernels("sitl.test_fake")
    assert ours["picker"](4.0) == 2.5 + 4.0  # a heterogeneous tuple indexed by a constant


def test_progress_counts_up_to_the_total_and_says_how_long():
    out = io.StringIO()
    progress = jit.CompileProgress(31, 40.0, out)
    progress.update(12)
    assert progress.done() >= 0.0
    lines = out.getvalue().splitlines()
    assert lines[0] == "compiling kernels for this version (first run only, about 40 s): 0/31"
    assert lines[-1].startswith("compiled 12 kernels in ")


def test_another_numbas_caching_module_is_left_as_it_is():
    import types

    assert jit._register(types.SimpleNamespace()) is False  # (no locator list to join)
    caching = types.SimpleNamespace(CacheImpl=types.SimpleNamespace(_locator_classes=()),
                                    IndexDataCacheFile=object, _CacheLocator=object)
    assert jit._register(caching) is False  # (a tuple: nothing to insert into)
