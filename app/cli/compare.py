"""``rehab compare``: CGPD vs IDPD vs adaptive fuzzy on one exercise and scenario, or a robustness matrix."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def fmt_time(v: float) -> str:
    """A settling or rise time [s] for a table: NaN (core.metrics' "not settled within the window")
    is written out, never shown as a number or the window's length."""
    import math

    return "not settled" if not math.isfinite(v) else f"{v:.2f}"


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``compare``."""
    from core.exercises import EXERCISES
    from core.scenarios import SCENARIOS

    p = sub.add_parser("compare", help="compare CGPD, IDPD and the adaptive fuzzy controller")
    p.add_argument(
        "--exercise", default="sine", choices=EXERCISES, help="reference motion (default: the paper's hip sine)"
    )
    p.add_argument("--scenario", default="ideal", choices=SCENARIOS, help="plant scenario (default: ideal)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: the exercise's own length)")
    p.add_argument("--matrix", action="store_true", help="robustness matrix: every controller x every scenario")
    p.add_argument(
        "--modes",
        action="store_true",
        help="the therapy modes with a simulated patient who takes part: "
        "assist-as-needed for a weak and an able patient, active assist, resistive, transparent",
    )
    p.add_argument("--repetitions", type=int, default=10, help="--modes: repetitions of the hip cycle (default 10)")
    p.add_argument("--out", default=None, help="output directory (default: <data dir>/compare)")
    p.set_defaults(func=run)


def _out_dir(arg: str | None, sub: str) -> Path | None:
    if arg is None:
        from app.settings import get_settings

        out = Path(get_settings().data_dir) / sub
    else:
        out = Path(arg)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"rehab: cannot create output directory {out}: {exc.strerror}", file=sys.stderr)
        return None
    return out


def metrics_table(cmp) -> str:
    """Markdown: one row per controller and joint."""
    lines = [
        "| controller | joint | ISE [rad² s] | IAE [rad s] | max error [deg] | RMS error [deg] | overshoot [%] | "
        "settling [s] | peak torque [N m] | RMS torque [N m] | energy [J] |",
        "|" + "---|" * 11,
    ]
    import numpy as np

    from core.clinical import JOINTS

    for name, e in cmp.entries.items():
        label = e.result.controller if e.result is not None else name.upper()
        if e.metrics is None:
            why = e.stability.message if not e.stability.stable else "diverged in simulation"
            lines.append(f"| {label} | all | {why} |" + " |" * 8)
            continue
        m = e.metrics
        for j, joint in enumerate(JOINTS):
            os_ = "—" if not np.isfinite(m.overshoot[j]) else f"{m.overshoot[j]:.1f}"
            lines.append(
                f"| {label} | {joint} | {m.ise[j]:.4g} | {m.iae[j]:.4g} | {np.degrees(m.max_error[j]):.3f} | "
                f"{np.degrees(m.rms_error[j]):.3f} | {os_} | {fmt_time(m.settling_time[j])} | "
                f"{m.peak_torque[j]:.1f} | {m.rms_torque[j]:.2f} | {m.energy[j]:.2f} |"
            )
    return "\n".join(lines) + "\n"


def margins_table(cmp) -> str:
    """Markdown: each controller's loop margins per joint (core.margins: loop at a time, the others closed,
    the worst over the operating points), with the sampling delay when the scenario samples."""
    import numpy as np

    from app.vocabulary import CONTROLLER_SHORT
    from core.clinical import JOINTS

    def db(v: float) -> str:
        return "∞" if v == np.inf else f"{v:.1f}"

    lines = [
        "| controller | joint | gain margin [dB] | phase margin [deg] | sensitivity peak Ms | closed loop |",
        "|---|---|---|---|---|---|",
    ]
    for name, e in cmp.entries.items():
        if e.margins is None:
            continue
        for joint, j in zip(JOINTS, e.margins.joints):
            lines.append(
                f"| {CONTROLLER_SHORT[name]} | {joint} | {db(j.gm_db)} | {j.pm:.1f} | "
                f"{j.ms:.2f} | {'stable' if j.stable else 'unstable'} |"
            )
    return "\n".join(lines) + "\n"


def _payload(cmp) -> dict:
    return {
        "exercise": cmp.exercise.name,
        "exercise_description": cmp.exercise.description,
        "scenario": cmp.scenario.name,
        "scenario_description": cmp.scenario.description,
        "control_rate_hz": cmp.scenario.control_rate,
        "dt_s": cmp.scenario.dt,
        "duration_s": cmp.duration,
        "controllers": {
            n: {
                "stable": e.stability.stable,
                "stability": e.stability.message,
                "metrics": e.metrics.as_dict() if e.metrics else None,
                "margins": e.margins.as_dict() if e.margins else None,
                "trip": None if e.result is None or e.result.trip is None else e.result.trip.__dict__,
            }
            for n, e in cmp.entries.items()
        },
    }


def run(args: argparse.Namespace) -> int:
    """Run the comparison (or the matrix), print the table, write JSON, Markdown and PNG."""
    from tqdm import tqdm

    from app.cli import figures
    from app.vocabulary import CONTROLLER_SHORT, CONTROLLERS
    from core.comparison import compare
    from core.exercises import exercise
    from core.scenarios import SCENARIOS, scenario

    if args.duration is not None and not (0 < args.duration <= 600):
        print(f"rehab compare: --duration must be in (0, 600] s, got {args.duration}", file=sys.stderr)
        return 2
    out = _out_dir(args.out, "compare")
    if out is None:
        return 2
    if args.modes:
        return run_modes(args, out)
    ex = exercise(args.exercise)
    if not args.matrix:
        cmp = compare(ex, scenario(args.scenario), duration=args.duration, margins=True)
        table = (
            metrics_table(cmp)
            + "\nLoop margins ("
            + (
                f"sampled at {cmp.scenario.control_rate:g} Hz: ZOH, encoder, velocity filter"
                if cmp.scenario.control_rate
                else "continuous-time control"
            )
            + "):\n\n"
            + margins_table(cmp)
        )
        stem = f"{args.exercise}_{args.scenario}"
        (out / f"{stem}.json").write_text(json.dumps(_payload(cmp), indent=2))
        (out / f"{stem}.md").write_text(
            f"# {args.exercise} on {args.scenario}\n\n{cmp.scenario.description}\n\n{table}"
        )
        results = [e.result for e in cmp.entries.values() if e.result is not None and not e.diverged]
        if results:
            figures.comparison(results, f"{ex.description} — scenario: {args.scenario}", out / f"{stem}.png")
        print(table)
        print(f"wrote {out}/{stem}.json, {stem}.md, {stem}.png")
        return 0
    import numpy as np

    names = CONTROLLERS
    rms = np.full((len(names), len(SCENARIOS)), np.nan)
    peak = np.full((len(names), len(SCENARIOS)), np.nan)
    status = np.full((len(names), len(SCENARIOS)), "", dtype=object)
    payload = {}
    for k, sc in enumerate(tqdm(SCENARIOS, desc="matrix", unit="scenario")):
        cmp = compare(ex, scenario(sc), duration=args.duration)
        payload[sc] = _payload(cmp)
        for i, n in enumerate(names):
            entry = cmp.entries[n]
            status[i, k] = "refused (unstable)" if not entry.stability.stable else "diverged" if entry.diverged else ""
            m = entry.metrics
            if m is not None:
                rms[i, k] = float(np.degrees(np.sqrt(np.mean(m.rms_error**2))))
                peak[i, k] = float(m.peak_torque.max())
    labels = [CONTROLLER_SHORT[n] for n in names]
    figures.robustness_matrix(
        rms,
        labels,
        SCENARIOS,
        f"RMS tracking error over all joints [deg] — {args.exercise}",
        out / f"matrix_{args.exercise}.png",
        fmt="{:.3f}",
        unit="deg",
        notes=status,
    )
    lines = ["| controller | " + " | ".join(SCENARIOS) + " |", "|---|" + "---|" * len(SCENARIOS)]
    for i, lab in enumerate(labels):
        cells = [status[i, k] or f"{rms[i, k]:.3f}° / {peak[i, k]:.0f} N m" for k in range(len(SCENARIOS))]
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    table = "RMS tracking error (all joints) / peak torque\n\n" + "\n".join(lines) + "\n"
    (out / f"matrix_{args.exercise}.md").write_text(f"# Robustness matrix — {ex.description}\n\n{table}")
    (out / f"matrix_{args.exercise}.json").write_text(json.dumps(payload, indent=2))
    print(table)
    print(f"wrote {out}/matrix_{args.exercise}.png, .md, .json")
    return 0


def modes_table(runs) -> str:
    """Markdown: one row per therapy-mode run (core.interaction.mode_study)."""
    from app.vocabulary import MODE_LABELS

    def num(v: float, fmt: str = ".0f") -> str:
        import math

        return "—" if not math.isfinite(v) else format(v, fmt)

    lines = [
        "| mode | patient strength [%] | participation [%] | patient / robot work [J] | hip interaction RMS "
        "[N m] | hip active ROM [deg] | guidance per repetition [%] | real-time factor |",
        "|" + "---|" * 8,
    ]
    for r in runs:
        m = r.metrics
        guid = " ".join(f"{g:.0f}" for g in m["guidance_pct"])
        rtf = r.result.t[-1] / r.wall_s if r.wall_s > 0 else float("nan")
        lines.append(
            f"| {MODE_LABELS[r.mode]} | {r.strength_pct:g} | {num(m['participation_pct'])} | "
            f"{m['patient_work_j']:.0f} / {m['robot_work_j']:.0f} | {m['interaction_torque_rms_nm'][0]:.1f} | "
            f"{m['active_rom_deg'][0]:.0f} | {guid} | {rtf:.0f}x |"
        )
    return "\n".join(lines) + "\n"


def run_modes(args: argparse.Namespace, out: Path) -> int:
    """``rehab compare --modes``: the table and the figure of docs/modes.md (guidance and participation per
    repetition under assist-as-needed for a weak and an able simulated patient)."""
    from app.cli import figures
    from core.interaction import mode_study

    if not (1 <= args.repetitions <= 100):
        print(f"rehab compare: --repetitions must be in [1, 100], got {args.repetitions}", file=sys.stderr)
        return 2
    runs = mode_study(repetitions=args.repetitions)
    table = modes_table(runs)
    payload = {
        "exercise": f"hip flexion 0-50 deg, {args.repetitions} repetitions of 6 s",
        "scenario": "patient",
        "runs": [
            {
                "mode": r.mode,
                "patient_strength_pct": r.strength_pct,
                "wall_s": r.wall_s,
                **{k: v for k, v in r.metrics.items()},
            }
            for r in runs
        ],
    }
    (out / "modes.json").write_text(json.dumps(payload, indent=2, default=float).replace("NaN", "null"))
    (out / "modes.md").write_text(f"# Therapy modes (hip flexion 0-50°, patient scenario)\n\n{table}")
    aan = [r for r in runs if r.mode == "assist_as_needed"]
    figures.modes(aan, "Assist as needed: guidance and participation per repetition", out / "modes.png")
    print(table)
    print(f"wrote {out}/modes.json, modes.md, modes.png")
    return 0
