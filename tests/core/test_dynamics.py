"""LegDynamics against an independent rigid-body engine (Pinocchio) and against physics.

The Pinocchio model is built from the conventions in docs/design.md only (it does not
reuse any formula from core/): three revolute joints about z, link i along its
own +x axis, joint i+1 at (L_i, 0, 0) in frame i, COM at (a_i, 0, 0), gravity
(0, -g, 0). Only Izz matters for planar motion; Ixx and Iyy get a tiny positive
value so the spatial inertia is positive-definite (they never couple into the
z-torques of a planar chain with diagonal inertia).
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest

from core.dynamics import LegDynamics
from core.params import LegParams, MotorParams

pin = pytest.importorskip("pinocchio")

N_STATES = 200
TOL = 1e-9

PARAM_SETS = {
    "rod": LegParams(),
    "point": LegParams(inertia="point"),
    "custom": LegParams(
        masses=[7.5, 4.2, 1.1], lengths=[0.45, 0.41, 0.26], com=[0.19, 0.18, 0.07], inertia="rod", g=9.81
    ),
    "custom_point": LegParams(
        masses=[1.3, 0.6, 2.0], lengths=[0.3, 0.55, 0.2], com=[0.3, 0.05, 0.13], inertia="point", g=3.7
    ),
    "explicit_inertia": LegParams(
        masses=[5.0, 3.0, 0.8], lengths=[0.42, 0.44, 0.24], com=[0.18, 0.19, 0.1], inertia=[0.11, 0.05, 0.004]
    ),
    "rotor": LegParams(rotor_inertia=[0.009025, 0.02, 0.001]),
}


def pin_model(p: LegParams) -> "pin.Model":
    """Planar 3R chain in Pinocchio following the conventions of docs/design.md."""
    model = pin.Model()
    parent = 0
    placement = pin.SE3.Identity()
    izz = p.centroidal_inertia
    for i in range(3):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        inertia = pin.Inertia(float(p.masses[i]), np.array([p.com[i], 0.0, 0.0]), np.diag([1e-6, 1e-6, float(izz[i])]))
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        parent = jid
        placement = pin.SE3(np.eye(3), np.array([p.lengths[i], 0.0, 0.0]))
    model.gravity = pin.Motion(np.array([0.0, -p.g, 0.0]), np.zeros(3))
    # Pinocchio adds the armature to the diagonal of M in crba/aba/rnea, exactly
    # the role of the reflected rotor inertia.
    model.armature = np.asarray(p.rotor_inertia, dtype=float).copy()
    return model


def full(M: np.ndarray) -> np.ndarray:
    """Symmetric matrix from crba's output (older versions fill the upper triangle only)."""
    return np.triu(M) + np.triu(M, 1).T


def assert_close(actual, expected, tol=TOL, what=""):
    actual = np.asarray(actual)
    expected = np.asarray(expected)
    scale = max(1.0, float(np.max(np.abs(expected))))
    err = float(np.max(np.abs(actual - expected)))
    assert err <= tol * scale, f"{what}: max |diff| = {err:.3e} (scale {scale:.3g})"


def random_states(seed: int, n: int = N_STATES):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (n, 3))
    qd = rng.uniform(-6.0, 6.0, (n, 3))
    qdd = rng.uniform(-30.0, 30.0, (n, 3))
    tau = rng.uniform(-40.0, 40.0, (n, 3))
    return q, qd, qdd, tau


@pytest.fixture(params=sorted(PARAM_SETS), scope="module")
def case(request):
    p = PARAM_SETS[request.param]
    model = pin_model(p)
    return request.param, p, LegDynamics(p), model, model.createData()


