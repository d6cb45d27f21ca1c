"""Comparisons: CGPD, IDPD and the adaptive fuzzy controller on the same exercise and scenario, or therapy
modes with the same simulated patient (:func:`run_mode_comparison`)."""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Path, Query

from app.api.deps import DBDep, SettingsDep, UserDep
from app.api.schemas import ComparisonCreate, ComparisonOut, Page, PrescriptionCreate
from app.errors import FieldError
from app.live.plan import build_plan, make_scenario
from app.live.summary import SummaryAccumulator, interaction_summary
from app.store import crud
from app.vocabulary import CONTROLLERS
from core.clinical import JOINTS, joint_to_clinical_deg

router = APIRouter(tags=["comparisons"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
#: A mode comparison's modes when the request names none (the three where the patient's effort matters).
DEFAULT_MODES = ("active_assist", "assist_as_needed", "resistive")
METRIC_NAMES = (
    "ise",
    "iae",
    "itae",
    "overshoot",
    "settling_time",
    "rise_time",
    "steady_state_error",
    "peak_torque",
    "rms_torque",
)


def _jsonable(a: Any) -> Any:
    arr = np.asarray(a, dtype=float)
    out = np.round(arr, 8).astype(object)
    out[~np.isfinite(arr)] = None
    return out.tolist()


def _shared_records(t_axis: np.ndarray, t: np.ndarray) -> int:
    """How many of a run's records lie on the time axis ``t_axis`` (the leading ones at the same times; a
    trip's last record, taken at the trip's step between two record steps, is not one of them)."""
    k = min(t.size, t_axis.size)
    same = np.isclose(t[:k], t_axis[:k], rtol=0.0, atol=1e-9)
    return int(k if same.all() else np.argmin(same))


def run_comparison(
    body: ComparisonCreate, patient: Any, spec: PrescriptionCreate, settings: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Simulate the three controllers; returns ``(metrics, curves)`` (curves decimated to ``max_points``)."""
    from dataclasses import replace

    from core.comparison import compare
    from core.exercises import Exercise as CoreExercise
    from core.metrics import Metrics

    ex = build_plan(spec, patient, settings, check_stability=False)
    scenario = body.scenario
    scen = make_scenario(scenario, patient if scenario == "patient" else None)
    scen = replace(scen, dt=ex.dt)  # the service's integration step
    control_rate = scen.control_rate
    duration = float(min(body.duration_s, ex.duration + 1.0))
    gains = body.gains or {}
    plan = CoreExercise(spec.exercise_type, ex.trajectory, np.asarray(ex.q0, dtype=float), duration, "")
    metrics: dict[str, Any] = {
        "scenario": scenario,
        "description": scen.description,
        "duration_s": duration,
        "control_rate_hz": control_rate,
        "dt_s": ex.dt,
        "controllers": {},
    }
    curves: dict[str, Any] = {}
    results = {}
    for name in CONTROLLERS:
        # core.comparison.compare: the scenario's plant and nominal model, checked for stability first
        try:
            entry = compare(
                plan,
                scen,
                duration=duration,
                gains={name: gains.get(name)},
                controllers=(name,),
                seed=0,
                record_every=4,
            ).entries[name]
        except (TypeError, ValueError) as exc:
            raise FieldError(f"gains.{name}", f"invalid gains for {name}: {exc}") from None
        rep = {"checked": True, "stable": entry.stability.stable, "message": entry.stability.message}
        if np.isfinite(entry.stability.spectral_radius):
            rep["spectral_radius"] = float(entry.stability.spectral_radius)
        if not entry.stability.stable:
            raise FieldError(
                f"gains.{name}", f"the stability check rejects {name}: {rep['message']}", source="core.stability"
            )
        res = entry.result
        results[name] = res
        acc = SummaryAccumulator()
        acc.update(res.t, res.q, res.tau, res.error)
        s = acc.result()
        m: dict[str, Any] = {
            k: s[k] for k in ("rms_error_deg", "max_error_deg", "ise_rad2s", "peak_torque_nm", "rms_torque_nm")
        }
        m["stability"] = rep
        ev: Metrics | None = entry.metrics
        if ev is not None:
            for key in METRIC_NAMES:
                m[key] = dict(zip(JOINTS, _jsonable(getattr(ev, key))))
        metrics["controllers"][name] = m
    any_res = results[CONTROLLERS[0]]
    n = any_res.t.size
    step = max(1, int(np.ceil(n / body.max_points)))
    sel = slice(0, n, step)
    curves["t"] = _jsonable(any_res.t[sel])
    curves["reference_deg"] = _jsonable(joint_to_clinical_deg(any_res.q_ref[sel]))
    for name, res in results.items():
        k = min(res.t.size, n)
        curves[name] = {
            "clinical_deg": _jsonable(joint_to_clinical_deg(res.q[:k][sel])),
            "error_deg": _jsonable(np.degrees(res.error[:k][sel])),
            "tau_nm": _jsonable(res.tau[:k][sel]),
        }
    return metrics, curves


def run_mode_comparison(
    body: ComparisonCreate, patient: Any, spec: PrescriptionCreate, settings: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run the prescription's exercise in each mode of ``body.modes`` with one simulated patient; returns
    ``(metrics, curves)`` like :func:`run_comparison`, keyed by mode.

    Each mode is the service's own plan (``app.live.plan.build_plan`` with ``mode`` and
    ``patient_strength_pct`` set: the patient's plant, the mode's law, the coupled stability check, the
    interaction-torque limit) run by its live engine (``plan.make_sim``, the session runner's) for the
    exercise; the metrics are the session summary's: tracking (``SummaryAccumulator``) and interaction
    (``core.metrics.interaction_metrics`` through ``app.live.summary.interaction_summary``).
    """
    from core.interaction import concatenate
    from core.metrics import interaction_metrics

    if body.gains:
        raise FieldError("gains", "a mode comparison runs each mode at its defaults: gains are for the controllers")
    if "scenario" in body.model_fields_set and body.scenario != "patient":
        raise FieldError(
            "scenario", f"a mode comparison runs on this patient's leg (scenario 'patient'), not {body.scenario!r}"
        )
    modes = tuple(dict.fromkeys(body.modes or DEFAULT_MODES))
    if len(modes) < 2:
        raise FieldError("modes", "name at least two different modes to compare")
    metrics: dict[str, Any] = {
        "compare": "modes",
        "scenario": "patient",
        "modes": {},
        "patient_strength_pct": body.patient_strength_pct,
    }
    curves: dict[str, Any] = {}
    results = {}
    for mode in modes:
        spec_m = spec.model_copy(
            update={
                "mode": mode,
                "patient_strength_pct": body.patient_strength_pct,
                "guidance_pct": None,
                "resistance_nm": None,
            }
        )
        try:
            plan = build_plan(spec_m, patient, settings)
        except FieldError as exc:
            raise FieldError("modes", f"{mode}: {exc}") from None
        duration = float(min(body.duration_s, plan.duration + 1.0))
        sim = plan.make_sim(seed=0, record_every=4)
        parts = []
        while sim.t < duration - 1e-9 and sim.trip is None:
            parts.append(sim.advance(min(2.0, duration - sim.t)))
        res = concatenate(parts)
        results[mode] = res
        acc = SummaryAccumulator()
        acc.update(res.t, res.q, res.tau, res.q_ref - res.q)
        s = acc.result()
        m: dict[str, Any] = {
            k: s[k] for k in ("rms_error_deg", "max_error_deg", "ise_rad2s", "peak_torque_nm", "rms_torque_nm")
        }
        m.update(interaction_summary(interaction_metrics(res)))
        m["trip"] = (
            None
            if res.trip is None
            else {"cause": res.trip.cause, "joint": JOINTS[res.trip.joint], "t": float(res.trip.t)}
        )
        metrics["modes"][mode] = m
        metrics.setdefault("duration_s", duration)
        metrics.setdefault("dt_s", plan.dt)
        metrics.setdefault("control_rate_hz", plan.control_rate)
    # every run's curve goes its whole length: the common time axis is the longest run's, and a run that
    # stopped earlier (a trip) is null from its last record on (its values are its own records: the runs share
    # dt and the record step, so on the common axis they are taken, not resampled)
    longest = max(results.values(), key=lambda r: r.t.size)
    n = longest.t.size
    step = max(1, int(np.ceil(n / body.max_points)))
    sel = slice(0, n, step)
    curves["t"] = _jsonable(longest.t[sel])
    curves["reference_deg"] = _jsonable(joint_to_clinical_deg(longest.q_ref[sel]))
    for mode, res in results.items():
        k = _shared_records(longest.t, res.t)

        def padded(a: np.ndarray, k: int = k) -> np.ndarray:
            out = np.full((n,) + a.shape[1:], np.nan)
            out[:k] = a[:k]
            return out[sel]

        curves[mode] = {
            "clinical_deg": _jsonable(joint_to_clinical_deg(padded(res.q))),
            "error_deg": _jsonable(np.degrees(padded(res.q_ref - res.q))),
            "tau_nm": _jsonable(padded(res.tau)),
            "interaction_nm": _jsonable(padded(res.tau_sensor)),
            "patient_nm": _jsonable(padded(res.tau_patient)),
            "guidance_pct": _jsonable(100.0 * padded(res.guidance)),
        }
    return metrics, curves


@router.post("/comparisons", response_model=ComparisonOut, status_code=201)
def create_comparison(body: ComparisonCreate, user: UserDep, db: DBDep, settings: SettingsDep) -> ComparisonOut:
    """Run the three controllers on a stored or inline prescription under a scenario (or, ``compare = modes``,
    the therapy modes with one simulated patient); store and return the metrics (per controller or mode, and
    joint) and the curves."""
    if (body.prescription_id is None) == (body.prescription is None):
        raise FieldError("prescription_id", "give prescription_id or an inline prescription (one of them)")
    if body.prescription_id is not None:
        rx = crud.get_prescription(db, body.prescription_id)
        spec = PrescriptionCreate(**rx.spec)
    else:
        spec = body.prescription  # type: ignore[assignment]
    patient = crud.get_patient(db, spec.patient_id)
    if body.compare == "modes":
        metrics, curves = run_mode_comparison(body, patient, spec, settings)
    else:
        metrics, curves = run_comparison(body, patient, spec, settings)
    c = crud.create_comparison(
        db, user, body.prescription_id, metrics["scenario"], body.model_dump(mode="json"), metrics, curves
    )
    return ComparisonOut.model_validate(c)


@router.get("/comparisons", response_model=Page)
def list_comparisons(
    user: UserDep,
    db: DBDep,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
) -> Page:
    """Stored comparisons, newest first (metrics only; fetch one for its curves)."""
    total, rows = crud.list_comparisons(db, offset, limit)
    items = []
    for c in rows:
        d = ComparisonOut.model_validate(c).model_dump(mode="json")
        d["curves"] = None
        items.append(d)
    return Page(total=total, offset=offset, limit=limit, items=items)


@router.get("/comparisons/{comparison_id}", response_model=ComparisonOut)
def get_comparison(comparison_id: Id, user: UserDep, db: DBDep) -> ComparisonOut:
    """One comparison with its curves."""
    return ComparisonOut.model_validate(crud.get_comparison(db, comparison_id))
