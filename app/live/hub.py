"""A service process's view of the live sessions, wherever their runners run.

:class:`LiveHub` is what the API routes, the telemetry WebSocket and the
viewer of one process use. It holds

* the process's :class:`app.live.bus.StateBus`, fed by its own station's
  runners (over pipes) and by every other station (through the store,
  :class:`app.live.channel.StoreSubscriber`);
* its :class:`app.live.station.Station`, when the process has the station
  role (``--role all``, the default, or ``--role station``);
* its :class:`app.live.housekeeping.Housekeeper` (registration, heartbeat,
  lease reaper).

Roles: ``all`` = API + station in one process; ``api`` = no runners here
(the sessions run on stations elsewhere); ``station`` = runners only, no API
(``rehab serve --role station``; the hub then has no subscriber).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any

from sqlalchemy import Engine

from app.errors import Unavailable
from app.live.bus import StateBus
from app.live.priority import lower_priority
from app.live.channel import StoreSubscriber
from app.live.housekeeping import Housekeeper
from app.live.station import Station, runners_refusal

log = logging.getLogger("rehab.hub")

#: A live state older than this is not shown as the session's status (the stored one, <= 1 s old, is) [s].
FRESH_S = 2.0


class LiveHub:
    """Bus, station, subscriber and housekeeper of one service process (see the module docstring)."""

    def __init__(
        self,
        settings: Any,
        engine: Engine,
        sessionmaker: Any,
        *,
        name: str,
        roles: tuple[str, ...],
        subscribe: bool = True,
        home_station: str | None = None,
        store_identity: tuple[int, int] | None = None,
    ) -> None:
        self.settings = settings
        #: the station of the ``rehab serve`` this process belongs to, when it is not this process's own (an API
        #: worker of ``--workers N``: its parent's)
        self.home_station = home_station
        self.engine = engine
        self.sm = sessionmaker
        self.name = name
        self.roles = roles
        self.bus = StateBus()
        self.station: Station | None = (
            Station(settings, engine, sessionmaker, self.bus, name, store_identity=store_identity)
            if "station" in roles
            else None
        )
        self.subscriber: StoreSubscriber | None = (
            StoreSubscriber(
                self.bus,
                engine,
                skip=self.station.owns if self.station else (lambda sid: False),
                poll_s=settings.outbox_poll_s,
            )
            if subscribe
            else None
        )
        station = self.station
        self.housekeeper = Housekeeper(
            settings,
            sessionmaker,
            name,
            ",".join(roles),
            runners=(lambda: (station.runners, station.runners_detail)) if station is not None else None,
        )

    @classmethod
    def for_process(
        cls,
        settings: Any,
        engine: Engine,
        sessionmaker: Any,
        *,
        api: bool,
        station: bool,
        worker: bool = False,
        viewer: bool = False,
        store_identity: tuple[int, int] | None = None,
    ) -> "LiveHub":
        """The hub of this process (not started). An API worker of several gets a name of its own; the bus
        hears other processes' sessions when this process serves the API or a viewer. ``store_identity``: the
        SQLite file's as this process opened it (``app.store.guard.StoreGuard``), handed to its runners."""
        name = home = settings.station_name
        if worker:
            name = f"{name}/api-{os.getpid()}"
        roles = tuple(r for r, on in (("api", api), ("station", station)) if on)
        return cls(
            settings,
            engine,
            sessionmaker,
            name=name,
            roles=roles,
            subscribe=api or viewer,
            home_station=home if worker and settings.role == "all" else None,
            store_identity=store_identity,
        )

    def start(self) -> "LiveHub":
        """Register this process (:class:`app.errors.Conflict` if its name is live elsewhere), interrupt
        what expired, start the threads."""
        self.housekeeper.register()
        self.housekeeper.reap()
        self.housekeeper.start()
        if self.station is not None:
            self.station.start()
        if self.subscriber is not None:
            self.subscriber.start()
        if "api" in self.roles and self.settings.api_nice:
            threading.Thread(target=self._lower_priority, name="rehab-api-nice", daemon=True).start()
        return self

    def _lower_priority(self) -> None:
        """Web traffic must never delay a control loop, on a machine it shares with them: once this process's
        runner forkserver runs (the runners are forked from it, at its priority), serve at a lower one."""
        if self.station is not None:
            self.station.spawned.wait()  # set once the forkserver exists (or could not be started)
        lower_priority(self.settings.api_nice)

    def stop(self) -> None:
        """Stop this process's runners (controlled stop, interrupted) and threads; unregister."""
        if self.station is not None:
            self.station.stop()
        if self.subscriber is not None:
            self.subscriber.stop()
        self.housekeeper.stop()

    # ------------------------------------------------------------------ for the routes
    @property
    def local_station(self) -> str | None:
        """The name of this process's station, if it has one."""
        return self.name if self.station is not None else None

    def wake_station(self) -> None:
        """A start was just written for this process's station: look now (no poll delay)."""
        if self.station is not None:
            self.station.wake()

    def status(self, sid: int, stored: dict[str, Any] | None = None) -> dict[str, Any] | None:
        """The runner's live status: from its latest state on the bus if fresh, else as last stored."""
        msg = self.bus.last_state(sid)
        if msg is not None and time.time() - float(msg.get("wall", 0.0)) < FRESH_S and msg.get("status"):
            return dict(msg["status"])
        return stored

    def runners_refusal(self, db: Any, station: str) -> Unavailable | None:
        """Why ``station``'s runners cannot start a session now (``app.live.station.runners_refusal``), from
        this process's own station or from the station's heartbeat row; ``None`` when they can."""
        from app.store.models import ServiceProcess, utcnow

        if self.station is not None and station == self.name:
            return self.station.not_ready()
        row = db.get(ServiceProcess, station)
        if row is None:
            return None
        return runners_refusal(station, row.runners, (utcnow() - row.started_at).total_seconds(), row.runners_detail)

    def runners(self, db: Any) -> dict[str, Any] | None:
        """The readiness of this process's station's runners for ``/health`` (``state``, ``for_s``, ``message``;
        an API worker reports its parent's, from the station's heartbeat row); ``None`` without a station."""
        from app.store.models import ServiceProcess, utcnow

        if self.station is not None:
            return self.station.readiness()
        row = db.get(ServiceProcess, self.home_station) if self.home_station is not None else None
        if row is None:
            return None
        for_s = (utcnow() - row.started_at).total_seconds() if row.runners == "preparing" else None
        refusal = runners_refusal(row.name, row.runners, for_s, row.runners_detail)
        return {
            "state": row.runners,
            "for_s": None if for_s is None else round(for_s, 1),
            "message": str(refusal) if refusal else None,
        }

    def live_count(self) -> int:
        """Runner processes of this process's station."""
        return self.station.live_count() if self.station is not None else 0
