"""Matplotlib figures for ``rehab reproduce``, ``rehab compare`` and ``rehab sweep`` (PNG files)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from app.vocabulary import CONTROLLER_SHORT, JOINTS, controller_colour  # noqa: E402
from core.simulate import SimulationResult  # noqa: E402


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def angle_pair(step: SimulationResult, sine: SimulationResult, title: str, path: Path) -> Path:
    """Hip angle vs reference for the step (a) and the sine (b): the paper's Figs. 4, 6, 9."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, r, label in zip(axes, (step, sine), ("a. reference 1 rad", "b. sinusoidal reference")):
        ax.plot(r.t, r.q_ref[:, 0], "k--", lw=1.2, label="reference q_d")
        ax.plot(r.t, r.q[:, 0], color=controller_colour(r.controller), lw=1.6, label=f"hip θ1 ({r.controller})")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("hip angle [rad]")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def error_torque(r: SimulationResult, title: str, path: Path, t_max: float | None = 3.0) -> Path:
    """Hip error (a) and the three joint torques (b): the paper's Figs. 5, 7."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    m = r.t <= (t_max if t_max else r.t[-1])
    axes[0].plot(r.t[m], r.error[m, 0], color=controller_colour(r.controller))
    axes[0].set_title(f"a. hip angle error e = q_d - q ({r.controller})")
    axes[0].set_ylabel("error [rad]")
    for j, name in enumerate(JOINTS):
        axes[1].plot(r.t[m], r.tau[m, j], label=name)
    axes[1].set_title(f"b. joint torques ({r.controller})")
    axes[1].set_ylabel("torque [N m]")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def error_overlay(
    results: Sequence[SimulationResult], title: str, path: Path, joint: int = 0, t_max: float | None = None
) -> Path:
    """Tracking error of several controllers on one joint (the paper's Fig. 8)."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for r in results:
        m = r.t <= (t_max if t_max else r.t[-1])
        ax.plot(r.t[m], r.error[m, joint], color=controller_colour(r.controller), label=r.controller)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{JOINTS[joint]} error [rad]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(fig, path)


def comparison(results: Sequence[SimulationResult], title: str, path: Path) -> Path:
    """Angles vs reference, errors and torques of each controller, per joint (3 x 3 grid)."""
    fig, axes = plt.subplots(3, 3, figsize=(14, 9), sharex=True)
    for j, name in enumerate(JOINTS):
        ax_q, ax_e, ax_t = axes[0, j], axes[1, j], axes[2, j]
        ax_q.plot(results[0].t, np.degrees(results[0].q_ref[:, j]), "k--", lw=1.2, label="reference")
        for r in results:
            c = controller_colour(r.controller)
            ax_q.plot(r.t, np.degrees(r.q[:, j]), color=c, lw=1.2, label=r.controller)
            ax_e.plot(r.t, np.degrees(r.error[:, j]), color=c, lw=1.0, label=r.controller)
            ax_t.plot(r.t, r.tau[:, j], color=c, lw=1.0, label=r.controller)
        ax_q.set_title(f"{name}: angle θ{j + 1} [deg]")
        ax_e.set_title(f"{name}: error q_d - q [deg]")
        ax_t.set_title(f"{name}: commanded torque [N m]")
        ax_t.set_xlabel("time [s]")
        for ax in (ax_q, ax_e, ax_t):
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def robustness_matrix(
    values: np.ndarray,
    controllers: Sequence[str],
    scenarios: Sequence[str],
    title: str,
    path: Path,
    fmt: str = "{:.2f}",
    unit: str = "",
    notes: np.ndarray | None = None,
) -> Path:
    """Controllers x scenarios heat map with the value in each cell (log colour scale);
    ``notes`` (same shape, strings) replaces the value where non-empty (e.g. "refused (unstable)")."""
    fig, ax = plt.subplots(figsize=(1.8 * len(scenarios) + 2, 1.0 * len(controllers) + 1.6))
    finite = np.where(np.isfinite(values), values, np.nan)
    positive = finite[np.isfinite(finite) & (finite > 0)]
    vmin, vmax = (positive.min(), positive.max()) if positive.size else (1e-3, 1)
    from matplotlib.colors import LogNorm

    im = ax.imshow(
        np.where(finite > 0, finite, np.nan), cmap="RdYlGn_r", norm=LogNorm(vmin=vmin, vmax=max(vmax, vmin * 1.01))
    )
    for i in range(len(controllers)):
        for k in range(len(scenarios)):
            v = values[i, k]
            note = notes[i, k] if notes is not None else ""
            text = note or ("diverged" if not np.isfinite(v) else fmt.format(v))
            ax.text(k, i, text.replace(" (", "\n("), ha="center", va="center", fontsize=10)
    ax.set_xticks(range(len(scenarios)), scenarios)
    ax.set_yticks(range(len(controllers)), controllers)
    ax.set_title(title)
    fig.colorbar(im, ax=ax, label=unit)
    return _save(fig, path)


def sweep_heatmaps(
    kp: np.ndarray, kd: np.ndarray, ise: np.ndarray, overshoot: np.ndarray, unstable: np.ndarray, title: str, path: Path
) -> Path:
    """ISE and overshoot over a Kp x Kd grid; cells the stability check rejects are hatched."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    from matplotlib.colors import LogNorm

    extent = [-0.5, kd.size - 0.5, -0.5, kp.size - 0.5]
    for ax, data, label, log in (
        (axes[0], ise, "hip ISE [rad² s]", True),
        (axes[1], overshoot, "hip overshoot [%]", False),
    ):
        shown = np.where(unstable | ~np.isfinite(data), np.nan, data)
        pos = shown[np.isfinite(shown) & (shown > 0)]
        norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.01)) if log and pos.size else None
        im = ax.imshow(shown, origin="lower", aspect="auto", cmap="viridis", norm=norm, extent=extent)
        for i in range(kp.size):
            for k in range(kd.size):
                if unstable[i, k]:
                    ax.add_patch(
                        plt.Rectangle(
                            (k - 0.5, i - 0.5),
                            1,
                            1,
                            fill=True,
                            facecolor="#eeeeee",
                            hatch="xx",
                            edgecolor="#c0392b",
                            lw=0,
                        )
                    )
        ax.set_xticks(range(kd.size), [f"{v:g}" for v in kd], rotation=45)
        ax.set_yticks(range(kp.size), [f"{v:g}" for v in kp])
        ax.set_xlabel("Kd [N m s/rad]")
        ax.set_ylabel("Kp [N m/rad]")
        ax.set_title(label + "  (hatched: rejected as unstable)")
        fig.colorbar(im, ax=ax)
    fig.suptitle(title)
    return _save(fig, path)


def population(res, title: str, path: Path) -> Path:
    """A population study (core.population): per controller, the distribution of RMS error, peak torque and
    time over the drive's limit (box: 5-95 %, line: median), and peak torque against body mass with the
    drive's limit."""
    names = list(res.outcomes)
    labels = [CONTROLLER_SHORT.get(n, n) for n in names]
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2))
    for ax, key, label in zip(
        axes[:3],
        ("rms_error_deg", "peak_torque_nm", "time_over_limit_s"),
        ("RMS tracking error [deg]", "peak commanded torque [N m]", "time over the drive's limit [s]"),
    ):
        data = [v[np.isfinite(v)] for v in (res.outcomes[n][key] for n in names)]
        ax.boxplot(data, tick_labels=labels, whis=(5, 95), showfliers=True, flierprops={"markersize": 2})
        for k, n in enumerate(labels):
            ax.scatter(
                np.full(data[k].size, k + 1) + np.random.default_rng(k).uniform(-0.15, 0.15, data[k].size),
                data[k],
                s=3,
                alpha=0.3,
                color=controller_colour(n),
            )
        if key == "peak_torque_nm":
            ax.axhline(res.drive_limit_nm, color="k", ls="--", lw=1, label="drive limit")
            ax.legend(fontsize=8)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    ax = axes[3]
    mass = np.array([p.patient.body_mass_kg for p in res.patients])
    for n, lab in zip(names, labels):
        ax.scatter(mass, res.outcomes[n]["peak_torque_nm"], s=4, alpha=0.5, color=controller_colour(lab), label=lab)
    ax.axhline(res.drive_limit_nm, color="k", ls="--", lw=1, label=f"drive limit {res.drive_limit_nm:.1f} N m")
    ax.set_xlabel("body mass [kg]")
    ax.set_ylabel("peak commanded torque [N m]")
    ax.set_title(f"drive cannot carry {res.infeasible.mean():.0%} of them", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def stiction_offset(runs: dict, kp: np.ndarray, offsets: dict, Fs: float, Fc: float, path: Path) -> Path:
    """CGPD with and without stiction: (a) hip error after a step, the ±Fs/Kp band; (b) the steady offset
    against Kp, beside Fs/Kp and Fc/Kp (the PD-plus-friction bounds)."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    ax = axes[0]
    for label, r in runs.items():
        ax.plot(r.t, np.degrees(r.error[:, 0]), lw=1.4, label=label)
    b = np.degrees(Fs / 450.0)
    ax.axhspan(-b, b, color="0.85", label="±Fs/Kp (Kp = 450)")
    ax.set_ylim(-3 * b, 6 * b)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("hip error q_d - q [deg]")
    ax.set_title("a. CGPD, step [0.3, -0.3, 0.3] rad: the hip stops short", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    for label, off in offsets.items():
        ax.loglog(kp, np.degrees(off), "o-", label=label)
    ax.loglog(kp, np.degrees(Fs / kp), "k--", lw=1, label="Fs / Kp")
    ax.loglog(kp, np.degrees(Fc / kp), "k:", lw=1, label="Fc / Kp")
    ax.set_xlabel("Kp [N m/rad]")
    ax.set_ylabel("steady-state |error| [deg]")
    ax.set_title("b. steady offset against the proportional gain (Kd = 50)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, path)


def modes(runs: Sequence, title: str, path: Path) -> Path:
    """Guidance and participation per repetition of therapy-mode runs (``core.interaction.mode_study``), one
    line per simulated patient: the figure of docs/modes.md."""
    from app.vocabulary import MODE_COLOURS, MODE_LABELS

    fig, (ax_g, ax_p) = plt.subplots(1, 2, figsize=(11, 3.8), sharex=True)
    styles = ("-", "--", ":", "-.")
    for k, r in enumerate(runs):
        per = r.metrics["per_repetition"]
        reps = [p["repetition"] + 1 for p in per]
        label = f"{MODE_LABELS[r.mode]}, patient {r.strength_pct:g} % strength"
        kw = {"color": MODE_COLOURS[r.mode], "ls": styles[k % len(styles)], "marker": "o", "ms": 4, "label": label}
        ax_g.plot(reps, [p["guidance_pct"] for p in per], **kw)
        ax_p.plot(reps, [p["participation_pct"] for p in per], **kw)
    ax_g.set_title("guidance given by the robot")
    ax_p.set_title("participation: the patient's share of the positive work")
    for ax in (ax_g, ax_p):
        ax.set_xlabel("repetition")
        ax.set_ylabel("[%]")
        ax.set_ylim(0, 105)
        ax.grid(alpha=0.3)
    ax_g.legend(fontsize=8, loc="lower left")
    fig.suptitle(title)
    return _save(fig, path)
