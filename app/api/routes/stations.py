"""``GET /api/v1/stations``: the service processes registered on the store (stations run sessions)."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import DBDep, SettingsDep, UserDep
from app.api.schemas import StationOut
from app.store import leases

router = APIRouter(tags=["stations"])


@router.get("/stations", response_model=list[StationOut])
def list_stations(user: UserDep, db: DBDep, settings: SettingsDep) -> list[StationOut]:
    """Every service process with a fresh heartbeat: its name, roles, host, pid and, for a station, how
    many live sessions it runs and whether its runner processes are ready (``runners``). A session is
    started on one of the stations (``POST /sessions/{id}/start`` with ``station``)."""
    out = []
    for p in leases.live_processes(db, settings.lease_s):
        roles = p.roles.split(",")
        out.append(
            StationOut(
                name=p.name,
                roles=roles,
                host=p.host,
                pid=p.pid,
                started_at=p.started_at,
                heartbeat_at=p.heartbeat_at,
                version=p.version,
                live_sessions=leases.live_count(db, p.name) if "station" in roles else None,
                runners=p.runners,
                runners_detail=p.runners_detail,
            )
        )
    return out
