"""What the browser dashboard (``static/``) needs to know about this service.

``GET /api/v1/dashboard/config`` (authenticated) returns, in one round trip:

* where the viser viewer runs (port and paths; the browser builds the URL
  from its own host name, because the viewer binds to the same interface);
* the clinical norms and hardware limits (clinical degrees) that bound the
  dashboard's range sliders besides the patient's assessed limits;
* the service's speed limit and longest session;
* each controller's default gains (read from the ``core.control`` classes)
  and, per plant, the gains its scenario uses instead (``plant_gains``), so the
  "advanced gains" form shows what the server would use;
* the exercise types, plants and comparison scenarios the API accepts;
* the product's words and colours (:mod:`app.vocabulary`): joint, motion,
  controller, exercise, plant and state labels and the one palette the
  figures and the 3D viewer use too.

No physics here: every number comes from ``core`` or the settings.
"""

from __future__ import annotations

import functools
import inspect
from typing import Any, get_args

import numpy as np
from fastapi import APIRouter

from app import vocabulary
from app.api.deps import SettingsDep, UserDep, ViewerDep
from app.api.schemas import ComparisonCreate, ControllerName, ExerciseType, PlantName
from app.settings import Settings

router = APIRouter(tags=["dashboard"])


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, tuple):
        return list(v)
    return v


def controller_defaults() -> dict[str, dict[str, Any]]:
    """Keyword defaults of each controller class (``model`` excluded)."""
    from core.control import CONTROLLERS

    out: dict[str, dict[str, Any]] = {}
    for name, cls in CONTROLLERS.items():
        params: dict[str, Any] = {}
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name in ("self", "model") or p.default is inspect.Parameter.empty:
                continue
            params[p.name] = _plain(p.default)
        out[name] = params
    return out


@functools.cache
def plant_gains() -> dict[str, dict[str, dict[str, Any]]]:
    """Per plant, the gains its scenario gives a controller beyond the controller's defaults
    (:attr:`core.scenarios.Scenario.gains`: CGPD's ankle on the patient plant). Built once: a scenario is
    a plant and a leg's inertias, fixed in the code, and the page asks on every load."""
    from core.control import CONTROLLERS
    from core.scenarios import scenario

    out: dict[str, dict[str, dict[str, Any]]] = {}
    for plant in get_args(PlantName):
        sc = scenario(plant)
        out[plant] = {c: {k: _plain(v) for k, v in sc.default_gains(c).items()} for c in CONTROLLERS}
    return out


def _limits(arr: Any) -> dict[str, dict[str, float]]:
    from core.clinical import CLINICAL_NAMES

    a = np.asarray(arr, dtype=float)
    return {n: {"min_deg": float(a[i, 0]), "max_deg": float(a[i, 1])} for i, n in enumerate(CLINICAL_NAMES)}


def viewer_info(settings: Settings, handle: Any) -> dict[str, Any]:
    """Viewer port and paths; ``running`` is whether the service started it (``handle``, ``None`` if not)."""
    port = getattr(handle, "port", None) or settings.viewer_port
    info: dict[str, Any] = {
        "enabled": bool(settings.viewer),
        "running": handle is not None,
        "port": int(port),
        "live_path": "/",
        "demo_path": "/",
    }
    for key in ("live_path", "demo_path"):
        v = getattr(handle, key, None)
        if isinstance(v, str) and v.startswith("/"):
            info[key] = v
    demo_port = getattr(handle, "demo_port", None)
    if isinstance(demo_port, int):
        info["demo_port"] = demo_port
    return info


@router.get("/dashboard/config")
def dashboard_config(user: UserDep, s: SettingsDep, viewer: ViewerDep) -> dict:
    """Viewer location, clinical and hardware limits, speed limit, controller defaults, accepted choices."""
    from core.clinical import CLINICAL_NORMS_DEG, HARDWARE_LIMITS_DEG

    scen = ComparisonCreate.model_fields["scenario"].annotation
    return {
        "user": {"username": user.username, "is_admin": user.is_admin},
        "viewer": viewer_info(s, viewer),
        "clinical_norms": _limits(CLINICAL_NORMS_DEG),
        "hardware_limits": _limits(HARDWARE_LIMITS_DEG),
        "speed_limit_deg_s": s.max_speed_deg_s,
        "max_session_s": s.max_session_s,
        "max_tracking_error_deg": s.max_tracking_error_deg,
        "max_torque_nm": s.max_torque_nm,
        "control_rate_hz": s.control_rate_hz,
        "controllers": controller_defaults(),
        "plant_gains": plant_gains(),
        "exercise_types": list(get_args(ExerciseType)),
        "controller_names": list(get_args(ControllerName)),
        "plants": list(get_args(PlantName)),
        "scenarios": list(get_args(scen)),
        "vocabulary": vocabulary.as_config(),
    }
