"""core.safety: ROM intersection, limit checks per cause, kernel trip translation, watchdog, latched e-stop."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from core.clinical import CLINICAL_NORMS_DEG, HARDWARE_LIMITS_DEG, clinical_deg_to_joint
from core.safety import CAUSES, SafetyError, SafetyLimits, Supervisor, Trip, combine_rom

PATIENT = np.array([[0.0, 90.0], [0.0, 100.0], [-30.0, 15.0]])


def test_rom_is_the_intersection_with_margin_and_tolerance() -> None:
    pres = np.array([[10.0, 60.0], [0.0, 0.0], [0.0, 0.0]])
    rom = combine_rom(pres, PATIENT, HARDWARE_LIMITS_DEG, margin_deg=5.0, patient_tolerance_deg=2.0)
    assert rom[0].tolist() == [5.0, 65.0]  # prescription +- margin
    assert rom[1].tolist() == [-2.0, 5.0]  # the patient's 0 deg extension + 2 deg tolerance
    assert rom[2].tolist() == [-5.0, 5.0]
    pres2 = np.array([[0.0, 89.0], [0.0, 99.0], [-30.0, 15.0]])
    rom2 = combine_rom(pres2, PATIENT, HARDWARE_LIMITS_DEG)
    assert rom2[0, 1] == 92.0 and rom2[2].tolist() == [-32.0, 17.0]  # never more than 2 deg beyond the patient
    hw_tight = HARDWARE_LIMITS_DEG.copy()
    hw_tight[0, 1] = 50.0
    assert combine_rom(pres, PATIENT, hw_tight)[0, 1] == 50.0  # the hardware stop always wins


def test_rom_rejects_bad_or_empty_input() -> None:
    with pytest.raises(SafetyError, match="empty"):
        combine_rom([[100.0, 110.0], [0, 0], [0, 0]], PATIENT, margin_deg=0.0)
    with pytest.raises(SafetyError):
        combine_rom([[0, 1], [0, 1]], PATIENT)
    with pytest.raises(SafetyError):
        combine_rom([[0, np.nan], [0, 1], [0, 1]], PATIENT)
    with pytest.raises(SafetyError):
        combine_rom([[0, 1], [0, 1], [0, 1]], PATIENT, margin_deg=-1)


def _limits() -> SafetyLimits:
    return SafetyLimits.from_clinical([[0.0, 60.0], [0.0, 90.0], [-20.0, 10.0]], qd_max=2.0, tau_max=100.0, e_max=0.2)


def _block(n: int = 10) -> dict[str, np.ndarray]:
    q = np.tile(clinical_deg_to_joint([30.0, 45.0, 0.0]), (n, 1))
    return {
        "t": np.arange(n) * 1e-3,
        "q": q,
        "qd": np.zeros((n, 3)),
        "tau": np.full((n, 3), 10.0),
        "error": np.zeros((n, 3)),
    }


@pytest.mark.parametrize(
    "cause,field,joint,value",
    [
        ("position", "q", 0, np.radians(61.0)),
        ("position", "q", 1, -np.radians(91.0)),  # knee flexion is -theta2
        ("velocity", "qd", 2, -2.5),
        ("torque", "tau", 1, 150.0),
        ("tracking_error", "error", 0, 0.25),
        ("non_finite", "q", 2, np.nan),
        ("non_finite", "tau", 0, np.inf),
    ],
)
def test_each_cause_is_detected_at_the_first_bad_sample(cause: str, field: str, joint: int, value: float) -> None:
    sup = Supervisor(_limits())
    b = _block()
    assert sup.check(**b) is None
    b[field] = b[field].copy()
    b[field][6:, joint] = value
    trip = sup.check(**b)
    assert trip is not None and trip.cause == cause and trip.joint == joint and trip.t == pytest.approx(6e-3)
    ev = trip.as_event()
    assert ev["cause"] == cause and ev["joint"] == ("hip", "knee", "ankle")[joint]
    if cause != "non_finite":
        assert abs(ev["value"]) > abs(ev["limit"]) or cause == "position"
    assert cause.split("_")[0] in trip.message


def test_check_order_within_a_sample_matches_the_kernel() -> None:
    sup = Supervisor(_limits())
    b = _block(1)
    b["qd"][0, 0] = 5.0
    b["tau"][0, 0] = 500.0
    assert sup.check(**b).cause == "velocity"
    b["q"][0, 2] = np.nan
    assert sup.check(**b).cause == "non_finite"


def test_kernel_trip_translation() -> None:
    sup = Supervisor(_limits())
    for raw, cause in (
        ("position_limit", "position"),
        ("velocity_limit", "velocity"),
        ("torque_limit", "torque"),
        ("tracking_error", "tracking_error"),
        ("non_finite", "non_finite"),
        (3, "velocity"),
    ):
        trip = sup.from_kernel(SimpleNamespace(cause=raw, joint=1, t=1.5, value=3.0, limit=2.0))
        assert trip.cause == cause and trip.joint_name == "knee" and trip.t == 1.5
    trip = sup.from_kernel(SimpleNamespace(cause="non_finite", joint=0, t=0.1, value=float("nan"), limit=float("nan")))
    assert trip.value is None and trip.as_event()["limit"] is None


def test_watchdog() -> None:
    sup = Supervisor(_limits(), watchdog_s=0.5)
    assert sup.watchdog(1.0, wall_lag_s=0.1, since_heartbeat_s=0.1) is None
    assert sup.watchdog(1.0, wall_lag_s=0.1, since_heartbeat_s=0.6).cause == "watchdog"
    assert sup.watchdog(1.0, wall_lag_s=0.7, since_heartbeat_s=0.0).cause == "watchdog"


def test_emergency_stop_latches_until_reset() -> None:
    sup = Supervisor(_limits())
    assert sup.ok
    with pytest.raises(RuntimeError):
        sup.reset()
    trip = sup.emergency_stop(2.0, "operator")
    assert trip.cause == "emergency_stop" and sup.latched and not sup.ok
    assert not sup.allows_controlled_stop(trip)
    sup.reset()
    assert not sup.latched and not sup.ok  # the trip stays on record: nothing restarts on its own
    assert sup.history == [trip]


def test_controlled_stop_policy_and_hold_pose() -> None:
    sup = Supervisor(_limits())
    assert sup.allows_controlled_stop(Trip("position", 0.0)) and sup.allows_controlled_stop(Trip("watchdog", 0.0))
    assert not sup.allows_controlled_stop(Trip("non_finite", 0.0))
    outside = clinical_deg_to_joint([75.0, 45.0, 0.0])
    hold = sup.hold_pose(outside)
    assert hold[0] == pytest.approx(np.radians(60.0))  # brought back inside the ROM
    assert np.all(np.isfinite(sup.hold_pose([np.nan, 0.0, np.pi / 2])))
    assert set(CAUSES) >= {
        "position",
        "velocity",
        "torque",
        "tracking_error",
        "non_finite",
        "watchdog",
        "emergency_stop",
    }


def test_limits_validation_and_kernel_form() -> None:
    with pytest.raises(SafetyError):
        SafetyLimits([0, 0, 0], [-1, 0, 0], 1, 1, 1)
    with pytest.raises(SafetyError):
        SafetyLimits([0, 0, 0], [1, 1, 1], 0, 1, 1)
    lim = _limits()
    k = lim.to_kernel()
    assert np.allclose(k.pack()[:3], lim.q_min)
    d = SafetyLimits.unlimited().as_dict()
    assert d["qd_max"] == [None, None, None]
    relaxed = lim.relaxed(2.0)
    assert np.allclose(relaxed.tau_max, 200.0) and np.allclose(relaxed.q_max, lim.q_max)
    assert CLINICAL_NORMS_DEG.shape == (3, 2)
