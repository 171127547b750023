"""The study table and plots from records: rates over the flown points, index percentiles
over the runs that formed up, failures counted apart; a heat map for a two-key sweep."""

from __future__ import annotations

import pytest

from gcs.sim.study_report import format_rows, strategy_rows, write_plots


def _rec(strategy: str, index: float | None, reached=True, collisions=0, error=None, **params):
    summary = None if error else {
        "reached_target": reached, "collisions": collisions,
        "index_windows": {"after_form_up": None if index is None else {"mean": index}}}
    return {"params": {"strategy": strategy, **params}, "summary": summary, "error": error}


def test_rates_and_percentiles():
    records = [_rec("total", 0.1), _rec("total", 0.3, collisions=2), _rec("total", None,
               reached=False), _rec("total", None, error="ValueError: bad"),
               _rec("minimal", 0.2)]
    total, minimal = strategy_rows(records)
    assert (total["strategy"], total["points"], total["failed"]) == ("total", 4, 1)
    assert total["success_pct"] == pytest.approx(100 / 3)
    assert total["reached_pct"] == pytest.approx(200 / 3)
    assert total["collision_pct"] == pytest.approx(100 / 3)
    assert total["formed_up"] == 2 and total["index_p50"] == pytest.approx(0.2)
    assert minimal["success_pct"] == 100.0 and minimal["index_p5"] == pytest.approx(0.2)
    assert "total" in format_rows([total, minimal]).splitlines()[1]


def test_plots_with_a_heat_map_for_two_keys(tmp_path):
    records = [_rec(s, 0.01 * a * b, **{"apf.k_att": a, "apf.k_rep": b})
               for s in ("total", "minimal") for a in (1, 0.5) for b in (40, 10, 1)]
    records[0] = _rec("total", None, error="boom", **{"apf.k_att": 1, "apf.k_rep": 40})
    paths = write_plots(tmp_path, records, "sweep", ("apf.k_att", "apf.k_rep"))
    assert [p.name for p in paths] == ["study.png", "heatmap_total.png", "heatmap_minimal.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
