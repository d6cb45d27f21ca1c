"""What one browser tab shows: the live session view, the comparison view, or an idle view.

A view draws into one client's scene and GUI (``client.scene`` /
``client.gui``; every viewer has its own copy, so two therapists can watch
different sessions) and is refreshed by the render thread with
:meth:`View.render`, inside ``client.atomic()`` so a frame's updates reach the
browser together. Node names (the tests rely on them)::

    /env/...                      bed, base plate, floor
    /session/leg/...              the live leg (see scene.LegNode), /session/leg/hip_frame
    /session/ghost/...            the reference pose, translucent
    /session/leg/labels/hip|knee|ankle   clinical angles
    /session/leg/torque/<interaction|patient>/<joint>   torque arcs (therapy modes; scene.TorqueArcs)
    /cmp/<lane>/leg/...           the comparison legs (lane: cgpd|idpd|fuzzy, or the modes of
                                  comparison.MODE_LANES), /cmp/<lane>/ghost/..., /cmp/<lane>/name,
                                  /cmp/<lane>/leg/torque/... (modes)
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from app.viewer import comparison as cmpmod
from app.viewer.geometry import LegGeometry
from app.viewer.plots import JOINT_COLORS, JOINT_LABELS, Plot, series
from app.viewer.scene import GHOST, LegNode, TorqueArcs, add_environment
from app.viewer.session import SessionFeed
from app.viewer.text import html, md
from app.vocabulary import (
    CLINICAL_LABELS,
    rgb,
    CONTROLLER_LABELS,
    EXERCISE_LABELS,
    JOINTS,
    MODE_LABELS,
    PLANT_LABELS,
    TORQUE_COLOURS,
    TORQUE_LABELS,
)
from core.clinical import joint_to_clinical_deg
from core.params import LegParams

if TYPE_CHECKING:
    import viser

LEG_COLOR = (222, 184, 150)


def made_by_person(event: viser.GuiEvent) -> bool:
    """Whether a GUI callback's event is a person's change in a browser, not the echo of the server's own
    assignment: viser calls the callbacks of a value the server assigns synchronously, with no client. (A flag
    set around the server's assignments would also swallow a person's change arriving meanwhile on the
    websocket's thread.)"""
    return event.client_id is not None


class View(ABC):
    """Base class: owns the nodes and GUI elements it created, removes them on :meth:`close`."""

    key = "view"

    def __init__(self, client: Any, plot_hz: float) -> None:
        self.client = client
        self.scene = client.scene
        self.gui = client.gui
        self.plot_period = 1.0 / plot_hz
        self._next_plot = 0.0
        self._gui_items: list[Any] = []
        self._scene_roots: list[str] = []
        self.frames = 0

    def _keep(self, handle: Any) -> Any:
        self._gui_items.append(handle)
        return handle

    @abstractmethod
    def render(self, now: float) -> None:
        """Draw what changed since the last frame (each view its own)."""

    def plots_due(self, now: float) -> bool:
        if now >= self._next_plot:
            self._next_plot = max(self._next_plot + self.plot_period, now - self.plot_period)
            return True
        return False

    def close(self) -> None:
        for h in reversed(self._gui_items):
            try:
                h.remove()
            except Exception:  # noqa: BLE001 - the client may be gone
                pass
        self._gui_items.clear()
        for root in self._scene_roots:
            try:
                self.scene.remove_by_name(root)
            except Exception:  # noqa: BLE001
                pass
        self._scene_roots.clear()


class IdleView(View):
    """No live session yet: the empty bed and a note."""

    key = "idle"

    def __init__(self, client: Any, plot_hz: float, *, has_comparison: bool, waiting_for: str | None = None) -> None:
        super().__init__(client, plot_hz)
        add_environment(self.scene, "/env", width=0.9)
        self._scene_roots.append("/env")
        hint = (
            " Choose **Live comparison** above to run CGPD / IDPD / fuzzy, or three therapy modes, side by side."
            if has_comparison
            else ""
        )
        head = (
            f"**Waiting for session {md(waiting_for)}** to send its first state (it is not live in this service yet)."
            if waiting_for
            else "**No live session.**"
        )
        self._keep(
            self.gui.add_markdown(
                head + " A session started from the dashboard appears in the *View* list as soon as it runs." + hint
            )
        )

    def render(self, now: float) -> None:
        self.frames += 1


def _md_status(feed: SessionFeed) -> str:
    m = feed.latest or {}
    p = feed.info.get("patient") or {}
    bits = [f"**{md(feed.label())}**", ""]
    who = []
    if p.get("code"):
        who.append(f"patient {md(p['code'])}")
    if p.get("body_mass_kg"):
        who.append(md(f"{p['body_mass_kg']:g} kg, {p.get('height_m', 0):g} m"))
    if p.get("leg_side"):
        side = md(p["leg_side"])
        who.append(f"**{side} leg**, seen from the patient's {side} side")
    if who:
        bits.append(", ".join(who) + "  ")
    ex = feed.info.get("exercise_type")
    ctl = feed.info.get("controller")
    if ex or ctl:
        plant = feed.info.get("plant")
        mode = feed.info.get("mode")
        who_moves = (
            f"{MODE_LABELS.get(mode, mode).lower()} mode"
            if mode not in (None, "passive")
            else f"controller {CONTROLLER_LABELS.get(ctl, ctl or '?')}"
        )
        bits.append(
            md(
                f"{EXERCISE_LABELS.get(ex, ex or '?')} · {who_moves} · "
                f"{PLANT_LABELS.get(plant, plant or '?').split(':')[0].lower()}"
            )
            + "  "
        )
    t = m.get("exercise_t", m.get("t", 0.0)) or 0.0
    reps = m.get("repetitions", 0)
    cyc = m.get("cycles")
    rep_txt = f"{reps} / {cyc}" if cyc else f"{reps}"
    lag = m.get("lag_s")
    lag_txt = f" · lag {1000 * lag:.0f} ms" if isinstance(lag, (int, float)) else ""
    bits.append(f"state **{md(feed.display_state())}** · t = {t:.1f} s · repetitions {rep_txt}{lag_txt}")
    cd = m.get("clinical_deg") or [None] * 3
    cr = m.get("clinical_ref_deg") or [None] * 3
    rows = ["", "| joint | angle [°] | reference [°] |", "|---|---:|---:|"]
    for name, a, r in zip((v.lower() for v in CLINICAL_LABELS.values()), cd, cr):
        rows.append(f"| {name} | {a:.1f} | {r:.1f} |" if a is not None and r is not None else f"| {name} | -- | -- |")
    return "\n".join(bits + rows + _md_effort(m))


def _num(v: Any) -> float | None:
    """A finite number from a message field, else ``None`` (a message is data, not trusted to be well formed)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if np.isfinite(v) else None


def _three(v: Any) -> list[float | None]:
    return [_num(x) for x in v] if isinstance(v, (list, tuple)) and len(v) == 3 else [None] * 3


def torque_legend_html() -> str:
    """The colours of the torque arcs, named (one line of HTML; the words are the viewer's own)."""
    return " ".join(
        f"<span style='color:{TORQUE_COLOURS[k]}'>&#9679;</span> {html(TORQUE_LABELS[k])}" for k in TorqueArcs.KINDS
    )


def _md_effort(m: dict[str, Any]) -> list[str]:
    """The therapy mode's lines of the status panel: mode, guidance, participation, and per joint the patient's
    voluntary torque, its share of what he can give now (strength x fatigue) and the robot's torque on the leg.
    Empty for a passive session (its messages carry no interaction)."""
    if "interaction_nm" not in m and "patient_nm" not in m:
        return []
    st = m.get("status") if isinstance(m.get("status"), dict) else {}
    mode = st.get("therapy_mode")
    head = [f"mode **{md(MODE_LABELS.get(mode, mode) if isinstance(mode, str) else '?')}**"]
    g, part = _num(m.get("guidance_pct")), _num(m.get("participation_pct"))
    if g is not None and (st.get("guidance_pct") is not None or mode in ("assist_as_needed", "active_assist")):
        head.append(f"guidance {g:.0f} %")
    head.append(f"participation {part:.0f} %" if part is not None else "participation --")
    rows = [
        "",
        "**Patient's effort**  ",
        " · ".join(head),
        "",
        "| joint | patient [N m] | of his capacity | robot on leg [N m] |",
        "|---|---:|---:|---:|",
    ]
    pat, cap, inter = _three(m.get("patient_nm")), _three(m.get("patient_capacity_nm")), _three(m.get("interaction_nm"))
    for j, p, c, r in zip(JOINTS, pat, cap, inter):
        share = f"{100.0 * abs(p) / c:.0f} %" if p is not None and c else "--"
        rows.append(f"| {j} | {'--' if p is None else f'{p:.1f}'} | {share} | {'--' if r is None else f'{r:.1f}'} |")
    return rows


def _md_trip(feed: SessionFeed) -> str:
    tr = feed.trip or {}
    cause = html(str(tr.get("cause") or "unknown").replace("_", " "))
    t = tr.get("t")
    when = f" at t = {t:.2f} s" if isinstance(t, (int, float)) else ""
    return (
        f"<div style='background:#fee2e2;border:2px solid #dc2626;border-radius:6px;padding:6px 8px;"
        f"color:#7f1d1d'><b>SAFETY TRIP{when}: {cause}</b><br>"
        f"{html(tr.get('clinical_message') or tr.get('message') or '')}"
        "</div>"
    )


class SessionView(View):
    """One live session: the leg, its reference ghost, clinical labels, status, safety panel, three plots."""

    key = "session"

    def __init__(self, client: Any, plot_hz: float, feed: SessionFeed) -> None:
        super().__init__(client, plot_hz)
        self.feed = feed
        self._build()

    def _build(self) -> None:
        f = self.feed
        self._info_version = f.info_version
        self._seen = -1
        self._trip_shown = False
        add_environment(self.scene, "/env", width=0.9)
        self._scene_roots += ["/env", "/session"]
        self.scene.add_frame("/session", show_axes=False)
        geo = f.geometry
        self.ghost = LegNode(self.scene, "/session/ghost", geo, color=GHOST, opacity=0.35, markers=False)
        self.leg = LegNode(self.scene, "/session/leg", geo, color=LEG_COLOR, labels=True, hip_axes=True, torso=True)
        # which leg: drawn as seen from that side of the patient (the camera, app.viewer.server), and said so
        # the interaction and the patient's torque at each joint (therapy modes), in front of the leg as seen
        y_off = (1.0 if self.side == "left" else -1.0) * (geo.radii[0] + 0.05)
        self.arcs = TorqueArcs(self.scene, "/session/leg/torque", geo, y_offset=y_off)
        self.scene.add_label(
            "/session/side",
            text=f"{self.side.capitalize()} leg, seen from the patient's {self.side}",
            position=(0.3, 0.0, 0.42),
            font_screen_scale=0.9,
        )
        g = self.gui
        self.md_status = self._keep(g.add_markdown(_md_status(f)))
        self.md_trip = self._keep(g.add_html(_md_trip(f), visible=f.trip is not None))
        self.md_legend = self._keep(
            g.add_html(
                f"<div style='font-size:0.85em'>Arcs at the joints: "
                f"{torque_legend_html()} (length: share of a healthy adult's "
                "maximal torque; the head points where it turns the limb)</div>",
                visible=False,
            )
        )
        cols = []
        for j, c in zip(JOINT_LABELS, JOINT_COLORS):
            cols += [series(j, c), series(f"{j} ref", c, dash=(6, 4), width=1.2)]
        self.p_angle = Plot(g, "Joint angle vs reference", "deg", cols)
        self.p_tau = Plot(g, "Torque", "N m", [series(j, c) for j, c in zip(JOINT_LABELS, JOINT_COLORS)])
        self.p_err = Plot(
            g, "Tracking error e = q_d - q", "deg", [series(j, c) for j, c in zip(JOINT_LABELS, JOINT_COLORS)]
        )
        for p in (self.p_angle, self.p_tau, self.p_err):
            self._keep(p.handle)
        self._plot_version = -1
        self._status_next = 0.0
        self._status_dirty = True

    @property
    def side(self) -> str:
        """The treated leg (``left`` or ``right``): the camera looks at it from that side of the patient."""
        return str((self.feed.info.get("patient") or {}).get("leg_side") or "right")

    def render(self, now: float) -> None:
        f = self.feed
        if f.info_version != self._info_version:  # the patient's leg changed: redraw it to scale
            self.close()
            self._build()
        if self._status_dirty and now >= self._status_next:
            # (also when nothing changed since: the session's last change may have come inside the 0.2 s)
            self._status_next = now + 0.2
            self._status_dirty = False
            self.md_status.content = _md_status(f)
        if f.version == self._seen:
            return
        self._seen = f.version
        self._status_dirty = True
        m = f.latest
        if m is not None:
            self.leg.set_pose(m.get("q") or [0, 0, 0])
            self.ghost.set_pose(m.get("q_ref") or [0, 0, 0])
            self.arcs.set(
                m.get("q") or [0, 0, 0], {"interaction": m.get("interaction_nm"), "patient": m.get("patient_nm")}
            )
            therapy = "interaction_nm" in m
            if self.md_legend.visible != therapy:
                self.md_legend.visible = therapy
            self.frames += 1
        tripped = f.trip is not None or bool((m or {}).get("tripped"))
        self.leg.set_alarm(tripped)
        if tripped and not self._trip_shown:
            self.md_trip.content = _md_trip(f)
            self.md_trip.visible = True
            self._trip_shown = True
        if self.plots_due(now) and f.history.version != self._plot_version:
            self._plot_version = f.history.version
            t, v = f.window()
            deg = np.degrees(v)
            ang = np.empty((v.shape[0], 6))
            ang[:, 0::2] = joint_to_clinical_deg(v[:, 0:3])
            ang[:, 1::2] = joint_to_clinical_deg(v[:, 3:6])
            self.p_angle.set(t, ang)
            self.p_tau.set(t, v[:, 6:9])
            self.p_err.set(t, deg[:, 9:12])


CMP_SPACING = 0.75


COMPARE_OPTIONS = {
    "Controllers: CGPD · IDPD · fuzzy (passive leg)": "controllers",
    "Therapy modes: active assist · assist as needed · resistive": "modes",
}


class ComparisonView(View):
    """Three legs side by side (CGPD, IDPD, fuzzy; or three therapy modes with a patient who takes part), overlay
    plots, live metrics, and the demo's controls."""

    key = "comparison"

    def __init__(
        self, client: Any, plot_hz: float, engine: cmpmod.ComparisonEngine, on_change: Callable[[], None] | None = None
    ) -> None:
        super().__init__(client, plot_hz)
        self.engine = engine
        self.on_change = on_change
        self._seen = -1
        self._cfg_seen = -1
        self._metrics_next = 0.0
        self._plot_version = -1
        self._build_scene()
        self._build_gui()

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        snap = self.engine.snapshot()
        self._lengths = snap["lengths"]
        self._compare = snap["compare"]
        self.lanes: tuple[str, ...] = tuple(snap["lanes"])
        self.labels: dict[str, str] = dict(snap["labels"])
        self.css: dict[str, str] = dict(snap["css"])
        geo = LegGeometry.from_params(LegParams(lengths=self._lengths))
        n = len(self.lanes)
        add_environment(self.scene, "/env", width=n * CMP_SPACING + 0.2)
        self._scene_roots += ["/env", "/cmp"]
        self.scene.add_frame("/cmp", show_axes=False)
        self.legs: dict[str, LegNode] = {}
        self.ghosts: dict[str, LegNode] = {}
        self.name_labels: dict[str, Any] = {}
        self.arcs: dict[str, TorqueArcs] = {}
        for k, name in enumerate(self.lanes):
            y = (k - (n - 1) / 2) * CMP_SPACING
            self.scene.add_frame(f"/cmp/{name}", show_axes=False, position=(0.0, y, 0.0))
            self.ghosts[name] = LegNode(self.scene, f"/cmp/{name}/ghost", geo, color=GHOST, opacity=0.35, markers=False)
            self.legs[name] = LegNode(
                self.scene, f"/cmp/{name}/leg", geo, color=rgb(self.css[name]), hip_axes=(k == 0), torso=True
            )
            self.name_labels[name] = self.scene.add_label(
                f"/cmp/{name}/name", text=self.labels[name], position=(-0.25, 0.0, 0.35), font_screen_scale=1.1
            )
            if self._compare == "modes":  # the camera looks from -y (the patient's right)
                self.arcs[name] = TorqueArcs(
                    self.scene, f"/cmp/{name}/leg/torque", geo, y_offset=-(geo.radii[0] + 0.05)
                )

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        g = self.gui
        e = self.engine
        snap = e.snapshot()
        self.md_head = self._keep(g.add_html(self._legend_html()))
        by_kind = {v: k for k, v in COMPARE_OPTIONS.items()}
        self.dd_compare = self._keep(
            g.add_dropdown("Compare", tuple(COMPARE_OPTIONS), initial_value=by_kind[self._compare])
        )
        self.md_status = self._keep(g.add_markdown(""))
        ex_opts = tuple(cmpmod.EXERCISES[k].label for k in cmpmod.EXERCISES)
        self._ex_by_label = {cmpmod.EXERCISES[k].label: k for k in cmpmod.EXERCISES}
        self.dd_ex = self._keep(
            g.add_dropdown("Exercise", ex_opts, initial_value=cmpmod.EXERCISES[snap["exercise"]].label)
        )
        self.dd_sc = self._keep(g.add_dropdown("Scenario", tuple(cmpmod.SCENARIOS), initial_value=snap["scenario"]))
        self.btn_pause = self._keep(g.add_button("Pause", color="gray"))
        self.btn_reset = self._keep(g.add_button("Reset", color="gray"))
        self.num_strength = self.btn_strength = None
        if self._compare == "modes":
            self.num_strength = self._keep(
                g.add_number("Patient strength [%]", float(snap["strength_pct"]), min=1.0, max=100.0, step=5.0)
            )
            self.btn_strength = self._keep(g.add_button("Apply strength and restart", color="blue"))
        self.dd_joint = self._keep(g.add_dropdown("Plot joint", JOINTS, initial_value="hip"))
        self.md_metrics = self._keep(g.add_markdown(""))
        lanes = [series(self.labels[n], self.css[n]) for n in self.lanes]
        self.p_angle = Plot(
            g, "Hip angle vs reference", "deg", [series("reference", "#6b7280", dash=(6, 4), width=1.4)] + lanes
        )
        self.p_err = Plot(g, "Hip tracking error", "deg", [series(self.labels[n], self.css[n]) for n in self.lanes])
        self.p_tau = Plot(g, "Hip torque", "N m", [series(self.labels[n], self.css[n]) for n in self.lanes])
        for p in (self.p_angle, self.p_err, self.p_tau):
            self._keep(p.handle)
        fd = self._keep(g.add_folder("Disturbance (all three at once)", expand_by_default=True))
        with fd:
            self.dd_djoint = g.add_dropdown("Joint", JOINTS, initial_value="hip")
            self.num_mag = g.add_number("Torque [N m]", 20.0, min=-200.0, max=200.0, step=0.5)
            self.num_dur = g.add_number("Duration [s]", 0.2, min=0.01, max=5.0, step=0.01)
            self.btn_pulse = g.add_button("Apply torque pulse", color="orange")
        self.gain_inputs: dict[str, dict[str, Any]] = {}
        fg = self._keep(g.add_folder("Gains", expand_by_default=False, visible=self._compare == "controllers"))
        with fg:
            for name in cmpmod.CONTROLLERS:
                self.gain_inputs[name] = {}
                g.add_markdown(f"**{cmpmod.LABELS[name]}**")
                for key, val in snap["gains"][name].items():
                    self.gain_inputs[name][key] = g.add_number(
                        f"{cmpmod.LABELS[name]} {key}", float(val), min=0.0, step=0.01 if "scale" in key else 0.5
                    )
            self.btn_gains = g.add_button("Apply gains and restart", color="blue")
            self.btn_gains_default = g.add_button("Paper defaults", color="gray")
        self.md_log = self._keep(g.add_markdown(""))

        self.dd_ex.on_update(
            lambda ev: self._guard(ev, lambda: self._configure(exercise=self._ex_by_label[self.dd_ex.value]))
        )
        self.dd_sc.on_update(lambda ev: self._guard(ev, lambda: self._configure(scenario=self.dd_sc.value)))
        self.btn_pause.on_click(lambda _: self._act(lambda: e.set_paused(not e.paused)))
        self.btn_reset.on_click(lambda _: self._act(e.reset))
        self.btn_pulse.on_click(
            lambda _: self._act(
                lambda: e.disturb(
                    JOINTS.index(self.dd_djoint.value), float(self.num_mag.value), float(self.num_dur.value)
                )
            )
        )
        self.btn_gains.on_click(
            lambda _: self._act(
                lambda: e.configure(
                    gains={n: {k: float(h.value) for k, h in d.items()} for n, d in self.gain_inputs.items()}
                )
            )
        )
        self.btn_gains_default.on_click(lambda _: self._act(lambda: e.configure(gains=cmpmod.DEFAULT_GAINS)))
        self.dd_joint.on_update(lambda _: self._retitle())
        self.dd_compare.on_update(
            lambda ev: self._guard(ev, lambda: self._configure(compare=COMPARE_OPTIONS[self.dd_compare.value]))
        )
        if self.btn_strength is not None:
            self.btn_strength.on_click(
                lambda _: self._act(lambda: e.configure(strength_pct=float(self.num_strength.value)))
            )

    def _legend_html(self) -> str:
        sw = " ".join(
            f"<span style='display:inline-block;width:10px;height:10px;background:{html(self.css[n])};"
            f"border-radius:2px;margin:0 3px 0 8px'></span>{html(self.labels[n])}"
            for n in self.lanes
        )
        who = ""
        if self._compare == "modes":
            who = (
                f"<br>The same simulated patient in each (he follows the plan); arcs at the joints: "
                f"{torque_legend_html()}"
            )
        return (
            f"<div style='font-size:0.9em'><b>Live comparison</b> — same reference, same plant, in lockstep;"
            f" ghost = reference.<br>{sw}{who}</div>"
        )

    def _guard(self, event: viser.GuiEvent, fn: Callable[[], Any]) -> None:
        """Act on a change a person made in a browser, not on the echo of the view's own assignment."""
        if not made_by_person(event):
            return
        self._act(fn)

    def _act(self, fn: Callable[[], Any]) -> None:
        try:
            fn()
        except ValueError as exc:
            self.engine.refuse(str(exc))
        if self.on_change is not None:
            self.on_change()

    def _configure(self, **kw: Any) -> None:
        self.engine.configure(**kw)

    def _retitle(self) -> None:
        j = self.dd_joint.value
        self.p_angle.handle.title = f"{j.capitalize()} angle vs reference"
        self.p_err.handle.title = f"{j.capitalize()} tracking error"
        self.p_tau.handle.title = f"{j.capitalize()} torque"
        self._plot_version = -1
        self._metrics_next = 0.0

    def _rebuild(self) -> None:
        """What is compared changed (lanes, controls): draw the view again, in one batch (the tab sees the new
        controls only once their callbacks exist)."""
        with self.client.atomic():
            self.close()
            self._seen = self._plot_version = -1
            self._build_scene()
            self._build_gui()

    def _sync_gui(self, snap: dict[str, Any]) -> None:
        """Show the engine's configuration (another viewer, or a refused change, may have altered it)."""
        if self.num_strength is not None and abs(float(self.num_strength.value) - snap["strength_pct"]) > 1e-9:
            self.num_strength.value = snap["strength_pct"]
        label = cmpmod.EXERCISES[snap["exercise"]].label
        if self.dd_ex.value != label:
            self.dd_ex.value = label
        if self.dd_sc.value != snap["scenario"]:
            self.dd_sc.value = snap["scenario"]
        for n, d in self.gain_inputs.items():
            for k, h in d.items():
                if abs(float(h.value) - snap["gains"][n][k]) > 1e-12:
                    h.value = snap["gains"][n][k]
        want = "Resume" if snap["paused"] else "Pause"
        if self.btn_pause.label != want:
            self.btn_pause.label = want
        if tuple(snap["lengths"]) != tuple(self._lengths):
            for root in ("/env", "/cmp"):
                self.scene.remove_by_name(root)
            self._scene_roots = []
            self._build_scene()

    # ------------------------------------------------------------------ refresh
    def render(self, now: float) -> None:
        snap = self.engine.snapshot()
        if snap["compare"] != self._compare or tuple(snap["lanes"]) != self.lanes:
            self._rebuild()
        if snap["config_version"] != self._cfg_seen:
            self._cfg_seen = snap["config_version"]
            self._sync_gui(snap)
            self._metrics_next = 0.0
        if snap["version"] != self._seen:
            self._seen = snap["version"]
            for n in self.lanes:
                self.legs[n].set_pose(snap["q"][n])
                self.ghosts[n].set_pose(snap["q_ref"])
                self.legs[n].set_alarm(snap["trips"][n] is not None)
                if n in self.arcs:
                    self.arcs[n].set(
                        snap["q"][n],
                        {"interaction": snap["interaction"][n].tolist(), "patient": snap["patient"][n].tolist()},
                    )
            self.frames += 1
        if now >= self._metrics_next:
            self._metrics_next = now + 0.25
            self.md_status.content = self._status_md(snap)
            self.md_metrics.content = self._metrics_md(snap)
            self.md_log.content = ("**Events**  \n" + "  \n".join(md(x) for x in snap["log"])) if snap["log"] else ""
        if self.plots_due(now) and snap["history_version"] != self._plot_version:
            self._plot_version = snap["history_version"]
            t, v = self.engine.window()
            j = JOINTS.index(self.dd_joint.value)
            ref = np.degrees(v[:, j : j + 1])
            q = np.degrees(v[:, [3 + 3 * k + j for k in range(3)]])
            tau = v[:, [12 + 3 * k + j for k in range(3)]]
            err = np.degrees(v[:, [21 + 3 * k + j for k in range(3)]])
            if j == 1:  # clinical: knee flexion = -theta2, ankle = theta3 - 90 deg
                ref, q = -ref, -q
            elif j == 2:
                ref, q = ref - 90.0, q - 90.0
            self.p_angle.set(t, np.hstack([ref, q]))
            self.p_err.set(t, err)
            self.p_tau.set(t, tau)

    def _status_md(self, snap: dict[str, Any]) -> str:
        state = "paused" if snap["paused"] else "running"
        msg = snap["message"]
        desc = snap["description"].replace(" (see below)", "")
        return f"t = **{snap['t']:.1f} s** · {state} · scenario {md(snap['scenario'])}: {md(desc)}" + (
            f"  \n_{md(msg)}_" if msg else ""
        )

    def _metrics_md(self, snap: dict[str, Any]) -> str:
        j = JOINTS.index(self.dd_joint.value)
        modes = snap["compare"] == "modes"
        rows = [
            f"**Metrics so far — {JOINTS[j]}** (ISE = ∫e²dt, paper Eq. 19)"
            + (f"; patient at {snap['strength_pct']:g} % strength" if modes else ""),
            "",
        ]
        if modes:
            rows += [
                "| | ISE [rad² s] | max \\|e\\| [°] | RMS τ [N m] | guidance | participation | patient / robot "
                "work [J] |",
                "|---|---:|---:|---:|---:|---:|---:|",
            ]
        else:
            rows += ["| | ISE [rad² s] | max \\|e\\| [°] | RMS τ [N m] |", "|---|---:|---:|---:|"]
        for n in self.lanes:
            ise, mx, rms = snap["metrics"][n]
            tr = snap["trips"][n]
            name = md(self.labels[n]) + (" ⛔" if tr else "")
            row = f"| {name} | {ise[j]:.3g} | {np.degrees(mx[j]):.2f} | {rms[j]:.2f} |"
            if modes:
                im = snap["interaction_metrics"].get(n, {})
                g, part = snap["guidance"][n], im.get("participation_pct", float("nan"))
                row += f" {100 * g:.0f} % |" if np.isfinite(g) else " -- |"
                row += f" {part:.0f} % |" if np.isfinite(part) else " -- |"
                row += f" {im.get('patient_work_j', 0.0):.1f} / {im.get('robot_work_j', 0.0):.1f} |"
            rows.append(row)
        trips = [
            f"{md(self.labels[n])} tripped: {tr['cause'].replace('_', ' ')} on the {JOINTS[tr['joint']]} at "
            f"t = {tr['t']:.2f} s"
            for n, tr in snap["trips"].items()
            if tr
        ]
        if trips:
            rows += ["", "  \n".join(trips)]
        return "\n".join(rows)
