"""The leg after a drive cut (core.brakes): checked against physical laws, not against the code.

* Without brakes on the ideal (frictionless) plant the coast conserves mechanical energy (kinetic +
  potential, from core.dynamics, an independent computation of the same leg).
* Spring-applied brakes hold a leg whose load is below their holding torque: it comes to rest after a
  small motion, where without brakes it falls tens of degrees.
* A load above the holding torque makes the joint slip, and while it slips the brake gives exactly its
  holding torque (Coulomb friction).
* Before the engagement delay the joint is free: the motion is the brakeless one, to the last bit.
* The result is step-size converged.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.brakes import HoldingBrakes, coast
from core.clinical import clinical_deg_to_joint
from core.control import CGPD
from core.dynamics import LegDynamics
from core.plant import Patient, Plant, TorquePulse
from core.simulate import LiveSimulation
from core.trajectory import Sine

DT = 2.5e-4


def _state(clinical_deg, qd=(0.0, 0.0, 0.0), n: int = 9) -> np.ndarray:
    x = np.zeros(n)
    x[0:3] = clinical_deg_to_joint(np.asarray(clinical_deg, dtype=float))
    x[3:6] = qd
    return x


def test_without_brakes_the_ideal_leg_conserves_energy() -> None:
    plant = Plant()
    dyn = LegDynamics(plant.rigid_body)
    x = _state([30.0, 20.0, 5.0], qd=(1.0, -2.0, 0.5))
    energy0 = dyn.kinetic_energy(x[0:3], x[3:6]) + dyn.potential_energy(x[0:3])
    r = coast(plant, x, 0.0, 1.0, DT, record_every=40)
    energy = np.array([dyn.kinetic_energy(q, qd) + dyn.potential_energy(q) for q, qd in zip(r.q, r.qd)])
    assert np.abs(r.q[-1] - x[0:3]).max() > 0.5  # it fell: the energy moved between its forms
    assert np.abs(energy - energy0).max() < 1e-6 * max(1.0, abs(energy0))


def test_brakes_hold_a_leg_whose_load_is_below_their_holding_torque() -> None:
    plant = Plant.realistic(Patient())
    assert plant.brakes is not None
    x = _state([20.0, 30.0, 0.0])
    held = coast(plant, x, 0.0, 1.0, DT)
    free = coast(replace(plant, brakes=None), x, 0.0, 1.0, DT)
    assert np.abs(held.qd[-1]).max() < 1e-3  # at rest
    assert np.degrees(np.abs(held.q[-1] - x[0:3])).max() < 1.0  # after a small motion
    assert np.degrees(np.abs(free.q[-1] - x[0:3])).max() > 20.0  # where a free leg falls
    assert held.engaged_at == pytest.approx(plant.brakes.engage_delay_s, abs=DT)


def test_a_load_above_the_holding_torque_slips_at_the_holding_torque() -> None:
    brakes = HoldingBrakes(holding_torque_nm=[5.0, 5.0, 5.0])
    plant = Plant(brakes=brakes)
    assert abs(LegDynamics(plant.rigid_body).gravity_vector(np.zeros(3))[0]) > 5.0  # gravity beats the brake
    r = coast(plant, np.zeros(9), 0.0, 0.5, DT)
    slipping = (r.t > brakes.engage_delay_s + 0.01) & (np.abs(r.qd[:, 0]) > 0.05)
    assert slipping.sum() > 100
    np.testing.assert_allclose(np.abs(r.brake_torque[slipping, 0]), 5.0, rtol=0, atol=1e-9)
    # the brake opposes the motion
    assert np.all(np.sign(r.brake_torque[slipping, 0]) == -np.sign(r.qd[slipping, 0]))


def test_before_engagement_the_joint_is_free() -> None:
    plant = Plant.realistic(Patient()).with_disturbances(TorquePulse(joint=1, magnitude=80.0, start=0.0, duration=0.3))
    x = _state([20.0, 10.0, 0.0])
    held = coast(plant, x, 0.0, 0.2, DT)
    free = coast(replace(plant, brakes=None), x, 0.0, 0.2, DT)
    before = held.t < plant.brakes.engage_delay_s - 1e-12
    assert before.sum() > 50
    np.testing.assert_array_equal(held.q[before], free.q[before])
    assert np.all(held.brake_torque[before] == 0.0)
    assert np.abs(held.brake_torque[~before]).max() > 1.0


def test_the_coast_is_step_size_converged() -> None:
    plant = Plant.realistic(Patient()).with_disturbances(TorquePulse(joint=1, magnitude=80.0, start=0.0, duration=0.3))
    x = _state([20.0, 10.0, 0.0])
    a = coast(plant, x, 0.0, 0.5, DT)
    b = coast(plant, x, 0.0, 0.5, DT / 2)
    assert np.abs(a.q[-1] - b.q[-1]).max() < 1e-4


@pytest.mark.parametrize(
    "kw",
    [
        {"holding_torque_nm": [-1.0, 1.0, 1.0]},
        {"engage_delay_s": -0.01},
        {"stiffness_nm_rad": 0.0},
        {"damping_ratio": float("nan")},
    ],
)
def test_bad_brake_parameters_are_refused(kw: dict) -> None:
    with pytest.raises(ValueError, match=next(iter(kw))):
        HoldingBrakes(**kw)


def test_a_live_simulation_cannot_be_driven_after_its_coast() -> None:
    sim = LiveSimulation(CGPD(), Sine(), plant=Plant.realistic(Patient()), control_rate=1000.0)
    sim.advance(0.1)
    t_cut = sim.t
    res = sim.coast(0.5)
    assert res.t[0] > t_cut and sim.t == pytest.approx(t_cut + 0.5)
    np.testing.assert_array_equal(sim.q, res.q[-1])
    with pytest.raises(RuntimeError, match="drive was cut"):
        sim.advance(0.01)