def test_against_pinocchio(case):
    name, _, dyn, model, data = case
    q, qd, qdd, tau = random_states(zlib.crc32(name.encode()))
    c_matrix_max = 0.0
    for k in range(q.shape[0]):
        qk, vk, ak, tk = q[k], qd[k], qdd[k], tau[k]
        M = dyn.mass_matrix(qk)
        assert_close(M, full(pin.crba(model, data, qk)), what=f"{name} M at {qk}")
        assert_close(dyn.gravity_vector(qk), pin.computeGeneralizedGravity(model, data, qk), what=f"{name} G")
        C = dyn.coriolis_matrix(qk, vk)
        C_pin = pin.computeCoriolisMatrix(model, data, qk, vk)
        assert_close(C @ vk, C_pin @ vk, what=f"{name} C qd")
        assert_close(dyn.velocity_coupling(qk, vk), C_pin @ vk, what=f"{name} V")
        # Pinocchio's C is also the Christoffel-consistent one for this chain: compare the matrix.
        assert_close(C, C_pin, what=f"{name} C")
        c_matrix_max = max(c_matrix_max, float(np.abs(C).max()))
        assert_close(dyn.inverse_dynamics(qk, vk, ak), pin.rnea(model, data, qk, vk, ak), what=f"{name} rnea")
        assert_close(dyn.forward_dynamics(qk, vk, tk), pin.aba(model, data, qk, vk, tk), what=f"{name} aba")
    assert c_matrix_max > 0.1  # the velocity terms were actually exercised


def test_forward_inverts_inverse(case):
    name, _, dyn, _, _ = case
    q, qd, qdd, _ = random_states(7, 50)
    for k in range(q.shape[0]):
        tau = dyn.inverse_dynamics(q[k], qd[k], qdd[k])
        assert_close(dyn.forward_dynamics(q[k], qd[k], tau), qdd[k], tol=1e-9, what=name)


def test_design_values_at_zero():
    dyn = LegDynamics()
    M_ref = np.array([[1.775222, 0.706455, 0.045375], [0.706455, 0.344355, 0.028875], [0.045375, 0.028875, 0.009075]])
    G_ref = np.array([28.304303, 8.880503, 0.404663])
    np.testing.assert_allclose(dyn.mass_matrix(np.zeros(3)), M_ref, atol=1e-6, rtol=0)
    np.testing.assert_allclose(dyn.gravity_vector(np.zeros(3)), G_ref, atol=1e-6, rtol=0)
    assert np.all(dyn.coriolis_matrix(np.zeros(3), np.ones(3)) == np.zeros((3, 3)))


def test_mass_matrix_symmetric_positive_definite(case):
    name, _, dyn, _, _ = case
    q, _, _, _ = random_states(11, 300)
    for qk in q:
        M = dyn.mass_matrix(qk)
        assert np.array_equal(M, M.T), name
        assert np.linalg.eigvalsh(M).min() > 0, name


def test_mdot_minus_2c_skew_symmetric(case):
    name, _, dyn, _, _ = case
    q, qd, _, _ = random_states(13, 100)
    h = 1e-6
    for qk, vk in zip(q, qd):
        Mdot = (dyn.mass_matrix(qk + h * vk) - dyn.mass_matrix(qk - h * vk)) / (2 * h)
        S = Mdot - 2.0 * dyn.coriolis_matrix(qk, vk)
        scale = max(1.0, float(np.abs(Mdot).max()))
        assert np.abs(S + S.T).max() < 1e-7 * scale, name
        # and the antisymmetry is not trivial: S itself is non-zero in general
    assert np.abs(S).max() > 1e-3


def test_coriolis_linear_in_qd():
    dyn = LegDynamics()
    q, qd, qdd, _ = random_states(17, 20)
    for qk, a, b in zip(q, qd, qdd):
        C = dyn.coriolis_matrix(qk, a) + 2.5 * dyn.coriolis_matrix(qk, b)
        assert_close(dyn.coriolis_matrix(qk, a + 2.5 * b), C, tol=1e-12)


