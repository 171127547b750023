"""The docs' equation table names, for each equation, a file whose code carries its marker."""

from __future__ import annotations

import re
from pathlib import Path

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
