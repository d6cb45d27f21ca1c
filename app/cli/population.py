"""``rehab population``: every controller on a sampled population of patients (core.population)."""

from __future__ import annotations

import argparse
import json

from app.cli.engine_opts import add_engine_options, open_runner


def _controllers(text: str) -> list[str]:
    from core.comparison import CONTROLLER_NAMES

    names = [t.strip().lower() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in CONTROLLER_NAMES]
    if not names or bad or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated subset of {','.join(CONTROLLER_NAMES)} without repeats, got {text!r}"
        )
    return names


def _count(text: str) -> int:
    from core.population import MAX_PATIENTS

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of patients, got {text!r}") from None
    if not 1 <= n <= MAX_PATIENTS:
        raise argparse.ArgumentTypeError(f"must be from 1 to {MAX_PATIENTS}, got {n}")
    return n


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``population``."""
    from core.exercises import EXERCISES

    p = sub.add_parser("population", help="run the controllers on a sampled population of patients")
    p.add_argument(
        "--controller",
        type=_controllers,
        default="cgpd,idpd,fuzzy",
        help="comma-separated controllers (default cgpd,idpd,fuzzy)",
    )
    p.add_argument("--n", type=_count, default=200, help="number of patients (default 200)")
    p.add_argument("--exercise", default="hip-rom", choices=EXERCISES, help="exercise (default hip-rom)")
    p.add_argument("--seed", type=int, default=0, help="random seed: the same seed draws the same patients")
    p.add_argument("--out", default=None, help="output directory (default: <data dir>/population)")
    add_engine_options(p)
    p.set_defaults(func=run)


OUTCOME_LABELS = {
    "rms_error_deg": "RMS tracking error [deg]",
    "peak_torque_nm": "peak torque [N m]",
    "time_over_limit_s": "time over the drive's torque limit [s]",
}


def summary_markdown(summary: dict) -> str:
    """The study's table: median [5 %, 95 %] of each outcome per controller, and the shares."""

    def band(b: dict, spec: str = ".2f") -> str:
        if b["median"] is None:
            return "—"
        return f"{b['median']:{spec}} [{b['p5']:{spec}}, {b['p95']:{spec}}]"

    ctrl = summary["controllers"]
    lines = [
        f"{summary['n']} patients ({summary['sexes']['male']} men, {summary['sexes']['female']} women; body mass "
        f"{band(summary['body_mass_kg'], '.0f')} kg, height {band(summary['height_m'])} m; MAS grades "
        + ", ".join(f"{g}: {c}" for g, c in summary["mas"].items())
        + f"), exercise {summary['exercise']}, "
        f"seed {summary['seed']}. Median [5 %, 95 %] over the patients each controller ran on.",
        "",
        "| outcome | " + " | ".join(n.upper() if n != "fuzzy" else "Fuzzy" for n in ctrl) + " |",
        "|---|" + "---|" * len(ctrl),
    ]
    for key, label in OUTCOME_LABELS.items():
        lines.append(f"| {label} | " + " | ".join(band(c[key]) for c in ctrl.values()) + " |")
    lines.append(
        "| refused by the stability check | " + " | ".join(f"{c['refused_share']:.1%}" for c in ctrl.values()) + " |"
    )
    lines.append("| diverged in simulation | " + " | ".join(f"{c['diverged_share']:.1%}" for c in ctrl.values()) + " |")
    lines += [
        "",
        f"Patients Table 1's drive cannot carry through this exercise (core.feasibility, "
        f"{summary['drive_limit_nm']:.1f} N m at stall): **{summary['infeasible_share']:.1%}**.",
    ]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """Run the study with a progress bar; write population.json, population.md and population.png."""
    from tqdm import tqdm

    from app.cli import figures
    from app.cli.compare import _out_dir
    from core.population import run_population, summarise

    out = _out_dir(args.out, "population")
    if out is None:
        return 2
    run_on = open_runner(args, "rehab population")
    if run_on is None:
        return 2
    bar = tqdm(total=1, desc="population", unit="run")

    def progress(done: int, total: int, label: str) -> None:
        bar.total = total
        bar.set_postfix_str(label)
        bar.update(done - bar.n)

    try:
        res = run_population(args.controller, args.n, args.exercise, seed=args.seed, progress=progress, runner=run_on)
    finally:
        bar.close()
        if hasattr(run_on, "close"):
            run_on.close()
    summary = summarise(res)
    stem = f"population_{args.exercise}_n{args.n}_seed{args.seed}"
    table = summary_markdown(summary)
    (out / f"{stem}.json").write_text(json.dumps(summary, indent=2))
    (out / f"{stem}.md").write_text(f"# Population study — {args.exercise}\n\n{table}")
    figures.population(res, f"{args.n} patients, {args.exercise} (seed {args.seed})", out / f"{stem}.png")
    print(table)
    print(f"wrote {out}/{stem}.json, {stem}.md, {stem}.png")
    return 0
