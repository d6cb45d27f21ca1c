"""The 3D view as a therapist needs it (issue 18, item 9), through the real service and a headless viser client:
a left leg is seen from the patient's left side and says so, the state shown is the session's (completed,
ended by the therapist) and does not stay "running" after the end, and the three controllers have one
palette in the viewer, the dashboard's configuration and the figures."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from app import vocabulary
from tests.support.service import free_port, new_patient, new_session, wait_state
from tests.support.viewer_probe import ViserProbe


def _camera_y(p: ViserProbe) -> float:
    pos = [m["position"] for _, m in p.messages if m.get("type") == "SetCameraPositionMessage"]
    return float(pos[-1][1])


def _status(p: ViserProbe) -> str:
    return next((t for t in p.texts() if "state **" in t), "")


def test_left_leg_side_and_session_state(make_server) -> None:
    port = free_port()
    srv = make_server(viewer=True, viewer_port=port)
    c = srv.client
    seen = {}
    for side in ("left", "right"):
        pid = new_patient(c, leg_side=side)["id"]
        sid = new_session(c, patient_id=pid, period_s=2.0, repetitions=1)["id"]
        assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
        with ViserProbe(f"http://127.0.0.1:{port}", url_params={"session": str(sid)}) as p:
            assert p.wait_for(lambda s: f"**{side} leg**, seen from the patient's {side} side" in _status(s), 20)
            assert p.wait_for(
                lambda s: (
                    (s.node("/session/side") or {})
                    .get("props", {})
                    .get("text", "")
                    .startswith(f"{side.capitalize()} leg, seen from the patient's {side}")
                ),
                10,
            )
            # the camera looks at the leg from the patient's side of it: mirrored across the leg's plane (y = 0)
            assert p.wait_for(lambda s: (_camera_y(s) > 0.5) == (side == "left"), 5)
            seen[side] = _camera_y(p)
            assert p.wait_for(lambda s: "state **running**" in _status(s), 10)
            # the session completes: the view says so within a moment, and keeps saying so
            wait_state(c, sid, ("completed",), timeout=30)
            assert p.wait_for(lambda s: "state **completed**" in _status(s), 5), _status(p)
            time.sleep(1.0)
            assert "state **completed**" in _status(p)
    assert seen["left"] > 0.5 and seen["right"] < -0.5 and seen["left"] == pytest.approx(-seen["right"])
    # a therapist's controlled stop
    sid = new_session(c, patient_id=pid, period_s=4.0, repetitions=10)["id"]
    assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    with ViserProbe(f"http://127.0.0.1:{port}", url_params={"session": str(sid)}) as p:
        assert p.wait_for(lambda s: "state **running**" in _status(s), 20)
        assert c.post(f"/api/v1/sessions/{sid}/stop", json={"reason": "viewer test"}).status_code == 200
        assert p.wait_for(lambda s: "state **ended by the therapist**" in _status(s), 10), _status(p)


def test_one_palette_for_viewer_dashboard_and_figures(make_server, tmp_path: Path) -> None:
    port = free_port()
    srv = make_server(viewer=True, viewer_port=port)
    cfg = srv.client.get("/api/v1/dashboard/config").json()["vocabulary"]
    assert cfg["controller_colours"] == vocabulary.CONTROLLER_COLOURS
    assert cfg["controller_labels"]["fuzzy"] == "Adaptive fuzzy" and cfg["joint_colours"]["knee"] == "#d62728"
    with ViserProbe(f"http://127.0.0.1:{port}", url_params={"view": "comparison"}) as p:
        thigh = {n: f"/cmp/{n}/leg/hip/thigh" for n in vocabulary.CONTROLLERS}
        assert p.wait_for(lambda s: all(t in s.scene for t in thigh.values()), 20)
        for n, node in thigh.items():
            assert tuple(p.node(node)["props"]["color"]) == vocabulary.rgb(cfg["controller_colours"][n]), n
    # the figures draw each controller in its colour
    import matplotlib.image as mpimg

    from app.cli import figures
    from core.control import make_controller
    from core.simulate import simulate
    from core.trajectory import Sine

    runs = [simulate(make_controller(n), Sine([0.3, 0.0, 0.0]), 0.5) for n in vocabulary.CONTROLLERS]
    png = figures.comparison(runs, "palette", tmp_path / "cmp.png")
    img = (mpimg.imread(png)[..., :3] * 255).round()
    for n in vocabulary.CONTROLLERS:
        want = np.array(vocabulary.rgb(vocabulary.CONTROLLER_COLOURS[n]))
        assert (np.abs(img - want).max(axis=-1) < 8).sum() > 200, n
