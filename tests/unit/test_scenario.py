"""Scenario loading: sections that can be overridden by key, and profiles."""

from __future__ import annotations

import dataclasses

import pytest

from gcs.guidance.apf import ApfConfig
from gcs.guidance.keeping import KeepingConfig
from gcs.sim.scenario import load_scenario
from gcs.sim.studies import profile_settings
from sitl.errors import ConfigError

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
}


def test_the_paper_profile_sets_every_departure_to_the_papers_setting():
    sc = load_scenario("case1_big_obstacle", ["profile=paper"]).scenario
    default = load_scenario("case1_big_obstacle").scenario
    for (section, key), value in PAPER.items():
        assert getattr(getattr(sc, section), key) == value, key
        assert getattr(getattr(default, section), key) != value, key  # a departure by default
    assert len(profile_settings("paper")) == len(PAPER)
    # the rest is the scenario's: only the departures differ
    for section in ("apf", "keeping"):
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
