"""A session's running statistics, folded chunk by chunk as the chunks are stored.

:class:`StatsFolder` continues the session's
:class:`app.live.summary.SummaryAccumulator` with each chunk's samples and
counts chunks and samples; a runner keeps one in memory and writes its row
with each chunk (``crud.prepare_chunk``), ``crud.add_chunk`` resumes one
from the stored row (:func:`fold_chunk`). The summary of a session the
runner did not finish (interrupted, or written by an older release) is then
read from one row instead of recomputed from every sample.
"""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session as DB

from app.live.summary import SummaryAccumulator
from app.store.models import SessionStats


class StatsFolder:
    """A session's running statistics, folded chunk by chunk in memory (a runner keeps one, so that what it
    writes is computed before its transaction opens); :meth:`values` is the ``session_stats`` row."""

    def __init__(self, st: SessionStats | None = None) -> None:
        self.acc = SummaryAccumulator() if st is None else SummaryAccumulator.from_state(st.summary_state)
        self.chunks = 0 if st is None else st.chunks
        self.samples = 0 if st is None else st.samples
        self.last_seq = -1 if st is None else st.last_seq
        self.t_first = None if st is None else st.t_first
        self.t_last = None if st is None else st.t_last
        self.sample_interval_s = None if st is None else st.sample_interval_s

    @classmethod
    def resume(cls, db: DB, sid: int) -> "StatsFolder":
        """Continue from the stored row."""
        return cls(db.get(SessionStats, sid))

    def fold(self, seq: int, t: np.ndarray, arrays: dict[str, np.ndarray]) -> "StatsFolder":
        """Add one chunk."""
        self.acc.update(t, arrays["q"], arrays["tau"], arrays["error"])
        self.chunks += 1
        self.samples += int(t.size)
        self.last_seq = max(self.last_seq, seq)
        if t.size:
            self.t_first = float(t[0]) if self.t_first is None else min(self.t_first, float(t[0]))
            self.t_last = float(t[-1]) if self.t_last is None else max(self.t_last, float(t[-1]))
        if self.sample_interval_s is None and t.size > 1:
            self.sample_interval_s = float(t[1] - t[0])
        return self

    def values(self, sid: int) -> dict:
        """The ``session_stats`` row."""
        return {
            "session_id": sid,
            "chunks": self.chunks,
            "samples": self.samples,
            "last_seq": self.last_seq,
            "t_first": self.t_first,
            "t_last": self.t_last,
            "sample_interval_s": self.sample_interval_s,
            "summary_state": self.acc.state(),
        }


def write(db: DB, values: dict) -> None:
    """Store a :meth:`StatsFolder.values` row (insert or replace; the caller commits)."""
    db.merge(SessionStats(**values))


def fold_chunk(db: DB, sid: int, seq: int, t: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
    """Add one chunk to the session's stored statistics (the caller commits)."""
    write(db, StatsFolder.resume(db, sid).fold(seq, t, arrays).values(sid))


def get(db: DB, sid: int) -> SessionStats | None:
    """The session's statistics row (``None`` if no chunk was indexed)."""
    return db.get(SessionStats, sid)


def accumulator(db: DB, sid: int) -> SummaryAccumulator:
    """The summary accumulator over every stored sample of the session."""
    st = get(db, sid)
    return SummaryAccumulator() if st is None else SummaryAccumulator.from_state(st.summary_state)
