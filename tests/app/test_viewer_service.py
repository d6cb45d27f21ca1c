"""The viewer inside the real service: started by the lifespan hook, fed by a real session runner."""

from __future__ import annotations

import time

import numpy as np

from app.viewer.geometry import LegGeometry, chain_positions
from tests.support.viewer_probe import ViserProbe
from app.viewer.scene import RED
from tests.support.service import free_port, new_patient, new_session, wait_state
from core.dynamics import LegDynamics
from core.params import LegParams
from core.plant import Patient


def test_a_live_session_in_the_viewer(make_server) -> None:
    port = free_port()
    srv = make_server(viewer=True, viewer_port=port)
    handle = srv.app.state.viewer
    assert handle is not None and handle.port == port
    assert handle.viewer.host == "127.0.0.1"  # loopback only, whatever the API binds to
    c = srv.client
    pid = new_patient(c, body_mass_kg=60.0, height_m=1.62)["id"]
    sid = new_session(c, patient_id=pid, period_s=2.0, repetitions=3)["id"]
    assert c.post(f"/api/v1/sessions/{sid}/start").status_code == 200
    with ViserProbe(f"http://127.0.0.1:{port}", url_params={"session": str(sid)}) as p:
        hip = "/session/leg/hip"
        assert p.wait_for(lambda s: s.gui_by_label("Joint angle vs reference") is not None and hip in s.scene, 20)
        uuid, _ = p.gui_by_label("Joint angle vs reference")
        time.sleep(2.0)
        n0, t0 = p.gui[uuid]["updates"], time.monotonic()
        time.sleep(2.0)
        plot_hz = (p.gui[uuid]["updates"] - n0) / (time.monotonic() - t0)
        # drawn for this patient
        geo = LegGeometry.from_params(LegParams(), Patient(60.0, 1.62))
        assert p.node(hip + "/thigh")["props"]["radius"] == np.float64(geo.radii[0])
        # the pose shown is the runner's latest state, to within one runner tick of motion
        live = srv.last_state(sid)
        wx = [p.node(n)["wxyz"] for n in (hip, hip + "/knee", hip + "/knee/ankle")]
        shown = chain_positions(np.array(LegParams().lengths), wx)[:, [0, 2]]
        want = LegDynamics(LegParams()).joint_positions(np.array(live["q"]))
        assert np.abs(shown - want).max() < 0.03
        data = p.gui[uuid]["props"]["data"]
        assert data[0][-1] - data[0][0] > 3.0 and len(data) == 7
        # the hip ROM exercise (0-40 deg): the plotted reference sweeps it, the angle follows within the
        # service's tracking-error limit (15 deg)
        assert 35.0 < np.nanmax(data[2]) < 41.0 and np.nanmax(np.abs(data[1] - data[2])) < 15.0
        # an emergency stop is a safety trip: the leg turns red and the panel names the cause
        assert c.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "viewer test"}).status_code == 200
        assert p.wait_for(lambda s: tuple(s.scene[hip + "/thigh"].get("props", {}).get("color", ())) == RED, 10)
        assert p.wait_for(lambda s: any("SAFETY TRIP" in t and "emergency" in t.lower() for t in s.texts()), 10)
    assert plot_hz >= 20.0, plot_hz
    wait_state(c, sid, ("aborted", "stopped"), timeout=20)
