"""``qswarm docs``: re-run what every generated table and figure of README.md and docs/*.md
shows and rewrite its marked block in place; ``--check``: write nothing, name each block
that differs and exit 1 (0 when every block is current). Either way the bench blocks of
docs/performance.md are checked, never their figures (:mod:`gcs.docs.bench`): a fault is
named and the exit code is 1. docs/development.md describes the markers."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 naming each block that differs")
    parser.add_argument("--only", action="append", default=None, metavar="NAME",
                        help="just this block (repeatable)")
    parser.add_argument("--root", type=Path, default=ROOT,
                        help="the repository whose README.md and docs/ (default: this one)")


def run(args: argparse.Namespace) -> int:
    from gcs.docs.bench import problems
    from gcs.docs.blocks import update
    from gcs.docs.tables import GENERATORS, Runs

    runs = Runs()
    generators = {name: (lambda g=g: g(runs)) for name, g in GENERATORS.items()}
    start = time.perf_counter()
    differ = update(args.root, not args.check, generators, args.only)
    took = time.perf_counter() - start
    for b in differ:
        where = b.path.relative_to(args.root) if b.path.is_relative_to(args.root) else b.path
        verb = "differs from what its command prints" if args.check else "rewritten"
        print(f"{where}: block {b.name} {verb}", file=sys.stderr if args.check else sys.stdout)
    print(f"qswarm docs: {len(differ)} block(s) {'stale' if args.check else 'rewritten'}, "
          f"{len(runs)} runs flown in {took:.1f} s", file=sys.stderr)
    faults = problems(args.root)
    for fault in faults:
        print(fault, file=sys.stderr)
    return 1 if faults or (args.check and differ) else 0
