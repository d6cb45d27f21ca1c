"""``rehab demo``: the live CGPD vs IDPD vs fuzzy comparison in the 3D viewer, on its own (no login, no database)."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``demo``."""
    p = sub.add_parser(
        "demo",
        help="live CGPD / IDPD / fuzzy comparison in the 3D viewer (http://127.0.0.1:8080)",
        description="Run the three controllers side by side on the same reference and plant, live, "
        "in the viser viewer. No login and no database; the viewer binds 127.0.0.1.",
    )
    p.add_argument(
        "--viewer-port", type=int, default=8080, help="viser port (default 8080; the next free one if taken)"
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="bind address (default 127.0.0.1; anything else exposes the demo without authentication)",
    )
    p.add_argument("--exercise", default="sine", choices=["sine", "step", "rom", "gait"], help="initial exercise")
    p.add_argument(
        "--scenario",
        default="ideal",
        choices=["ideal", "realistic", "patient", "mismatch", "disturbance"],
        help="initial plant scenario (core.scenarios)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Start the viewer and wait (Ctrl-C stops it)."""
    import time

    from app.viewer import start_demo

    handle = start_demo(host=args.host, port=args.viewer_port, exercise=args.exercise, scenario=args.scenario)
    print(f"rehab demo: open {handle.url}  (Ctrl-C to stop)", flush=True)
    try:
        if args.duration is not None:
            time.sleep(max(0.0, args.duration))
        else:
            while True:
                time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        handle.stop()
    return 0
