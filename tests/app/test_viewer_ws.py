"""The viewer through viser's own websocket protocol, without a browser.

A real viser server (``app.viewer.server.Viewer``) is fed by a real
:class:`app.live.bus.StateBus`; :class:`tests.support.viewer_probe.ViserProbe` connects as a
browser would and keeps what it was sent. The tests publish *known* states and
check scene node names, the poses the client would render, labels, colours,
the safety panel, the plots and their update rates.
"""

from __future__ import annotations

import threading
import time
from typing import Any, Iterator

import numpy as np
import pytest

from app.live.bus import StateBus
from app.live.messages import problems
from app.viewer.geometry import LegGeometry, chain_positions, joint_wxyz
from tests.support.viewer_probe import ViserProbe
from app.viewer.scene import RED
from app.viewer.server import Viewer
from core.clinical import joint_to_clinical_deg
from core.dynamics import LegDynamics
from core.params import LegParams
from core.plant import Patient

PATIENT = {"code": "P-VIEW", "leg_side": "right", "body_mass_kg": 92.0, "height_m": 1.88}
INFO = {"patient": PATIENT, "plant": "ideal", "controller": "cgpd", "exercise_type": "hip_rom"}


def state(sid: int, t: float, q: Any, q_ref: Any | None = None, **kw: Any) -> dict[str, Any]:
    """A runner's state message (of the bus's schema, app.live.messages)."""
    q = np.asarray(q, dtype=float)
    qr = np.asarray(q if q_ref is None else q_ref, dtype=float)
    msg = {
        "type": "state",
        "session_id": sid,
        "t": t,
        "wall": time.time(),
        "state": "running",
        "q": q.tolist(),
        "qd": [0.0, 0.0, 0.0],
        "q_ref": qr.tolist(),
        "tau": [10.0, 2.0, 0.1],
        "error": (qr - q).tolist(),
        "clinical_deg": joint_to_clinical_deg(q).tolist(),
        "clinical_ref_deg": joint_to_clinical_deg(qr).tolist(),
        "repetitions": 0,
        "cycles": 3,
        "exercise_t": t,
        "lag_s": 0.001,
        "tripped": False,
        "estop": False,
        **kw,
    }
    assert not problems(msg), problems(msg)
    return msg


def moving(t: float) -> np.ndarray:
    return np.array([0.4 + 0.3 * np.sin(2 * t), -0.5 - 0.2 * np.sin(t), np.pi / 2 + 0.1 * np.cos(t)])


class Publisher:
    """Publishes ``moving(t)`` for a session at ``hz``, like a runner (one state per tick);
    simulated time runs ``speed`` times faster than the wall clock (to fill a 10 s window quickly)."""

    def __init__(self, bus: StateBus, sid: int, hz: float = 50.0, speed: float = 1.0) -> None:
        self.bus, self.sid, self.hz, self.speed = bus, sid, hz, speed
        self.stop = threading.Event()
        self.t = 0.0
        self.publish_times: list[float] = []
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self.stop.is_set():
            k += 1
            self.t = self.speed * k / self.hz
            a = time.perf_counter()
            self.bus.publish(state(self.sid, self.t, moving(self.t), moving(self.t) + 0.01))
            self.publish_times.append(time.perf_counter() - a)
            delay = t0 + k / self.hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def __enter__(self) -> "Publisher":
        self.thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop.set()
        self.thread.join(5)


@pytest.fixture(scope="module")
def bus() -> StateBus:
    return StateBus()


@pytest.fixture(scope="module")
def viewer(bus: StateBus) -> Iterator[Viewer]:
    v = Viewer(host="127.0.0.1", port=0, bus=bus, comparison=True).start()
    v.engine.warm()
    yield v
    v.stop()


def created(bus: StateBus, sid: int, q: Any, **info: Any) -> None:
    msg = {"type": "session", "action": "created", "session_id": sid, **INFO, **info}
    assert not problems(msg), problems(msg)
    bus.publish(msg)
    bus.publish(state(sid, 0.0, q))


def wxyz_close(a: Any, b: Any, tol: float = 1e-9) -> bool:
    return a is not None and (np.allclose(a, b, atol=tol) or np.allclose(a, -np.asarray(b), atol=tol))


