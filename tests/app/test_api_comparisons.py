"""Comparisons: CGPD, IDPD and fuzzy on one exercise and scenario, stored with metrics and curves."""

from __future__ import annotations

from tests.support.service import Server, hip_rom, new_patient


def test_compare_three_controllers(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    rx = c.post("/api/v1/prescriptions", json=hip_rom(p["id"])).json()
    r = c.post(
        "/api/v1/comparisons",
        json={"prescription_id": rx["id"], "scenario": "ideal", "duration_s": 3.0, "max_points": 300},
    )
    assert r.status_code == 201, r.text
    d = r.json()
    ctrls = d["metrics"]["controllers"]
    assert set(ctrls) == {"cgpd", "idpd", "fuzzy"}
    for name, m in ctrls.items():
        for key in ("rms_error_deg", "max_error_deg", "ise_rad2s", "peak_torque_nm", "rms_torque_nm", "ise", "iae"):
            assert set(m[key]) == {"hip", "knee", "ankle"}, (name, key)
        assert m["stability"]["stable"] is True
    # IDPD with an exact model tracks far better than CGPD on the ideal plant (the paper's point)
    assert ctrls["idpd"]["max_error_deg"]["hip"] < ctrls["cgpd"]["max_error_deg"]["hip"]
    cur = d["curves"]
    assert 100 <= len(cur["t"]) <= 300 and len(cur["reference_deg"]) == len(cur["t"])
    for name in ("cgpd", "idpd", "fuzzy"):
        assert len(cur[name]["clinical_deg"]) == len(cur["t"]) and len(cur[name]["tau_nm"][0]) == 3
    got = c.get(f"/api/v1/comparisons/{d['id']}").json()
    assert got["metrics"] == d["metrics"] and got["curves"]["t"] == cur["t"]
    lst = c.get("/api/v1/comparisons").json()
    assert lst["total"] >= 1 and lst["items"][0]["curves"] is None


def test_compare_inline_prescription_on_the_patient_scenario(srv: Server) -> None:
    c = srv.client
    p = new_patient(c, body_mass_kg=60, height_m=1.6)
    r = c.post("/api/v1/comparisons", json={"prescription": hip_rom(p["id"]), "scenario": "patient", "duration_s": 2.0})
    assert r.status_code == 201, r.text
    assert r.json()["metrics"]["control_rate_hz"] == 1000.0


def test_compare_rejections(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    body = hip_rom(p["id"])
    assert c.post("/api/v1/comparisons", json={"scenario": "ideal"}).status_code == 422
    rx = c.post("/api/v1/prescriptions", json=body).json()
    assert c.post("/api/v1/comparisons", json={"prescription_id": rx["id"], "prescription": body}).status_code == 422
    assert c.post("/api/v1/comparisons", json={"prescription_id": rx["id"], "scenario": "moon"}).status_code == 422
    assert c.post("/api/v1/comparisons", json={"prescription_id": 999999}).status_code == 404
    r = c.post("/api/v1/comparisons", json={"prescription_id": rx["id"], "gains": {"idpd": {"Kp": -1}}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "gains.idpd"
    before = c.get("/api/v1/comparisons").json()["total"]
    r = c.post(
        "/api/v1/comparisons",
        json={"prescription_id": rx["id"], "scenario": "ideal", "gains": {"cgpd": {"Kp": 450, "Kd": 5000}}},
    )
    assert r.status_code == 422 and "stability" in r.json()["detail"][0]["msg"]
    assert c.get("/api/v1/comparisons").json()["total"] == before


def test_compare_therapy_modes_with_one_simulated_patient(srv: Server) -> None:
    c = srv.client
    p = new_patient(c)
    rx = hip_rom(p["id"])
    r = c.post(
        "/api/v1/comparisons",
        json={"prescription": rx, "compare": "modes", "patient_strength_pct": 60, "duration_s": 6.0, "max_points": 300},
    )
    assert r.status_code == 201, r.text
    d = r.json()
    modes = d["metrics"]["modes"]
    assert list(modes) == ["active_assist", "assist_as_needed", "resistive"] and d["scenario"] == "patient"
    for name, m in modes.items():
        for key in ("rms_error_deg", "interaction_torque_rms_nm", "active_rom_deg"):
            assert set(m[key]) == {"hip", "knee", "ankle"}, (name, key)
    # the guided modes take the leg through the range; under the load the patient lags behind the plan, which is
    # measured, not a fault (it tripped the tracking-error limit at 1.7 s until the modes in which the patient
    # moves had none at the joints he moves, docs/modes.md)
    for name in ("active_assist", "assist_as_needed"):
        assert modes[name]["trip"] is None and modes[name]["active_rom_deg"]["hip"] > 38.0, name
    assert modes["resistive"]["trip"] is None and modes["resistive"]["active_rom_deg"]["hip"] > 10.0
    # the robot helps in active assist and resists in resistive mode: who does the work changes
    assert modes["active_assist"]["robot_work_j"] > 0 > modes["resistive"]["robot_work_j"]
    assert modes["resistive"]["participation_pct"] > 90 > modes["active_assist"]["participation_pct"]
    assert len(d["curves"]["assist_as_needed"]["interaction_nm"]) == len(d["curves"]["t"])
    # every mode's curve goes its whole length: the time axis covers the comparison, a run that tripped is
    # drawn up to its trip and null after it, the others to the end
    cur = d["curves"]
    t = cur["t"]
    assert t[-1] >= d["metrics"]["duration_s"] - 0.05, (t[-1], d["metrics"]["duration_s"])
    for name, m in modes.items():
        hip = [row[0] for row in cur[name]["clinical_deg"]]
        assert len(hip) == len(t) and len(cur[name]["guidance_pct"]) == len(t), name
        end = m["trip"]["t"] if m["trip"] else float("inf")
        assert all(v is not None for ti, v in zip(t, hip) if ti < end - 0.01), name
        assert all(v is None for ti, v in zip(t, hip) if ti > end + 0.01), name
    assert any(m["trip"] for m in modes.values()) or all(row[0] is not None for row in cur["resistive"]["clinical_deg"])
    # the controllers' fields are refused in a mode comparison, naming the field
    for extra, field in (
        ({"scenario": "ideal"}, "scenario"),
        ({"gains": {"cgpd": {"Kp": 1.0}}}, "gains"),
        ({"modes": ["resistive"]}, "modes"),
        ({"patient_strength_pct": 0}, "patient_strength_pct"),
    ):
        r = c.post("/api/v1/comparisons", json={"prescription": rx, "compare": "modes", "duration_s": 2.0, **extra})
        assert r.status_code == 422 and field in r.text, (extra, r.text)
