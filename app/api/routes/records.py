"""A session's record: events, summary, samples and the whole-log exports (CSV, JSON, Parquet, C3D, FHIR)."""

from __future__ import annotations

import json
from typing import Annotated, Any, Iterator

import numpy as np
from fastapi import APIRouter, Path, Query
from fastapi.responses import JSONResponse, Response, StreamingResponse

from app.api.deps import AuditDep, DBDep, SessionmakerDep, UserDep
from app.api.schemas import EventOut, Page
from app.clinic.record import clinical_extremes
from app.errors import FieldError
from app.export import c3d, fhir, parquet, record, text
from app.store import crud, pyramid, samples
from core.clinical import joint_to_clinical_deg

router = APIRouter(tags=["sessions"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]
Decimate = Annotated[int, Query(ge=1, le=10**7, description="keep every n-th sample")]
TFrom = Annotated[float | None, Query(ge=0, le=1e6, description="first time [s]")]
TTo = Annotated[float | None, Query(ge=0, le=1e6, description="last time [s]")]


@router.get("/sessions/{session_id}/events", response_model=Page)
def events(
    session_id: Id,
    user: UserDep,
    db: DBDep,
    audit: AuditDep,
    kind: Annotated[str | None, Query(pattern="^(state|safety|info)$")] = None,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
) -> Page:
    """The session's events in order (state changes, safety trips, notes)."""
    crud.get_session(db, session_id)
    total, rows = crud.list_events(db, session_id, kind, offset, limit)
    audit.read(user, "read_events", "session", session_id)
    return Page(
        total=total,
        offset=offset,
        limit=limit,
        items=[EventOut.model_validate(e).model_dump(mode="json") for e in rows],
    )


@router.get("/sessions/{session_id}/summary")
def summary(session_id: Id, user: UserDep, db: DBDep, audit: AuditDep) -> dict:
    """Duration, repetitions, ROM achieved per joint, RMS / max tracking error, ISE, peak / RMS torque, safety events.

    The stored final summary, or the statistics folded as the chunks were stored (one row, never a pass over
    the samples; stored as final once the session has ended).
    """
    s = crud.get_session(db, session_id)
    audit.read(user, "read_summary", "session", session_id)
    data = record.summary(db, session_id)
    return {"session_id": s.id, "state": s.state, "estop_latched": s.estop_latched, "end_reason": s.end_reason, **data}


def _window(t_from: float | None, t_to: float | None) -> None:
    if t_from is not None and t_to is not None and t_to < t_from:
        raise FieldError("t_to", f"t_to ({t_to:g} s) is before t_from ({t_from:g} s)", limit=t_from, loc_prefix="query")


@router.get("/sessions/{session_id}/samples")
def get_samples(
    session_id: Id,
    user: UserDep,
    db: DBDep,
    audit: AuditDep,
    offset: Annotated[int, Query(ge=0, le=2**40, description="first sample index")] = 0,
    limit: Annotated[int, Query(ge=1, le=20000)] = 2000,
    decimate: Decimate = 1,
    max_points: Annotated[
        int | None,
        Query(
            ge=1,
            le=20000,
            description="an envelope of at most this many points over the rest of the session (or window)",
        ),
    ] = None,
    t_from: TFrom = None,
    t_to: TTo = None,
    envelope: Annotated[
        str | None,
        Query(
            max_length=200,
            description="with max_points: the fields "
            "whose min and max to add, comma-separated (q, qd, q_ref, "
            "qd_ref, tau, error, clinical_deg, clinical_ref_deg)",
        ),
    ] = None,
) -> Any:
    """Full-rate samples (SI units; clinical angles in degrees), paged by sample index and decimated.

    ``next_offset`` continues the page (``null`` at the end). With ``max_points`` the answer is read from the
    session's min / max / mean pyramid (O(max_points) stored data, whatever the session's length): each point is
    a run of consecutive samples (``index`` its first sample, ``count`` its length), the channels hold the run's
    mean, ``min`` and ``max`` the extremes of the fields named in ``envelope``, ``nonfinite`` how many of the
    run's values were not finite.
    """
    _window(t_from, t_to)
    wanted = [f for f in (envelope or "").split(",") if f]
    bad = [f for f in wanted if f not in ENVELOPE_FIELDS]
    if bad:
        raise FieldError(
            "envelope",
            f"unknown field {bad[0]!r}; choose from {', '.join(ENVELOPE_FIELDS)}",
            limit=list(ENVELOPE_FIELDS),
            loc_prefix="query",
        )
    crud.get_session(db, session_id)
    crud.ensure_indexed(db, session_id)
    total = crud.sample_count(db, session_id)
    if max_points is not None:
        env = pyramid.read(db, session_id, max_points, offset, t_from, t_to)
        audit.read(user, "read_samples", "session", session_id, {"offset": offset, "n": len(env)})
        return _envelope_response(
            {
                "session_id": session_id,
                "total": total,
                "offset": offset,
                "n": len(env),
                "next_offset": None,
                "decimate": max(1, round(float(env.n.mean()))) if len(env) else 1,
            },
            env,
            wanted,
        )
    t, arrs, idx = crud.read_samples(db, session_id, offset, limit, decimate, t_from, t_to)
    nxt = int(idx[-1]) + decimate if idx.size and int(idx[-1]) + decimate < total and idx.size >= limit else None
    audit.read(user, "read_samples", "session", session_id, {"offset": offset, "n": int(t.size)})
    return {
        "session_id": session_id,
        "total": total,
        "offset": offset,
        "decimate": decimate,
        "n": int(t.size),
        "next_offset": nxt,
        "index": idx.tolist(),
        **samples.to_json(t, arrs),
    }


ENVELOPE_FIELDS = samples.FIELDS + ("clinical_deg", "clinical_ref_deg")


def _envelope_response(head: dict[str, Any], env: pyramid.Envelope, extremes: list[str]) -> Response:
    """``head`` plus the points: the mean of every field as :func:`samples.to_json` names them (``null`` where a
    point has no finite value), the counts, and ``min`` / ``max`` of the fields in ``extremes``.

    The arrays are written by the export's compiled formatter (9 significant digits): json.dumps of the
    ~100 000 numbers of 3 000 points took longer than reading them from the pyramid.
    """
    with np.errstate(invalid="ignore"):
        mean, (lo, hi) = env.mean(), env.bounds()
        clin = {"mean": (joint_to_clinical_deg(mean[:, 0:3]), joint_to_clinical_deg(mean[:, 6:9]))}
        ext = [clinical_extremes(lo[:, q], hi[:, q]) for q in (slice(0, 3), slice(6, 9))]
        clin["min"], clin["max"] = (ext[0][0], ext[1][0]), (ext[0][1], ext[1][1])

    def fields(m: np.ndarray, which: str, keep: list[str]) -> list[bytes]:
        cols = {f: m[:, 3 * k : 3 * k + 3] for k, f in enumerate(samples.FIELDS)}
        cols["clinical_deg"], cols["clinical_ref_deg"] = clin[which]
        return [f'"{f}":'.encode() + text.json_matrix(cols[f]) for f in keep]

    nonfinite = (env.n[:, None] - env.finite).sum(axis=1)
    parts = [
        json.dumps(
            {
                **head,
                "t": np.round((env.t0 + env.t1) / 2, 6).tolist(),
                "index": env.first.tolist(),
                "count": env.n.tolist(),
                "nonfinite": nonfinite.tolist(),
            }
        )[:-1].encode()
    ]
    parts += fields(mean, "mean", list(ENVELOPE_FIELDS))
    for name, m in (("min", lo), ("max", hi)):
        if extremes:
            parts.append(f'"{name}":{{'.encode() + b",".join(fields(m, name, extremes)) + b"}")
    return Response(b",".join(parts) + b"}", media_type="application/json")


# ---------------------------------------------------------------- exports
def _record(sessionmaker: Any, db: Any, sid: int) -> record.SessionRecord:
    return record.load(db, sid, sessionmaker)


def _download(body: Iterator[bytes], media: str, sid: int, ext: str) -> StreamingResponse:
    return StreamingResponse(
        body, media_type=media, headers={"Content-Disposition": f'attachment; filename="session-{sid}.{ext}"'}
    )


@router.get(
    "/sessions/{session_id}/export.csv",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {"schema": {"type": "string"}}}, "description": "CSV, one row per sample"}
    },
)
def export_csv(
    session_id: Id, sm: SessionmakerDep, user: UserDep, db: DBDep, audit: AuditDep, decimate: Decimate = 1
) -> StreamingResponse:
    """Every sample as CSV (header row first; non-finite values as ``nan``, ``inf``, ``-inf``)."""
    rec = _record(sm, db, session_id)
    audit.read(user, "export_csv", "session", session_id, {"decimate": decimate})
    return _download(text.csv_stream(rec, decimate), "text/csv", session_id, "csv")