def test_rotor_inertia_adds_to_diagonal_only():
    base = LegParams()
    rotor = np.array([0.009025, 0.013, 0.0042])
    d0, d1 = LegDynamics(base), LegDynamics(LegParams(rotor_inertia=rotor))
    q, qd, _, _ = random_states(19, 50)
    for qk, vk in zip(q, qd):
        np.testing.assert_allclose(d1.mass_matrix(qk) - d0.mass_matrix(qk), np.diag(rotor), atol=1e-14, rtol=0)
        np.testing.assert_array_equal(d1.gravity_vector(qk), d0.gravity_vector(qk))
        np.testing.assert_array_equal(d1.coriolis_matrix(qk, vk), d0.coriolis_matrix(qk, vk))
    # The motor's reflected inertia Kg^2 Im (Table 1: 19^2 * 2.5e-5).
    motor = MotorParams()
    with_rotor = base.with_rotor(motor)
    np.testing.assert_allclose(with_rotor.rotor_inertia, 19.0**2 * 2.5e-5, rtol=1e-15)
    diff = LegDynamics(with_rotor).mass_matrix(np.zeros(3)) - d0.mass_matrix(np.zeros(3))
    np.testing.assert_allclose(diff, np.diag(motor.reflected_inertia), atol=1e-14, rtol=0)


def test_potential_energy_gradient_is_gravity(case):
    name, _, dyn, _, _ = case
    q, _, _, _ = random_states(23, 50)
    h = 1e-6
    for qk in q:
        grad = np.array(
            [(dyn.potential_energy(qk + h * e) - dyn.potential_energy(qk - h * e)) / (2 * h) for e in np.eye(3)]
        )
        assert_close(grad, dyn.gravity_vector(qk), tol=1e-7, what=name)


def test_potential_energy_matches_pinocchio(case):
    name, _, dyn, model, data = case
    q, _, _, _ = random_states(29, 30)
    # Both are m g y summed over the links (gravity -y), zero with the leg along +x.
    assert dyn.potential_energy(np.zeros(3)) == 0.0
    U0 = pin.computePotentialEnergy(model, data, np.zeros(3))
    for qk in q:
        U = pin.computePotentialEnergy(model, data, qk) - U0
        assert abs(dyn.potential_energy(qk) - U) < 1e-9 * max(1.0, abs(U)), name


def test_kinetic_energy_matches_pinocchio(case):
    name, _, dyn, model, data = case
    q, qd, _, _ = random_states(31, 30)
    for qk, vk in zip(q, qd):
        T = pin.computeKineticEnergy(model, data, qk, vk)
        # (Pinocchio includes the armature in its kinetic energy, as M does.)
        assert abs(dyn.kinetic_energy(qk, vk) - T) < 1e-9 * max(1.0, T), name


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(masses=[0.0, 3.1, 0.25]), "masses"),
        (dict(masses=[3.2, -1.0, 0.25]), "masses"),
        (dict(lengths=[0.4, 0.0, 0.33]), "lengths"),
        (dict(lengths=[0.4, 0.48, -0.33]), "lengths"),
        (dict(com=[0.5, 0.24, 0.165]), "com"),  # beyond the link's end
        (dict(com=[0.2, -0.01, 0.165]), "com"),  # behind the joint
        (dict(masses=[np.nan, 3.1, 0.25]), "masses"),
        (dict(lengths=[0.4, np.inf, 0.33]), "lengths"),
        (dict(com=[0.2, 0.24, np.nan]), "com"),
        (dict(masses=[3.2, 3.1]), "masses"),  # wrong shape
        (dict(inertia="sphere"), "inertia"),
        (dict(inertia=[0.1, -0.1, 0.0]), "inertia"),
        (dict(inertia=[0.1, np.nan, 0.0]), "inertia"),
        (dict(g=float("nan")), "g"),
        (dict(g=float("inf")), "g"),
        (dict(rotor_inertia=[0.0, -1e-3, 0.0]), "rotor_inertia"),
        (dict(rotor_inertia=[0.0, np.inf, 0.0]), "rotor_inertia"),
    ],
)
def test_leg_params_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        LegParams(**kwargs)


