"""What every export of a session carries: its metadata, summary, events and a stream of its samples.

:func:`load` reads the small parts once (in the request's database session);
:meth:`SessionRecord.blocks` streams the samples chunk by chunk from a
database session of its own, so a streamed response never holds more than
one batch of chunks in memory, whatever the session's length.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Iterator

import numpy as np
from sqlalchemy.exc import SQLAlchemyError

from app.export import timeline
from app.live import states
from app.store import crud, samples, stats
from app.store.guard import store_error_text

log = logging.getLogger("rehab.export")

#: Exports and the formats' metadata say which software wrote them.
SOFTWARE = "rehab-robot"


def software_version() -> str:
    """The installed package version."""
    try:
        return metadata.version("rehab-robot")
    except metadata.PackageNotFoundError:  # pragma: no cover - running from a source tree without install
        return "unknown"


@dataclass
class Block:
    """Consecutive kept samples: global indices, time [s] and the stored fields (n, 3), SI units."""

    index: np.ndarray
    t: np.ndarray
    arrays: dict[str, np.ndarray]


def join(blocks: list[Block]) -> Block:
    """Consecutive blocks as one."""
    if len(blocks) == 1:
        return blocks[0]
    return Block(
        np.concatenate([b.index for b in blocks]),
        np.concatenate([b.t for b in blocks]),
        {f: np.concatenate([b.arrays[f] for b in blocks]) for f in blocks[0].arrays},
    )


@dataclass
class SessionRecord:
    """A session as the exports see it."""

    session: dict[str, Any]
    patient: dict[str, Any]
    prescription: dict[str, Any]
    summary: dict[str, Any]
    events: list[dict[str, Any]]
    sample_count: int
    sample_rate_hz: float | None
    sessionmaker: Callable[[], Any]

    @property
    def id(self) -> int:
        return int(self.session["id"])

    def index_range(self, t_from: float | None = None, t_to: float | None = None) -> tuple[int, int]:
        """Sample indices ``[i0, i1)`` of the samples within [t_from, t_to]."""
        with self.sessionmaker() as db:
            i0 = self._edge(db, t_from, "left") if t_from is not None else 0
            i1 = self._edge(db, t_to, "right") if t_to is not None else self.sample_count
        return i0, max(i0, min(i1, self.sample_count))

    def _edge(self, db: Any, t: float, side: str) -> int:
        for row, ts, _ in crud.iter_chunks(db, self.id, t_from=t, batch=1):
            return int(row.first_index + np.searchsorted(ts, t, side=side))
        return self.sample_count

    def blocks(self, decimate: int = 1, t_from: float | None = None, t_to: float | None = None) -> Iterator[Block]:
        """The samples with index divisible by ``decimate`` within [t_from, t_to], chunk by chunk."""
        with self.sessionmaker() as db:
            for row, t, arrs in crud.iter_chunks(db, self.id, t_from=t_from, t_to=t_to):
                idx = row.first_index + np.arange(row.n)
                keep = (idx % decimate) == 0
                if t_from is not None:
                    keep &= t >= t_from
                if t_to is not None:
                    keep &= t <= t_to
                if keep.all():
                    yield Block(idx, t, arrs)
                elif keep.any():
                    yield Block(idx[keep], t[keep], {f: a[keep] for f, a in arrs.items()})

    def batches(
        self, rows: int, decimate: int = 1, t_from: float | None = None, t_to: float | None = None
    ) -> Iterator[Block]:
        """:meth:`blocks` joined into blocks of at least ``rows`` samples (the last may be shorter)."""
        pending: list[Block] = []
        count = 0
        for block in self.blocks(decimate, t_from, t_to):
            pending.append(block)
            count += block.t.size
            if count >= rows:
                yield join(pending)
                pending, count = [], 0
        if pending:
            yield join(pending)

    def metadata(self) -> dict[str, Any]:
        """Who, what and how, for the formats' headers (JSON-friendly)."""
        rx = self.prescription
        return {
            "software": SOFTWARE,
            "software_version": software_version(),
            "sample_format_version": samples.FORMAT_VERSION,
            "session_id": self.id,
            "state": self.session["state"],
            "started_at": self.session.get("started_at"),
            "ended_at": self.session.get("ended_at"),
            "patient_code": self.patient["code"],
            "leg_side": self.patient["leg_side"],
            "body_mass_kg": self.patient["body_mass_kg"],
            "height_m": self.patient["height_m"],
            "prescription_id": rx["id"],
            "exercise_type": rx["spec"].get("exercise_type"),
            "controller": rx["spec"].get("controller"),
            "gains": rx["spec"].get("gains"),
            "plant": rx["spec"].get("plant", "patient"),
            "prescription": rx["spec"],
            "control_rate_hz": rx["derived"].get("control_rate_hz"),
            "sample_rate_hz": self.sample_rate_hz,
            "samples": self.sample_count,
        }

    def repetition_starts(self) -> list[float]:
        """Simulated start time of each repetition that began."""
        end_t = self.summary.get("t_last") or float(self.session.get("sim_t") or 0.0)
        try:
            return timeline.repetition_starts(self.prescription["derived"], self.events, end_t)
        except (KeyError, TypeError):
            return []

    def safety_events(self) -> list[dict[str, Any]]:
        """Safety trips and emergency stops (not the resets of a latch)."""
        return [e for e in self.events if e["kind"] == "safety" and e.get("cause") != "reset"]


