"""The fault-injection table of ``python -m bench.faults``, asserted (no timing is asserted).

One case per cause through ``core.simulate.LiveSimulation`` and
``core.safety.Supervisor`` with the session runner's reactions: every fault
is detected and recorded as a safety event, motion stops (controlled stop or
drive cut), no joint leaves the software ROM by more than 2 degrees, and
nothing can resume without a reset. After a drive cut the leg rests on its holding brakes within the
patient's assessed limits (issue 18: the 80 N m knee pulse).
"""

from __future__ import annotations

import pytest

from app.settings import Settings
from bench.faults import CASES, run_all

SPEED_LIMIT_DEG_S = Settings().max_speed_deg_s

EXPECTED_CAUSE = {
    "sensor NaN": {"non_finite"},
    "encoder dropout": {"velocity", "position", "tracking_error", "torque"},
    "encoder jump": {"position", "tracking_error", "torque", "velocity"},
    "spasm pulse": {"velocity", "tracking_error", "torque", "position"},
    "knee pulse 80 N m": {"velocity", "tracking_error", "torque", "position"},
    "overspeed reference": {"velocity", "tracking_error", "torque", "position"},
    "runaway gains": {"velocity", "torque", "tracking_error", "position", "non_finite"},
    "watchdog timeout": {"watchdog"},
    "emergency stop": {"emergency_stop"},
}


@pytest.fixture(scope="module")
def outcomes() -> dict:
    return {o.case: o for o in run_all()}


@pytest.mark.parametrize("case", CASES)
def test_fault_is_stopped_recorded_and_latched(outcomes: dict, case: str) -> None:
    o = outcomes[case]
    assert o.event_recorded, o
    assert o.cause in EXPECTED_CAUSE[case], o
    assert o.stop_s is not None, f"{case}: motion did not stop: {o}"
    assert o.excursion_deg <= 2.0, o
    assert not o.resumes_without_reset, o
    # the leg's motion after a drive cut is simulated on its holding brakes: it stays within the patient's
    # assessed limits (the runaway gains move it half a degree before the cut), where a robot without brakes
    # lets it fall tens of degrees beyond them
    assert o.beyond_assessed_deg <= (1.0 if case == "runaway gains" else 0.0), o
    if o.reaction == "drive cut":
        assert o.beyond_without_brakes_deg is not None and o.beyond_without_brakes_deg > 20.0, o
    # a speed trip quotes the session's speed limit, the number the therapist set, also when it came during the
    # controlled stop (whose threshold is relaxed by STOP_RELAX_FACTOR): never the trip's own threshold
    for e in o.events:
        if e["kind"] == "safety" and e["cause"] == "velocity":
            assert f"speed limit of {SPEED_LIMIT_DEG_S:.0f} °/s" in e["data"]["clinical_message"], e
    if case in ("sensor NaN", "emergency stop"):
        assert o.reaction == "drive cut"