@router.get(
    "/sessions/{session_id}/export.json",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"application/json": {"schema": {"type": "object"}}}, "description": "The whole session log"}
    },
)
def export_json(
    session_id: Id, sm: SessionmakerDep, user: UserDep, db: DBDep, audit: AuditDep, decimate: Decimate = 1
) -> StreamingResponse:
    """The whole session log as JSON: session, prescription, patient code, summary, events, metadata, samples
    (``samples.columns`` names the entries of each row of ``samples.rows``; non-finite values are the strings
    ``"NaN"``, ``"Infinity"``, ``"-Infinity"``)."""
    rec = _record(sm, db, session_id)
    body = text.json_stream(rec, decimate)
    audit.read(user, "export_json", "session", session_id, {"decimate": decimate})
    return _download(body, "application/json", session_id, "json")


@router.get(
    "/sessions/{session_id}/export.parquet",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}}},
            "description": "Parquet, one row per sample, metadata in the schema",
        }
    },
)
def export_parquet(
    session_id: Id, sm: SessionmakerDep, user: UserDep, db: DBDep, audit: AuditDep, decimate: Decimate = 1
) -> StreamingResponse:
    """Every sample as a Parquet table (typed columns with units; the session's metadata in the schema)."""
    rec = _record(sm, db, session_id)
    audit.read(user, "export_parquet", "session", session_id, {"decimate": decimate})
    return _download(parquet.stream(rec, decimate), "application/vnd.apache.parquet", session_id, "parquet")


