"""qswarm SITL vehicle: Quanser Qdrone dynamics, inner loop and MAVLink 2 endpoint.

This package imports :mod:`common` first (it points numba's kernel cache at a source-keyed
folder and selects MAVLink 2) and never imports :mod:`gcs` (dependencies point one way).
"""

import common  # noqa: F401  (first: the kernel cache folder and MAVLink 2)
