"""The docs' equation table points at the lines that implement each equation."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_model_md_references_carry_their_equation():
    rows = re.findall(
        r"^\| (eq\. \d+|Table III) \|.*`([\w/]+\.py):(\d+)`",
        (ROOT / "docs/model.md").read_text(),
        flags=re.M,
    )
    assert len(rows) >= 15
    for marker, path, line in rows:
        text = (ROOT / path).read_text().splitlines()[int(line) - 1]
        assert re.search(re.escape(f"# {marker}") + r"(?!\d)", text), (marker, path, line, text)