def test_session_scene_names_pose_labels_and_scale(viewer: Viewer, bus: StateBus) -> None:
    q = np.array([0.5, -0.8, np.pi / 2 + 0.2])
    created(bus, 11, q)
    with ViserProbe(viewer.url, url_params={"session": "11"}) as p:
        hip = "/session/leg/hip"
        knee, ankle = hip + "/knee", hip + "/knee/ankle"
        assert p.wait_for(lambda s: wxyz_close(s.scene.get(ankle, {}).get("wxyz"), joint_wxyz(q[2])), 15)
        names = set(p.names())
        for n in (
            "/env/bed",
            "/env/floor",
            "/session/leg/hip_frame",
            "/session/leg/trunk",
            hip + "/thigh",
            hip + "/thigh/s0",
            hip + "/thigh/s1",
            hip + "/joint",
            knee + "/shank",
            ankle + "/foot",
            ankle + "/foot/s1",
            "/session/ghost/hip/knee/ankle/foot",
            "/session/leg/labels/hip",
            "/session/leg/labels/knee",
            "/session/leg/labels/ankle",
        ):
            assert n in names, n
        assert p.node(hip)["type"] == "FrameMessage" and p.node(hip + "/thigh")["type"] == "CylinderMessage"
        assert p.node(hip + "/thigh/s0")["type"] == "IcosphereMessage"
        # the pose the browser renders: compose the chain of frames it was sent
        wx = [p.node(n)["wxyz"] for n in (hip, knee, ankle)]
        lengths = [
            p.node(knee)["position"][0],
            p.node(ankle)["position"][0],
            p.node(ankle + "/foot")["props"]["height"],
        ]
        np.testing.assert_allclose(lengths, LegParams().lengths)
        pts = chain_positions(np.array(lengths), wx)
        want = LegDynamics(LegParams()).joint_positions(q)
        np.testing.assert_allclose(pts[:, [0, 2]], want, atol=1e-9)
        # drawn to scale: limb radii from this patient's anthropometry
        geo = LegGeometry.from_params(LegParams(), Patient(92.0, 1.88))
        assert p.node(hip + "/thigh")["props"]["radius"] == pytest.approx(geo.radii[0])
        assert p.node(ankle + "/foot")["props"]["radius"] == pytest.approx(geo.radii[2])
        # clinical labels
        assert p.wait_for(
            lambda s: "Knee flexion" in str(s.scene["/session/leg/labels/knee"].get("props", {}).get("text")), 5
        )
        assert p.node("/session/leg/labels/hip")["props"]["text"] == f"Hip flexion {np.degrees(0.5):.1f}°"
        assert p.node("/session/leg/labels/knee")["props"]["text"] == f"Knee flexion {np.degrees(0.8):.1f}°"
        assert p.node("/session/leg/labels/ankle")["props"]["text"] == f"Ankle dorsiflexion {np.degrees(0.2):.1f}°"
        # the ghost is translucent
        assert p.node("/session/ghost/hip/thigh")["props"]["opacity"] < 0.5
        # the status panel names the patient and the controller
        assert p.wait_for(lambda s: any("P-VIEW" in t and "CGPD" in t for t in s.texts()), 5)


def test_reference_ghost_follows_q_ref(viewer: Viewer, bus: StateBus) -> None:
    q, qr = np.array([0.2, -0.3, 1.4]), np.array([0.6, -0.9, 1.7])
    created(bus, 12, q)
    bus.publish(state(12, 0.1, q, qr))
    with ViserProbe(viewer.url, url_params={"session": "12"}) as p:
        assert p.wait_for(
            lambda s: wxyz_close(s.scene.get("/session/ghost/hip/knee", {}).get("wxyz"), joint_wxyz(qr[1])), 15
        )
        assert wxyz_close(p.node("/session/leg/hip/knee")["wxyz"], joint_wxyz(q[1]))
        assert wxyz_close(p.node("/session/ghost/hip")["wxyz"], joint_wxyz(qr[0]))


