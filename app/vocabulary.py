"""The product's words and colours, in one place.

Joints, their clinical motions, controllers, exercises, plants and session
states: the names the API uses, the labels people read, and one palette. The
dashboard receives all of it from ``GET /api/v1/dashboard/config``
(:func:`as_config`), the 3D viewer (``app.viewer``) and the figures
(``app.cli.figures``) import it, so a controller has the same colour in a
comparison plot, the live 3D demo and a printed figure.

Controller colours are the Okabe-Ito palette (distinguishable with the common
colour-vision deficiencies); joint colours are matplotlib's first three.
"""

from __future__ import annotations

from typing import Any

from app.live import states as _states
from core.clinical import CLINICAL_NAMES, JOINTS
from core.control import CONTROLLERS as _CORE_CONTROLLERS
from core.interaction import GUIDED_MODES, MODES as _CORE_MODES, PATIENT_MOVES
from core.safety import VELOCITY_TRIP_FACTOR

__all__ = [
    "JOINTS",
    "CLINICAL_NAMES",
    "JOINT_LABELS",
    "CLINICAL_LABELS",
    "MOTIONS",
    "JOINT_COLOURS",
    "CONTROLLERS",
    "CONTROLLER_LABELS",
    "CONTROLLER_SHORT",
    "CONTROLLER_COLOURS",
    "REFERENCE_COLOUR",
    "EXERCISE_LABELS",
    "EXERCISE_JOINT",
    "PLANT_LABELS",
    "STATE_LABELS",
    "controller_colour",
    "rgb",
    "motion_label",
    "as_config",
    "MODES",
    "MODE_LABELS",
    "MODE_EXPLANATIONS",
    "MODE_COLOURS",
    "TORQUE_COLOURS",
    "TORQUE_LABELS",
    "LIVE_STATES",
    "FINAL_STATES",
]

JOINT_LABELS = {"hip": "Hip", "knee": "Knee", "ankle": "Ankle"}
CLINICAL_LABELS = {
    "hip_flexion": "Hip flexion",
    "knee_flexion": "Knee flexion",
    "ankle_dorsiflexion": "Ankle dorsiflexion",
}
#: The motion towards each end of a joint's clinical range: (towards the minimum, towards the maximum).
MOTIONS = {
    "hip": ("extension", "flexion"),
    "knee": ("extension", "flexion"),
    "ankle": ("plantarflexion", "dorsiflexion"),
}
JOINT_COLOURS = {"hip": "#1f77b4", "knee": "#d62728", "ankle": "#2ca02c"}

#: The controllers (core.control.CONTROLLERS), in the order the product shows them.
CONTROLLERS = tuple(_CORE_CONTROLLERS)
CONTROLLER_LABELS = {"cgpd": "CGPD", "idpd": "IDPD", "fuzzy": "Adaptive fuzzy"}
#: Short names for tight places (3D labels, figure legends, CLI tables).
CONTROLLER_SHORT = {"cgpd": "CGPD", "idpd": "IDPD", "fuzzy": "Fuzzy"}
CONTROLLER_COLOURS = {"cgpd": "#0072b2", "idpd": "#d55e00", "fuzzy": "#009e73"}
REFERENCE_COLOUR = "#444444"
#: Therapy modes (core.interaction.MODES): label and the therapist's one-line explanation.
MODES = _CORE_MODES
MODE_LABELS = {
    "passive": "Passive",
    "assist_as_needed": "Assist as needed",
    "active_assist": "Active assist",
    "resistive": "Resistive",
    "transparent": "Transparent",
}
MODE_EXPLANATIONS = {
    "passive": "The robot moves the leg along the plan; the patient need not help.",
    "assist_as_needed": "The robot helps only as much as needed: its help falls when the patient follows well "
    "and rises when he falls behind.",
    "active_assist": "The robot gives a fixed share of the help (the guidance); the patient does the rest.",
    "resistive": "The robot resists the movement; the patient works against it.",
    "transparent": "The robot carries only itself; the leg moves as the patient moves it (range and strength tests).",
}
MODE_COLOURS = {
    "passive": "#444444",
    "assist_as_needed": "#cc79a7",
    "active_assist": "#56b4e9",
    "resistive": "#e69f00",
    "transparent": "#999999",
}
#: The torques drawn at the joints in a therapy mode (the viewer's arcs, the live page): the robot's push on the
#: leg as the torque sensor reads it, and the simulated patient's own voluntary torque (a diverging pair of the
#: colour-blind-safe PuOr scheme, distinct from the controller and mode colours).
TORQUE_COLOURS = {"interaction": "#5e3c99", "patient": "#e66101"}
TORQUE_LABELS = {"interaction": "robot on the leg", "patient": "patient's own torque"}

