"""Named reference motions for comparisons and sweeps (the paper's and clinical ones).

The paper's experiments start the leg at rest at q = 0 (Section 3). The
clinical ones start from the neutral supine pose (hip 0°, knee 0°, ankle 0°,
i.e. q = [0, 0, π/2]) and use a minimum-jerk lead-in, like a real session.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.clinical import clinical_deg_to_joint
from core.trajectory import Gait, RomCycle, Sine, Step, Trajectory, Waypoints

#: The paper's experiments (Section 3) and its q_design.
PAPER_HIP_STEP = np.array([1.0, 0.0, 0.0])
PAPER_Q_DESIGN = np.array([1.5, 1.0, 1.2])
NEUTRAL = clinical_deg_to_joint([0.0, 0.0, 0.0])

EXERCISES = ("step", "design", "sine", "hip-rom", "knee-rom", "ankle-rom", "gait")


@dataclass(frozen=True)
class Exercise:
    """A reference, the pose it starts from, and how long it naturally runs."""

    name: str
    reference: Trajectory
    q0: np.ndarray
    duration: float
    description: str


def _rom(low_deg, high_deg, period=6.0, cycles=3, hold=0.5, warmup=1) -> Waypoints:
    return RomCycle(
        clinical_deg_to_joint(low_deg),
        clinical_deg_to_joint(high_deg),
        period,
        cycles=cycles,
        hold=hold,
        warmup_cycles=warmup,
        start=NEUTRAL,
        lead_in=2.0,
    )


def exercise(name: str) -> Exercise:
    """The exercise called ``name`` (one of :data:`EXERCISES`)."""
    zero = np.zeros(3)
    if name == "step":
        return Exercise(name, Step(PAPER_HIP_STEP), zero, 10.0, "the paper's 1 rad hip step from q = 0 (Figs. 4a, 6a)")
    if name == "design":
        return Exercise(name, Step(PAPER_Q_DESIGN), zero, 10.0, "step to the paper's q_design = [1.5, 1, 1.2] rad")
    if name == "sine":
        return Exercise(
            name,
            Sine(),
            zero,
            10.0,
            "hip sine, 1 rad amplitude at 1 rad/s (Simulink's default Sine Wave; the paper states neither)",
        )
    if name == "hip-rom":
        ref = _rom([0, 0, 0], [60, 0, 0])
        return Exercise(name, ref, NEUTRAL, ref.duration, "hip flexion 0-60°, 6 s cycles, 0.5 s holds, 1 warm-up cycle")
    if name == "knee-rom":
        ref = _rom([30, 0, 0], [30, 60, 0])
        return Exercise(name, ref, NEUTRAL, ref.duration, "knee flexion 0-60° with the hip at 30°, 6 s cycles")
    if name == "ankle-rom":
        ref = _rom([0, 0, -20], [0, 0, 15])
        return Exercise(name, ref, NEUTRAL, ref.duration, "ankle -20° (plantar) to 15° (dorsi), 6 s cycles")
    if name == "gait":
        gait = Gait(period=4.0)
        return Exercise(name, gait, gait(0.0)[0], 12.0, "normative gait pattern (Winter 2009) slowed to 4 s cycles")
    raise ValueError(f"exercise: expected one of {list(EXERCISES)}, got {name!r}")
