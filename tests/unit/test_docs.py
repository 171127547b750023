"""The docs: the equation table names, for each equation, a file whose code carries its
marker; every generated block matches what its runs give; every bench block of
docs/performance.md is there, stamped, with a command ``qswarm bench`` takes, and no other
page has one or a "Measured" heading; the README's structure."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gcs.bench.report import PERFORMANCE
from gcs.bench.suites import SUITES
from gcs.docs.bench import problems
from gcs.docs.blocks import BENCH, blocks_of, doc_files, update
from gcs.docs.tables import GENERATORS, Runs

ROOT = Path(__file__).resolve().parents[2]


def test_model_md_references_carry_their_equation():
    rows = re.findall(
        r"^\| (eq\. \d+|Table III) \|.*`([\w/]+\.py)`",
        (ROOT / "docs/model.md").read_text(),
        flags=re.M,
    )
    assert len(rows) >= 15
    for marker, path in rows:
        marked = re.compile(re.escape(f"# {marker}") + r"(?!\d)")
        lines = (ROOT / path).read_text().splitlines()
        assert any(marked.search(line) for line in lines), (marker, path)


# ------------------------------------------------------------------ generated blocks and README

#: blocks that fly some hundred runs (minutes of sim time): checked in the e2e tier
SLOW_BLOCKS = ("departures", "paper-profile", "monte-carlo")


def _stale(names) -> list[str]:
    runs = Runs()
    generators = {n: (lambda g=g: g(runs)) for n, g in GENERATORS.items()}
    return [f"{b.path.relative_to(ROOT)}: {b.name} differs from its runs (run `qswarm docs`)"
            for b in update(ROOT, False, generators, names)]


def test_the_fast_generated_blocks_match_their_runs():
    assert _stale([n for n in GENERATORS if n not in SLOW_BLOCKS]) == []


@pytest.mark.e2e
def test_the_departures_paper_profile_and_monte_carlo_blocks_match_their_runs():
    assert _stale(SLOW_BLOCKS) == []


def test_every_generator_has_one_block_and_every_block_a_generator():
    names = [b.name for path in doc_files(ROOT) for b in blocks_of(path)]
    assert sorted(names) == sorted(GENERATORS)


def test_a_stale_block_is_named_and_rewritten(tmp_path):
    (tmp_path / "docs").mkdir()
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- qswarm docs: a -->\nold\n<!-- /qswarm docs -->\nhand\n")
    (tmp_path / "docs/b.md").write_text("<!-- qswarm docs: b -->\n\nB\n\n<!-- /qswarm docs -->\n")
    gens = {"a": lambda: "new", "b": lambda: "B"}
    assert [b.name for b in update(tmp_path, False, gens)] == ["a"]
    assert "old" in readme.read_text()  # --check writes nothing
    update(tmp_path, True, gens)
    assert readme.read_text() == ("# x\n<!-- qswarm docs: a -->\n\nnew\n\n<!-- /qswarm docs -->"
                                  "\nhand\n")
    assert update(tmp_path, False, gens) == []


def test_every_bench_suite_has_its_stamped_block_in_performance_md():
    assert problems(ROOT) == []
    names = [b.name for b in blocks_of(ROOT / PERFORMANCE, BENCH)]
    assert names == list(SUITES)


_STAMPED = """<!-- qswarm bench: {suite} -->

- command: `{command}`
- date: 2026-01-01 00:00 UTC
- machine: 2 cores, Test CPU
- software: Python 3.11.7, numba 0.68.1
- load average (1, 5, 15 min): 0.10 0.10 0.10 before, 0.20 0.20 0.20 after
- figures: one run

| name | x |
|---|---|
| {suite}/row | 1 |

