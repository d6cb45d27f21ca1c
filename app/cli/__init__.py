"""The ``rehab`` command line.

Each subcommand lives in its own module of this package and is found
automatically: a module here defines ``add_parser(subparsers)``, which adds
its parser and sets ``func`` (called with the parsed arguments, returning the
exit code). Adding a command means adding a file; this one does not change.
Keep the modules' top-level imports light (import heavy things inside ``run``).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from typing import Sequence


class OneLineErrorParser(argparse.ArgumentParser):
    """Bad arguments give one line on stderr ("rehab sweep: --kp: ...") and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The parser with every subcommand of this package (modules that define ``add_parser``)."""
    parser = OneLineErrorParser(
        prog="rehab",
        description="3-DOF lower-limb rehabilitation robot: simulate, serve the clinic service, reproduce the paper.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"{__name__}.{info.name}")
        add = getattr(mod, "add_parser", None)
        if add is not None:
            add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rehab`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    code = func(args)
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
