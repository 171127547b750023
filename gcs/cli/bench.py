"""``qswarm bench SUITE``: print the performance figures of one suite of :mod:`gcs.bench`
(a table, or one JSON object per line with the machine it was measured on)."""

from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gcs.bench.suites import SUITES

    parser.add_argument("suite", choices=SUITES, help="what to measure")
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--vehicle", default="qdrone", help="vehicle config (name or path)")
    parser.add_argument(
        "--cases", default="1,5,100,1000", help="model: comma-separated vehicle counts"
    )
    parser.add_argument("--seconds", type=float, default=2.0, help="model: sim seconds per case")


def run(args: argparse.Namespace) -> int:
    from gcs.bench.suites import machine_info, print_table, run_suite
    from sitl.model.params import load_vehicle

    cases = [int(n) for n in args.cases.split(",")]
    rows = run_suite(args.suite, load_vehicle(args.vehicle), cases, args.seconds)
    machine = machine_info()
    if args.json:
        for row in rows:
            print(json.dumps({**row, "machine": machine}))
    else:
        print_table(rows, machine)
    return 0
