"""Pydantic request and response bodies of the API.

Every float in a request is finite (NaN and infinity are rejected with 422) and
bounded; strings have length limits; unknown fields are rejected, so a typo
never silently falls back to a default.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, PlainSerializer, StringConstraints
from pydantic_core import PydanticCustomError

from app.live.states import ALL as SESSION_STATES
from core.clinical import JOINTS
from core.control import CONTROLLERS
from core.interaction import MODES

Finite = Annotated[float, Field(allow_inf_nan=False)]

#: The range a datetime filter may name (UTC): every offset of the calendar's edges stays representable.
DATETIME_MIN = datetime(1900, 1, 1)
DATETIME_MAX = datetime(9999, 12, 30, 23, 59, 59)


def utc_naive(d: datetime) -> datetime:
    """A datetime of a request as the store keeps them (naive UTC), or 422 naming the range when it lies
    outside :data:`DATETIME_MIN` .. :data:`DATETIME_MAX` (the conversion of ``9999-12-31T23:59-14:00`` to UTC
    overflows the calendar)."""
    try:
        utc = d if d.tzinfo is None else d.astimezone(timezone.utc).replace(tzinfo=None)
    except OverflowError:
        utc = None
    if utc is None or not DATETIME_MIN <= utc <= DATETIME_MAX:
        raise PydanticCustomError(
            "datetime_range",
            "must lie between {ge} and {le} (UTC)",
            {"ge": DATETIME_MIN.isoformat(), "le": DATETIME_MAX.isoformat()},
        )
    return utc


#: A datetime query parameter or field: ISO 8601, with or without an offset (none: UTC), in range.
UtcDateTime = Annotated[datetime, AfterValidator(utc_naive)]
Deg = Annotated[float, Field(allow_inf_nan=False, ge=-360.0, le=360.0)]
Code = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")
]
Username = Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@\-]+$")
]

ExerciseType = Literal["hip_rom", "knee_rom", "ankle_rom", "combined", "gait"]
#: The vocabularies' keys from their one home (their labels in app.vocabulary)
ControllerName = Literal[tuple(CONTROLLERS)]  # type: ignore[valid-type]
PlantName = Literal["ideal", "realistic", "patient", "mismatch", "disturbance"]
JointName = Literal[JOINTS]  # type: ignore[valid-type]
#: The therapy modes (keys from core.interaction.MODES; labels and explanations in app.vocabulary).
TherapyMode = Literal[MODES]  # type: ignore[valid-type]
Percent = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=100.0)]
SessionState = Literal[SESSION_STATES]  # type: ignore[valid-type]

ROM_FIELDS = (
    "hip_flexion_min_deg",
    "hip_flexion_max_deg",
    "knee_flexion_min_deg",
    "knee_flexion_max_deg",
    "ankle_dorsiflexion_min_deg",
    "ankle_dorsiflexion_max_deg",
)


def iso(dt: datetime | None) -> str | None:
    """ISO 8601 UTC with a ``Z``."""
    return None if dt is None else dt.replace(microsecond=dt.microsecond).isoformat(timespec="milliseconds") + "Z"


class Strict(BaseModel):
    """Base of request bodies: unknown fields are an error."""

    model_config = ConfigDict(extra="forbid")


#: A stored (naive UTC) time, rendered as ISO 8601 with a ``Z`` in JSON.
UtcTime = Annotated[datetime, PlainSerializer(iso, return_type=str, when_used="json")]


class Out(BaseModel):
    """Base of responses: built from ORM objects; times are :data:`UtcTime` (ISO UTC strings)."""

    model_config = ConfigDict(from_attributes=True)


# ---------------------------------------------------------------- auth / users
class TokenOut(BaseModel):
    """OAuth2 token response."""

    access_token: str
    token_type: str = "bearer"
    expires_in: int


class UserCreate(Strict):
    """A new therapist account (admin only)."""

    username: Username
    password: Annotated[str, StringConstraints(min_length=8, max_length=256)]
    is_admin: bool = False


class UserOut(Out):
    """A therapist account (never the hash)."""

    id: int
    username: str
    is_admin: bool
    is_active: bool
    created_at: UtcTime


# ---------------------------------------------------------------- patients
class PatientBase(Strict):
    """Fields shared by create and read. Limits are clinical degrees (docs/design.md)."""

    leg_side: Literal["left", "right"]
    body_mass_kg: Annotated[float, Field(allow_inf_nan=False, ge=20.0, le=250.0)]
    height_m: Annotated[float, Field(allow_inf_nan=False, ge=1.0, le=2.3)]
    hip_flexion_min_deg: Deg | None = None
    hip_flexion_max_deg: Deg | None = None
    knee_flexion_min_deg: Deg | None = None
    knee_flexion_max_deg: Deg | None = None
    ankle_dorsiflexion_min_deg: Deg | None = None
    ankle_dorsiflexion_max_deg: Deg | None = None
    notes: Annotated[str, StringConstraints(max_length=2000)] = Field("", description="diagnosis and notes")
    treated_joint: JointName | None = Field(None, description="the joint being treated: the exercise page opens on it")


class PatientCreate(PatientBase):
    """A new patient. Missing ROM limits default to the clinical norms."""

    code: Code


class PatientUpdate(Strict):
    """Partial update: only the given fields change."""

    leg_side: Literal["left", "right"] | None = None
    body_mass_kg: Annotated[float, Field(allow_inf_nan=False, ge=20.0, le=250.0)] | None = None
    height_m: Annotated[float, Field(allow_inf_nan=False, ge=1.0, le=2.3)] | None = None
    hip_flexion_min_deg: Deg | None = None
    hip_flexion_max_deg: Deg | None = None
    knee_flexion_min_deg: Deg | None = None
    knee_flexion_max_deg: Deg | None = None
    ankle_dorsiflexion_min_deg: Deg | None = None
    ankle_dorsiflexion_max_deg: Deg | None = None
    notes: Annotated[str, StringConstraints(max_length=2000)] | None = None
    treated_joint: JointName | None = Field(None, description="null clears it")


class PatientOut(Out):
    """A stored patient."""

    id: int
    code: str
    leg_side: str
    body_mass_kg: float
    height_m: float
    hip_flexion_min_deg: float
    hip_flexion_max_deg: float
    knee_flexion_min_deg: float
    knee_flexion_max_deg: float
    ankle_dorsiflexion_min_deg: float
    ankle_dorsiflexion_max_deg: float
    notes: str
    treated_joint: str | None = None
    created_at: UtcTime
    updated_at: UtcTime


class Page(BaseModel):
    """A page of a list: ``items`` plus the total count matching the filter."""

    total: int
    offset: int
    limit: int
    items: list[Any]


# ---------------------------------------------------------------- prescriptions
class PrescriptionCreate(Strict):
    """An exercise prescription in clinical terms.

    Ranges: ``hip_flexion_*``, ``knee_flexion_*``, ``ankle_dorsiflexion_*`` in
    clinical degrees; the single-joint exercises need their joint's pair, the
    combined cycle at least one pair (the others are held at rest), the gait
    pattern none (``gait_scale`` shrinks the normative excursions). The length
    is ``repetitions`` or ``duration_s``.

    ``spec_version`` says what the timing fields mean (docs/prescriptions.md).
    **2** (the default): the pace is ``period_s`` (the motion of one cycle, out
    and back), ``speed_deg_s`` (peak joint speed) or ``speed_percent`` (peak
    speed as % of the speed limit); ``hold_flexion_s`` and ``hold_extension_s``
    pause at the two ends of the range and are *added* to the cycle;
    ``warmup_cycles`` run before the repetitions at a growing range and are not
    counted; ``duration_s`` is the time of the repetitions. **1** (every
    prescription stored before this release): ``hold_s`` pauses at both ends
    *within* ``period_s``, the warm-up cycles are the first repetitions and
    ``duration_s`` includes the move to the start.
    """

    spec_version: Literal[1, 2] = Field(2, description="meaning of the timing fields: 2 (CPM-like, default) or 1")
    patient_id: int = Field(ge=1, le=2**31 - 1)
    exercise_type: ExerciseType
    hip_flexion_min_deg: Deg | None = None
    hip_flexion_max_deg: Deg | None = None
    knee_flexion_min_deg: Deg | None = None
    knee_flexion_max_deg: Deg | None = None
    ankle_dorsiflexion_min_deg: Deg | None = None
    ankle_dorsiflexion_max_deg: Deg | None = None
    period_s: Annotated[float, Field(allow_inf_nan=False, ge=0.5, le=600.0)] | None = None
    speed_deg_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1000.0)] | None = None
    speed_percent: (
        Annotated[
            float,
            Field(allow_inf_nan=False, gt=0.0, le=100.0, description="version 2: peak speed as % of the speed limit"),
        ]
        | None
    ) = None
    repetitions: Annotated[int, Field(ge=1, le=10000)] | None = None
    duration_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=86400.0)] | None = None
    hold_flexion_s: Annotated[
        float,
        Field(
            allow_inf_nan=False,
            ge=0.0,
            le=60.0,
            description="version 2: pause at the flexion end of the range "
            "(dorsiflexion for the ankle), added to the cycle",
        ),
    ] = 0.0
    hold_extension_s: Annotated[
        float,
        Field(
            allow_inf_nan=False,
            ge=0.0,
            le=60.0,
            description="version 2: pause at the extension end of the range "
            "(plantarflexion for the ankle), added to the cycle",
        ),
    ] = 0.0
    hold_s: Annotated[
        float,
        Field(allow_inf_nan=False, ge=0.0, le=60.0, description="version 1 only: pause at both ends, within period_s"),
    ] = 0.0
    warmup_cycles: Annotated[int, Field(ge=0, le=100)] = 0
    gait_scale: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1.0)] = 1.0
    controller: ControllerName = "cgpd"
    gains: dict[Annotated[str, StringConstraints(max_length=32)], Finite | list[Finite] | list[list[Finite]]] | None = (
        Field(None, max_length=16)
    )
    plant: PlantName = "patient"
    control_rate_hz: Annotated[float, Field(allow_inf_nan=False, ge=100.0, le=20000.0)] | None = None
    max_speed_deg_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1000.0)] | None = None
    notes: Annotated[str, StringConstraints(max_length=2000)] = ""
    protocol_id: int | None = Field(None, ge=1, le=2**31 - 1, description="the patient's protocol it is made from")
    # ---- therapy modes (issue 13, docs/modes.md); the defaults are the passive motion of before
    mode: TherapyMode = Field(
        "passive",
        description="passive (the robot moves the leg) | assist_as_needed | active_assist | resistive | transparent",
    )
    guidance_pct: Percent | None = Field(
        None, description="assist-as-needed and active assist: the (starting) guidance, 0-100 %; default 100"
    )
    resistance_nm: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)] | None = Field(
        None,
        description="resistive mode: the load the patient should meet, as the RMS torque he feels [N m]; "
        "default a fixed damper",
    )
    patient_strength_pct: Percent = Field(
        0.0,
        description="the simulated patient's effort: strength as % of "
        "normative maximal joint torques; 0 = a passive leg",
    )
    patient_fatigue: bool = Field(False, description="the simulated patient tires with the work he does")


class PrescriptionOut(Out):
    """A stored prescription: the accepted spec and what was derived from it."""

    id: int
    patient_id: int
    exercise_type: str
    controller: str
    spec: dict[str, Any]
    derived: dict[str, Any]
    created_at: UtcTime
    protocol_id: int | None = None


# ---------------------------------------------------------------- protocols
ProgressionEnd = Literal["flexion", "extension", "both"]
Progression = Annotated[
    float,
    Field(allow_inf_nan=False, ge=0.0, le=30.0, description="degrees added per completed session of the protocol"),
]


class ProtocolCreate(Strict):
    """Save a prescription as one of the patient's protocols, with an optional progression."""

    name: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=120)]
    prescription: PrescriptionCreate
    progression_deg: Progression = 0.0
    progression_end: ProgressionEnd = Field(
        "flexion",
        description="the end of each range that progresses "
        "(flexion: the maximum, dorsiflexion for the ankle; extension: the "
        "minimum) or both",
    )


