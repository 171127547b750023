"""Scenario loading: sections that can be overridden by key, and profiles."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from common.config import CONFIG_ROOT
from common.errors import ConfigError
from gcs.guidance.apf import ApfConfig
from gcs.guidance.keeping import KeepingConfig
from gcs.sim.scenario import EXTENT_M, load_scenario
from gcs.sim.studies import profile_settings

#: every designer's choice that changes the paper's method, with the paper's setting
PAPER = {
    ("apf", "leader_turns_at_rho0"): False,
    ("apf", "goal_floor_m"): 0.0,
    ("apf", "minimal_floor_m"): 0.0,
    ("apf", "escape_gain"): 0.0,
    ("keeping", "slowdown_trigger"): "leader_distance",
    ("keeping", "leader_speed_fraction"): 0.0,
    ("keeping", "follower_gain_per_s"): 0.0,
    ("keeping", "follower_guide_velocity"): False,
    ("envelope", "enabled"): False,
}


def test_the_paper_profile_sets_every_departure_to_the_papers_setting():
    sc = load_scenario("case1_big_obstacle", ["profile=paper"]).scenario
    default = load_scenario("case1_big_obstacle").scenario
    for (section, key), value in PAPER.items():
        assert getattr(getattr(sc, section), key) == value, key
        assert getattr(getattr(default, section), key) != value, key  # a departure by default
    assert len(profile_settings("paper")) == len(PAPER)
    # the rest is the scenario's: only the departures differ
    for section in ("apf", "keeping", "envelope"):
        for f in dataclasses.fields(getattr(sc, section)):
            if (section, f.name) not in PAPER:
                assert getattr(getattr(sc, section), f.name) == getattr(
                    getattr(default, section), f.name), f.name


def test_explicit_keys_win_over_the_profile_and_sections_need_no_yaml_entry():
    sc = load_scenario("case2_small_obstacle",
                       ["profile=paper", "apf.escape_gain=0.5", "keeping.too_far_m=3"]).scenario
    assert sc.apf.escape_gain == 0.5 and sc.apf.goal_floor_m == 0.0
    assert sc.keeping.too_far_m == 3.0 and sc.apf.strategy == "minimal"
    assert sc.index.duration_s == 180.0
    assert ApfConfig().escape_gain == 1.0 and KeepingConfig().too_far_m == 5.0


def test_an_unknown_profile_names_the_folder():
    with pytest.raises(ConfigError, match="profiles"):
        load_scenario("case1_big_obstacle", ["profile=nonesuch"])


def test_the_run_folders_config_holds_every_resolved_value_and_repeats_the_run(tmp_path):
    import numpy as np
    import yaml

    from gcs.sim.engine import fly
    from gcs.sim.run_folder import write_run
    from gcs.sim.scenario import DEFAULT_ORIGIN

    overrides = ["mission.target_m=[60.0, 40.0, 12.0]", "apf.k_att=1.5"]
    res = load_scenario("case2_small_obstacle", overrides)
    flight = fly(res)
    write_run(tmp_path / "a", res, flight, "inprocess", plots=False)
    record = yaml.safe_load((tmp_path / "a" / "config.yaml").read_text())
    # values the scenario file leaves to the defaults are written too
    assert record["scenario"]["origin"] == list(DEFAULT_ORIGIN)
    assert record["scenario"]["start_tolerance_m"] == 3.0
    assert record["scenario"]["mission"]["target_m"] == [60.0, 40.0, 12.0]
    assert record["scenario"]["apf"]["k_att"] == 1.5
    again = load_scenario(tmp_path / "a")  # the folder, or its config.yaml
    assert again.scenario == res.scenario
    assert again.vehicle == res.vehicle and again.formation == res.formation
    repeat = fly(again)
    np.testing.assert_array_equal(repeat.states, flight.states)


@pytest.mark.parametrize(("override", "key"), [
    ("mission.target_m=[.inf, 0.0, 10.0]", "mission.target_m[0]"),
    ("mission.max_time_s=.inf", "mission.max_time_s"),
    ("mission.max_time_s=0", "mission"),
    ("mission.max_time_s=-5", "mission"),
    ("mission.arrive_radius_m=0", "mission"),
    ("outer_hz=.nan", "outer_hz"),
])
def test_a_number_out_of_range_names_its_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_scenario("case1_big_obstacle", [override])
    assert err.value.key == key


def _scenario_file(tmp_path, extra: str):
    text = (CONFIG_ROOT / "scenarios" / "case1_big_obstacle.yaml").read_text()
    path = tmp_path / "s.yaml"
    path.write_text(text + extra)
    return path


def test_a_yaml_alias_bomb_is_refused_at_once_in_one_short_line(tmp_path):
    bomb = "\n".join(["bomb0: &a0 [x, x, x, x, x, x, x, x, x]"] + [
        f"bomb{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}]"
        for i in range(1, 12)])
    with pytest.raises(ConfigError) as err:
        load_scenario(_scenario_file(tmp_path, "\n" + bomb + "\n"))
    assert "aliases" in str(err.value) and len(str(err.value)) < 500


def test_too_large_a_file_and_too_many_obstacles_are_refused(tmp_path):
    huge = _scenario_file(tmp_path, "\n# " + "x" * (2 << 20) + "\n")
    with pytest.raises(ConfigError, match="MiB a config may be"):
        load_scenario(huge)
    many = "\n".join(f"  - {{x_m: {1000 + i}.0, y_m: -900.0, height_m: 5.0, radius_m: 1.0}}"
                     for i in range(1001))
    text = (CONFIG_ROOT / "scenarios" / "case1_big_obstacle.yaml").read_text()
    head, _, _ = text.partition("\nobstacles:")
    path = tmp_path / "many.yaml"
    path.write_text(head + "\nobstacles:\n" + many + "\n")
    with pytest.raises(ConfigError, match="at most 1000"):
        load_scenario(path)


def test_a_run_that_would_record_gigabytes_is_refused():
    with pytest.raises(ConfigError, match="vehicle-ticks"):
        load_scenario("case1_big_obstacle", ["mission.max_time_s=1000000.0"])


def test_an_error_line_quoting_a_huge_value_is_cut():
    with pytest.raises(ConfigError) as err:
        load_scenario("case1_big_obstacle", ["mission.takeoff_alt_m=[" + "1, " * 10000 + "1]"])
    assert len(str(err.value)) < 500


def _run_cli(tmp_path, *args):
    """``qswarm run`` (in-process engine) as a process: its exit code and stderr."""
    proc = subprocess.run([sys.executable, "-m", "gcs", "run", "--engine", "inprocess",
                           "--out", str(tmp_path / "out"), *args],
                          capture_output=True, text=True, timeout=120)
    return proc.returncode, proc.stderr


def _one_config_line(tmp_path, source, key, *args):
    """``qswarm run *args`` exits 2 with one short line naming ``source`` and ``key``."""
    code, err = _run_cli(tmp_path, *args)
    assert code == 2 and "Traceback" not in err, err[-2000:]
    assert err.count("\n") == 1 and len(err) < 1000, err[:2000]
    assert err.startswith(f"qswarm: {source}: {key}: "), err


_BIG = "1" + "0" * 5000  # past Python's int-str limit (4300 digits)
_PAST_FLOATS = "1" + "0" * 400  # an integer no float holds


@pytest.mark.parametrize(("override", "key"), [
    (f"mission.max_time_s={_BIG}", "mission.max_time_s"),
    (f"mission.arrive_radius_m={_PAST_FLOATS}", "mission.arrive_radius_m"),
    (f"starts_m=[[0x{'f' * 400}, 1.0, 0.0]]", "starts_m[0][0]"),
])
@pytest.mark.integration
def test_an_integer_too_long_to_use_is_one_line_naming_its_key(tmp_path, override, key):
    source = CONFIG_ROOT / "scenarios" / "case1_big_obstacle.yaml"
    _one_config_line(tmp_path, source, key, "--set", override)


@pytest.mark.integration
def test_an_integer_too_long_in_a_scenario_file_names_the_file_and_key(tmp_path):
    text = (CONFIG_ROOT / "scenarios" / "case1_big_obstacle.yaml").read_text()
    path = tmp_path / "s.yaml"
    path.write_text(text.replace("target_m: [500.0, 500.0, 30.0]",
                                 f"target_m: [500.0, {_BIG}, 30.0]"))
    _one_config_line(tmp_path, path, "mission.target_m[1]", str(path))


@pytest.mark.integration
def test_a_huge_key_or_file_name_is_cut_in_the_error_line(tmp_path):
    source = CONFIG_ROOT / "scenarios" / "case1_big_obstacle.yaml"
    _one_config_line(tmp_path, source, "k" * 299 + "…", "--set", "k" * 100_000 + "=1")
    _one_config_line(tmp_path, "s" * 299 + "…", "(file)", "s" * 100_000)


@pytest.mark.parametrize(("override", "key"), [
    ("mission.target_m=[100001.0, 0.0, 30.0]", "mission.target_m"),
    ("mission.target_m=[500.0, 500.0, -1.0]", "mission.target_m"),
    ("starts_m=[[1.0, 1.0, 0.0], [50.0, -200000.0, 0.0], [1.0, 50.0, 0.0], [25.0, 20.0, 0.0], "
     "[20.0, 25.0, 0.0]]", "starts_m[1]"),
    ("obstacles=[{x_m: 0.0, y_m: 0.0, height_m: 200000.0, radius_m: 1.0}]", "obstacles[0]"),
    ("obstacles=[{x_m: 1000000.0, y_m: 0.0, height_m: 5.0, radius_m: 1.0}]", "obstacles[0]"),
    ("obstacles=[{x_m: 0.0, y_m: 0.0, height_m: 5.0, radius_m: 1000000.0}]",
     "obstacles[0].radius_m"),
])
def test_a_position_past_the_scenarios_extent_names_its_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_scenario("case1_big_obstacle", [override])
    assert err.value.key == key and "may span" in err.value.problem


@pytest.mark.integration
def test_a_position_past_the_extent_exits_2_in_one_line(tmp_path):
    source = CONFIG_ROOT / "scenarios" / "case1_big_obstacle.yaml"
    _one_config_line(tmp_path, source, "mission.target_m",
                     "--set", f"mission.target_m=[{EXTENT_M * 10}, 0.0, 30.0]")