def summary(db: Any, sid: int) -> dict[str, Any]:
    """The session's summary: the stored one if it is final (or the session is still live), else folded from the
    stored statistics (one row, never a pass over the samples) and, once the session has ended, stored as final.

    Includes ``t_first`` and ``t_last`` of the samples. Storing it is a cache, not the answer: a store that
    refuses that write (full disk, lost file) still gets the summary computed and returned (a read is answered),
    and it is stored at a later read once the store takes writes again.
    """
    s = crud.get_session(db, sid)
    if s.summary is not None and (s.summary.get("final") or s.state not in states.FINAL):
        return s.summary
    crud.ensure_indexed(db, sid)
    acc = stats.accumulator(db, sid)
    _, evs = crud.list_events(db, sid, None, 0, 100000)
    evd = [{"kind": e.kind, "cause": e.cause, "message": e.message, "t": e.t, "data": e.data} for e in evs]
    try:
        derived = crud.get_prescription(db, s.prescription_id).derived
        reps: int | None = timeline.repetitions_done(derived, evd, acc.t_last or 0.0)
    except (KeyError, TypeError, ValueError, LookupError):
        reps = None
    data = {**acc.result(reps, evd), "t_first": acc.t_first, "t_last": acc.t_last}
    if s.state in states.FINAL:
        data["final"] = True
        try:
            crud.set_session_fields(db, sid, summary=data)
        except SQLAlchemyError as exc:
            db.rollback()
            log.warning(
                "session %s: its final summary was computed but not stored (%s); it is computed again at the next read",
                sid,
                store_error_text(exc),
            )
    return data


def load(db: Any, sid: int, sessionmaker: Callable[[], Any]) -> SessionRecord:
    """The record of session ``sid`` (:class:`app.errors.NotFound` if there is none)."""
    from app.api.schemas import EventOut, SessionOut

    s = crud.get_session(db, sid)
    rx = crud.get_prescription(db, s.prescription_id)
    p = crud.get_patient(db, s.patient_id)
    _, evs = crud.list_events(db, sid, None, 0, 100000)
    crud.ensure_indexed(db, sid)
    st = stats.get(db, sid)
    interval = st.sample_interval_s if st is not None else None
    return SessionRecord(
        session=SessionOut.model_validate(s).model_dump(mode="json"),
        patient={
            "id": p.id,
            "code": p.code,
            "leg_side": p.leg_side,
            "body_mass_kg": p.body_mass_kg,
            "height_m": p.height_m,
        },
        prescription={"id": rx.id, "spec": rx.spec, "derived": rx.derived},
        summary=summary(db, sid),
        events=[EventOut.model_validate(e).model_dump(mode="json") for e in evs],
        sample_count=st.samples if st is not None else crud.sample_count(db, sid),
        sample_rate_hz=round(1.0 / interval, 6) if interval else None,
        sessionmaker=sessionmaker,
    )
