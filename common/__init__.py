"""qswarm shared infrastructure: what both :mod:`sitl` and :mod:`gcs` import (errors, config
loading, the numba cache, MAVLink framing and signing, frames and geodesy, launch helpers).

This package imports neither :mod:`sitl` nor :mod:`gcs`.
"""