EXERCISE_LABELS = {
    "hip_rom": "Hip ROM",
    "knee_rom": "Knee ROM",
    "ankle_rom": "Ankle ROM",
    "combined": "Combined cycle",
    "gait": "Gait-like",
}
#: The joint a single-joint exercise treats (the exercise page opens on the patient's treated joint).
EXERCISE_JOINT = {"hip_rom": "hip", "knee_rom": "knee", "ankle_rom": "ankle"}
PLANT_LABELS = {
    "patient": "Patient's leg: spasticity, friction, encoder, 1 kHz",
    "ideal": "Ideal robot (the paper's model)",
    "realistic": "Realistic robot (motors, friction, encoders, 1 kHz)",
    "mismatch": "Model mismatch (leg 30 % heavier than the model)",
    "disturbance": "Ideal robot with torque pulses",
}
#: The session states (app.live.states) in which a session runs (its runner is live) and those it ends in.
LIVE_STATES, FINAL_STATES = _states.LIVE, _states.FINAL
STATE_LABELS = {
    "scheduled": "scheduled",
    "running": "running",
    "paused": "paused",
    "completed": "completed",
    "stopped": "ended by the therapist",
    "aborted": "stopped for safety",
    "interrupted": "interrupted",
}


def rgb(colour: str) -> tuple[int, int, int]:
    """``"#rrggbb"`` -> ``(r, g, b)`` (what viser takes)."""
    c = colour.lstrip("#")
    return int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16)


def controller_colour(name: str) -> str:
    """The colour of a controller given by its key (``cgpd``) or a label (``CGPD``, ``Fuzzy``)."""
    key = name.lower()
    if key not in CONTROLLER_COLOURS:
        key = next((k for k, v in {**CONTROLLER_SHORT, **CONTROLLER_LABELS}.items() if v.lower() == key), key)
    return CONTROLLER_COLOURS.get(key, REFERENCE_COLOUR)


#: What stopped or paused a session (the events' ``cause``: ``core.safety``'s trip causes and the supervision
#: pause), as a therapist names it.
CAUSE_LABELS = {
    "position": "range limit",
    "velocity": "speed limit",
    "torque": "torque limit",
    "tracking_error": "away from the plan",
    "interaction_torque": "patient and robot pushed",
    "non_finite": "sensor fault",
    "watchdog": "control timing",
    "emergency_stop": "emergency stop",
    "supervision_lost": "nobody supervising",
}


def motion_label(joint: int | str, towards_max: bool) -> str:
    """``"knee flexion"``, ``"ankle plantarflexion"``: the joint and the motion towards one end of its range."""
    j = JOINTS[joint] if isinstance(joint, int) else joint
    return f"{j} {MOTIONS[j][1 if towards_max else 0]}"


def as_config() -> dict[str, Any]:
    """Everything above as JSON for the dashboard."""
    return {
        "joints": list(JOINTS),
        "clinical_names": list(CLINICAL_NAMES),
        "joint_labels": JOINT_LABELS,
        "clinical_labels": CLINICAL_LABELS,
        "motions": {k: list(v) for k, v in MOTIONS.items()},
        "joint_colours": JOINT_COLOURS,
        "controllers": list(CONTROLLERS),
        "controller_labels": CONTROLLER_LABELS,
        "controller_colours": CONTROLLER_COLOURS,
        "reference_colour": REFERENCE_COLOUR,
        "exercise_labels": EXERCISE_LABELS,
        "exercise_joint": EXERCISE_JOINT,
        "plant_labels": PLANT_LABELS,
        "state_labels": STATE_LABELS,
        "live_states": list(LIVE_STATES),
        "final_states": list(FINAL_STATES),
        "modes": list(MODES),
        "guided_modes": list(GUIDED_MODES),
        "patient_moves_modes": list(PATIENT_MOVES),
        "velocity_trip_factor": VELOCITY_TRIP_FACTOR,
        "mode_labels": MODE_LABELS,
        "mode_explanations": MODE_EXPLANATIONS,
        "mode_colours": MODE_COLOURS,
        "torque_colours": TORQUE_COLOURS,
        "torque_labels": TORQUE_LABELS,
        "cause_labels": CAUSE_LABELS,
    }