class ProtocolUpdate(Strict):
    """Rename, archive (or restore) a protocol, or change its progression."""

    name: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=120)] | None = None
    archived: bool | None = None
    progression_deg: Progression | None = None
    progression_end: ProgressionEnd | None = None


class ProtocolOut(Out):
    """A stored protocol and how far its progression has come."""

    id: int
    patient_id: int
    name: str
    spec: dict[str, Any]
    progression_deg: float
    progression_end: str
    archived: bool
    created_at: UtcTime
    completed_sessions: int = 0


class NoteIn(Strict):
    """The therapist's part of a session's clinical record."""

    therapist: Annotated[str, StringConstraints(strip_whitespace=True, max_length=120)] = ""
    comments: Annotated[str, StringConstraints(max_length=4000)] = ""


# ---------------------------------------------------------------- sessions
class SessionCreate(Strict):
    """A session to run a prescription."""

    prescription_id: int = Field(ge=1, le=2**31 - 1)


class CommandOut(BaseModel):
    """What became of the request just made: the runner's acknowledgement, if it came in time."""

    id: int
    kind: str
    acknowledged: bool = Field(description="the runner acted on it (or refused it) within REHAB_COMMAND_ACK_S")
    applied: bool | None = Field(None, description="whether it changed anything (false: e.g. already paused)")
    latency_ms: float | None = Field(None, description="from the API receiving the request to the runner acting")
    drive_cut: bool | None = Field(None, description="emergency stop: the runner cut the drive")


