"""The docs: the equation table names, for each equation, a file whose code carries its
marker; every generated block matches what its runs give; the README's structure."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from gcs.docs.blocks import blocks_of, doc_files, update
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
