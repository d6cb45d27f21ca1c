"""``rehab reproduce [--out DIR]``: the paper's Table 2 and Figs. 4-9, beside this project's numbers."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``reproduce``."""
    p = sub.add_parser("reproduce", help="rerun the paper's experiments: Table 2 and Figs. 4-9")
    p.add_argument("--out", default=None, help="output directory (default: <data dir>/reproduce)")
    p.add_argument("--dt", type=float, default=2.5e-4, help="RK4 step [s] (default 0.25 ms)")
    p.set_defaults(func=run)


def _fmt(v, spec: str, *, time: bool = False) -> str:
    import math

    if v is None:
        return "—"
    if time and not math.isfinite(v):
        return "not settled"
    return format(v, spec)


SPECS = {
    "transient_time_s": ("Transient time [s]", ".2f"),
    "overshoot_pct": ("Overshoot [%]", ".1f"),
    "ise": ("J_ISE, Eq. (19) [rad² s]", ".4g"),
}


def table_markdown(rep) -> str:
    """Table 2 with the paper's and our numbers side by side, one row per specification and exercise."""
    from core.reproduction import CONTROLLERS, EXERCISE_LABEL, explain

    lines = [
        "| Specification | Exercise | CGPD paper | CGPD ours | IDPD paper | IDPD ours | Fuzzy paper | Fuzzy ours |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rep.rows:
        label, f = SPECS[r["spec"]]
        is_time = r["spec"] == "transient_time_s"
        cells = [label, EXERCISE_LABEL[r["exercise"]]]
        for c in CONTROLLERS:
            cells += [_fmt(r["paper"][c], f), _fmt(r["ours"][c], f, time=is_time)]
        lines.append("| " + " | ".join(cells) + " |")
    notes = [
        "",
        "Table 2 names no exercise; each paper number stands on the row of the exercise its text attaches "
        "it to (Sections 3.1-3.2: the transient times are the sine's).",
        "",
        "Where they differ:",
        "",
    ]
    why = explain(rep)
    notes += [f"- **{c}**: {why[c]}" for c in CONTROLLERS]
    return "\n".join(lines + notes) + "\n"


def run(args: argparse.Namespace) -> int:
    """Run the experiments with a progress bar and write table2.md/json, figures and report.md."""
    from tqdm import tqdm

    from app.cli import figures
    from core.reproduction import RUNS, run_reproduction

    if not (args.dt > 0 and args.dt <= 1e-3):
        print(f"rehab reproduce: --dt must be in (0, 0.001] s, got {args.dt}", file=sys.stderr)
        return 2
    if args.out is None:
        from app.settings import get_settings

        out = Path(get_settings().data_dir) / "reproduce"
    else:
        out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"rehab reproduce: cannot create --out {out}: {exc.strerror}", file=sys.stderr)
        return 2
    bar = tqdm(total=len(RUNS) + 6, desc="reproduce", unit="step")

    def progress(label: str) -> None:
        bar.set_postfix_str(label)
        bar.update(1)

    rep = run_reproduction(progress, dt=args.dt)
    R = rep.results
    figs = []
    for name, fn in (
        (
            "fig4_cgpd_hip.png",
            lambda p: figures.angle_pair(R[("CGPD", "step")], R[("CGPD", "sine")], "Fig. 4 — CGPD, hip", p),
        ),
        (
            "fig5_cgpd_error_torque.png",
            lambda p: figures.error_torque(R[("CGPD", "step")], "Fig. 5 — CGPD, 1 rad hip step", p),
        ),
        (
            "fig6_idpd_hip.png",
            lambda p: figures.angle_pair(R[("IDPD", "step")], R[("IDPD", "sine")], "Fig. 6 — IDPD, hip", p),
        ),
        (
            "fig7_idpd_error_torque.png",
            lambda p: figures.error_torque(R[("IDPD", "step")], "Fig. 7 — IDPD, 1 rad hip step", p),
        ),
        (
            "fig8_error_comparison.png",
            lambda p: figures.error_overlay(
                [R[("CGPD", "step")], R[("IDPD", "step")]],
                "Fig. 8 — hip error, CGPD vs IDPD (1 rad step)",
                p,
                t_max=2.0,
            ),
        ),
        (
            "fig9_fuzzy_sine.png",
            lambda p: figures.angle_pair(R[("Fuzzy", "step")], R[("Fuzzy", "sine")], "Fig. 9 — adaptive fuzzy, hip", p),
        ),
    ):
        figs.append(fn(out / name))
        progress(name)
    bar.close()
    table = table_markdown(rep)
    (out / "table2.md").write_text("# Table 2 — the paper beside this project\n\n" + table)
    payload = {
        "rows": rep.rows,
        "extra": rep.extra,
        "setting": {
            "plant": "ideal rigid body (Table 1)",
            "control": "continuous time (every RK4 stage)",
            "dt_s": args.dt,
            "duration_s": 10.0,
            "step_reference_rad": [1, 0, 0],
            "sine": "hip 1 rad, 1 rad/s",
        },
        "motor": {"table1_Km_Nm_per_A": 0.08, "table1_Ke_V_s_per_rad": 0.287, "used_Km_equals_Ke": 0.08},
    }
    (out / "table2.json").write_text(json.dumps(payload, indent=2))
    (out / "report.md").write_text(_report(table, rep, [f.name for f in figs]))
    print(table)
    print(f"wrote {out}/table2.md, table2.json, report.md and {len(figs)} figures")
    return 0


