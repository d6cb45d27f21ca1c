"""Stored sessions for the record and export tests and the bench, built from real simulated chunks.

:func:`store_session` writes a patient, a prescription and a session whose
samples are a real simulated hip ROM run (patient plant, CGPD, 1 kHz,
0.25 s chunks, as the runner stores them) through ``crud.add_chunk``;
longer than the simulated run, the run's chunks repeat with time and sample
index continued, so an hour costs seconds to build, not an hour to run.
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import numpy as np

from app.live import states

CHUNK = 250


@functools.lru_cache(maxsize=4)
def simulated_run(seconds: float = 20.0) -> tuple[np.ndarray, dict[str, np.ndarray], Any, Any]:
    """``seconds`` of a real hip ROM run at 1 kHz: ``(t, arrays, spec, plan)``."""
    from bench.service_load import recorded_run

    t, arrays, (spec, ex) = recorded_run(int(round(seconds * 1000)))
    return t, arrays, spec, ex


def store_session(
    sessionmaker: Callable[[], Any],
    seconds: float,
    *,
    state: str = states.COMPLETED,
    code: str | None = None,
    leg_side: str = "right",
    events: list[dict] | None = None,
    edit: Callable[[int, np.ndarray, dict[str, np.ndarray]], None] | None = None,
    base_seconds: float = 20.0,
) -> int:
    """Store a session with ``seconds`` of samples; returns its id.

    ``events`` are added as given (``kind``, ``message``, ``t``, ``cause``, ``data``); ``edit(first_index, t, arrays)``
    may change a chunk's arrays in place before it is stored (to plant non-finite values).
    """
    from bench.service_load import _limits
    from app.store import crud
    from app.store.models import Session

    t0, arrays0, spec, ex = simulated_run(base_seconds)
    period = t0.size
    dt = float(t0[1] - t0[0])
    total = int(round(seconds / dt))
    with sessionmaker() as db:
        admin = crud.user_by_name(db, "records-admin") or crud.create_user(
            db, "records-admin", "records-password", is_admin=True
        )
        p = crud.create_patient(
            db,
            {
                "code": code or f"REC-{np.random.default_rng().integers(1e12)}",
                "leg_side": leg_side,
                "body_mass_kg": 75.0,
                "height_m": 1.75,
                "notes": "",
                **_limits(),
            },
            admin,
        )
        rx = crud.create_prescription(
            db,
            p,
            spec.model_dump(mode="json") | {"patient_id": p.id},
            {k: v for k, v in ex.derived.items() if k != "stability"},
            admin,
        )
        s = Session(patient_id=p.id, prescription_id=rx.id, state=state, created_by=admin.id, sim_t=total * dt)
        db.add(s)
        db.flush()
        crud.add_event(db, s.id, "state", "session started", t=0.0, data={"state": states.RUNNING}, commit=False)
        for e in events or []:
            crud.add_event(
                db, s.id, e["kind"], e["message"], t=e.get("t"), cause=e.get("cause"), data=e.get("data"), commit=False
            )
        db.commit()
        sid = s.id
        for seq, first in enumerate(range(0, total, CHUNK)):
            n = min(CHUNK, total - first)
            a = first % period
            idx = (np.arange(a, a + n)) % period
            t = (first + np.arange(n)) * dt
            arrs = {k: np.array(v[idx]) for k, v in arrays0.items()}
            if edit is not None:
                edit(first, t, arrs)
            crud.add_chunk(db, sid, seq, first, t, arrs)
            db.commit()
    return sid
