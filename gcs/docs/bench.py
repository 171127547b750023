"""The bench blocks' check of ``qswarm docs``: timing figures are never compared (they depend
on the machine), but every suite of ``qswarm bench`` has one block in docs/performance.md,
each block carries its stamp (:data:`gcs.bench.report.STAMP_KEYS`) and a table, the command
it names is one ``qswarm bench``'s parser takes and rewrites that block, and no other page
of README.md and docs/ holds a bench block or a "Measured" heading (:data:`MEASURED`)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from common.errors import ConfigError
from gcs.bench.report import PERFORMANCE, STAMP_KEYS, stamp_of
from gcs.bench.suites import SUITES
from gcs.docs.blocks import BENCH, Block, blocks_of, doc_files

#: a Markdown heading that opens a section of measured figures, which only PERFORMANCE holds
MEASURED = re.compile(r"^#{1,6} +measured\b.*$", re.I | re.M)


def problems(root: Path) -> list[str]:
    """One line per fault of the bench blocks and the measured headings of the docs at
    ``root`` (none: all is well)."""
    found = []
    page = root / PERFORMANCE
    for path in doc_files(root):
        where = path.relative_to(root)
        try:
            blocks = blocks_of(path, BENCH)
        except ConfigError as exc:
            found.append(str(exc))
            continue
        if path != page:
            found += [f"{where}: bench block {b.name}: timing figures belong in {PERFORMANCE}"
                      for b in blocks]
            found += [f"{where}: heading '{m.group(0)}': measured figures belong in "
                      f"{PERFORMANCE}" for m in MEASURED.finditer(path.read_text())]
            continue
        names = [b.name for b in blocks]
        found += [f"{where}: {names.count(s)} bench blocks {s} (one each: "
                  f"{BENCH.begin(s)} ... {BENCH.end})" for s in SUITES if names.count(s) != 1]
        found += [f"{where}: bench block {b.name}: {p}" for b in blocks for p in _faults(b)]
    return found


def _faults(block: Block) -> list[str]:
    """What is wrong with one bench block."""
    if block.name not in SUITES:
        return [f"no such suite (suites: {', '.join(SUITES)})"]
    stamp = stamp_of(block.body)
    missing = [f"no stamp line '- {key}: ...'" for key in STAMP_KEYS if key not in stamp]
    if not any(line.startswith("|") for line in block.body.splitlines()):
        missing.append("no table of figures")
    if "command" not in stamp:
        return missing
    from gcs.cli.bench import parse_command

    command = stamp["command"].strip("`")
    try:
        words = shlex.split(command)
        if words[:2] != ["qswarm", "bench"]:
            return [*missing, f"command {command!r} is not a qswarm bench command"]
        args = parse_command(words[2:])
    except (ValueError, ConfigError) as exc:  # (ValueError: unbalanced quotes)
        return [*missing, f"command {command!r}: {exc}"]
    if args.suite != block.name or not args.markdown:
        missing.append(f"command {command!r} does not rewrite this block "
                       f"(qswarm bench {block.name} --markdown ...)")
    return missing
