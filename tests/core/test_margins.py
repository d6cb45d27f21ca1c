"""core.margins: loop-at-a-time gain/phase margins and sensitivity peaks (python-control), checked
against core.stability (a different linearisation: central differences of the compiled RK4 loop)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from core.control import CGPD, IDPD
from core.margins import loop_margins
from core.params import LegParams
from core.plant import Plant
from core.scenarios import scenario
from core.stability import check_stability

POSE = [[0.3, -0.5, 1.0]]
Kp0, Kd0 = np.array([450.0, 450.0, 150.0]), np.array([50.0, 50.0, 10.0])


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def test_gain_margin_is_where_the_spectral_radius_reaches_one():
    """In zero gravity CGPD's torque is Kp e - Kd qd, so multiplying joint i's gains by k multiplies that loop's
    gain by k. At k = GM_i (python-control, from the exact ZOH discretisation) core.stability's spectral radius
    of the RK4-integrated loop is 1; 2 % below it is < 1 and 2 % above > 1, for each joint."""
    body = LegParams(g=0.0)
    plant = Plant(body=body)
    m = loop_margins(CGPD(Kp=Kp0, Kd=Kd0, model=body), plant, control_rate=1000.0, poses=POSE)
    assert all(j.stable and 1.0 < j.gm < np.inf for j in m.joints)
    for i, j in enumerate(m.joints):
        radii = []
        for f in (0.98, 1.0, 1.02):
            Kp, Kd = Kp0.copy(), Kd0.copy()
            Kp[i] *= j.gm * f
            Kd[i] *= j.gm * f
            radii.append(
                check_stability(CGPD(Kp=Kp, Kd=Kd, model=body), plant, control_rate=1000.0, poses=POSE).spectral_radius
            )
        assert radii[0] < 1.0 < radii[2], (i, j.gm, radii)
        assert radii[1] == pytest.approx(1.0, abs=2e-3), (i, j.gm, radii)


@pytest.mark.parametrize(
    "sc_name, name",
    [("ideal", "cgpd"), ("realistic", "cgpd"), ("realistic", "idpd"), ("patient", "idpd"), ("patient", "fuzzy")],
)
def test_closed_loop_radius_at_rest_equals_the_stability_check(sc_name, name):
    """At rest poses the margins' linear model (ZOH by python-control, the law and the velocity filter)
    and core.stability's Jacobian of the compiled loop have the same spectral radius."""
    sc = scenario(sc_name)
    rate = sc.control_rate or 1000.0
    c = sc.controller(name)
    poses = [[0.0, 0.0, 0.0], [0.5, -0.8, 1.2]]
    m = loop_margins(c, sc.plant, dt=sc.dt, control_rate=rate, poses=poses)
    r = check_stability(c, sc.plant, dt=sc.dt, control_rate=rate, poses=poses)
    # (with friction the points are also taken at speed; compare the rest points)
    np.testing.assert_allclose(m.radii[:2], r.radii[:2], atol=1e-4)


def test_margins_of_the_paper_settings():
    """Continuous time (the paper's setting): a PD loop on a rigid body has no phase crossover, GM = inf.
    The paper's CGPD sampled at 1 kHz on the motor-driven plant is refused by the check; its ankle loop
    is unstable here too (GM < 1, negative PM), while IDPD keeps > 20 dB on every joint."""
    ideal = loop_margins(CGPD())
    assert all(j.gm == np.inf and 30.0 < j.pm < 180.0 and j.ms >= 1.0 for j in ideal.joints)
    sc = scenario("realistic")
    cg = loop_margins(sc.controller("cgpd"), sc.plant, dt=sc.dt, control_rate=sc.control_rate)
    assert not cg.joints[2].stable and cg.joints[2].gm < 1.0 and cg.joints[2].pm < 0.0
    idpd = loop_margins(sc.controller("idpd"), sc.plant, dt=sc.dt, control_rate=sc.control_rate)
    assert all(j.stable and j.gm_db > 20.0 and j.ms < 1.5 for j in idpd.joints)
    d = idpd.as_dict()
    assert set(d) == {"hip", "knee", "ankle"} and set(d["hip"]) == {"gm_db", "pm_deg", "ms"}


def test_lower_sampling_rate_erodes_the_margin():
    """ZOH delay: the same gains sampled slower have less gain margin (monotone in the rate)."""
    gms = [loop_margins(IDPD(), control_rate=r, poses=POSE).joints[2].gm for r in (4000.0, 1000.0, 500.0)]
    assert gms[0] > gms[1] > gms[2] > 1.0
