"""Imported by the runner forkserver before it forks any runner: the project, and its kernels compiled.

Every runner process is forked from a process that has already imported
numpy, numba, SQLAlchemy and the project, and loaded (or compiled) the
simulation kernel for every plant and controller a session can use (built
the way a session builds them, :func:`app.live.plan.build_plan`, so the
kernels' type signatures are the same), and the brakes' coast after a drive
cut, and the therapy modes' loop, so a runner is ready in milliseconds
and these pages are shared between runners.

It also compiles (into numba's cache on disk) the kernels of the stability checks that the API process
runs on every prescription (:func:`warm_checks`): they are not used by the runners, but on an empty cache
the API's first prescription would otherwise compile them itself, 70-80 s measured on the 2-core machine,
while the therapist waits. Here that happens once, while the station says its runners are being prepared,
and the API process then loads them from the cache in about a second. ``make serve`` and ``make test``
import this module before anything else for the same reason.

``REHAB_PRELOAD_DELAY_S`` (the cold-start tests) makes it wait that much longer, as an empty numba cache
does (minutes of compiling), without the compiler.
"""

from __future__ import annotations

import time
import types
from typing import get_args

import app.live.runner  # noqa: F401 - imported for its (heavy) imports
from app.api.schemas import ControllerName, PlantName, PrescriptionCreate
from app.errors import FieldError
from app.live.plan import build_plan, default_patient_limits
from app.settings import Settings


def warm() -> None:
    """One short run per plant and controller: every kernel a session can need, compiled or loaded; then the
    stability checks' kernels (:func:`warm_checks`)."""
    settings = Settings(data_dir="/nonexistent-unused", viewer=False)
    patient = types.SimpleNamespace(body_mass_kg=75.0, height_m=1.75, **default_patient_limits())
    _warm(settings, patient)
    warm_checks(settings, patient)
    if settings.preload_delay_s:
        time.sleep(settings.preload_delay_s)


def _warm(settings: Settings, patient: types.SimpleNamespace) -> None:
    for plant in get_args(PlantName):
        for controller in get_args(ControllerName):
            spec = PrescriptionCreate(
                patient_id=1,
                exercise_type="ankle_rom",
                ankle_dorsiflexion_min_deg=0.0,
                ankle_dorsiflexion_max_deg=10.0,
                period_s=8.0,
                repetitions=1,
                plant=plant,
                controller=controller,
                control_rate_hz=1000.0 if plant == "ideal" else None,
            )
            try:
                plan = build_plan(spec, patient, settings, check_stability=False)
            except FieldError:
                continue  # e.g. a drive that cannot carry a leg: no session can run it
            sim = plan.make_sim(record_every=4)
            sim.advance(0.004)
            sim.coast(0.004)  # the leg on its brakes after a drive cut (core.brakes)
        # the therapy modes' loop (core.hri_kernels), once per plant part it is compiled for
        spec = PrescriptionCreate(
            patient_id=1,
            exercise_type="ankle_rom",
            ankle_dorsiflexion_min_deg=0.0,
            ankle_dorsiflexion_max_deg=10.0,
            period_s=8.0,
            repetitions=1,
            plant=plant,
            mode="assist_as_needed",
            patient_strength_pct=50.0,
            control_rate_hz=1000.0,
        )
        try:
            plan = build_plan(spec, patient, settings, check_stability=False)
        except FieldError:
            continue
        sim = plan.make_sim(record_every=4)
        sim.advance(0.004)


def warm_checks(settings: Settings, patient: types.SimpleNamespace) -> None:
    """One prescription per controller and therapy mode with the stability check on (as the API checks a
    prescription), for a ``patient`` of default limits: the checks' kernels compiled or loaded. A refusal
    is fine: the check ran."""
    specs: list[dict] = [dict(controller=c, plant="patient") for c in get_args(ControllerName)]
    specs.append(dict(plant="patient", mode="assist_as_needed", patient_strength_pct=50.0))
    for extra in specs:
        spec = PrescriptionCreate(
            patient_id=1,
            exercise_type="hip_rom",
            hip_flexion_min_deg=0.0,
            hip_flexion_max_deg=30.0,
            period_s=8.0,
            repetitions=1,
            **extra,
        )
        try:
            build_plan(spec, patient, settings, check_stability=True)
        except FieldError:
            pass


warm()
