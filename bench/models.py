"""The peers the benchmark measures against: a MuJoCo model and a plain-numpy RK4 loop.

Both are written from the conventions of docs/design.md, not from :mod:`core.kernels`:

* :func:`mjcf` — three hinge joints about z in the xy plane, link i along its
  own +x axis, body i+1 at (L_i, 0, 0), COM at (a_i, 0, 0), centroidal Izz as in
  :class:`core.params.LegParams` (Iyy = Izz, Ixx ~ 0, a slender rod along x),
  gravity (0, -g, 0), RK4. Joint armature carries the rotor inertia.
* :class:`NumpyLeg` — the closed-form M, V, G of Eq. (1) in interpreted
  Python/numpy and an RK4 step of the CGPD closed loop, the controller
  evaluated at every stage (continuous time, as in :func:`core.simulate.simulate`).
"""

from __future__ import annotations

import math

import numpy as np

from core.params import LegParams


def mjcf(params: LegParams, timestep: float, integrator: str = "RK4") -> str:
    """MJCF text of the leg (no geoms, no contacts)."""
    izz = params.centroidal_inertia
    rotor = np.asarray(params.rotor_inertia, dtype=float)
    opened, closed = [], []
    for i in range(3):
        pos = "0 0 0" if i == 0 else f"{float(params.lengths[i - 1])!r} 0 0"
        # MuJoCo needs strictly positive principal inertias obeying the triangle
        # inequality; the in-plane ones only matter through Izz.
        Iz = max(float(izz[i]), 1e-12)
        opened.append(
            f'<body name="link{i + 1}" pos="{pos}">'
            f'<joint name="joint{i + 1}" type="hinge" axis="0 0 1" armature="{float(rotor[i])!r}"/>'
            f'<inertial pos="{float(params.com[i])!r} 0 0" mass="{float(params.masses[i])!r}" '
            f'diaginertia="1e-12 {Iz!r} {Iz!r}"/>'
        )
        closed.append("</body>")
    return (
        '<mujoco model="leg3">'
        '<compiler angle="radian" inertiafromgeom="false"/>'
        f'<option timestep="{float(timestep)!r}" integrator="{integrator}" gravity="0 {-float(params.g)!r} 0">'
        '<flag contact="disable"/></option>'
        f"<worldbody>{''.join(opened)}{''.join(closed)}</worldbody>"
        "</mujoco>"
    )