def test_safety_trip_turns_the_leg_red_and_shows_the_cause(viewer: Viewer, bus: StateBus) -> None:
    q = np.array([0.3, -0.4, 1.5])
    created(bus, 13, q)
    with ViserProbe(viewer.url, url_params={"session": "13"}) as p:
        thigh = "/session/leg/hip/thigh"
        assert p.wait_for(lambda s: thigh in s.scene, 15)
        assert tuple(p.node(thigh)["props"]["color"]) != RED
        bus.publish(
            {
                "type": "event",
                "session_id": 13,
                "kind": "safety",
                "cause": "tracking_error",
                "message": "tracking error 16.2 deg on the hip exceeds 15 deg",
                "t": 1.25,
                "data": {},
            }
        )
        bus.publish(state(13, 1.26, q, tripped=True, state="stopping"))
        assert p.wait_for(lambda s: tuple(s.scene[thigh].get("props", {}).get("color", ())) == RED, 5)
        for part in ("/session/leg/hip/knee/shank", "/session/leg/hip/knee/ankle/foot/s1"):
            assert tuple(p.node(part)["props"]["color"]) == RED
        assert tuple(p.node("/session/ghost/hip/thigh")["props"]["color"]) != RED

        assert p.wait_for(lambda s: any("SAFETY TRIP" in t and "tracking error" in t for t in s.texts()), 5)


def test_plots_and_scene_update_rates_and_late_joiner(viewer: Viewer, bus: StateBus) -> None:
    created(bus, 14, moving(0.0))
    with Publisher(bus, 14, hz=50.0, speed=3.0):
        time.sleep(1.5)  # history builds up before this viewer joins
        with ViserProbe(viewer.url, url_params={"session": "14"}) as p:
            assert p.wait_for(lambda s: s.gui_by_label("Joint angle vs reference") is not None, 15)
            uuid, plot = p.gui_by_label("Joint angle vs reference")
            # a late joiner gets the history at once: > 1 s of samples in the first data it sees
            assert p.wait_for(
                lambda s: (
                    s.gui[uuid].get("props", {}).get("data") is not None and len(s.gui[uuid]["props"]["data"][0]) > 1
                ),
                5,
            )
            first = p.gui[uuid]["props"]["data"][0]
            assert first[-1] - first[0] > 3.0
            time.sleep(0.3)
            n0 = p.gui[uuid]["updates"]
            hip_updates0 = p.counts.get("SetOrientationMessage", 0)
            t0 = time.monotonic()
            time.sleep(3.0)
            dt = time.monotonic() - t0
            plot_hz = (p.gui[uuid]["updates"] - n0) / dt
            scene_hz = (p.counts.get("SetOrientationMessage", 0) - hip_updates0) / 6 / dt  # 6 frames per pose
            data = p.gui[uuid]["props"]["data"]
            assert len(data) == 7  # t + 3 joints x (angle, reference)
            assert 9.0 < data[0][-1] - data[0][0] <= 10.0 + 1e-6  # the rolling 10 s window
            # the viewer samples the latest state at 60 Hz: (nearly) every 50 Hz state is in the history
            assert 3.0 / 50 <= np.diff(data[0]).mean() < 1.5 * 3.0 / 50
            # the latest sample is the publisher's (clinical degrees; knee flexion = -theta2)
            t_last = data[0][-1]
            np.testing.assert_allclose(data[3][-1], -np.degrees(moving(t_last)[1]), atol=1e-6)
        assert plot_hz >= 20.0, plot_hz
        assert scene_hz >= 30.0, scene_hz  # (nearly) every 50 Hz state reaches the scene
        # That publishing never waits for a viewer is a property of the bus (tests/app/test_api_telemetry.py
        # stalls a subscriber); its timing is measured in bench/viewer_pace.py, not asserted here.


def test_two_viewers_watch_different_sessions_and_one_switches(viewer: Viewer, bus: StateBus) -> None:
    qa, qb = np.array([0.1, -0.2, 1.5]), np.array([0.9, -1.1, 1.2])
    created(bus, 21, qa)
    created(bus, 22, qb)
    with (
        ViserProbe(viewer.url, url_params={"session": "21"}) as a,
        ViserProbe(viewer.url, url_params={"session": "22"}) as b,
        ViserProbe(viewer.url, url_params={"session": "22"}) as c,
    ):
        hip = "/session/leg/hip"
        assert a.wait_for(lambda s: wxyz_close(s.scene.get(hip, {}).get("wxyz"), joint_wxyz(qa[0])), 15)
        assert b.wait_for(lambda s: wxyz_close(s.scene.get(hip, {}).get("wxyz"), joint_wxyz(qb[0])), 15)
        assert c.wait_for(lambda s: wxyz_close(s.scene.get(hip, {}).get("wxyz"), joint_wxyz(qb[0])), 15)
        # the View selector lists both sessions and the comparison
        uuid, sel = a.gui_by_label("View")
        opts = a.gui[uuid]["props"].get("options")
        assert any("Session 21" in o for o in opts) and any("Session 22" in o for o in opts)
        assert any("comparison" in o.lower() for o in opts)
        # viewer a switches to session 22 from its own selector; b and c are unaffected
        target = next(o for o in opts if o.startswith("Session 22"))
        a.set_gui(uuid, value=target)
        assert a.wait_for(lambda s: wxyz_close(s.scene.get(hip, {}).get("wxyz"), joint_wxyz(qb[0])), 10)
        assert b.node(hip) is not None and wxyz_close(b.node(hip)["wxyz"], joint_wxyz(qb[0]))


