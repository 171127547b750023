"""``qswarm bench``'s report: medians and spread of repeated runs, their order, the bench
block of docs/performance.md rewritten in place, ``--only`` and the command of a block's
stamp. No timing is asserted: the rows here are made up."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest

from common.errors import ConfigError
from gcs.bench.report import PERFORMANCE, markdown, measure, stamp, stamp_of, summarise
from gcs.bench.suites import FAMILIES
from gcs.cli.bench import command_line, families, parse_command
from gcs.docs.blocks import BENCH, DOCS, blocks_of, rewrite

MACHINE = {"cores": 2, "cpu": "Test CPU", "python": "3.11.7", "numba": "0.68.1"}


def test_the_median_and_spread_of_each_number_and_the_rows_matched_by_name_and_place():
    runs = [
        [{"name": "a", "n": 1, "x": 3.0}, {"name": "a", "n": 5, "x": 30.0}, {"name": "b", "y": 1}],
        [{"name": "a", "n": 1, "x": 1.0}, {"name": "a", "n": 5, "x": 10.0}, {"name": "b", "y": 1}],
        [{"name": "a", "n": 1, "x": 2.0}, {"name": "a", "n": 5, "x": 20.0}, {"name": "b", "y": 1}],
    ]
    rows = summarise(runs)
    assert [(r["name"], r.get("n")) for r in rows] == [("a", 1), ("a", 5), ("b", None)]
    assert rows[0]["x"] == 2.0 and rows[0]["spread"] == {"x": (1.0, 3.0)}
    assert rows[1]["x"] == 20.0 and rows[1]["spread"] == {"x": (10.0, 30.0)}
    assert rows[2] == {"name": "b", "y": 1}  # the runs agree: no spread


def test_nan_is_left_out_of_the_median_other_values_shown_as_they_differ():
    runs = [[{"name": "f", "p99": math.nan, "completed": True, "error": "lost"}],
            [{"name": "f", "p99": 4.0, "completed": False}],
            [{"name": "f", "p99": 2.0, "completed": True}]]
    (row,) = summarise(runs)
    assert row["p99"] == 3.0 and row["spread"] == {"p99": (2.0, 4.0)}
    assert row["completed"] == "True / False"  # (a bool is no number)
    assert row["error"] == "lost"


def test_whole_numbers_stay_whole_where_their_median_is_one():
    (row,) = summarise([[{"name": "a", "n": 5, "k": 1}], [{"name": "a", "n": 5, "k": 2}]])
    assert (row["n"], type(row["n"])) == (5, int)
    assert row["k"] == 1.5


def test_a_row_missing_from_some_runs_says_in_how_many_it_was():
    rows = summarise([[{"name": "a", "x": 1}], [{"name": "a", "x": 1}, {"name": "b", "x": 2}]])
    assert [r.get("runs") for r in rows] == [None, 1]


def test_runs_are_whole_suites_one_after_the_other_so_variants_alternate():
    order: list[str] = []

    def suite() -> list[dict]:
        order.extend(["halt", "spin"])
        return [{"name": "halt"}, {"name": "spin"}]

    done = []
    measured = measure(suite, 3, lambda run, _s: done.append(run))
    assert order == ["halt", "spin"] * 3
    assert len(measured) == 3 and done == [1, 2, 3]


def _stamp(runs: int = 3) -> dict[str, str]:
    return stamp("qswarm bench engine --markdown --runs 3", MACHINE, (0.5, 0.4, 0.3),
                 (1.5, 1.4, 1.3), runs, time.gmtime(0))


def test_the_block_text_carries_its_stamp_and_one_table_per_row_shape():
    rows = summarise([[{"name": "a", "x": 1.0}, {"name": "b", "x": 2.0}, {"name": "c", "y": 3}],
                      [{"name": "a", "x": 3.0}, {"name": "b", "x": 2.0}, {"name": "c", "y": 3}]])
    text = markdown(rows, _stamp())
    assert stamp_of(text) == _stamp()
    assert "- date: 1970-01-01 00:00 UTC" in text
    assert "- machine: 2 cores, Test CPU" in text
    assert "- load average (1, 5, 15 min): 0.50 0.40 0.30 before, 1.50 1.40 1.30 after" in text
    assert "| a | 2 (1-3) |" in text
    assert "| b | 2 |" in text
    assert text.count("| name |") == 2  # (a, b) and (c)


def test_a_cell_stays_on_its_line_with_its_bars_escaped():
    text = markdown([{"name": "x", "error": "a | b\nc"}], _stamp())
    assert "| x | a \\| b c |" in text


def test_the_bench_block_is_rewritten_in_place_and_nothing_else(tmp_path):
    page = tmp_path / "performance.md"
    before = ("# P\nhand\n<!-- qswarm bench: model -->\nold model\n<!-- /qswarm bench -->\n"
              "between\n<!-- qswarm bench: engine -->\nold engine\n<!-- /qswarm bench -->\n"
              "<!-- qswarm docs: engine -->\ndocs\n<!-- /qswarm docs -->\n")
    page.write_text(before)
    assert rewrite(page, lambda name: f"new {name}", ["engine"], BENCH)
    assert page.read_text() == before.replace("old engine\n", "\nnew engine\n\n")
    assert [b.name for b in blocks_of(page, BENCH)] == ["model", "engine"]
    assert [b.name for b in blocks_of(page, DOCS)] == ["engine"]


def test_a_bench_block_without_its_end_is_named(tmp_path):
    page = tmp_path / "performance.md"
    page.write_text("<!-- qswarm bench: model -->\nfigures\n")
    with pytest.raises(ConfigError, match="without its end line <!-- /qswarm bench -->"):
        blocks_of(page, BENCH)


def test_only_takes_the_suites_families_and_names_the_choices():
    assert families(parse_command(["swarm", "--only", "case1,bus"])) == ("case1", "bus")
    assert families(parse_command(["engine"])) == tuple(FAMILIES["engine"])
    with pytest.raises(ConfigError, match=r"--only: no row family 'case1' \(choices: kernel, jit"):
        parse_command(["model", "--only", "case1"])
    with pytest.raises(ConfigError, match="--runs: 0: at least 1"):
        parse_command(["model", "--runs", "0"])
    with pytest.raises(ConfigError, match="invalid choice"):
        parse_command(["nosuite"])


def test_the_stamped_command_names_every_option_that_changes_what_is_measured(tmp_path):
    args = parse_command(["model", "--cases", "1,5", "--only", "kernel", "--root",
                          str(tmp_path), "--runs", "2"])
    line = command_line(args)
    assert line == "qswarm bench model --markdown --runs 2 --only kernel --cases 1,5"
    again = parse_command(line.split()[2:])
    assert (again.suite, again.runs, again.only, again.cases, again.markdown) == (
        "model", 2, "kernel", "1,5", True)


@pytest.mark.integration
def test_a_bad_family_is_one_line_naming_the_choices_and_exit_2():
    proc = subprocess.run([sys.executable, "-m", "gcs", "bench", "swarm", "--only", "lockstp"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "qswarm: bench swarm: --only: no row family 'lockstp' (choices: "
        + ", ".join(FAMILIES["swarm"]) + ")"]


def test_markdown_refuses_a_page_without_the_suites_block_before_measuring(tmp_path, capsys):
    from gcs.cli.main import main

    (tmp_path / PERFORMANCE).parent.mkdir()
    (tmp_path / PERFORMANCE).write_text("# P\n")
    assert main(["bench", "engine", "--markdown", "--root", str(tmp_path)]) == 2
    out, err = capsys.readouterr()
    assert "no such block to rewrite" in err
    assert out == ""  # nothing measured


def _page(root, blocks: str) -> None:
    (root / "docs").mkdir(exist_ok=True)
    (root / "README.md").write_text("# R\n")
    (root / PERFORMANCE).write_text(blocks)


def _empty_blocks(suites=tuple(FAMILIES)) -> str:
    return "".join(f"{BENCH.begin(s)}\n{BENCH.end}\n" for s in suites)


def test_markdown_writes_a_block_the_docs_check_takes(tmp_path, capsys):
    from gcs.cli.main import main
    from gcs.docs.bench import problems

    _page(tmp_path, "# Performance\nhand\n" + _empty_blocks())
    assert any(p.startswith("docs/performance.md: bench block model: no stamp line")
               for p in problems(tmp_path))
    assert main(["bench", "model", "--only", "kernel", "--cases", "1", "--seconds", "0.05",
                 "--runs", "2", "--markdown", "--root", str(tmp_path)]) == 0
    text = (tmp_path / PERFORMANCE).read_text()
    assert text.startswith("# Performance\nhand\n")
    (model,) = [b for b in blocks_of(tmp_path / PERFORMANCE, BENCH) if b.name == "model"]
    assert stamp_of(model.body)["command"] == (
        "`qswarm bench model --markdown --runs 2 --only kernel --cases 1 --seconds 0.05`")
    assert "| model/advance | 1 |" in model.body
    assert [p for p in problems(tmp_path) if "block model" in p] == []
