"""Scenario loading: sections that can be overridden by key, and profiles."""

from __future__ import annotations

import dataclasses

import pytest

from common.config import CONFIG_ROOT
from common.errors import ConfigError
from gcs.guidance.apf import ApfConfig
from gcs.guidance.keeping import KeepingConfig
from gcs.sim.scenario import load_scenario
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