def test_comparison_view_three_legs_and_its_controls(viewer: Viewer) -> None:
    e = viewer.engine
    with ViserProbe(viewer.url, url_params={"view": "comparison"}) as p:
        legs = [f"/cmp/{n}/leg/hip/thigh" for n in ("cgpd", "idpd", "fuzzy")]
        assert p.wait_for(lambda s: all(n in s.scene for n in legs) and "/cmp/fuzzy/name" in s.scene, 15)
        colors = {tuple(p.node(n)["props"]["color"]) for n in legs}
        assert len(colors) == 3
        ys = [p.node(f"/cmp/{n}")["position"][1] for n in ("cgpd", "idpd", "fuzzy")]
        assert ys[0] < ys[1] < ys[2]  # side by side
        assert {p.node(f"/cmp/{n}/name")["props"]["text"] for n in ("cgpd", "idpd", "fuzzy")} == {
            "CGPD",
            "IDPD",
            "Fuzzy",
        }
        for title in ("Hip angle vs reference", "Hip tracking error", "Hip torque"):
            assert p.wait_for(lambda s: s.gui_by_label(title) is not None, 10)
        # the engine runs while someone watches, and the three legs move in step
        assert p.wait_for(lambda s: e.t > 0.5, 10)
        uuid, _ = p.gui_by_label("Hip tracking error")
        assert p.wait_for(lambda s: len(s.gui[uuid].get("props", {}).get("data", [[]])[0]) > 10, 5)
        assert len(p.gui[uuid]["props"]["data"]) == 4  # t + one series per controller
        with e.lock:  # stepping holds it: read between two advances, not during one
            assert len({sim.t for sim in e.sims.values()}) == 1
        # the metrics table
        assert p.wait_for(lambda s: any("ISE" in t and "Fuzzy" in t and "RMS" in t for t in s.texts()), 5)
        # a torque pulse on all three at once
        n_log = len(e.log)
        p.click("Apply torque pulse")
        assert p.wait_for(lambda s: len(e.log) > n_log, 5)
        starts = {sim.plant.disturbances[-1].start for sim in e.sims.values()}
        assert len(starts) == 1
        # pause, then resume
        p.click("Pause")
        assert p.wait_for(lambda s: e.paused, 5)
        t_paused = e.t
        time.sleep(0.3)
        assert e.t == t_paused
        uuid_pause = next(u for u, g in p.guis("GuiButtonMessage") if g["props"].get("label") in ("Pause", "Resume"))
        assert p.wait_for(lambda s: s.gui[uuid_pause].get("props", {}).get("label") == "Resume", 5)
        p.set_gui(uuid_pause, value=True)
        assert p.wait_for(lambda s: not e.paused, 5)
        # choose another scenario from the GUI: the engine restarts on it
        uuid_sc, _ = p.gui_by_label("Scenario")
        p.set_gui(uuid_sc, value="mismatch")
        assert p.wait_for(lambda s: e.scenario_key == "mismatch", 10)
        # unstable gains are refused with the stability check's reason, the old gains stay
        uuid_kd, _ = p.gui_by_label("CGPD Kd")
        p.set_gui(uuid_kd, value=5000.0)
        p.click("Apply gains and restart")
        assert p.wait_for(lambda s: "stability check" in e.message, 15)
        assert e.gains["cgpd"]["Kd"] == 50.0
        assert p.wait_for(lambda s: s.gui[uuid_kd].get("value") == 50.0, 5)  # the GUI shows what runs
        p.click("Reset")
        assert p.wait_for(lambda s: e.message == "reset", 5)
    e.configure(scenario="ideal")


