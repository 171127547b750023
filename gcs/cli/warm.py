"""``qswarm warm``: compile every kernel of the given roles (default: all of them) into this
version's cache, with the first-run progress line, so that no command compiles later (an
install, an image build: ``docker/Dockerfile`` runs it). The roles and their kernels are the
table :data:`sitl.warmups.KERNELS`; the vehicle's compile in a child process meanwhile. A
role whose sample calls fail is warmed again here, so that its error shows."""

from __future__ import annotations

import argparse

from common.errors import ConfigError
from common.jit import is_compiled
from sitl.warming import compile_kernels
from sitl.warmups import ROLES, VEHICLE, warm


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("roles", nargs="*", metavar="ROLE",
                        help=f"the roles to compile: {', '.join(ROLES)} (default: all)")


def run(args: argparse.Namespace) -> int:
    roles = args.roles or list(ROLES)
    for role in roles:
        if role not in ROLES:
            raise ConfigError("qswarm warm", role, f"not a role (one of {', '.join(ROLES)})")
    compile_kernels([r for r in roles if r != VEHICLE], [r for r in roles if r == VEHICLE])
    for role in roles:
        if not is_compiled(role):
            warm(role)  # (its error, with its traceback)
    return 0
