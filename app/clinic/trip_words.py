"""A safety trip in a therapist's words: the joint and the motion, degrees and °/s, what happened and what
to do (issue 18, item 4).

:class:`core.safety.Trip` records the engineering facts in joint coordinates (radians, the knee's sign
flipped). :func:`clinical_message` turns them into the sentence the dashboard, the 3D view and the report
show (``data.clinical_message`` of the trip's event); the event's ``message`` keeps the engineering one.
"""

from __future__ import annotations

import math

import numpy as np

from app.vocabulary import JOINT_LABELS, MOTIONS, motion_label
from core.clinical import JOINTS, joint_to_clinical_deg
from core.safety import (
    EMERGENCY_STOP,
    INTERACTION_TORQUE,
    NON_FINITE,
    POSITION,
    TORQUE,
    TRACKING_ERROR,
    VELOCITY,
    WATCHDOG,
    Trip,
)

#: What the leg does after each kind of stop.
HELD = "The robot stopped the motion and holds the leg where it is."
BRAKED = "The drive was switched off and the joint brakes hold the leg."


def _clinical_deg(joint: int, q: float) -> float:
    """A joint angle [rad] in clinical degrees (the joint's own sign and offset)."""
    v = np.zeros(3)
    v[joint] = q
    return float(joint_to_clinical_deg(v)[joint])


def _motion(joint: int, change: float) -> str:
    """The motion (``"flexion"``, ``"plantarflexion"``) in which a joint-coordinate change (an angle, a speed, a
    torque) of sign ``change`` turns the joint."""
    towards_max = _clinical_deg(joint, change) > _clinical_deg(joint, 0.0)
    return MOTIONS[JOINTS[joint]][1 if towards_max else 0]


def clinical_message(trip: Trip, *, drive_cut: bool, speed_limit_deg_s: float | None = None) -> str:
    """The trip as the therapist reads it (``drive_cut``: the drive was cut rather than a controlled stop).

    ``speed_limit_deg_s`` is the session's speed limit, the number the therapist knows: a speed trip quotes it.
    The trip's own limit is above it (``VELOCITY_TRIP_FACTOR`` times it while the exercise runs, and relaxed
    further during a controlled stop), so it cannot be derived from the trip. Without it, the trip's limit is
    quoted as the stop's threshold."""
    after = BRAKED if drive_cut else HELD
    when = f" after {trip.t:.1f} s" if math.isfinite(trip.t) else ""
    j = trip.joint if trip.joint is not None and 0 <= trip.joint < 3 else None
    joint = JOINT_LABELS[JOINTS[j]].lower() if j is not None else None
    value, limit = trip.value, trip.limit
    if trip.cause == POSITION and j is not None and value is not None and limit is not None:
        v, lim = _clinical_deg(j, value), _clinical_deg(j, limit)
        motion = motion_label(j, v > lim).capitalize()
        d = 1 if abs(v - lim) < 1.0 else 0  # (a trip just past the limit must not read "-2° beyond -2°")
        return (
            f"{motion} reached {v:.{d}f}°, beyond the limit of {lim:.{d}f}° for this session{when}. {after} "
            "Check the patient and the assessed range before starting again."
        )
    if trip.cause == VELOCITY and j is not None and value is not None and limit is not None:
        # the stop acts above the session's speed limit (VELOCITY_TRIP_FACTOR x, more in a controlled stop): the
        # therapist knows the speed limit, one number
        bound = (
            f"well above this session's speed limit of {speed_limit_deg_s:.0f} °/s"
            if speed_limit_deg_s
            else f"above the stop threshold of {math.degrees(limit):.0f} °/s"
        )
        return (
            f"The {joint} moved in {_motion(j, value)} at {abs(math.degrees(value)):.0f} °/s, {bound}{when}: a "
            f"sudden movement of the leg or the robot. {after} Check the patient before starting again."
        )
    if trip.cause == TORQUE and j is not None and value is not None and limit is not None:
        return (
            f"The robot had to push the {joint} towards {_motion(j, value)} with {abs(value):.0f} N·m, more than "
            f"its limit of {limit:.0f} N·m{when}: the patient may be resisting or in spasm. {after} Check the "
            "patient before starting again."
        )
    if trip.cause == TRACKING_ERROR and j is not None and value is not None and limit is not None:
        # value = planned - actual: the leg was that far from the plan in the motion of actual - planned
        return (
            f"The {joint} was {abs(math.degrees(value)):.0f}° further in {_motion(j, -value)} than the planned "
            f"motion (limit {math.degrees(limit):.0f}°){when}: the patient may be resisting or in spasm. "
            f"{after} Check the patient before starting again."
        )
    if trip.cause == INTERACTION_TORQUE and j is not None and value is not None and limit is not None:
        return (
            f"The patient and the robot pushed against each other at the {joint} with {abs(value):.0f} N·m, "
            f"more than the limit of {limit:.0f} N·m{when}: the patient may be pushing against the motion or "
            f"in spasm. {after} Check the patient before starting again."
        )
    if trip.cause == NON_FINITE:
        where = f" at the {joint}" if joint else ""
        return (
            f"A joint sensor{where} gave no valid reading{when}. {BRAKED} Do not use the robot again "
            "before technical support has checked it."
        )
    if trip.cause == WATCHDOG:
        return (
            f"The robot's control stopped keeping time{when}. {BRAKED} Start a new session; if it "
            "happens again, call technical support."
        )
    if trip.cause == EMERGENCY_STOP:
        reason = f" ({trip.detail})" if trip.detail and trip.detail != "operator" else ""
        return (
            f"Emergency stop{reason}{when}. {BRAKED} Check the patient; the stop must be reset before the next session."
        )
    return f"Safety stop{when}. {after} Check the patient before starting again."