def test_leg_params_defaults_are_table1():
    p = LegParams()
    np.testing.assert_array_equal(p.masses, [3.2, 3.1, 0.25])
    np.testing.assert_array_equal(p.lengths, [0.4, 0.48, 0.33])
    np.testing.assert_array_equal(p.com, [0.2, 0.24, 0.165])
    np.testing.assert_allclose(p.centroidal_inertia, p.masses * p.lengths**2 / 12, rtol=1e-15)
    np.testing.assert_array_equal(LegParams(inertia="point").centroidal_inertia, np.zeros(3))
    assert p.g == 9.81
    # COM at either end of the link is allowed.
    LegParams(com=[0.0, 0.48, 0.33])


def test_bad_state_shape_raises():
    dyn = LegDynamics()
    with pytest.raises(ValueError, match="q"):
        dyn.mass_matrix(np.zeros(2))
    with pytest.raises(ValueError, match="qd"):
        dyn.coriolis_matrix(np.zeros(3), np.zeros(4))


# ------------------------------------------------- random parameter sets

from hypothesis import given, settings, strategies as st  # noqa: E402


@st.composite
def leg_params(draw):
    masses = [draw(st.floats(0.05, 20.0)) for _ in range(3)]
    lengths = [draw(st.floats(0.05, 1.0)) for _ in range(3)]
    com = [draw(st.floats(0.05, 1.0)) * L for L in lengths]  # COM at 5-100 % of the link
    inertia = draw(st.sampled_from(["rod", "explicit"]))
    if inertia == "explicit":
        inertia = [draw(st.floats(1e-4, 0.5)) * m * L * L for m, L in zip(masses, lengths)]
    rotor = [draw(st.floats(0.0, 0.05)) for _ in range(3)]
    g = draw(st.floats(0.0, 20.0))
    return LegParams(masses=masses, lengths=lengths, com=com, inertia=inertia, rotor_inertia=rotor, g=g)


@settings(max_examples=40, deadline=None)
@given(p=leg_params(), seed=st.integers(0, 2**32 - 1))
def test_random_parameters_against_pinocchio(p, seed):
    dyn, model = LegDynamics(p), pin_model(p)
    data = model.createData()
    q, qd, qdd, tau = random_states(seed, 10)
    for k in range(q.shape[0]):
        assert_close(dyn.mass_matrix(q[k]), full(pin.crba(model, data, q[k])), what="M")
        assert_close(dyn.gravity_vector(q[k]), pin.computeGeneralizedGravity(model, data, q[k]), what="G")
        assert_close(dyn.coriolis_matrix(q[k], qd[k]), pin.computeCoriolisMatrix(model, data, q[k], qd[k]), what="C")
        assert_close(dyn.inverse_dynamics(q[k], qd[k], qdd[k]), pin.rnea(model, data, q[k], qd[k], qdd[k]), what="rnea")
        # Forward dynamics: compare M qdd (the residual), robust to ill-conditioned M.
        a_ours = dyn.forward_dynamics(q[k], qd[k], tau[k])
        a_pin = pin.aba(model, data, q[k], qd[k], tau[k])
        M = dyn.mass_matrix(q[k])
        assert_close(M @ a_ours, M @ a_pin, what="aba")


# ------------------------------------------------------ trigonometry of the RK4 stages


@pytest.mark.parametrize("d", [0.0, 1e-9, -3e-6, 1e-4, -2.4e-3, 0.005, -0.0050001, 0.011, -0.02, 0.0200001, 0.3, -2.0])
def test_sincos_near_equals_math_to_rounding(d):
    """The loop takes cos/sin of a stage's angle a + d from those of a, with truncated Taylor
    series for |d| <= 0.02 (two tiers) and math beyond: equal to math.cos/sin to an ulp or two
    (the angle-addition formula itself rounds a few ulp when d is large)."""
    from core.kernels import sincos_near

    tol = 4.5e-16 if abs(d) <= 0.02 else 1.2e-15
    for a in np.linspace(-3.0, 3.0, 41):
        c, s = sincos_near(math.cos(a), math.sin(a), d)
        assert abs(c - math.cos(a + d)) <= tol and abs(s - math.sin(a + d)) <= tol, (a, d)
