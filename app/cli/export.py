"""``rehab export SESSION --format parquet|csv|json|c3d|fhir --out FILE [--decimate N] [--t-from S --t-to S]``.

Reads the configured store directly (no server needed) through the same
code as the API's export routes, writes ``FILE`` (``-`` for stdout) and
records the export in the audit log (user: the operating-system account).
A partial file is never left behind: it is written under a temporary name
and renamed when complete. Bad arguments give one line and exit status 2; an
unknown session or a failure of the store, exit status 1.
"""

from __future__ import annotations

import argparse
import getpass
import os
import sys
from pathlib import Path

FORMATS = ("parquet", "csv", "json", "c3d", "fhir")


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= v <= 10**7:
        raise argparse.ArgumentTypeError(f"{v} is outside 1..10000000")
    return v


def _time(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not 0.0 <= v <= 1e6:
        raise argparse.ArgumentTypeError(f"{v:g} is outside 0..1e6 s")
    return v


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``export``."""
    p = sub.add_parser(
        "export",
        help="write a session's record as Parquet, CSV, JSON, C3D or a FHIR Bundle",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument("session", type=_positive, help="session id")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--out", required=True, help="output file ('-' for standard output)")
    p.add_argument("--decimate", type=_positive, default=1, help="keep every n-th sample (default 1: all)")
    p.add_argument("--t-from", type=_time, help="C3D only: first time [s]")
    p.add_argument("--t-to", type=_time, help="C3D only: last time [s]")
    p.add_argument("--data-dir", help="data directory (REHAB_DATA_DIR, default ./sessions)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export one session; returns the exit status."""
    prog = "rehab export"
    if args.format != "c3d" and (args.t_from is not None or args.t_to is not None):
        print(f"{prog}: --t-from/--t-to apply to --format c3d only", file=sys.stderr)
        return 2
    if args.t_from is not None and args.t_to is not None and args.t_to < args.t_from:
        print(f"{prog}: --t-to ({args.t_to:g} s) is before --t-from ({args.t_from:g} s)", file=sys.stderr)
        return 2
    out = None if args.out == "-" else Path(args.out)
    if out is not None and not (out.parent.resolve().is_dir() and os.access(out.parent.resolve(), os.W_OK)):
        print(f"{prog}: cannot write {args.out}: {out.parent} is not a writable directory", file=sys.stderr)
        return 2

    import json

    from sqlalchemy.exc import SQLAlchemyError

    from app.errors import NotFound
    from app.export import c3d, fhir, parquet, record, text
    from app.settings import get_settings
    from app.store import crud
    from app.store.db import make_engine, make_sessionmaker, migrate

    settings = get_settings(data_dir=args.data_dir)
    if settings.db_url.startswith("sqlite:///") and not Path(settings.db_url[len("sqlite:///") :]).exists():
        print(f"{prog}: no store at {settings.db_url[len('sqlite:///') :]}", file=sys.stderr)
        return 1
    engine = make_engine(settings.db_url)
    tmp = None
    try:
        migrate(engine)
        sm = make_sessionmaker(engine)
        with sm() as db:
            rec = record.load(db, args.session, sm)
            if args.format == "fhir":
                pieces = iter([json.dumps(fhir.bundle(rec), indent=1).encode()])
            elif args.format == "c3d":
                pieces = c3d.stream(rec, args.decimate, args.t_from, args.t_to)
            else:
                pieces = {"parquet": parquet.stream, "csv": text.csv_stream, "json": text.json_stream}[args.format](
                    rec, args.decimate
                )
            crud.audit(
                db,
                None,
                f"export_{args.format}",
                "session",
                args.session,
                {"via": "cli", "os_user": getpass.getuser(), "decimate": args.decimate, "out": args.out},
            )
        if out is None:
            for piece in pieces:
                sys.stdout.buffer.write(piece)
            sys.stdout.buffer.flush()
        else:
            tmp = out.with_name(f".{out.name}.partial")
            with open(tmp, "wb") as f:
                for piece in pieces:
                    f.write(piece)
            os.replace(tmp, out)
            tmp = None
    except NotFound as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 1
    except c3d.TooManyFrames as exc:
        print(
            f"{prog}: the C3D file would hold {exc.frames} frames; C3D counts at most {c3d.MAX_FRAMES}: "
            f"choose --decimate >= {exc.limit} or a shorter --t-from/--t-to window",
            file=sys.stderr,
        )
        return 2
    except (SQLAlchemyError, OSError, ValueError) as exc:
        print(f"{prog}: export failed: {exc}", file=sys.stderr)
        return 1
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        engine.dispose()
    if out is not None:
        print(f"wrote {out} ({out.stat().st_size} bytes)", file=sys.stderr)
    return 0