#: Every modelling and measuring choice issue 16 made, and what it changes (stated in the report).
CHOICES = (
    (
        "Km = Ke = 0.08 (Table 1 prints Ke = 0.287 V s/rad)",
        "Table 1's pair is not one motor: in SI the torque and back-EMF constants are equal, and with 0.287 the "
        "drive would lose 39 W at 1 rad/s and 10 A (54.5 W into the back-EMF, 15.2 W out). 0.08 keeps the "
        "mechanical time constant (4.7 ms) above the electrical one (2.2 ms) as in DC motors of this size, and "
        "the 45.6 N m torque limit. Changes: nothing in Table 2 (the ideal plant has no motor); on the motor "
        "plant the back-EMF (1.52 instead of 5.45 V s/rad at the joint), the torque-speed limit of "
        "core.feasibility and the electrical energy. `MotorParams.paper_table1()` keeps the printed pair.",
    ),
    (
        'Settling and rise time are NaN ("not settled") when the response is still outside the band at the '
        "end of the window",
        "Changes CGPD's sine transient from 10.00 s (the window's length) to \"not settled\".",
    ),
    (
        "Overshoot and settling against the reference (q_d at the end), not the response's final value",
        "Agrees with python-control's step_info when there is no steady-state error (every Table 2 run here); "
        "`evaluate(..., final_value=True)` gives step_info's convention.",
    ),
    (
        "simulate() checks stability first and refuses an unstable combination",
        "Changes no number here (every Table 2 run is accepted); point-mass links with the paper's gains are "
        "refused instead of returning NaN.",
    ),
    (
        "Fuzzy: projection bound 45.6 N m (the drive's limit, was 100), Λ, K_D, Γ tuned on gait only",
        "Changes the fuzzy column (the hand-chosen gains' numbers are given beside it).",
    ),
    (
        "LuGre stiction available as a plant option",
        "Not used in Table 2 (ideal plant); with it CGPD stops Fs/Kp = 2 mrad short of a step (docs/science.md).",
    ),
    (
        "Every controller on both the step and the sine",
        "Table 2 is like for like; before, the fuzzy "
        "controller's sine transient stood beside the PD laws' step settling times.",
    ),
)


def _report(table: str, rep, figs: list[str]) -> str:
    from core.reproduction import ROBOT_ONLY_POSES
    from core.reproduction import __doc__ as setting_doc

    ex = rep.extra
    lines = [
        '# Reproducing "Advanced Method for Motion Control of a 3 DOFs Lower Limb Rehabilitation Robot"',
        "",
        "## Setting",
        "",
        setting_doc.strip(),
        "",
        "## Robot-only poses",
        "",
        ROBOT_ONLY_POSES,
        "",
        "## Table 1: an inconsistent motor",
        "",
        "Table 1 gives Km = 0.08 N m/A and Ke = 0.287 V s/rad. In SI these are one constant (the back-EMF's "
        "power Ke ω i is the mechanical power Km i ω), so the pair violates energy conservation. This project "
        "uses Km = Ke = 0.08 (see below); Table 2 is on the ideal plant and does not depend on it.",
        "",
        "## Table 2",
        "",
        table,
        "",
        "## Choices and the figures they change",
        "",
    ]
    lines += [f"- **{c}.** {what}" for c, what in CHOICES]
    lines += [
        "",
        "## Further numbers",
        "",
        f"- Step to q_design = [1.5, 1, 1.2] rad, ISE per joint: "
        f"CGPD {[round(v, 4) for v in ex['design_ise']['CGPD']]}, "
        f"IDPD {[round(v, 4) for v in ex['design_ise']['IDPD']]} rad² s; overshoot CGPD "
        f"{[round(v, 2) for v in ex['design_overshoot']['CGPD']]} %, "
        f"IDPD {[round(v, 2) for v in ex['design_overshoot']['IDPD']]} %.",
    ]
    for c, d in ex["per_controller"].items():
        lines.append(
            f"- {c} on the hip sine: largest hip error after 2 s {d['sine_max_error_after_2s']:.4f} rad, "
            f"final error {d['sine_final_error']:.4f} rad."
        )
    lines += ["", "## Figures", ""]
    lines += [f"![{f}]({f})" for f in figs]
    return "\n".join(lines) + "\n"
