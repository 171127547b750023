"""The kernel table (:data:`sitl.warmups.KERNELS`) holds every numba kernel of ``common``,
``sitl`` and ``gcs``, each with a role and a sample call that exists; the vehicle's stay in
``common`` and ``sitl``."""

from __future__ import annotations

import importlib
import pkgutil

from numba.core.registry import CPUDispatcher

import common
import gcs
import sitl
from sitl.warmups import KERNELS, ROLES, VEHICLE, _resolve, samples


def _kernels() -> set[str]:
    """Every ``@njit`` kernel defined in a module of ``common``, ``sitl`` or ``gcs``
    (``module.name``)."""
    found = set()
    for package in (common, sitl, gcs):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if info.name.endswith("__main__"):  # (runs its command line)
                continue
            module = importlib.import_module(info.name)
            for value in vars(module).values():
                if isinstance(value, CPUDispatcher) and value.py_func.__module__ == info.name:
                    found.add(f"{info.name}.{value.py_func.__name__}")
    return found


def test_every_kernel_is_in_the_table():
    kernels = _kernels()
    assert len(kernels) > 100
    assert sorted(kernels - KERNELS.keys()) == []  # a new kernel: add it with its roles
    assert sorted(KERNELS.keys() - kernels) == []  # a row for a kernel that is gone


def test_every_row_has_known_roles_and_sample_calls_that_exist():
    assert sum(1 for roles in KERNELS.values() if roles) > 100
    for name, roles in KERNELS.items():
        assert set(roles) <= set(ROLES), name
        for target in roles.values():
            assert callable(_resolve(target)), (name, target)
    for role in ROLES:
        assert samples(role)


def test_a_vehicle_warms_from_sitl_alone():
    assert all(t.startswith("sitl.") for t in samples(VEHICLE))
    assert all(name.startswith(("common.", "sitl."))
               for name, roles in KERNELS.items() if VEHICLE in roles)