@router.get(
    "/sessions/{session_id}/export.c3d",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
            "description": "C3D: angles as points, torques and errors as analog channels, events",
        }
    },
)
def export_c3d(
    session_id: Id,
    sm: SessionmakerDep,
    user: UserDep,
    db: DBDep,
    audit: AuditDep,
    decimate: Decimate = 1,
    t_from: TFrom = None,
    t_to: TTo = None,
) -> StreamingResponse:
    """The session (or the window [t_from, t_to]) as C3D; at most 65 535 frames (422 beyond, naming the
    decimation that fits)."""
    _window(t_from, t_to)
    rec = _record(sm, db, session_id)
    try:
        body = c3d.stream(rec, decimate, t_from, t_to)
    except c3d.TooManyFrames as exc:
        raise FieldError("decimate", str(exc), limit=exc.limit, loc_prefix="query") from None
    audit.read(user, "export_c3d", "session", session_id, {"decimate": decimate, "t_from": t_from, "t_to": t_to})
    return _download(body, "application/octet-stream", session_id, "c3d")


@router.get(
    "/sessions/{session_id}/export.fhir.json",
    responses={
        200: {"content": {"application/fhir+json": {"schema": {"type": "object"}}}, "description": "FHIR R4 Bundle"}
    },
)
def export_fhir(session_id: Id, sm: SessionmakerDep, user: UserDep, db: DBDep, audit: AuditDep) -> JSONResponse:
    """The session as a FHIR R4 Bundle: pseudonymous Patient, Procedure, Observations, DetectedIssues."""
    data = fhir.bundle(_record(sm, db, session_id))
    audit.read(user, "export_fhir", "session", session_id)
    return JSONResponse(
        data,
        media_type="application/fhir+json",
        headers={"Content-Disposition": f'attachment; filename="session-{session_id}.fhir.json"'},
    )