class SessionOut(Out):
    """A session and, while a runner drives it, its runner's status (``live``) and owner (``station``)."""

    id: int
    patient_id: int
    prescription_id: int
    state: str
    created_at: UtcTime
    started_at: UtcTime | None
    ended_at: UtcTime | None
    estop_latched: bool
    end_reason: str | None
    sim_t: float
    station: str | None = None
    supervised: bool = False
    live: dict[str, Any] | None = None
    command: CommandOut | None = None


class StationOut(Out):
    """A registered service process (a station runs sessions; an API serves requests)."""

    name: str
    roles: list[str]
    host: str
    pid: int
    started_at: UtcTime
    heartbeat_at: UtcTime
    version: str
    live_sessions: int | None = None
    #: a station's runner processes: "preparing" (a start is refused until they are ready), "ready" or "failed"
    runners: str | None = None
    runners_detail: str | None = None  #: why they could not be prepared


class StartRequest(Strict):
    """Which station (robot) runs the session; default: this service's own, or the only one running."""

    station: Annotated[str, StringConstraints(min_length=1, max_length=128)] | None = None
    supervised: bool | None = Field(
        None,
        description=(
            "whether a supervising page must be heard from (a heartbeat, POST /supervision) or the session pauses. "
            "A session started from the dashboard is always supervised; an API client's is supervised unless it "
            "asks for false, which the service allows only with REHAB_ALLOW_UNSUPERVISED"
        ),
    )


