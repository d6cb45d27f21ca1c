"""Where the viewer draws things: the planar leg model mapped into viser's 3D world.

The model is planar (docs/design.md): the leg moves in the x-y plane with gravity
along -y. viser's world is z-up, so the model's (x, y) is drawn at world
(x, 0, y): the leg moves in the world x-z plane, gravity points down (-z) and
the joint axes are parallel to world y. A joint angle phi counter-clockwise in
the model (from +x towards +y) is a rotation by -phi about world +y.

The scene is a kinematic chain of frames, so a pose update is one orientation
per joint::

    <root>/hip              at the hip, rotated by theta1
    <root>/hip/knee         at (L1, 0, 0) in the hip frame, rotated by theta2
    <root>/hip/knee/ankle   at (L2, 0, 0) in the knee frame, rotated by theta3

Link i lies along the +x axis of its frame, as in the model.

Everything here is plain numpy (no viser), so the tests can check the poses the
viewer sends against :meth:`core.dynamics.LegDynamics.joint_positions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.clinical import joint_to_clinical_deg
from core.params import LegParams
from core.plant import Patient

#: Soft-tissue density used to turn segment mass and length into a limb radius [kg/m^3].
TISSUE_DENSITY = 1050.0
#: wxyz of the rotation that lays viser's cylinder axis (local +z) along the link (+x).
Z_TO_X = (float(np.cos(np.pi / 4)), 0.0, float(np.sin(np.pi / 4)), 0.0)
#: wxyz of the rotation that lays the cylinder axis along the joint axis (world y).
Z_TO_Y = (float(np.cos(np.pi / 4)), float(-np.sin(np.pi / 4)), 0.0, 0.0)


def joint_wxyz(angle: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of a model rotation by ``angle`` [rad] (= -angle about world +y)."""
    a = float(angle) if np.isfinite(angle) else 0.0
    return (float(np.cos(a / 2)), 0.0, float(-np.sin(a / 2)), 0.0)


def model_to_world(xy: np.ndarray, origin: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Planar model points (..., 2) -> world points (..., 3), shifted by ``origin``."""
    xy = np.asarray(xy, dtype=float)
    out = np.zeros(xy.shape[:-1] + (3,))
    out[..., 0] = xy[..., 0]
    out[..., 2] = xy[..., 1]
    return out + np.asarray(origin, dtype=float)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of two wxyz quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vector ``v`` by the wxyz quaternion ``q``."""
    qv = np.concatenate([[0.0], np.asarray(v, dtype=float)])
    conj = np.array([q[0], -q[1], -q[2], -q[3]])
    return quat_multiply(quat_multiply(np.asarray(q, dtype=float), qv), conj)[1:]


def chain_positions(
    lengths: np.ndarray,
    wxyzs: list[tuple[float, float, float, float]],
    origin: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """World positions of hip, knee, ankle and toe by composing the chain of frames (what a client renders)."""
    pos = np.asarray(origin, dtype=float).copy()
    rot = np.array([1.0, 0.0, 0.0, 0.0])
    out = [pos.copy()]
    for L, w in zip(lengths, wxyzs):
        rot = quat_multiply(rot, np.asarray(w, dtype=float))
        pos = pos + quat_rotate(rot, np.array([L, 0.0, 0.0]))
        out.append(pos.copy())
    return np.array(out)


@dataclass(frozen=True)
class LegGeometry:
    """Sizes of the drawn leg [m]: link lengths from the robot model, limb radii from the patient.

    The link lengths are the kinematic lengths L_i of the simulated device (the
    joints are where the model has them). Each limb segment is a capsule whose
    radius is that of a uniform cylinder of tissue with the segment's mass and
    length (Winter's anthropometric tables via :class:`core.plant.Patient`).
    """

    lengths: tuple[float, float, float]
    radii: tuple[float, float, float]
    joint_radius: float
    patient: Patient

    @classmethod
    def from_params(cls, params: LegParams | None = None, patient: Patient | None = None) -> "LegGeometry":
        params = params if params is not None else LegParams()
        patient = patient if patient is not None else Patient()
        seg = patient.segments()
        radii = np.sqrt(seg["mass"] / (TISSUE_DENSITY * np.pi * seg["length"]))
        return cls(
            tuple(float(x) for x in params.lengths), tuple(float(r) for r in radii), float(0.55 * radii[0]), patient
        )

    @classmethod
    def from_info(cls, info: dict | None, params: LegParams | None = None) -> "LegGeometry":
        """From a session message's ``patient`` dict (``body_mass_kg``, ``height_m``) and the robot's link
        lengths (``lengths_m``); defaults if absent."""
        p = (info or {}).get("patient") or {}
        lengths = (info or {}).get("lengths_m")
        if params is None and isinstance(lengths, (list, tuple)) and len(lengths) == 3:
            try:
                params = LegParams(lengths=tuple(float(x) for x in lengths))
            except (TypeError, ValueError):
                params = None
        try:
            patient = Patient(float(p.get("body_mass_kg", 75.0)), float(p.get("height_m", 1.75)))
        except (TypeError, ValueError):
            patient = Patient()
        return cls.from_params(params, patient)


def clinical_label_texts(q: np.ndarray) -> tuple[str, str, str]:
    """The three clinical angle labels for joint angles ``q`` [rad] (docs/design.md conventions)."""
    q = np.asarray(q, dtype=float)
    if not np.all(np.isfinite(q)):
        return ("Hip flexion --", "Knee flexion --", "Ankle --")
    hip, knee, ankle = joint_to_clinical_deg(q)
    ankle = round(float(ankle), 1) + 0.0  # (as shown: -0.04 is "dorsiflexion 0.0°", not "plantarflexion")
    ankle_txt = f"Ankle dorsiflexion {ankle:.1f}°" if ankle >= 0 else f"Ankle plantarflexion {-ankle:.1f}°"
    return (f"Hip flexion {hip:.1f}°", f"Knee flexion {knee:.1f}°", ankle_txt)


#: A torque arc's sweep at full scale [rad] (three quarters of a turn: the arc never closes on itself).
TORQUE_SWEEP = 1.5 * np.pi
#: Below this share of full scale no arc is drawn (the sensor's noise would make it flicker).
TORQUE_MIN_SHARE = 0.02


def torque_arc(
    center_xy: np.ndarray, tau: float, full_scale: float, radius: float, start_angle: float = 0.0, n: int = 24
) -> np.ndarray | None:
    """An arc around a joint that shows a joint torque: model points on a circle, world coordinates.

    The arc starts at ``start_angle`` [rad, model, from +x] (the distal link's direction) and sweeps

        Δφ = clip(τ / τ_fs, -1, 1) · TORQUE_SWEEP

    counter-clockwise in the model for τ > 0, the direction a positive joint torque turns the distal
    link (the model's joint angles are counter-clockwise: docs/design.md, "Conventions"), so its head
    points where the torque pushes the limb. The length is proportional to |τ| up to the full scale ``full_scale``
    [N m]; ``None`` below ``TORQUE_MIN_SHARE`` of it or for a non-finite torque. Returns ``(n, 3)``
    world points (:func:`model_to_world`, no origin: the caller's frame places them).
    """
    try:
        share = float(tau) / float(full_scale)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    if not np.isfinite(share) or abs(share) < TORQUE_MIN_SHARE:
        return None
    phi = float(start_angle) + np.linspace(0.0, float(np.clip(share, -1.0, 1.0)) * TORQUE_SWEEP, n)
    xy = np.asarray(center_xy, dtype=float)[:2] + radius * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    return model_to_world(xy)
