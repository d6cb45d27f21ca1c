"""``--engine`` / ``--scheduler``: where ``rehab sweep`` and ``rehab population`` run their batches."""

from __future__ import annotations

import argparse
import sys


def add_engine_options(p: argparse.ArgumentParser) -> None:
    """Add ``--engine local|dask`` and ``--scheduler ADDR`` to ``p``."""
    p.add_argument(
        "--engine",
        default="local",
        choices=("local", "dask"),
        help="where the batches run: here (default) or on a dask.distributed cluster "
        "(pip install 'rehab-robot[cluster]')",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDR",
        help="the dask scheduler's address, e.g. tcp://10.0.0.5:8786 (with --engine dask)",
    )


def open_runner(args: argparse.Namespace, prog: str):
    """The :mod:`core.cluster` runner the options ask for, or ``None`` after printing why not."""
    from core.cluster import runner

    if args.engine == "dask" and not args.scheduler:
        print(f"{prog}: --engine dask needs --scheduler ADDR (the dask scheduler's address)", file=sys.stderr)
        return None
    try:
        r = runner(args.engine, args.scheduler)
    except (RuntimeError, OSError, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    if args.engine == "dask":
        print(f"dask scheduler {args.scheduler}: {r.n_workers} worker threads, numba warmed", flush=True)
    return r
