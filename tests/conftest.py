"""Shared fixtures: the default Qdrone as kernel arrays."""

from __future__ import annotations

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
