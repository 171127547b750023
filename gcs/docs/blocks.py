"""The generated blocks of the Markdown docs: find them, compare them, rewrite them in place.

A block is the text between a line ``<!-- qswarm KIND: NAME -->`` and the next line
``<!-- /qswarm KIND -->`` in ``README.md`` or ``docs/*.md``. Two kinds exist: ``docs``
blocks (:data:`DOCS`), where ``NAME`` is a generator of :data:`gcs.docs.tables.GENERATORS`
(``qswarm docs``), and ``bench`` blocks (:data:`BENCH`), where ``NAME`` is a suite of
``qswarm bench`` (its ``--markdown``, :mod:`gcs.bench.report`). Everything outside the markers
is written by hand and never touched.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from common.errors import ConfigError


@dataclass(frozen=True)
class Markers:
    """The marker lines of one kind of block."""

    kind: str  #: ``docs`` or ``bench``

    def begin(self, name: str) -> str:
        return f"<!-- qswarm {self.kind}: {name} -->"

    @property
    def end(self) -> str:
        return f"<!-- /qswarm {self.kind} -->"

    @property
    def pattern(self) -> re.Pattern:
        """A whole block; group 1 its name, group 2 its body."""
        return re.compile(rf"^<!-- qswarm {self.kind}: ([\w-]+) -->\n(.*?)"
                          rf"^<!-- /qswarm {self.kind} -->$", re.M | re.S)


DOCS = Markers("docs")  #: the blocks of ``qswarm docs``
BENCH = Markers("bench")  #: the blocks of ``qswarm bench SUITE --markdown``


@dataclass(frozen=True)
class Block:
    """One marked block of one file."""

    path: Path
    name: str
    body: str  #: the text between the marker lines


def doc_files(root: Path) -> list[Path]:
    """``README.md`` and ``docs/*.md`` of the repository at ``root``, in that order."""
    return [root / "README.md", *sorted((root / "docs").glob("*.md"))]


def blocks_of(path: Path, markers: Markers = DOCS) -> list[Block]:
    """The blocks of one kind in one file, in file order; ConfigError naming the file for a
    begin marker without its end."""
    text = path.read_text()
    found = [Block(path, m.group(1), m.group(2)) for m in markers.pattern.finditer(text)]
    begins = sum(line.startswith(f"<!-- qswarm {markers.kind}:") for line in text.splitlines())
    if begins != len(found):
        raise ConfigError(str(path), markers.begin("NAME"),
                          f"a block without its end line {markers.end}")
    return found


def stale(found: Iterable[Block], generate: Callable[[str], str]) -> list[Block]:
    """The blocks whose text differs from ``generate(name)``."""
    return [b for b in found if b.body != _as_body(generate(b.name))]


def rewrite(path: Path, generate: Callable[[str], str],
            only: Iterable[str] | None = None, markers: Markers = DOCS) -> bool:
    """Replace every block of ``markers``' kind in ``path`` (``only``: of these names) by
    ``generate(name)``; whether the file changed."""
    text = path.read_text()

    def body(m: re.Match) -> str:
        if only is not None and m.group(1) not in only:
            return m.group(0)
        return (markers.begin(m.group(1)) + "\n" + _as_body(generate(m.group(1)))
                + markers.end)

    new = markers.pattern.sub(body, text)
    if new != text:
        path.write_text(new)
    return new != text


def _as_body(generated: str) -> str:
    """A generator's text as a block body: one blank line before and after it (Markdown then
    reads it apart from the marker comments)."""
    return "\n" + generated.strip("\n") + "\n\n"


def update(root: Path, write: bool, generators: dict[str, Callable[[str], str]],
           only: Iterable[str] | None = None) -> list[Block]:
    """The blocks of the docs at ``root`` that differ from their generator's text (each
    generated once); ``write``: rewrite those files in place. ``only``: just these block
    names. ConfigError naming the file for a block no generator knows."""
    found = [b for path in doc_files(root) for b in blocks_of(path)
             if only is None or b.name in only]
    for b in found:
        if b.name not in generators:
            raise ConfigError(str(b.path), b.name, "no such generated block (known: "
                              + ", ".join(generators) + ")")
    texts: dict[str, str] = {}

    def generate(name: str) -> str:
        if name not in texts:
            texts[name] = generators[name]()
        return texts[name]

    differ = stale(found, generate)
    if write:
        for path in dict.fromkeys(b.path for b in differ):
            rewrite(path, generate, only)
    return differ
