"""``rehab sweep``: a Kp x Kd gain grid run as one batch, drawn as ISE / overshoot heat maps."""

from __future__ import annotations

import argparse
import json
import sys

from app.cli.engine_opts import add_engine_options, open_runner


def _grid(text: str, name: str):
    import numpy as np

    try:
        lo, hi, n = text.split(":")
        lo, hi, n = float(lo), float(hi), int(n)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW:HIGH:COUNT, e.g. 100:800:8, got {text!r}")
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi and 2 <= n <= 40):
        raise argparse.ArgumentTypeError(f"need 0 < LOW < HIGH and 2 <= COUNT <= 40, got {text!r}")
    return np.linspace(lo, hi, n)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``sweep``."""
    from core.exercises import EXERCISES
    from core.scenarios import SCENARIOS

    p = sub.add_parser("sweep", help="Kp x Kd gain grid as one batch: ISE and overshoot heat maps")
    p.add_argument("--controller", default="cgpd", choices=("cgpd", "idpd"))
    p.add_argument(
        "--kp", type=lambda s: _grid(s, "--kp"), default="100:800:8", help="LOW:HIGH:COUNT (default 100:800:8)"
    )
    p.add_argument("--kd", type=lambda s: _grid(s, "--kd"), default="10:80:8", help="LOW:HIGH:COUNT (default 10:80:8)")
    p.add_argument("--exercise", default="step", choices=EXERCISES)
    p.add_argument("--scenario", default="ideal", choices=SCENARIOS)
    p.add_argument("--duration", type=float, default=3.0, help="seconds per run (default 3)")
    p.add_argument("--out", default=None, help="output directory (default: <data dir>/sweep)")
    add_engine_options(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the grid, write sweep PNG + JSON, print a summary."""
    import numpy as np

    from app.cli import figures
    from app.cli.compare import _out_dir
    from core.comparison import sweep_gains
    from core.exercises import exercise
    from core.scenarios import scenario

    if not (0 < args.duration <= 60):
        print(f"rehab sweep: --duration must be in (0, 60] s, got {args.duration}", file=sys.stderr)
        return 2
    out = _out_dir(args.out, "sweep")
    if out is None:
        return 2
    print(
        f"sweeping {args.controller.upper()} over {args.kp.size} x {args.kd.size} gains "
        f"({args.exercise}, {args.scenario}, {args.duration:g} s each) ...",
        flush=True,
    )
    from tqdm import tqdm

    run_on = open_runner(args, "rehab sweep")
    if run_on is None:
        return 2
    bar = tqdm(total=args.kp.size * args.kd.size, desc="sweep", unit="run")
    try:
        sw = sweep_gains(
            args.controller,
            args.kp,
            args.kd,
            exercise(args.exercise),
            scenario(args.scenario),
            duration=args.duration,
            runner=run_on,
            progress=lambda done, total, label: bar.update(done - bar.n),
        )
    finally:
        bar.close()
        if hasattr(run_on, "close"):
            run_on.close()
    stem = f"sweep_{args.controller}_{args.exercise}_{args.scenario}"
    figures.sweep_heatmaps(
        sw.kp,
        sw.kd,
        sw.ise[..., 0],
        sw.overshoot[..., 0],
        sw.unstable | sw.diverged,
        f"{args.controller.upper()} gain sweep — {args.exercise}, {args.scenario}",
        out / f"{stem}.png",
    )
    (out / f"{stem}.json").write_text(
        json.dumps(
            {
                "kp": sw.kp.tolist(),
                "kd": sw.kd.tolist(),
                "hip_ise": np.where(np.isfinite(sw.ise[..., 0]), sw.ise[..., 0], None).tolist(),
                "hip_overshoot_pct": np.where(np.isfinite(sw.overshoot[..., 0]), sw.overshoot[..., 0], None).tolist(),
                "unstable_by_check": sw.unstable.tolist(),
                "diverged_in_simulation": sw.diverged.tolist(),
            },
            indent=2,
        )
    )
    agree = int(np.sum(sw.unstable == sw.diverged))
    print(
        f"{int(sw.unstable.sum())} of {sw.unstable.size} cells rejected by the stability check, "
        f"{int(sw.diverged.sum())} diverged in simulation; the check and the simulation agree on {agree} cells"
    )
    ok = ~(sw.unstable | sw.diverged)
    if ok.any():
        i, k = np.unravel_index(np.nanargmin(np.where(ok, sw.ise[..., 0], np.nan)), ok.shape)
        print(
            f"lowest hip ISE {sw.ise[i, k, 0]:.4f} rad² s at Kp = {sw.kp[i]:g}, Kd = {sw.kd[k]:g} "
            f"(overshoot {sw.overshoot[i, k, 0]:.1f} %)"
        )
    print(f"wrote {out}/{stem}.png and {stem}.json")
    return 0