<!-- /qswarm bench -->
"""


def _docs(root: Path, performance: str, readme: str = "# R\n") -> None:
    (root / "docs").mkdir(exist_ok=True)
    (root / "README.md").write_text(readme)
    (root / PERFORMANCE).write_text(performance)


def _all_stamped(**commands: str) -> str:
    return "".join(_STAMPED.format(suite=s, command=commands.get(
        s, f"qswarm bench {s} --markdown --runs 1")) for s in SUITES)


def test_the_check_takes_stamped_blocks_of_every_suite(tmp_path):
    _docs(tmp_path, "# P\n" + _all_stamped())
    assert problems(tmp_path) == []


@pytest.mark.parametrize("command, fault", [
    ("qswarm bench swarm --markdown --only lockstp", "no row family 'lockstp'"),
    ("qswarm bench swarm --markdown --runs many", "invalid int value"),
    ("qswarm bench engine --markdown", "does not rewrite this block"),
    ("qswarm bench swarm --runs 1", "does not rewrite this block"),
    ("qswarm run --markdown", "is not a qswarm bench command"),
])
def test_a_block_whose_command_bench_does_not_take_is_named(tmp_path, command, fault):
    _docs(tmp_path, _all_stamped(swarm=command))
    (found,) = problems(tmp_path)
    assert found.startswith("docs/performance.md: bench block swarm: ") and fault in found


def test_a_missing_block_a_missing_stamp_line_and_a_block_elsewhere_are_named(tmp_path):
    text = _all_stamped().replace("- date: 2026-01-01 00:00 UTC\n", "", 1)
    text = text.split("<!-- qswarm bench: multihost -->")[0]
    _docs(tmp_path, text, readme="# R\n" + _STAMPED.format(suite="sitl", command="x"))
    assert problems(tmp_path) == [
        "README.md: bench block sitl: timing figures belong in docs/performance.md",
        "docs/performance.md: 0 bench blocks multihost (one each: "
        "<!-- qswarm bench: multihost --> ... <!-- /qswarm bench -->)",
        "docs/performance.md: bench block model: no stamp line '- date: ...'",
    ]


def test_a_measured_heading_outside_performance_md_is_named(tmp_path):
    _docs(tmp_path, "# P\n## Measured\n" + _all_stamped(),
          readme="# R\n## Measured here\ntext\n## What is measured\n")
    (tmp_path / "docs/bus.md").write_text("# Bus\n### measured latency\n")
    assert problems(tmp_path) == [
        "README.md: heading '## Measured here': measured figures belong in "
        "docs/performance.md",
        "docs/bus.md: heading '### measured latency': measured figures belong in "
        "docs/performance.md",
    ]


def test_qswarm_docs_check_fails_on_a_bad_bench_block(tmp_path, capsys):
    from gcs.cli.main import main

    _docs(tmp_path, _all_stamped().replace("| model/row | 1 |\n", "").replace(
        "| name | x |\n|---|---|\n", "", 1))
    assert main(["docs", "--check", "--root", str(tmp_path)]) == 1
    assert "docs/performance.md: bench block model: no table of figures" in capsys.readouterr().err
    _docs(tmp_path, _all_stamped())
    assert main(["docs", "--check", "--root", str(tmp_path)]) == 0


def test_the_readme_first_screen_is_the_quick_start_then_its_output_then_the_docs():
    text = (ROOT / "README.md").read_text()
    heads = re.findall(r"^## (.+)$", text, flags=re.M)
    assert heads == ["Quick start", "What the first command prints", "Where to go next"]
    first_screen = "\n".join(text.splitlines()[:20])
    assert "pip install -e . && qswarm run" in first_screen
    assert "python3 -m pytest" in first_screen


def test_the_readme_quotes_no_timing_and_every_doc_link_resolves():
    text = (ROOT / "README.md").read_text()
    assert not re.search(r"\d+(\.\d+)?x real time|\d+(\.\d+)? (s|min) (to|end|warm)", text)
    for path in doc_files(ROOT):
        for link in re.findall(r"\]\(([\w./-]+\.md)\)", path.read_text()):
            assert (path.parent / link).is_file(), (path.name, link)
    listed = set(re.findall(r"\]\(docs/([\w-]+\.md)\)", text))
    assert listed == {p.name for p in (ROOT / "docs").glob("*.md")}
