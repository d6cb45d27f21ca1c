"""core.population: the sampled patients follow the cited distributions; every run is the real simulator's."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.exercises import exercise
from core.feasibility import check_feasibility
from core.params import MotorParams
from core.population import ANTHROPOMETRY_BY_SEX, MAS_GRADES, MAS_SHARES, run_population, sample_patients, summarise
from core.scenarios import scenario
from core.simulate import simulate


def test_sampled_patients_follow_the_cited_distributions_and_the_seed():
    pts = sample_patients(3000, seed=4)

    def key(ps):
        return [(p.sex, p.patient, p.mas) for p in ps]

    assert key(pts) == key(sample_patients(3000, seed=4)) and key(pts) != key(sample_patients(3000, seed=5))
    for sex, (h_mean, h_sd, bmi_med, bmi_sd) in ANTHROPOMETRY_BY_SEX.items():
        group = [p.patient for p in pts if p.sex == sex]
        h = np.array([p.height_m for p in group])
        bmi = np.array([p.body_mass_kg / p.height_m**2 for p in group])
        assert len(group) == pytest.approx(1500, abs=120)
        assert h.mean() == pytest.approx(h_mean, abs=0.006) and h.std() == pytest.approx(h_sd, rel=0.08)
        assert np.median(bmi) == pytest.approx(bmi_med, rel=0.03)
        assert np.log(bmi).std() == pytest.approx(bmi_sd, rel=0.1)
    # NHANES 2015-2018 mean masses: 90.6 kg (men), 77.5 kg (women); ours from height and BMI come close.
    men = np.mean([p.patient.body_mass_kg for p in pts if p.sex == "male"])
    women = np.mean([p.patient.body_mass_kg for p in pts if p.sex == "female"])
    assert men == pytest.approx(90.6, rel=0.05) and women == pytest.approx(77.5, rel=0.05)
    shares = np.array([sum(p.mas == g for p in pts) for g in MAS_GRADES]) / len(pts)
    np.testing.assert_allclose(shares, MAS_SHARES, atol=0.025)
    scale = np.log([p.patient.segment_scale for p in pts])
    assert scale.std() == pytest.approx(0.10, rel=0.1)
    # The nominal model is Winter's table from the measured height and mass, the plant is the person.
    p = pts[0]
    assert p.nominal.segment_scale == (1.0, 1.0, 1.0) and p.nominal.body_mass_kg == p.patient.body_mass_kg
    for bad in (0, -1, 5001, 2.5):
        with pytest.raises(ValueError, match="^n:"):
            sample_patients(bad)


def test_population_rows_are_single_simulations_of_each_patient():
    """Each patient's outcome from the batch equals simulate() of that patient's plant with a controller
    holding the nominal (Winter) model; the drive's verdict is core.feasibility's on the same leg."""
    ticks: list[tuple[int, int]] = []
    res = run_population(
        ["cgpd", "idpd", "fuzzy"],
        5,
        "ankle-rom",
        seed=3,
        progress=lambda done, total, label: ticks.append((done, total)),
    )
    # the progress reaches its total, never goes back (the CLI's bar is drawn from it)
    assert ticks and ticks[-1][0] == ticks[-1][1] and all(b[0] >= a[0] for a, b in zip(ticks, ticks[1:]))
    ex = exercise("ankle-rom")
    limit = MotorParams().torque_limit[0]
    for i, sp in enumerate(res.patients):
        sc = scenario("patient", sp.nominal)
        plant = replace(sc.plant, patient=sp.patient, spasticity=sp.spasticity)
        assert res.infeasible[i] == (
            not check_feasibility(replace(plant, motor=MotorParams()), ex.reference, ex.duration).feasible
        )
        for name in ("cgpd", "idpd", "fuzzy"):  # the adaptive law's batch rows too
            if res.refused[name][i]:
                continue
            one = simulate(
                sc.controller(name),
                ex.reference,
                ex.duration,
                plant=plant,
                dt=sc.dt,
                control_rate=sc.control_rate,
                q0=ex.q0,
                seed=3,
                record_every=4,
            )
            assert res.outcomes[name]["rms_error_deg"][i] == pytest.approx(
                np.degrees(np.sqrt(np.mean(one.error**2))), rel=1e-12
            )
            assert res.outcomes[name]["peak_torque_nm"][i] == pytest.approx(np.abs(one.tau).max(), rel=1e-12)
            over = np.any(np.abs(one.tau) > limit, axis=1).sum() * 1e-3
            assert res.outcomes[name]["time_over_limit_s"][i] == pytest.approx(over, abs=1e-12)
    s = summarise(res)
    assert s["n"] == 5 and set(s["controllers"]) == {"cgpd", "idpd", "fuzzy"}
    b = s["controllers"]["idpd"]["rms_error_deg"]
    assert b["p5"] <= b["median"] <= b["p95"]


def test_population_rejects_bad_arguments():
    with pytest.raises(ValueError, match="^controllers:"):
        run_population(["pid"], 3)
    with pytest.raises(ValueError, match="^controllers:"):
        run_population(["cgpd", "cgpd"], 3)
    with pytest.raises(ValueError, match="^exercise:"):
        run_population(["cgpd"], 3, "dance")