def mujoco_model(params: LegParams, timestep: float):
    """(MjModel, MjData) of :func:`mjcf`."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(mjcf(params, timestep))
    return model, mujoco.MjData(model)


class NumpyLeg:
    """Eq. (1) in plain numpy, and the CGPD closed loop integrated by RK4."""

    def __init__(
        self, params: LegParams | None = None, Kp: float = 450.0, Kd: float = 50.0, nominal: LegParams | None = None
    ) -> None:
        p = params if params is not None else LegParams()
        self.p = p
        self.nominal = nominal if nominal is not None else p
        self.Kp = Kp * np.eye(3)
        self.Kd = Kd * np.eye(3)
        self._consts = self._constants(p)
        self._gconsts = self._gravity_constants(self.nominal)
        self._gplant = self._gravity_constants(p)

    @staticmethod
    def _constants(p: LegParams):
        m, L, a, I = p.masses, p.lengths, p.com, p.centroidal_inertia
        A = I[0] + m[0] * a[0] ** 2 + (m[1] + m[2]) * L[0] ** 2
        B = I[1] + m[1] * a[1] ** 2 + m[2] * L[1] ** 2
        Cc = I[2] + m[2] * a[2] ** 2
        D = (m[1] * a[1] + m[2] * L[1]) * L[0]
        E = m[2] * a[2] * L[0]
        F = m[2] * a[2] * L[1]
        return A, B, Cc, D, E, F, np.asarray(p.rotor_inertia, dtype=float)

    @staticmethod
    def _gravity_constants(p: LegParams):
        m, L, a = p.masses, p.lengths, p.com
        return (p.g * (m[0] * a[0] + (m[1] + m[2]) * L[0]), p.g * (m[1] * a[1] + m[2] * L[1]), p.g * m[2] * a[2])

    def mass_matrix(self, q):
        A, B, Cc, D, E, F, r = self._consts
        c2, c3, c23 = math.cos(q[1]), math.cos(q[2]), math.cos(q[1] + q[2])
        m02 = Cc + E * c23 + F * c3
        m12 = Cc + F * c3
        m01 = B + Cc + D * c2 + E * c23 + 2 * F * c3
        return np.array(
            [
                [A + B + Cc + 2 * (D * c2 + E * c23 + F * c3) + r[0], m01, m02],
                [m01, B + Cc + 2 * F * c3 + r[1], m12],
                [m02, m12, Cc + r[2]],
            ]
        )

    def velocity_coupling(self, q, qd):
        _, _, _, D, E, F, _ = self._consts
        s2, s3, s23 = math.sin(q[1]), math.sin(q[2]), math.sin(q[1] + q[2])
        w1, w2, w3 = qd
        return np.array(
            [
                -(
                    D * s2 * w2 * (2 * w1 + w2)
                    + E * s23 * (w1 + w2 + w3) ** 2
                    - E * s23 * w1 * w1
                    + F * s3 * w3 * (2 * w1 + 2 * w2 + w3)
                ),
                (D * s2 + E * s23) * w1 * w1 - F * s3 * w3 * (2 * w1 + 2 * w2 + w3),
                E * s23 * w1 * w1 + F * s3 * (w1 + w2) ** 2,
            ]
        )

    @staticmethod
    def _gravity(k, q):
        c1, c12, c123 = math.cos(q[0]), math.cos(q[0] + q[1]), math.cos(q[0] + q[1] + q[2])
        g3 = k[2] * c123
        g2 = k[1] * c12 + g3
        return np.array([k[0] * c1 + g2, g2, g3])

    def gravity_vector(self, q):
        return self._gravity(self._gplant, q)

    def cgpd(self, q, qd, q_ref):
        """Eq. (11) with the nominal model's gravity."""
        return self._gravity(self._gconsts, q) + self.Kp @ (q_ref - q) - self.Kd @ qd

    def derivative(self, x, q_ref):
        q, qd = x[:3], x[3:]
        tau = self.cgpd(q, qd, q_ref)
        qdd = np.linalg.solve(self.mass_matrix(q), tau - self.velocity_coupling(q, qd) - self.gravity_vector(q))
        return np.concatenate([qd, qdd])

    def run_cgpd(self, reference, duration: float, dt: float, q0=(0.0, 0.0, 0.0)) -> np.ndarray:
        """RK4 of the CGPD closed loop; returns q at every step, shape (n + 1, 3)."""
        n = int(round(duration / dt))
        th = 0.5 * dt * np.arange(2 * n + 1)
        ref = reference.evaluate(th)[0]
        x = np.concatenate([np.asarray(q0, dtype=float), np.zeros(3)])
        out = np.empty((n + 1, 3))
        out[0] = x[:3]
        for k in range(n):
            h = 2 * k
            k1 = self.derivative(x, ref[h])
            k2 = self.derivative(x + 0.5 * dt * k1, ref[h + 1])
            k3 = self.derivative(x + 0.5 * dt * k2, ref[h + 1])
            k4 = self.derivative(x + dt * k3, ref[h + 2])
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            out[k + 1] = x[:3]
        return out


def run_mujoco_cgpd(
    params: LegParams,
    reference,
    duration: float,
    dt: float,
    *,
    continuous: bool,
    Kp: float = 450.0,
    Kd: float = 50.0,
    q0=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """CGPD on the MuJoCo model, torque computed in numpy and applied as ``qfrc_applied``.

    ``continuous=False``: the torque is computed once per step from the state at
    the start of the step and held over the RK4 stages (the plain way to step
    MuJoCo from Python; this is what the speed comparison times).
    ``continuous=True``: the torque is recomputed at every RK4 stage through
    MuJoCo's control callback, the same continuous-time closed loop as
    :func:`core.simulate.simulate` (for the agreement check).
    Returns q at every step, shape (n + 1, 3).
    """
    import mujoco

    model, data = mujoco_model(params, dt)
    leg = NumpyLeg(params, Kp=Kp, Kd=Kd)
    n = int(round(duration / dt))
    th = 0.5 * dt * np.arange(2 * n + 1)
    ref = reference.evaluate(th)[0]
    data.qpos[:] = q0
    out = np.empty((n + 1, 3))
    out[0] = data.qpos
    if continuous:

        def control(m, d):
            h = int(round(d.time / (0.5 * dt)))
            d.qfrc_applied[:] = leg.cgpd(d.qpos, d.qvel, ref[h])

        mujoco.set_mjcb_control(control)
        try:
            for k in range(n):
                mujoco.mj_step(model, data)
                out[k + 1] = data.qpos
        finally:
            mujoco.set_mjcb_control(None)
    else:
        for k in range(n):
            data.qfrc_applied[:] = leg.cgpd(data.qpos, data.qvel, ref[2 * k])
            mujoco.mj_step(model, data)
            out[k + 1] = data.qpos
    return out
