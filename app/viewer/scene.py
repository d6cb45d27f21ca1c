"""Scene pieces: a leg drawn as capsules on a kinematic chain of frames, its ghost, the bed.

A :class:`LegNode` owns every viser node of one leg under a root name, e.g.
``/session/leg`` (the live leg) and ``/session/ghost`` (the reference pose)::

    <root>                      frame at the hip position (no axes)
    <root>/hip                  joint frame rotated by theta1 (see geometry.py)
    <root>/hip/thigh            limb capsule: cylinder + end spheres (thigh/s0, thigh/s1)
    <root>/hip/joint            joint marker (axle along the joint axis)
    <root>/hip/knee             joint frame at (L1, 0, 0), rotated by theta2
    <root>/hip/knee/shank ...   and so on to <root>/hip/knee/ankle/foot
    <root>/labels/hip|knee|ankle  clinical angle labels (world positions)

``set_pose(q)`` sends three orientations (plus label positions/texts when
labels are on). Callers batch a frame's updates inside ``atomic()``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.viewer.geometry import (
    Z_TO_X,
    Z_TO_Y,
    LegGeometry,
    clinical_label_texts,
    joint_wxyz,
    model_to_world,
    torque_arc,
)
from app.vocabulary import TORQUE_COLOURS, rgb
from core.active_patient import NORMATIVE_MAX_TORQUE
from core.clinical import JOINTS
from core.dynamics import LegDynamics
from core.params import LegParams

RED = (220, 38, 38)
JOINT_GREY = (70, 76, 86)
GHOST = (200, 200, 210)
TRUNK = (190, 196, 206)
SEGMENTS = ("thigh", "shank", "foot")


class LegNode:
    """One leg in a viser scene (``scene`` is ``server.scene`` or ``client.scene``)."""

    def __init__(
        self,
        scene: Any,
        root: str,
        geometry: LegGeometry,
        *,
        color: tuple[int, int, int],
        origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
        opacity: float | None = None,
        labels: bool = False,
        markers: bool = True,
        label_prefix: str = "",
        hip_axes: bool = False,
        torso: bool = False,
    ) -> None:
        self.scene = scene
        self.root = root
        self.geo = geometry
        self.color = tuple(color)
        self.origin = np.asarray(origin, dtype=float)
        self.labels_on = labels
        self.label_prefix = label_prefix
        self._dyn = LegDynamics(LegParams(lengths=geometry.lengths))
        self._red = False
        self._last_text: tuple[str, str, str] | None = None
        self.frames: list[Any] = []
        self.limb_parts: list[Any] = []
        self.labels: list[Any] = []
        cast = opacity is None
        scene.add_frame(root, show_axes=False, position=tuple(self.origin))
        if torso:
            # the trunk lying on the bed (static context; not part of the model)
            scene.add_cylinder(
                f"{root}/trunk",
                radius=0.1,
                height=0.55,
                wxyz=Z_TO_X,
                position=(-0.36, 0.0, 0.0),
                color=TRUNK,
                opacity=0.55,
                cast_shadow=False,
                receive_shadow=False,
            )
        if hip_axes:
            # the hip frame: world-fixed axes at the hip joint (x along the leg at q = 0, z up)
            scene.add_frame(f"{root}/hip_frame", show_axes=True, axes_length=0.18, axes_radius=0.006)
        parent = root
        for i, (seg, jname) in enumerate(zip(SEGMENTS, JOINTS)):
            name = f"{parent}/{jname}"
            pos = (0.0, 0.0, 0.0) if i == 0 else (geometry.lengths[i - 1], 0.0, 0.0)
            self.frames.append(scene.add_frame(name, show_axes=False, position=pos))
            L, r = geometry.lengths[i], geometry.radii[i]
            kw = dict(color=self.color, opacity=opacity, cast_shadow=cast, receive_shadow=cast)
            self.limb_parts.append(
                scene.add_cylinder(f"{name}/{seg}", radius=r, height=L, wxyz=Z_TO_X, position=(L / 2, 0.0, 0.0), **kw)
            )
            self.limb_parts.append(
                scene.add_icosphere(f"{name}/{seg}/s0", radius=r, subdivisions=3, position=(0.0, 0.0, -L / 2), **kw)
            )
            self.limb_parts.append(
                scene.add_icosphere(f"{name}/{seg}/s1", radius=r, subdivisions=3, position=(0.0, 0.0, L / 2), **kw)
            )
            if markers:
                # the joint: an axle along the joint axis, wider than the limb so that it shows
                scene.add_cylinder(
                    f"{name}/joint",
                    radius=geometry.joint_radius * (1.0 if i == 0 else 0.8),
                    height=2.0 * geometry.radii[i] + 0.06,
                    wxyz=Z_TO_Y,
                    color=JOINT_GREY,
                    opacity=opacity,
                    cast_shadow=cast,
                    receive_shadow=cast,
                )
            parent = name
        if labels:
            for j in JOINTS:
                self.labels.append(
                    scene.add_label(
                        f"{root}/labels/{j}", text=f"{label_prefix}{j}", position=(0.0, 0.0, 0.0), font_screen_scale=0.8
                    )
                )

    # ------------------------------------------------------------------ updates
    def set_pose(self, q: np.ndarray | list[float | None], *, texts: bool = True) -> None:
        """Pose the chain at joint angles ``q`` [rad] (non-finite entries keep their last value)."""
        qa = np.array([np.nan if v is None else float(v) for v in q], dtype=float)
        for frame, a in zip(self.frames, qa):
            if np.isfinite(a):
                frame.wxyz = joint_wxyz(a)
        if self.labels_on and np.all(np.isfinite(qa)):
            pts = model_to_world(self._dyn.joint_positions(qa)[:3])
            above = np.array([0.0, -0.15, 0.16])
            for lab, p in zip(self.labels, pts):
                lab.position = tuple(p + above)
            if texts:
                t = clinical_label_texts(qa)
                if t != self._last_text:
                    for lab, s in zip(self.labels, t):
                        lab.text = self.label_prefix + s
                    self._last_text = t

    def set_alarm(self, on: bool) -> None:
        """Turn the limb red (a safety trip) or back to its colour."""
        if on == self._red:
            return
        self._red = on
        c = RED if on else self.color
        for part in self.limb_parts:
            part.color = c

    @property
    def alarm(self) -> bool:
        return self._red

    def world_joint_positions(self, q: np.ndarray) -> np.ndarray:
        """World hip, knee, ankle, toe positions at ``q`` (for tests and labels)."""
        return model_to_world(self._dyn.joint_positions(np.asarray(q, dtype=float)), self.origin)


class TorqueArcs:
    """The torques at the joints of one leg as arcs with an arrowhead (:func:`app.viewer.geometry.torque_arc`).

    Nodes ``<root>/<kind>/<joint>`` (line segments) and ``<root>/<kind>/<joint>/head`` (the arrowhead),
    one ``kind`` per entry of :data:`app.vocabulary.TORQUE_COLOURS` in its colour: ``interaction`` (the
    robot on the leg, the torque sensor's reading) on the inner circle, ``patient`` (his voluntary
    torque) on the outer one. The full scale per joint is the normative maximal joint torque
    (:data:`core.active_patient.NORMATIVE_MAX_TORQUE`, 120 / 110 / 40 N m), so an arc's length reads
    as a share of what a healthy adult can give at that joint. ``root`` must sit at the leg's hip
    (e.g. ``/session/leg`` of a :class:`LegNode`); the arcs lie in a plane ``y_offset`` [m] in front of
    the leg's (towards the camera) so that the limb does not hide them.
    """

    KINDS = ("interaction", "patient")

    def __init__(
        self,
        scene: Any,
        root: str,
        geometry: LegGeometry,
        *,
        y_offset: float = -0.12,
        full_scale: tuple[float, float, float] = NORMATIVE_MAX_TORQUE,
    ) -> None:
        self.scene = scene
        self.root = root
        self.full_scale = tuple(float(v) for v in full_scale)
        self.y_offset = float(y_offset)
        self._dyn = LegDynamics(LegParams(lengths=geometry.lengths))
        base = 1.8 * geometry.radii[0] + 0.03
        self.radius = {"interaction": base, "patient": base + 0.05}
        self.lines: dict[tuple[str, str], Any] = {}
        self.heads: dict[tuple[str, str], Any] = {}
        for kind in self.KINDS:
            colour = rgb(TORQUE_COLOURS[kind])
            for j in JOINTS:
                name = f"{root}/{kind}/{j}"
                self.lines[kind, j] = scene.add_line_segments(
                    name, points=np.zeros((1, 2, 3)), colors=colour, thickness=0.012, visible=False
                )
                self.heads[kind, j] = scene.add_arrows(
                    f"{name}/head",
                    points=np.zeros((1, 2, 3)),
                    colors=colour,
                    shaft_radius=0.004,
                    head_radius=0.022,
                    head_length=0.045,
                )
        self.shown: dict[tuple[str, str], bool] = {k: False for k in self.lines}

    def set(self, q: np.ndarray | list[float | None], torques: dict[str, Any]) -> None:
        """Draw ``torques[kind]`` (three joint torques [N m], ``None`` entries hidden) at pose ``q`` [rad];
        a kind left out (or a non-finite pose) hides its arcs."""
        qa = np.array([np.nan if v is None else float(v) for v in q], dtype=float)
        pose_ok = bool(np.all(np.isfinite(qa)))
        pts = self._dyn.joint_positions(qa)[:3] if pose_ok else None
        link_dir = np.cumsum(qa) if pose_ok else None  # absolute angle of each joint's distal link
        for kind in self.KINDS:
            values = torques.get(kind)
            for i, j in enumerate(JOINTS):
                arc = None
                if pose_ok and isinstance(values, (list, tuple)) and len(values) == 3:
                    arc = torque_arc(
                        pts[i],
                        values[i] if values[i] is not None else np.nan,
                        self.full_scale[i],
                        self.radius[kind],
                        start_angle=float(link_dir[i]),
                    )
                self._show(kind, j, arc)

    def _show(self, kind: str, joint: str, arc: np.ndarray | None) -> None:
        line, head = self.lines[kind, joint], self.heads[kind, joint]
        if arc is None:
            if self.shown[kind, joint]:
                line.visible = False
                self.shown[kind, joint] = False
            return
        arc = arc + np.array([0.0, self.y_offset, 0.0])
        line.points = np.stack([arc[:-1], arc[1:]], axis=1)
        tangent = arc[-1] - arc[-2]
        tangent /= max(float(np.linalg.norm(tangent)), 1e-12)
        head.points = np.array([[arc[-1] - 0.045 * tangent, arc[-1] + 0.02 * tangent]])
        if not self.shown[kind, joint]:
            line.visible = True
            self.shown[kind, joint] = True


def add_environment(
    scene: Any,
    root: str,
    *,
    width: float,
    length: float = 1.4,
    depth_center: float = 0.0,
    bed_top: float = -0.1,
    bed_height: float = 0.55,
) -> None:
    """The bed (support plane) under the trunk, the floor, and nothing in the leg's way.

    The patient lies supine with the hip at the origin and the leg along +x;
    the bed carries the trunk (x < 0) and ends just short of the hip, so the
    leg can swing below the bed's surface (the paper's hip sine reaches -57°).
    """
    scene.add_box(
        f"{root}/bed",
        dimensions=(length, width, bed_height),
        color=(214, 222, 232),
        position=(-length / 2 - 0.06, depth_center, bed_top - bed_height / 2),
        receive_shadow=True,
        cast_shadow=False,
    )
    scene.add_box(
        f"{root}/mattress",
        dimensions=(length, width - 0.04, 0.05),
        color=(173, 196, 222),
        position=(-length / 2 - 0.06, depth_center, bed_top - 0.025),
        receive_shadow=True,
        cast_shadow=False,
    )
    scene.add_grid(
        f"{root}/floor",
        width=4.0,
        height=max(4.0, width + 2),
        plane="xy",
        cell_size=0.1,
        section_size=0.5,
        position=(0.3, depth_center, bed_top - bed_height - 0.25),
        shadow_opacity=0.15,
    )
