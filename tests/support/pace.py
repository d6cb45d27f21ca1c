"""Measure whether live sessions keep pace, from outside their runner processes.

Two sources, both the runners' own messages (the runners are other processes):

* :class:`BusPace` reads a service's state bus in this process (an in-process test server): every state
  a runner publishes carries its simulated time ``t``, its publish time ``wall``, the wall time its loop
  started (``status.started_wall``) and the lag it measured before its last tick (``status.lag_s``);
* :func:`store_pace` reads the store (any process, any deployment): the status each runner writes with its
  lease (``sessions.live``), and the pace figures of its final summary once it has ended.

Drift is ``(wall - started_wall) - t``: how far the simulated clock is behind the wall clock at the moment
of publishing; a runner that keeps pace has a drift of about one tick, which never grows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Pace:
    """Lag and drift samples [s]."""

    lags: list[float] = field(default_factory=list)
    drifts: list[float] = field(default_factory=list)

    def figures(self) -> dict[str, float]:
        """Median, p95, p99 and max of each, in ms (NaN without samples)."""
        out: dict[str, float] = {}
        for name, vals in (("lag", self.lags), ("drift", self.drifts)):
            a = np.asarray(vals, dtype=float) * 1e3
            for stat, fn in (
                ("median", np.median),
                ("p95", lambda x: np.percentile(x, 95)),
                ("p99", lambda x: np.percentile(x, 99)),
                ("max", np.max),
            ):
                out[f"{name}_{stat}_ms"] = float(fn(a)) if a.size else float("nan")
        return out


class BusPace:
    """Samples the pace of ``sids`` from a bus (see the module docstring)."""

    def __init__(self, bus: Any, sids: list[int]) -> None:
        self.bus = bus
        self.sids = list(sids)
        self.pace = Pace()
        self._seen: dict[int, float] = {}

    def sample(self) -> None:
        """Take the newest state of every session, once per state."""
        for sid in self.sids:
            st = self.bus.last_state(sid)
            if not st or not st.get("status") or self._seen.get(sid) == st["t"]:
                continue
            self._seen[sid] = st["t"]
            self.pace.lags.append(float(st["status"]["lag_s"]))
            self.pace.drifts.append((float(st["wall"]) - float(st["status"]["started_wall"])) - float(st["t"]))

    def run(self, seconds: float, every: float = 0.02) -> Pace:
        """Sample for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.sample()
            time.sleep(every)
        return self.pace


def store_pace(sessionmaker: Any, sids: list[int]) -> dict[int, dict[str, Any]]:
    """Per session: state, and the runner's max lag and ticks (live status, or its final summary)."""
    from app.store.models import Session

    out: dict[int, dict[str, Any]] = {}
    with sessionmaker() as db:
        for sid in sids:
            s = db.get(Session, sid)
            live = s.live or {}
            pace = (s.summary or {}).get("pace") or {}
            out[sid] = {
                "state": s.state,
                "end_reason": s.end_reason,
                "max_lag_s": live.get("max_lag_s", pace.get("max_lag_s")),
                "ticks": live.get("ticks", pace.get("ticks")),
            }
    return out
