"""The messages a runner publishes about its live session: one schema for every producer and consumer.

A runner (``app.live.runner``) produces them; they travel to its station over
a pipe and to other service processes over the store (``app.live.channel``);
every process fans them out on its :class:`app.live.bus.StateBus` to the
telemetry WebSocket, the viewer and the API's ``live`` status. SI units.

* :class:`StateMessage` - the latest state of the leg, published every runner
  tick (50 Hz); subscribers keep only the newest one per session.
* :class:`EventMessage` - something that happened (a safety trip, a note, a
  state change); never dropped by the runner, bounded per subscriber.
* :class:`StatusMessage` - the session's state changed (``state`` is a
  session state of :mod:`app.live.states`, or ``"ended"`` when the runner
  finished).
* :class:`SessionMessage` - a live session appeared (``action: "created"``,
  with :class:`SessionInfo`) or its runner finished (``"ended"``).
"""

from __future__ import annotations

import functools
import json
import math
from typing import Any, Literal, TypedDict, get_type_hints

#: Longest text a message carries (a NOTIFY payload is limited to 8000 bytes; the store keeps the whole event).
MAX_TEXT = 2000


class PatientInfo(TypedDict, total=False):
    """What the viewer needs to draw the patient's leg."""

    code: str
    leg_side: str
    body_mass_kg: float
    height_m: float


class SessionInfo(TypedDict, total=False):
    """Who and what a live session is (sent with its creation and with every state)."""

    patient: PatientInfo
    plant: str
    controller: str  #: the passive motion's controller (not used in a therapy mode)
    mode: str  #: the therapy mode (``passive``: the controller moves the leg)
    exercise_type: str
    station: str
    lengths_m: list[float]  #: the robot's link lengths (the drawn leg)


class RunnerStatus(TypedDict, total=False):
    """The runner's own view: served as ``live`` by ``GET /sessions/{id}``."""

    mode: str  #: running | paused | stopping | halted | done
    sim_t: float
    exercise_t: float
    repetitions: int
    cycles: int
    planned_duration_s: float
    lag_s: float
    max_lag_s: float
    ticks: int
    estop_latched: bool
    trip: dict[str, Any] | None
    station: str
    pid: int
    started_wall: float  #: time.time() when the loop started (wall - started_wall - sim_t is the drift)
    drive_cut_t: float | None  #: simulated time of the drive cut (None: the drive was not cut)
    supervised: bool  #: a supervising page must keep being heard from (else the session pauses)
    therapy_mode: str  #: core.interaction.MODES (passive: the robot moves the leg)
    guidance_pct: float | None  #: assist-as-needed and active assist: the guidance now [%]


class StateMessage(TypedDict, total=False):
    """The latest state of a live session's leg."""

    type: Literal["state"]
    session_id: int
    t: float  #: simulated time [s]
    wall: float  #: publisher's time.time() [s]
    state: str  #: the runner's mode
    q: list[float | None]
    qd: list[float | None]
    q_ref: list[float | None]
    tau: list[float | None]
    error: list[float | None]
    clinical_deg: list[float | None]
    clinical_ref_deg: list[float | None]
    repetitions: int
    cycles: int
    exercise_t: float
    lag_s: float
    tripped: bool
    estop: bool
    status: RunnerStatus
    info: SessionInfo
    # a therapy mode only:
    interaction_nm: list[float | None]  #: the torque sensor's reading per joint [N m]
    patient_nm: list[float | None]  #: the simulated patient's voluntary torque per joint [N m]
    patient_capacity_nm: list[float | None]  #: the torque he could give now (strength x fatigue) [N m]
    guidance_pct: float  #: the guidance now [%]
    participation_pct: float | None  #: his share of the positive work so far [%]


class EventMessage(TypedDict, total=False):
    """A session event, as stored in ``session_events``."""

    type: Literal["event"]
    session_id: int
    kind: str  #: state | safety | info
    cause: str | None
    message: str
    t: float
    data: dict[str, Any] | None


class StatusMessage(TypedDict, total=False):
    """The session's state changed."""

    type: Literal["status"]
    session_id: int
    state: str
    t: float
    trip: dict[str, Any] | None
    final: bool


class SessionMessage(SessionInfo, total=False):
    """A live session appeared (with its :class:`SessionInfo`) or its runner finished."""

    type: Literal["session"]
    session_id: int
    action: Literal["created", "ended"]


Message = StateMessage | EventMessage | StatusMessage | SessionMessage
#: Each message's schema by its ``type``.
SCHEMAS: dict[str, type] = {
    "state": StateMessage,
    "event": EventMessage,
    "status": StatusMessage,
    "session": SessionMessage,
}


def problems(msg: Any) -> list[str]:
    """What makes ``msg`` not a message of this schema (``[]``: it is one): an unknown ``type``, no integer
    ``session_id``, a key its type does not declare, or a :class:`StateMessage`'s ``info`` or ``status`` with
    keys their types do not declare. The tests check what the runner really publishes with it."""
    if not isinstance(msg, dict) or msg.get("type") not in SCHEMAS:
        return [f"not a live message: type {msg.get('type') if isinstance(msg, dict) else type(msg).__name__!r}"]
    out = [] if isinstance(msg.get("session_id"), int) else ["session_id: missing or not an integer"]
    out += [f"{msg['type']}: undeclared key {k!r}" for k in msg if k not in _keys(SCHEMAS[msg["type"]])]
    for key, schema in (("info", SessionInfo), ("status", RunnerStatus)):
        if msg["type"] == "state" and isinstance(msg.get(key), dict):
            out += [f"state.{key}: undeclared key {k!r}" for k in msg[key] if k not in _keys(schema)]
    return out


@functools.lru_cache(maxsize=None)
def _keys(schema: type) -> frozenset[str]:
    """The keys a TypedDict declares, its bases' included."""
    return frozenset(get_type_hints(schema))


def finite_list(values: Any) -> list[float | None]:
    """Floats for JSON, ``None`` for NaN and infinities."""
    return [float(x) if math.isfinite(float(x)) else None for x in values]


def clip_text(msg: dict[str, Any]) -> dict[str, Any]:
    """Shorten an event's message so that the whole message stays small on the wire."""
    m = msg.get("message")
    if isinstance(m, str) and len(m) > MAX_TEXT:
        msg = {**msg, "message": m[:MAX_TEXT] + " …"}
    return msg


def encode(msg: dict[str, Any]) -> str:
    """A message as compact JSON (NaN is not valid JSON: producers send ``None``)."""
    return json.dumps(clip_text(msg), separators=(",", ":"), allow_nan=False, default=str)


def decode(text: str) -> dict[str, Any]:
    """Inverse of :func:`encode`; ``ValueError`` for anything that is not a message."""
    msg = json.loads(text)
    if not isinstance(msg, dict) or msg.get("type") not in SCHEMAS or not isinstance(msg.get("session_id"), int):
        raise ValueError("not a live message")
    return msg
