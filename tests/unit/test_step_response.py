"""The step-response metrics against closed forms, and the paper's inner loop given a
firmware flight's commands."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.faces.step_response import LIFTOFF_M, inner_loop_flight, step_metrics
from sitl.model.params import load_vehicle


def test_a_first_order_step_rises_in_tau_ln9_and_settles_in_tau_ln20():
    tau, t = 0.5, np.arange(0.0, 5.0, 1e-4)
    m = step_metrics("lag", "height", t, 2.0 + 10.0 * (1.0 - np.exp(-t / tau)), 2.0, 12.0)
    assert m.rise_s == pytest.approx(tau * math.log(9.0), abs=1e-3)
    assert m.settle_s == pytest.approx(tau * math.log(20.0), abs=1e-3)
    assert m.overshoot_m == 0.0


def test_an_underdamped_step_overshoots_by_its_closed_form():
    zeta, wn, t = 0.3, 2.0, np.arange(0.0, 20.0, 1e-4)
    wd = wn * math.sqrt(1 - zeta * zeta)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                      * np.sin(wd * t))
    m = step_metrics("spring", "east", t, -20.0 * y, 0.0, -20.0)  # a step down
    assert m.overshoot_pct == pytest.approx(100 * math.exp(-zeta * math.pi
                                                           / math.sqrt(1 - zeta**2)), abs=0.01)
    never = step_metrics("slow", "east", t, 0.5 * y, 0.0, 1.0)
    assert math.isnan(never.rise_s) and math.isnan(never.settle_s)


def test_the_inner_loop_gets_each_command_as_long_after_lift_off_as_the_firmware():
    t, pos = inner_loop_flight(load_vehicle(), [(0.0, (0.0, 0.0, 10.0)),
                                                (4.0, (20.0, 0.0, 10.0))], 12.0)
    assert t[0] == 0.0 and pos[0, 2] > LIFTOFF_M and t[-1] == pytest.approx(12.0, abs=0.03)
    assert np.all(np.abs(pos[t < 4.0, 0]) < 1e-6)  # no east command before 4 s
    assert pos[-1] == pytest.approx((20.0, 0.0, 10.0), abs=0.5)