def test_comparison_controls_arrive_whole_and_only_a_persons_change_acts(viewer: Viewer) -> None:
    """A tab sees the view's controls in one batch, once their callbacks exist: a choice made as soon as the first
    control shows is acted on (CI once lost one made while the view was still being built). The echo of the
    server's own assignment changes nothing; a person's change always acts, whatever the server does meanwhile."""
    e = viewer.engine
    with ViserProbe(viewer.url, url_params={"view": "comparison"}) as p:
        assert p.wait_for(lambda s: s.gui_by_label("Compare") is not None, 15)
        labels = (
            "Compare",
            "Exercise",
            "Scenario",
            "Pause",
            "Apply torque pulse",
            "Apply gains and restart",
            "Paper defaults",
            "Hip torque",
        )
        assert all(p.gui_by_label(lab) is not None for lab in labels), "the view's controls came in pieces"
        assert len({p.gui_by_label(lab)[1]["frame"] for lab in labels}) == 1
        ctx = next(c for c in viewer.clients.values() if c.view_key == "comparison")
        view = ctx.view
        assert view is not None
        # the server assigns a control's value (as when it shows another viewer's change): nothing restarts
        version = e.config_version
        with ctx.lock:
            view.dd_sc.value = "mismatch"
        time.sleep(0.3)
        assert e.scenario_key == "ideal" and e.config_version == version
        # a person's choice acts even while the server shows a configuration on another thread (a flag around that
        # once swallowed it)
        stop = threading.Event()

        def show() -> None:
            # until the choice acted: after it the view is rebuilt, and the old one must not draw again
            while not stop.is_set() and e.compare != "modes":
                try:
                    view._sync_gui(e.snapshot())
                except Exception:  # noqa: BLE001 - the view was rebuilt for the new choice: done
                    return

        t = threading.Thread(target=show, daemon=True)
        t.start()
        try:
            uuid, _ = p.gui_by_label("Compare")
            p.set_gui(uuid, value=next(o for o in p.gui[uuid]["props"]["options"] if "modes" in o.lower()))
            assert p.wait_for(lambda s: e.compare == "modes", 20)
        finally:
            stop.set()
            t.join(5)
    e.configure(compare="controllers", scenario="ideal")


def therapy(interaction: list[float], patient: list[float], **kw: Any) -> dict[str, Any]:
    """The fields a therapy-mode runner adds to its state messages (app.live.runner)."""
    return {
        "interaction_nm": interaction,
        "patient_nm": patient,
        "patient_capacity_nm": [96.0, 88.0, 32.0],
        "guidance_pct": 62.0,
        "participation_pct": 37.4,
        "status": {"therapy_mode": "assist_as_needed", "guidance_pct": 62.0},
        **kw,
    }


def test_therapy_mode_draws_the_torques_at_the_joints_and_the_patients_effort(viewer: Viewer, bus: StateBus) -> None:
    from app.viewer.geometry import TORQUE_SWEEP
    from app.vocabulary import TORQUE_COLOURS, rgb
    from core.active_patient import NORMATIVE_MAX_TORQUE

    q = np.array([0.5, -0.8, np.pi / 2 + 0.2])
    created(bus, 17, q, mode="assist_as_needed")
    inter, pat = [30.0, -22.0, 0.01], [-12.0, 8.5, 1.5]
    bus.publish(state(17, 0.1, q, **therapy(inter, pat)))
    with ViserProbe(viewer.url, url_params={"session": "17"}) as p:
        root = "/session/leg/torque"

        def drawn(s: ViserProbe, name: str) -> bool:  # more than the placeholder segment it is created with
            pts = s.scene.get(name, {}).get("props", {}).get("points")
            return pts is not None and np.asarray(pts).size > 6

        assert p.wait_for(
            lambda s: all(
                drawn(s, f"{root}/{k}/{j}")
                for k, j in (("interaction", "hip"), ("interaction", "knee"), ("patient", "ankle"))
            ),
            15,
        )
        joints = LegDynamics(LegParams()).joint_positions(q)[:3]
        for kind, values in (("interaction", inter), ("patient", pat)):
            for i, j in enumerate(("hip", "knee", "ankle")):
                node = p.node(f"{root}/{kind}/{j}")
                assert tuple(node["props"]["colors"].reshape(-1, 3)[0]) == rgb(TORQUE_COLOURS[kind])
                if abs(values[i]) / NORMATIVE_MAX_TORQUE[i] < 0.02:
                    assert node.get("visible") is False
                    continue
                pts = np.asarray(node["props"]["points"], dtype=float).reshape(-1, 2, 3)
                arc = np.vstack([pts[:, 0], pts[-1:, 1]])
                # around the joint the browser draws (model x-y is world x-z), in front of the leg
                rel = arc[:, [0, 2]] - joints[i]
                assert np.ptp(np.linalg.norm(rel, axis=1)) < 1e-6  # (sent as float32)
                assert np.all(arc[:, 1] < 0)  # a right leg: towards the camera at -y
                phi = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
                assert phi[-1] - phi[0] == pytest.approx(values[i] / NORMATIVE_MAX_TORQUE[i] * TORQUE_SWEEP, abs=1e-5)
        # the status panel: mode, guidance, participation, the patient's torque and its share of his capacity
        want = (
            "Patient's effort",
            "Assist as needed",
            "guidance 62 %",
            "participation 37 %",
            "| hip | -12.0 | 12 % | 30.0 |",
        )
        assert p.wait_for(lambda s: any(all(w in t for w in want) for t in s.texts()), 5), p.texts()
        # the mode moves the leg, not the passive motion's controller: the panel names the mode
        assert any("assist as needed mode" in t for t in p.texts()) and not any("controller" in t for t in p.texts())
        # a passive session's messages carry no interaction: no arcs, no effort table
        assert p.node(f"{root}/interaction/hip").get("visible") is True
        bus.publish(state(17, 0.2, q))
        assert p.wait_for(lambda s: s.scene[f"{root}/interaction/hip"].get("visible") is False, 5)
        assert p.wait_for(lambda s: not any("Patient's effort" in t for t in s.texts()), 5)


