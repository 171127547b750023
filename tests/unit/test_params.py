"""Vehicle config: Table I/II key for key, and clear errors for wrong keys and types."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from common.config import CONFIG_ROOT
from common.errors import ConfigError
from sitl.model.params import Airframe, InnerLoop, load_vehicle


def test_default_file_is_the_paper():
    cfg = load_vehicle()
    assert cfg.airframe == Airframe()  # the YAML and the dataclass defaults agree
    assert cfg.inner_loop == InnerLoop()
    a, g = cfg.airframe, cfg.inner_loop
    assert (a.mass_kg, a.gravity_mps2, a.jxx_kgm2, a.jyy_kgm2, a.jzz_kgm2, a.arm_m, a.drag) == (
        1.0,
        9.81,
        0.03,
        0.03,
        0.04,
        0.2,
        3.13e-5,
    )
    assert (g.k1, g.l1, g.k2, g.l2, g.k3, g.l3, g.k4, g.l4) == (16, 9, 100, 21, 100, 21, 0.09, 0.61)


def _write(tmp_path, mutate) -> str:
    data = yaml.safe_load((CONFIG_ROOT / "vehicle" / "qdrone.yaml").read_text())
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize(
    ("mutate", "key", "problem"),
    [
        (lambda d: d["airframe"].update(mas_kg=1.0), "airframe.mas_kg", "unknown key"),
        (lambda d: d["inner_loop"].update(k1="fast"), "inner_loop.k1", "expected a number"),
        (lambda d: d["inner_loop"]["fuzzy"].pop("far_m"), "inner_loop.fuzzy", "far"),
        (lambda d: d["airframe"].update(mass_kg=-1.0), "airframe", "mass_kg must be > 0"),
        (lambda d: d["rates"].update(control_hz=300.0), "rates", "whole multiple"),
    ],
)
def test_bad_config_names_file_and_key(tmp_path, mutate, key, problem):
    path = _write(tmp_path, mutate)
    if key == "inner_loop.fuzzy":  # a missing key with a default is fine: it takes the default
        assert load_vehicle(path).inner_loop.fuzzy.far_m == 25.0
        return
    with pytest.raises(ConfigError) as info:
        load_vehicle(path)
    assert info.value.source == path
    assert info.value.key == key
    assert problem in info.value.problem


@pytest.mark.integration
def test_cli_reports_a_bad_vehicle_config_without_traceback(tmp_path):
    path = _write(tmp_path, lambda d: d["airframe"].update(arm_m="long"))
    proc = subprocess.run(
        [sys.executable, "-m", "gcs", "bench", "model", "--vehicle", path, "--cases", "1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert f"{path}: airframe.arm_m: expected a number" in proc.stderr
    assert "Traceback" not in proc.stderr
