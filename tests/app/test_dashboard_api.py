"""``GET /api/v1/dashboard/config`` and what the dashboard relies on: static pages served,
cookie login with the X-Requested-With rule, the prescription preview the exercise page plots."""

from __future__ import annotations

import httpx

from tests.support.service import Server, hip_rom, new_patient


def test_config_needs_login_and_describes_the_service(srv: Server) -> None:
    assert srv.anon().get("/api/v1/dashboard/config").status_code == 401
    cfg = srv.client.get("/api/v1/dashboard/config").json()
    assert cfg["user"]["username"] == "admin"
    # the viewer is off in these tests: the dashboard is told so and where it would be
    assert cfg["viewer"]["enabled"] is False and cfg["viewer"]["running"] is False
    assert isinstance(cfg["viewer"]["port"], int) and cfg["viewer"]["live_path"].startswith("/")
    # limits in clinical degrees from core.clinical
    assert cfg["clinical_norms"]["knee_flexion"] == {"min_deg": 0.0, "max_deg": 135.0}
    assert cfg["hardware_limits"]["hip_flexion"]["max_deg"] >= cfg["clinical_norms"]["hip_flexion"]["max_deg"]
    # controller defaults are the classes' own (the paper's gains for the PD laws)
    assert cfg["controllers"]["cgpd"] == {"Kp": 450.0, "Kd": 50.0}
    assert cfg["controllers"]["idpd"] == {"Kp": 156.25, "Kd": 25.0}
    assert "gamma" in cfg["controllers"]["fuzzy"] and "model" not in cfg["controllers"]["fuzzy"]
    # what each plant's scenario uses instead: CGPD's ankle on the patient plant (core.scenarios), nothing else
    assert cfg["plant_gains"]["patient"]["cgpd"] == {"Kd": [50.0, 50.0, 10.0]}
    assert all(g == {} for p, by in cfg["plant_gains"].items() for c, g in by.items() if (p, c) != ("patient", "cgpd"))
    assert set(cfg["controller_names"]) == {"cgpd", "idpd", "fuzzy"}
    assert "gait" in cfg["exercise_types"] and "mismatch" in cfg["scenarios"]
    assert cfg["speed_limit_deg_s"] > 0


def test_static_pages_are_served(srv: Server) -> None:
    anon = srv.anon()
    r = anon.get("/", follow_redirects=False)
    assert r.status_code in (302, 307) and r.headers["location"].endswith("/static/index.html")
    for page in ("login", "patients", "exercise", "live", "history", "log", "compare"):
        r = anon.get(f"/static/{page}.html")
        assert r.status_code == 200 and "<main" in r.text, page
    assert anon.get("/static/vendor/uplot/uPlot.esm.js").status_code == 200
    assert "MIT" in anon.get("/static/vendor/uplot/LICENSE").text


def test_cookie_login_as_the_dashboard_does(srv: Server) -> None:
    c = httpx.Client(base_url=srv.base, timeout=30)
    r = c.post("/api/v1/auth/token", params={"cookie": "true"}, data={"username": "admin", "password": srv.password})
    assert r.status_code == 200
    assert "httponly" in r.headers["set-cookie"].lower()
    assert c.get("/api/v1/dashboard/config").status_code == 200
    # writes with the cookie need X-Requested-With (what static/js/api.js sends)
    body = {"code": "DASH-1", "leg_side": "left", "body_mass_kg": 60, "height_m": 1.6}
    assert c.post("/api/v1/patients", json=body).status_code == 403
    assert c.post("/api/v1/patients", json=body, headers={"X-Requested-With": "dashboard"}).status_code == 201
    assert c.post("/api/v1/auth/logout", headers={"X-Requested-With": "dashboard"}).status_code == 204
    assert c.get("/api/v1/dashboard/config").status_code == 401


def test_preview_rejection_names_the_field_shown_by_the_exercise_page(srv: Server) -> None:
    p = new_patient(srv.client, knee_flexion_max_deg=90.0)
    ok = srv.client.post("/api/v1/prescriptions/preview", params={"points": 50}, json=hip_rom(p["id"], period_s=8.0))
    assert ok.status_code == 200
    d = ok.json()
    assert len(d["t"]) == len(d["hip_flexion_deg"]) == 50 and max(d["hip_flexion_deg"]) <= 40.0 + 1e-6
    fast = srv.client.post("/api/v1/prescriptions/preview", json=hip_rom(p["id"], period_s=0.5))
    assert fast.status_code == 422
    assert fast.json()["detail"][0]["loc"] == ["body", "period_s"]
    knee = {
        "patient_id": p["id"],
        "exercise_type": "knee_rom",
        "knee_flexion_min_deg": 0,
        "knee_flexion_max_deg": 100,
        "period_s": 8,
        "repetitions": 1,
    }
    r = srv.client.post("/api/v1/prescriptions/preview", json=knee)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "knee_flexion_max_deg"]
    assert "assessed limit" in r.json()["detail"][0]["msg"]
