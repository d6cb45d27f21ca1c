"""Service settings from environment variables (pydantic-settings).

Every field of :class:`Settings` is read from ``REHAB_<FIELD>`` (``DATABASE_URL`` for
``database_url``); the docstring under each field is its documentation, and the table of
docs/service.md ("Configuration") is generated from them when the site is built.
"""

from __future__ import annotations

import socket
from functools import cached_property
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """All knobs of the service; each field is ``REHAB_<FIELD>``, documented by its docstring."""

    model_config = SettingsConfigDict(
        env_prefix="REHAB_", extra="ignore", populate_by_name=True, use_attribute_docstrings=True
    )

    host: str = "127.0.0.1"
    """API bind address."""
    port: int = Field(8000, ge=0, le=65535)
    """API port."""
    viewer_port: int = Field(8080, ge=0, le=65535)
    """viser viewer port."""
    viewer: bool = True
    """Start the viewer with the service."""
    data_dir: Path = Path("sessions")
    """Data directory (SQLite database, exports)."""
    database_url: str | None = Field(None, validation_alias="DATABASE_URL")
    """SQLAlchemy URL; overrides the SQLite file (e.g. ``postgresql+psycopg://user:pw@host/db``).
    Default: ``sqlite:///<data-dir>/rehab.db``."""

    token_ttl_s: int = Field(12 * 3600, gt=0)
    """Bearer token / cookie lifetime [s] (12 h)."""
    cookie_secure: bool = False
    """Mark the session cookie ``Secure`` (behind HTTPS)."""
    login_max_failures: int = Field(5, ge=1)
    """Failed logins allowed per username per window (then exponential back-off)."""
    login_max_failures_per_address: int = Field(50, ge=1)
    """Failed logins of any usernames from one client address per window."""
    login_window_s: float = Field(300.0, gt=0)
    """Login rate-limit window [s]."""
    forwarded_allow_ips: str = ""
    """Proxies whose ``X-Forwarded-For`` / ``-Proto`` are trusted (comma-separated addresses,
    ``*`` for any). Empty: the socket's address is the client's."""
    allowed_origins: str = ""
    """Browser origins allowed on the telemetry WebSocket besides the dashboard's own
    (``scheme://host:port`` of the request), comma-separated."""
    max_body_bytes: int = Field(1 << 20, gt=0)
    """Largest accepted request body (413 beyond)."""

    control_rate_hz: float = Field(4000.0, gt=0, le=100000)
    """Sampled control rate suggested to the dashboard [Hz] (a prescription without
    ``control_rate_hz`` uses its scenario's rate)."""
    dt_s: float = Field(2.5e-4, gt=0, le=0.01)
    """Integration step [s]."""
    record_every: int = Field(1, ge=1)
    """Store every n-th control sample (1: full rate)."""
    flush_interval_s: float = Field(0.25, gt=0, le=1.0)
    """Sample chunk length / commit interval [s] (at most 1)."""
    tick_s: float = Field(0.02, gt=0, le=0.2)
    """Runner pacing tick [s] (2 ms more per live session when more than ten run)."""
    watchdog_s: float = Field(1.0, gt=0)
    """Watchdog timeout [s]: a loop silent or behind the wall clock longer than this trips."""
    max_speed_deg_s: float = Field(90.0, gt=0)
    """Planned joint speed limit [deg/s]; the velocity trip is at 1.25x."""
    max_torque_nm: float = Field(150.0, gt=0)
    """Commanded-torque trip [N m]."""
    max_tracking_error_deg: float = Field(15.0, gt=0)
    """Tracking-error trip [deg]."""
    interaction_margin_nm: tuple[float, float, float] = (30.0, 25.0, 8.0)
    """Therapy modes: the interaction-torque limit is the leg's own weight along the plan plus this,
    hip, knee, ankle [N m] (a JSON list in the environment)."""
    rom_margin_deg: float = Field(5.0, ge=0)
    """Band around the prescribed range before the ROM trip [deg]."""
    patient_tolerance_deg: float = Field(2.0, ge=0)
    """Tolerance on the assessed limits in the ROM trip [deg]."""
    max_session_s: float = Field(3600.0, gt=0)
    """Longest session [s]."""
    max_live_sessions: int = Field(32, ge=1)
    """Concurrent live sessions per station."""

    role: Literal["all", "api", "station"] = "all"
    """What this process runs: ``all`` (API, viewer and station), ``api`` or ``station``."""
    station: str | None = Field(None, min_length=1, max_length=128)
    """This process's name, the owner of the sessions its station runs.
    Default: ``<host>:<API port>`` (``<host>`` for a station)."""
    workers: int = Field(1, ge=1, le=64)
    """API worker processes (uvicorn)."""
    lease_s: float = Field(3.0, ge=0.5, le=60.0)
    """A live session's lease [s]."""
    lease_renew_s: float = Field(0.5, gt=0.0, le=1.0)
    """Lease renewal interval [s] (at most half the lease)."""
    command_poll_s: float = Field(0.02, gt=0.0, le=0.05)
    """Runners' and stations' poll of the store for commands [s] (SQLite; PostgreSQL is woken by NOTIFY)."""
    outbox_poll_s: float = Field(0.05, gt=0.0, le=0.05)
    """API processes' poll of the live outbox (SQLite) [s]."""
    store_telemetry_hz: float = Field(20.0, gt=0.0, le=100.0)
    """Live states sent to other processes through the store [1/s]."""
    start_timeout_s: float = Field(30.0, gt=0.0, le=600.0)
    """How long a start waits for its runner to take the lease [s]."""
    command_ack_s: float = Field(1.0, ge=0.0, le=30.0)
    """How long a request waits for the runner to acknowledge it [s]."""
    fault_injection: bool = False
    """Accept fault-injection commands (the safety tests only)."""
    preload_delay_s: float = Field(0.0, ge=0.0, le=600.0)
    """The cold-start tests only: the runners' forkserver waits this long after loading the kernels, as it
    waits for the compiler on an empty numba cache (read from the environment by ``app.live.preload``)."""
    api_nice: int = Field(5, ge=0, le=19)
    """Scheduling priority an API process lowers itself by (the runners keep 0)."""
    supervision_timeout_s: float = Field(5.0, ge=1.0, le=60.0)
    """A supervised session pauses when no page has been heard from for this long [s]."""
    allow_unsupervised: bool = False
    """API clients (bearer token) may start unsupervised sessions."""

    @field_validator("data_dir")
    @classmethod
    def _expand(cls, v: Path) -> Path:
        return Path(v).expanduser()

    @field_validator("lease_renew_s")
    @classmethod
    def _renew_within_lease(cls, v: float, info: object) -> float:
        lease = getattr(info, "data", {}).get("lease_s", 3.0)
        if v > lease / 2:
            raise ValueError(f"must be at most half the lease ({lease:g} s)")
        return v

    @property
    def origin_list(self) -> list[str]:
        """``REHAB_ALLOWED_ORIGINS`` as a list (``scheme://host[:port]``, no trailing slash)."""
        return [o.strip().rstrip("/") for o in self.allowed_origins.split(",") if o.strip()]

    @property
    def station_name(self) -> str:
        """This process's name in the store (``REHAB_STATION``, default ``<host name>:<API port>``)."""
        if self.station:
            return self.station
        return f"{socket.gethostname()}:{self.port}" if self.role != "station" else socket.gethostname()

    @cached_property
    def db_url(self) -> str:
        """The effective database URL (``DATABASE_URL`` or the SQLite file in the data dir)."""
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'rehab.db').resolve()}"


def get_settings(**overrides: object) -> Settings:
    """Settings from the environment, with explicit ``overrides`` (CLI flags) on top."""
    clean = {k: v for k, v in overrides.items() if v is not None}
    return Settings(**clean)  # type: ignore[arg-type]
