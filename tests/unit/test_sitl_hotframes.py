"""sitl.mavlink.hotframes' own math against CPython's: VFR_HUD's ground speed (math.hypot)."""

import math

import numpy as np
from numba import njit

from sitl.mavlink.hotframes import _hypot32


@njit(cache=False)
def _all_hypot32(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.shape[0]):
        out[i] = _hypot32(a[i], b[i])


def test_hypot32_is_cpythons_hypot_as_float32():
    """The compiled math.hypot gives CPython's double (float32 0.0 alike below the smallest
    normal double), for speeds of every scale and the special values."""
    rng = np.random.default_rng(7)
    special = [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 5e-324, 1e-310,
               2.2250738585072014e-308, 1e-46, 1.0, 1.7976931348623157e308]
    pairs = [(x, y) for x in special for y in special]
    for scale in (1e-320, 1e-310, 1e-300, 1e-3, 1.0, 30.0, 1e5, 1e150, 1e300):
        a = rng.normal(0.0, scale, 20000)
        b = rng.normal(0.0, scale, 20000) * rng.choice([1.0, 1e-9, 1e3, 0.0], 20000)
        pairs += list(zip(a.tolist(), b.tolist(), strict=True))
    a, b = (np.array(v) for v in zip(*pairs, strict=True))
    out = np.empty_like(a)
    _all_hypot32(a, b, out)
    ref = np.array([math.hypot(x, y) for x, y in pairs])
    with np.errstate(over="ignore"):
        same32 = out.astype(np.float32).view(np.int32) == ref.astype(np.float32).view(np.int32)
    normal = ~(np.maximum(np.abs(a), np.abs(b)) < 2.2250738585072014e-308)
    same64 = out.view(np.int64) == ref.view(np.int64)
    assert same32.all() and same64[normal].all()
