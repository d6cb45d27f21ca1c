"""Population studies (core.population) as background jobs: submit, poll, read the stored summary."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel, ConfigDict, Field, field_validator
from sqlalchemy import func, select

from app.api.deps import DBDep, SettingsDep, UserDep
from app.api.schemas import Page
from app.errors import NotFound
from app.store import crud
from app.studies import worker
from app.studies.models import Study
from core.comparison import CONTROLLER_NAMES
from core.exercises import EXERCISES
from core.population import MAX_PATIENTS

router = APIRouter(tags=["studies"])
Id = Annotated[int, Path(ge=1, le=2**31 - 1)]


class StudyCreate(BaseModel):
    """What to study: the controllers, how many patients, the exercise, and the seed that draws them."""

    model_config = ConfigDict(extra="forbid")
    controllers: list[Literal[CONTROLLER_NAMES]] = Field(
        default_factory=lambda: list(CONTROLLER_NAMES), min_length=1, max_length=len(CONTROLLER_NAMES)
    )
    n: int = Field(200, ge=1, le=MAX_PATIENTS, description="patients to sample")
    exercise: Literal[EXERCISES] = "hip-rom"
    seed: int = Field(0, ge=0, le=2**31 - 1, description="the same seed draws the same patients")

    @field_validator("controllers")
    @classmethod
    def _distinct(cls, v: list[str]) -> list[str]:
        if len(set(v)) != len(v):
            raise ValueError(f"each controller at most once, got {v}")
        return v


class StudyOut(BaseModel):
    """A study and, once done, its summary (median and 5-95 % per outcome and controller)."""

    model_config = ConfigDict(from_attributes=True)
    id: int
    created_at: datetime
    state: str
    request: dict[str, Any]
    progress: float
    message: str | None
    started_at: datetime | None
    finished_at: datetime | None
    summary: dict[str, Any] | None


def _get(db: Any, sid: int) -> Study:
    s = db.get(Study, sid)
    if s is None:
        raise NotFound(f"study {sid} not found")
    return s


@router.post("/studies", response_model=StudyOut, status_code=202)
def create_study(body: StudyCreate, user: UserDep, db: DBDep, settings: SettingsDep) -> StudyOut:
    """Queue a population study; a low-priority worker process runs it (poll ``GET /studies/{id}``)."""
    s = Study(created_by=user.id, state="queued", request=body.model_dump(mode="json"), progress=0.0)
    db.add(s)
    db.flush()
    crud.audit(db, user, "create", "study", s.id, body.model_dump(mode="json"), commit=False)
    db.commit()
    worker.ensure_worker(settings.db_url)
    return StudyOut.model_validate(s)


@router.get("/studies", response_model=Page)
def list_studies(
    user: UserDep,
    db: DBDep,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
) -> Page:
    """Studies, newest first (summaries included)."""
    worker.mark_stale(db)
    total = db.scalar(select(func.count(Study.id))) or 0
    rows = db.scalars(select(Study).order_by(Study.id.desc()).offset(offset).limit(limit)).all()
    return Page(
        total=total,
        offset=offset,
        limit=limit,
        items=[StudyOut.model_validate(r).model_dump(mode="json") for r in rows],
    )


@router.get("/studies/{study_id}", response_model=StudyOut)
def get_study(study_id: Id, user: UserDep, db: DBDep, settings: SettingsDep) -> StudyOut:
    """One study: its state and progress while it runs, its summary when done."""
    worker.mark_stale(db)
    s = _get(db, study_id)
    if s.state == "queued":
        worker.ensure_worker(settings.db_url)  # e.g. queued before a restart
    db.refresh(s)
    return StudyOut.model_validate(s)
