"""A safety trip in a therapist's words (issue 18, item 4): each cause says the joint, the motion, clinical degrees
and °/s, what the leg does now and what to do, and never an engineering unit or a field name."""

from __future__ import annotations

import math

import pytest

from app.clinic.trip_words import BRAKED, HELD, clinical_message
from app.live.plan import VELOCITY_TRIP_FACTOR
from core.clinical import clinical_deg_to_joint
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

KNEE_AT = float(clinical_deg_to_joint([0.0, 2.05, 0.0])[1])  # the knee 2.05° flexed, in joint coordinates
KNEE_LIMIT = float(clinical_deg_to_joint([0.0, 2.0, 0.0])[1])

CASES = [
    # the knee's sign is flipped in joint coordinates: a positive clinical flexion is a negative joint angle
    (Trip(POSITION, 13.483, 1, KNEE_AT, KNEE_LIMIT), ("Knee flexion reached 2.0°", "limit of 2.0°", "13.5 s")),
    (
        Trip(VELOCITY, 3.2, 1, -2.5, math.radians(90.0 * VELOCITY_TRIP_FACTOR)),
        ("knee moved in flexion at 143 °/s", "speed limit of 90 °/s"),
    ),
    (Trip(TORQUE, 3.2, 0, -160.0, 150.0), ("push the hip towards extension with 160 N·m", "limit of 150 N·m")),
    # planned - actual > 0 at the hip: the leg is short of the plan, further in extension
    (
        Trip(TRACKING_ERROR, 3.2, 0, math.radians(17.0), math.radians(15.0)),
        ("hip was 17° further in extension than the planned motion", "limit 15°"),
    ),
    (Trip(TRACKING_ERROR, 3.2, 1, math.radians(17.0), math.radians(15.0)), ("knee was 17° further in flexion",)),
    (Trip(INTERACTION_TORQUE, 2.0, 2, 12.0, 9.0), ("ankle with 12 N·m", "limit of 9 N·m")),
    (Trip(NON_FINITE, 1.0, 0), ("sensor at the hip", "technical support")),
    (Trip(WATCHDOG, 1.0), ("stopped keeping time",)),
    (Trip(EMERGENCY_STOP, 1.0, detail="patient asked"), ("Emergency stop (patient asked)", "reset")),
]


@pytest.mark.parametrize("trip, words", CASES, ids=[c[0].cause + str(c[0].joint) for c in CASES])
@pytest.mark.parametrize("cut", [False, True])
def test_each_trip_reads_in_clinical_words(trip: Trip, words: tuple[str, ...], cut: bool) -> None:
    msg = clinical_message(trip, drive_cut=cut, speed_limit_deg_s=90.0)
    for w in words:
        assert w in msg, (w, msg)
    # what the leg does now: held by the robot after a controlled stop, on its brakes after a cut
    always_cut = trip.cause in (NON_FINITE, WATCHDOG, EMERGENCY_STOP)
    assert (BRAKED if cut or always_cut else HELD) in msg, msg
    assert "rad" not in msg and "_" not in msg and "beyond limit" not in msg and "t=" not in msg, msg


def test_a_speed_trip_quotes_the_session_limit_not_the_trips_threshold() -> None:
    """During a controlled stop the threshold is relaxed (STOP_RELAX_FACTOR): the message still quotes the limit the
    therapist set, and without it, names the threshold for what it is."""
    from app.live.reactions import STOP_RELAX_FACTOR

    trip = Trip(VELOCITY, 3.2, 1, -4.5, math.radians(90.0 * VELOCITY_TRIP_FACTOR * STOP_RELAX_FACTOR))
    assert "speed limit of 90 °/s" in clinical_message(trip, drive_cut=True, speed_limit_deg_s=90.0)
    bare = clinical_message(trip, drive_cut=True)
    assert "stop threshold of 225 °/s" in bare and "speed limit" not in bare, bare


def test_every_cause_has_a_therapists_label() -> None:
    """The event lists of the live page and the log show the cause by this label, never the code."""
    from app.vocabulary import CAUSE_LABELS, as_config
    from core.safety import CAUSES

    assert set(CAUSES) | {"supervision_lost"} == set(CAUSE_LABELS)
    assert all("_" not in v for v in CAUSE_LABELS.values())
    assert as_config()["cause_labels"] == CAUSE_LABELS
