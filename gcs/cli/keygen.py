"""``qswarm keygen FILE``: a new swarm signing key (:func:`common.mavlink.signing.write_key_file`)
for ``--signing-key FILE`` of ``qswarm run``, ``gcs``, ``vehicles`` and ``sitl``."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE",
                        help="where to write the key (64 hex digits, mode 0600); must not exist")


def run(args: argparse.Namespace) -> int:
    from common.mavlink.signing import write_key_file

    write_key_file(args.file)
    print(f"signing key written to {args.file}")
    return 0
