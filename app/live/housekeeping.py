"""What every service process does in the background: register itself, and end what a dead process left live.

:class:`Housekeeper` registers the process in ``service_processes`` (its
name, roles, pid; a station's runners' readiness), renews its heartbeat every ``REHAB_LEASE_RENEW_S``, and
every half second interrupts the live sessions whose lease has expired
(:func:`app.store.leases.reap_expired`), whichever station owned them: a
station killed with ``kill -9`` has its sessions interrupted within the lease
plus half a second by any surviving process. It also trims old rows of the
live outbox.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from typing import Any, Callable

from sqlalchemy import delete

from app.store import leases
from app.store.models import LiveMessage

log = logging.getLogger("rehab.housekeeping")

#: Interval of the lease reaper [s].
REAP_EVERY_S = 0.5
#: Outbox rows older than this are removed by any process [s] (their publishers trim their own sooner).
OUTBOX_MAX_AGE_S = 60.0


class Housekeeper(threading.Thread):
    """Registers this process, renews its heartbeat and reaps expired leases (see the module docstring)."""

    def __init__(
        self,
        settings: Any,
        sessionmaker: Callable[[], Any],
        name: str,
        roles: str,
        on_reaped: Callable[[list[int]], None] | None = None,
        runners: Callable[[], tuple[str, str | None]] | None = None,
    ) -> None:
        super().__init__(name="rehab-housekeeper", daemon=True)
        self.settings = settings
        self.sm = sessionmaker
        self.process_name = name
        self.roles = roles
        self.pid = os.getpid()
        self.on_reaped = on_reaped
        self.runners = runners  # a station's runners' state and why it failed, stored with each heartbeat
        self._halt = threading.Event()
        self.reaped: list[int] = []

    def register(self) -> None:
        """Claim this process's name; :class:`app.errors.Conflict` if a live process holds it."""
        from app import __version__

        with self.sm() as db:
            leases.register_process(
                db,
                self.process_name,
                self.roles,
                socket.gethostname(),
                self.pid,
                stale_s=self.settings.lease_s,
                version=__version__,
                runners=self.runners()[0] if self.runners is not None else None,
            )

    def reap(self) -> list[int]:
        """Interrupt the sessions whose lease expired now."""
        with self.sm() as db:
            ids = leases.reap_expired(db)
        if ids:
            log.warning("sessions %s: their runners stopped renewing their leases: marked interrupted", ids)
            self.reaped.extend(ids)
            if self.on_reaped is not None:
                self.on_reaped(ids)
        return ids

    def stop(self) -> None:
        """End the thread and remove this process's registration."""
        self._halt.set()
        self.join(timeout=5)
        try:
            with self.sm() as db:
                leases.unregister_process(db, self.process_name, self.pid)
        except Exception:  # noqa: BLE001 - its heartbeat will go stale instead
            log.warning("could not unregister %s", self.process_name, exc_info=True)

    def run(self) -> None:
        next_reap = next_trim = 0.0
        while not self._halt.wait(min(self.settings.lease_renew_s, REAP_EVERY_S)):
            now = time.monotonic()
            try:
                values = {}
                if self.runners is not None:
                    values["runners"], values["runners_detail"] = self.runners()
                with self.sm() as db:
                    leases.heartbeat_process(db, self.process_name, self.pid, **values)
                if now >= next_reap:
                    next_reap = now + REAP_EVERY_S
                    self.reap()
                if now >= next_trim:
                    next_trim = now + 10.0
                    with self.sm() as db:
                        db.execute(delete(LiveMessage).where(LiveMessage.wall < time.time() - OUTBOX_MAX_AGE_S))
                        db.commit()
            except Exception:  # noqa: BLE001 - the store is busy or down: try again
                log.warning("housekeeping failed", exc_info=True)