def test_comparison_view_runs_three_therapy_modes_side_by_side(viewer: Viewer) -> None:
    from app.viewer.comparison import MODE_LANES
    from app.vocabulary import MODE_COLOURS, MODE_LABELS, rgb

    e = viewer.engine
    e.warm(modes=True)
    try:
        with ViserProbe(viewer.url, url_params={"view": "comparison"}) as p:
            assert p.wait_for(lambda s: s.gui_by_label("Compare") is not None, 15)
            uuid, _ = p.gui_by_label("Compare")
            p.set_gui(uuid, value=next(o for o in p.gui[uuid]["props"]["options"] if "modes" in o.lower()))
            legs = [f"/cmp/{m}/leg/hip/thigh" for m in MODE_LANES]
            assert p.wait_for(lambda s: all(n in s.scene for n in legs), 20)
            assert e.compare == "modes" and e.scenario_key == "patient"
            assert {p.node(f"/cmp/{m}/name")["props"]["text"] for m in MODE_LANES} == {
                MODE_LABELS[m] for m in MODE_LANES
            }
            assert {m: tuple(p.node(f"/cmp/{m}/leg/hip/thigh")["props"]["color"]) for m in MODE_LANES} == {
                m: rgb(MODE_COLOURS[m]) for m in MODE_LANES
            }
            ys = [p.node(f"/cmp/{m}")["position"][1] for m in MODE_LANES]
            assert ys[0] < ys[1] < ys[2]
            # the modes move in step, with the robot's torque on each leg drawn at its hip
            assert p.wait_for(lambda s: e.t > 0.5, 15)
            with e.lock:  # stepping holds it: read between two advances, not during one
                assert len({sim.t for sim in e.sims.values()}) == 1
            arc = "/cmp/active_assist/leg/torque/interaction/hip"
            assert p.wait_for(
                lambda s: np.asarray(s.scene.get(arc, {}).get("props", {}).get("points", [])).size > 6, 10
            )
            assert p.wait_for(
                lambda s: any("participation" in t and "Resistive" in t and "Assist as needed" in t for t in s.texts()),
                10,
            ), p.texts()
            # the patient's strength from the GUI restarts the three with him
            uuid_s, _ = p.gui_by_label("Patient strength [%]")
            p.set_gui(uuid_s, value=30.0)
            p.click("Apply strength and restart")
            assert p.wait_for(lambda s: e.strength_pct == 30.0, 10)
            assert all(sim.patient.strength_pct == 30.0 for sim in e.sims.values())
            # and back to the controllers
            uuid, _ = p.gui_by_label("Compare")
            p.set_gui(uuid, value=next(o for o in p.gui[uuid]["props"]["options"] if "controllers" in o.lower()))
            assert p.wait_for(lambda s: "/cmp/cgpd/leg/hip/thigh" in s.scene and e.compare == "controllers", 20)
    finally:
        e.configure(compare="controllers", scenario="ideal", strength_pct=60.0)