class SupervisionIn(Strict):
    """A page's heartbeat: the live sessions it shows, with their stop, to a person."""

    sessions: list[Annotated[int, Field(ge=1, le=2**31 - 1)]] = Field(default_factory=list, max_length=64)


class LiveSessionOut(Out):
    """A live session as a stop bar shows it."""

    id: int
    patient_id: int
    patient_code: str
    state: str
    station: str | None
    supervised: bool


class SupervisionOut(BaseModel):
    """What a heartbeat reached, and every live session (the stop bars a page must show)."""

    heard: list[int]
    live: list[LiveSessionOut]
    timeout_s: float


class EventOut(Out):
    """A session event."""

    id: int
    session_id: int
    ts: UtcTime
    t: float | None
    kind: str
    cause: str | None
    message: str
    data: dict[str, Any] | None


class StopRequest(Strict):
    """Optional reason for stop / emergency stop / reset."""

    reason: Annotated[str, StringConstraints(max_length=500)] = ""


class GuidanceRequest(Strict):
    """The guidance of a live assist-as-needed or active-assist session, from now on."""

    guidance_pct: Percent


class DisturbanceRequest(Strict):
    """A torque pulse applied to a live session's plant (clinical testing / demo)."""

    joint: JointName
    magnitude_nm: Annotated[float, Field(allow_inf_nan=False, ge=-500.0, le=500.0)]
    duration_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)] = 0.2


