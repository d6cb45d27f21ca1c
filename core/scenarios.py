"""Named simulation scenarios shared by comparisons, the live demo and the API.

A scenario fixes what is simulated (the plant), how the controller runs
(continuous or sampled, and the integration step) and what the controllers
believe (their nominal model). The three controllers of a comparison are
built from the same scenario, so they face the same plant, reference and
disturbances.

========== ==================================================================
ideal       the paper's setting: rigid body of Table 1, continuous-time
            control, exact model
realistic   geared DC motors with 48 V / 30 A drive limits and rotor inertia,
            Stribeck friction (Table 1), 1 kHz sampled control with encoder
            quantisation and count-level noise; nominal model = robot + rotor
            inertia. The paper's CGPD gains are refused here (see below)
patient     a 75 kg, 1.75 m patient's leg (Winter's tables) with mild
            spasticity, friction and 1 kHz sampled control with encoder
            noise; the joints are ideal torque sources because Table 1's
            drives cannot carry an adult leg (see below); the controllers'
            nominal model includes the anthropometric estimate of the leg
mismatch    ideal plant whose links are 30 % heavier (mass and inertia) than
            the controllers' nominal model
disturbance ideal plus external torque pulses: hip 20 N m at 2 s, knee
            10 N m at 4 s, ankle 1 N m at 6 s, 0.2 s each
========== ==================================================================

Why the patient scenario has no motor model: with Table 1's motor and 19:1
gearbox a joint delivers at most Kg Km i_max = 45.6 N m (30 A; even 40 A, the
stall current at 48 V, gives 60.8 N m), while a 75 kg patient's straight leg
plus the robot's links need about 73 N m at the hip near 0° flexion
(:func:`core.feasibility.check_feasibility` shows it for every exercise). No
controller can track there; a real device needs a stronger drive. The
``realistic`` scenario (robot links only) keeps the motor model.

Why the paper's CGPD gains are refused on ``realistic``: its ankle derivative
gain Kd = 50 N m s/rad on the ankle's 0.018 kg m² (link plus reflected rotor)
gives Kd T / I ≈ 2.8 per 1 ms sample, beyond the zero-order-hold limit of 2,
and the current loop and velocity filter add lag; the linearised loop is
unstable at 1, 2 and 4 kHz (:mod:`core.stability`), and in simulation it
settles into an ankle limit cycle with the drives saturating at ±48 V.
At rest the steep smoothed static friction hides this, which is why the
check also linearises at speed. IDPD (ankle stiffness M̂33·Kp) and the fuzzy
controller are stable there.

Why CGPD's ankle derivative gain is 10, not the paper's 50, on ``patient``: with
the patient's foot the ankle's inertia is larger and the paper's gains are
stable at rest, but not along a motion. Linearised at speed (along the steady
motion, :mod:`core.stability`) the sampled loop grows at 17.5/s, the ankle's gain
margin is −0.8 dB with Ms = 23 (:mod:`core.margins`), and in simulation the
ankle velocity ripples by 0.3 rad/s peak to peak about the plan's on a slow
motion: a limit cycle held only by the friction band. The check and the margins
put the boundary between Kd = 45 (accepted) and 46 (refused).
:data:`PATIENT_CGPD_GAINS` takes the largest of Kd = 5, 10, 15, 20 that meets the
usual design margins (gain margin ≥ 6 dB, phase margin ≥ 45°, Ms ≤ 2): Kd = 10
gives 11.8 dB, 53° and 1.9 (15 gives a 32° phase margin). The hip and the knee
keep the paper's gains, and the paper's gains stay what every other scenario
uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from core.control import Controller, make_controller
from core.params import LegParams
from core.params import FrictionParams
from core.plant import Encoder, Patient, Plant, Spasticity, TorquePulse, attach_patient
from core.simulate import DEFAULT_DT

SCENARIOS = ("ideal", "realistic", "patient", "mismatch", "disturbance")
REALISTIC_CONTROL_RATE = 1000.0
MISMATCH_FACTOR = 1.3
#: CGPD's gains on the ``patient`` scenario where they differ from the paper's (module docstring).
PATIENT_CGPD_GAINS: dict[str, Any] = {"Kd": (50.0, 50.0, 10.0)}
DISTURBANCE_PULSES = (TorquePulse(0, 20.0, 2.0, 0.2), TorquePulse(1, 10.0, 4.0, 0.2), TorquePulse(2, 1.0, 6.0, 0.2))


@dataclass(frozen=True)
class Scenario:
    """What a comparison runs on: plant, nominal model, step and control rate."""

    name: str
    plant: Plant
    nominal: LegParams
    control_rate: float | None
    dt: float = DEFAULT_DT
    description: str = ""
    #: Per controller, the gains this scenario uses where they differ from the controller's defaults.
    gains: dict[str, dict[str, Any]] = field(default_factory=dict)

    def controller(self, name: str, gains: dict | None = None) -> Controller:
        """A controller (``"cgpd"``, ``"idpd"``, ``"fuzzy"``) holding this scenario's nominal model, with
        this scenario's gains for it (:attr:`gains`) under the given ``gains``."""
        return make_controller(name, self.default_gains(name) | dict(gains or {}) or None, model=self.nominal)

    def default_gains(self, name: str) -> dict[str, Any]:
        """The gains this scenario gives the controller ``name`` beyond the controller's own defaults."""
        return dict(self.gains.get(name, {}))

    def with_disturbances(self, *pulses: TorquePulse) -> "Scenario":
        """The same scenario with extra torque pulses on the plant."""
        return replace(self, plant=self.plant.with_disturbances(*pulses))


def scenario(name: str, patient: Patient | None = None) -> Scenario:
    """The scenario called ``name`` (one of :data:`SCENARIOS`).

    ``patient`` replaces the default 75 kg / 1.75 m patient of the ``patient``
    scenario (and adds that leg to the others' plant and nominal model when given).
    """
    robot = LegParams()
    if name == "ideal" or name == "disturbance":
        body = robot if patient is None else attach_patient(robot, patient)
        plant = Plant(patient=patient)
        if name == "disturbance":
            plant = plant.with_disturbances(*DISTURBANCE_PULSES)
        return Scenario(name, plant, body, None, description=_describe(name))
    if name == "realistic":
        plant = Plant.realistic(patient)
        return Scenario(name, plant, plant.rigid_body, REALISTIC_CONTROL_RATE, description=_describe(name))
    if name == "patient":
        p = patient if patient is not None else Patient()
        plant = Plant(patient=p, friction=FrictionParams(), spasticity=Spasticity(), encoder=Encoder(noise_std=5e-5))
        return Scenario(
            name,
            plant,
            plant.rigid_body,
            REALISTIC_CONTROL_RATE,
            description=_describe(name),
            gains={"cgpd": PATIENT_CGPD_GAINS},
        )
    if name == "mismatch":
        nominal = robot if patient is None else attach_patient(robot, patient)
        plant = Plant(body=robot.scaled(MISMATCH_FACTOR), patient=patient)
        return Scenario(name, plant, nominal, None, description=_describe(name))
    raise ValueError(f"scenario: expected one of {list(SCENARIOS)}, got {name!r}")


def _describe(name: str) -> str:
    lines = __doc__.split("\n")
    out, on = [], False
    for line in lines:
        if line.startswith(name + " ") or line.startswith(name + "\t"):
            on = True
            out.append(line[len(name) :].strip())
        elif on and line.startswith("            "):
            out.append(line.strip())
        elif on:
            break
    return " ".join(out)
