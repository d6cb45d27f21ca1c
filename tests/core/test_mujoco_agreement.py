"""Our simulator against MuJoCo, an independent engine: same leg, same integrator (RK4), same step.

Measured agreement is ~1e-13 rad over 1 s; the tests demand 1e-8 (the brief asks for ~1e-6).

The MJCF is written here from the conventions of docs/design.md only: three hinges about
z, link i along its own +x, body i+1 at (L_i, 0, 0), COM (a_i, 0, 0), centroidal
Izz (Iyy = Izz, Ixx ~ 0 for a rod along x; only Izz matters in the plane),
gravity (0, -g, 0), rotor inertia as joint armature.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.zero import ZeroTorque
from core.control import CGPD
from core.params import LegParams
from core.plant import Plant
from core.simulate import simulate
from core.trajectory import Sine, Step

mujoco = pytest.importorskip("mujoco")


def mj_model(p: LegParams, dt: float):
    izz = p.centroidal_inertia
    rotor = np.asarray(p.rotor_inertia, dtype=float)
    opened = []
    for i in range(3):
        pos = "0 0 0" if i == 0 else f"{float(p.lengths[i - 1])!r} 0 0"
        Iz = max(float(izz[i]), 1e-12)
        opened.append(
            f'<body pos="{pos}"><joint type="hinge" axis="0 0 1" armature="{float(rotor[i])!r}"/>'
            f'<inertial pos="{float(p.com[i])!r} 0 0" mass="{float(p.masses[i])!r}" '
            f'diaginertia="1e-12 {Iz!r} {Iz!r}"/>'
        )
    xml = (
        '<mujoco><compiler angle="radian" inertiafromgeom="false"/>'
        f'<option timestep="{dt!r}" integrator="RK4" gravity="0 {-float(p.g)!r} 0">'
        f'<flag contact="disable"/></option>'
        f"<worldbody>{''.join(opened)}{'</body>' * 3}</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def mj_free_fall(p: LegParams, q0, qd0, dt: float, n: int) -> np.ndarray:
    model, data = mj_model(p, dt)
    data.qpos[:] = q0
    data.qvel[:] = qd0
    out = np.empty((n + 1, 3))
    out[0] = data.qpos
    for k in range(n):
        mujoco.mj_step(model, data)
        out[k + 1] = data.qpos
    return out


@pytest.mark.parametrize(
    "body, q0, qd0",
    [
        (LegParams(), (0.3, -0.5, 1.2), (0.0, 0.0, 0.0)),
        (LegParams(rotor_inertia=19.0**2 * 2.5e-5), (1.0, 0.4, -0.8), (0.5, -1.0, 2.0)),
        (
            LegParams(masses=[6.0, 4.0, 1.0], lengths=[0.45, 0.42, 0.25], com=[0.2, 0.18, 0.08], g=9.81),
            (-1.2, 2.0, 0.4),
            (0.0, 0.0, 0.0),
        ),
    ],
    ids=["table1", "rotor-moving", "custom"],
)
def test_free_fall_matches_mujoco(body, q0, qd0):
    dt, duration = 1e-4, 1.0
    ours = simulate(ZeroTorque(), Step(target=(0.0, 0.0, 0.0)), duration, plant=Plant(body=body), dt=dt, q0=q0, qd0=qd0)
    theirs = mj_free_fall(body, q0, qd0, dt, ours.q.shape[0] - 1)
    assert np.ptp(ours.q, axis=0).min() > 0.5  # a large motion, not a rest state
    diff = np.abs(ours.q - theirs).max()
    assert diff < 1e-8, f"max joint-angle difference {diff:.2e} rad"


def test_closed_loop_cgpd_matches_mujoco():
    """The paper's CGPD, evaluated at every RK4 stage in both engines (MuJoCo's control callback)."""
    p = LegParams()
    dt, duration = 2.5e-4, 0.5
    ref = Sine(amplitude=(0.5, -0.4, 0.2), offset=(0.0, -0.2, 0.1))
    ours = simulate(CGPD(), ref, duration, dt=dt)
    model, data = mj_model(p, dt)
    Kp, Kd = 450.0, 50.0
    m, L, a, g = p.masses, p.lengths, p.com, p.g
    k1, k2, k3 = g * (m[0] * a[0] + (m[1] + m[2]) * L[0]), g * (m[1] * a[1] + m[2] * L[1]), g * m[2] * a[2]

    def gravity(q):
        c1, c12, c123 = np.cos(q[0]), np.cos(q[0] + q[1]), np.cos(q.sum())
        return np.array([k1 * c1 + k2 * c12 + k3 * c123, k2 * c12 + k3 * c123, k3 * c123])

    def control(_m, d):
        qd_ref = ref.evaluate(np.array([d.time]))[0][0]
        d.qfrc_applied[:] = gravity(d.qpos) + Kp * (qd_ref - d.qpos) - Kd * d.qvel

    n = ours.q.shape[0] - 1
    out = np.empty((n + 1, 3))
    out[0] = data.qpos
    mujoco.set_mjcb_control(control)
    try:
        for k in range(n):
            mujoco.mj_step(model, data)
            out[k + 1] = data.qpos
    finally:
        mujoco.set_mjcb_control(None)
    diff = np.abs(ours.q - out).max()
    assert diff < 1e-8, f"max joint-angle difference {diff:.2e} rad"