# ---------------------------------------------------------------- comparisons
#: The modes a comparison can run side by side (passive is the controller comparison).
ComparedMode = Literal["assist_as_needed", "active_assist", "resistive", "transparent"]


class ComparisonCreate(Strict):
    """Run CGPD, IDPD and fuzzy (``compare = controllers``), or therapy modes with one simulated patient
    (``compare = modes``), on one exercise.

    In a mode comparison the prescription's exercise runs once per mode of ``modes`` (2-4 of them;
    default active assist, assist as needed and resistive) on this patient's leg with the simulated
    patient of ``patient_strength_pct``, each mode at its defaults (full starting guidance, the
    default resistive load); ``scenario`` and ``gains`` are for the controllers and are then refused.

    Give a stored ``prescription_id`` or an inline ``prescription`` (its
    exercise is the reference). ``scenario`` is one of ``core.scenarios``:
    ``ideal`` (the paper), ``realistic`` (motors, friction, encoder),
    ``patient`` (this patient's leg, friction, spasticity, encoder),
    ``mismatch`` (links 30 % heavier than the controllers believe),
    ``disturbance`` (torque pulses). Only ``patient`` carries the patient's
    leg. ``duration_s`` caps the run.
    """

    prescription_id: int | None = Field(None, ge=1, le=2**31 - 1)
    prescription: PrescriptionCreate | None = None
    scenario: PlantName = "ideal"
    duration_s: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=120.0)] = 20.0
    max_points: Annotated[int, Field(ge=10, le=20000)] = 2000
    gains: (
        dict[
            ControllerName,
            dict[Annotated[str, StringConstraints(max_length=32)], Finite | list[Finite] | list[list[Finite]]],
        ]
        | None
    ) = None
    compare: Literal["controllers", "modes"] = "controllers"
    modes: Annotated[list[ComparedMode], Field(min_length=2, max_length=4)] | None = None
    patient_strength_pct: Annotated[float, Field(allow_inf_nan=False, ge=1.0, le=100.0)] = Field(
        60.0, description="mode comparison: the simulated patient's strength [% of normative maximal torques]"
    )


class ComparisonOut(Out):
    """A stored comparison."""

    id: int
    created_at: UtcTime
    prescription_id: int | None
    scenario: str
    request: dict[str, Any]
    metrics: dict[str, Any]
    curves: dict[str, Any] | None = None


class AuditOut(Out):
    """An audit log entry."""

    id: int
    ts: UtcTime
    user_id: int | None
    username: str | None
    action: str
    entity_type: str
    entity_id: int | None
    detail: dict[str, Any] | None


class ErrorOut(BaseModel):
    """An error other than a validation failure: ``detail`` says what went wrong."""

    detail: str | list[Any] | dict[str, Any]


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for the error statuses a route can answer with."""
    text = {
        401: "Not authenticated (no, an expired or a revoked token)",
        403: "Not allowed (administrators only, or a cookie-authenticated change without X-Requested-With)",
        404: "Unknown id",
        409: "The current state does not allow this",
        413: "Request body too large",
        429: "Too many failed logins (see Retry-After)",
    }
    return {c: {"model": ErrorOut, "description": text[c]} for c in codes}
