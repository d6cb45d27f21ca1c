"""Min / max / mean pyramids of a session's samples: a plot of N points reads O(N) stored data.

An :class:`Envelope` is a run of buckets, each holding for every channel of
:data:`app.store.samples.CHANNELS` the minimum, maximum, sum and count of its
finite samples (non-finite samples are counted apart: ``n - finite``).

The pyramid is written with the chunks (:func:`index_chunk`, inside the same
transaction as the chunk row) into ``sample_envelopes``:

* level 0: one row per chunk, its samples in buckets of :data:`BUCKET` samples;
* level k >= 1: one row per ``FANOUT**k`` chunks, holding ``FANOUT`` buckets,
  each the merge of one level-(k-1) row (so a bucket spans ``FANOUT**(k-1)`` chunks).
  It is written when the last chunk of its group arrives.

:func:`read` picks the coarsest level whose buckets are no longer than the
plot needs per point, takes each part of the window from the highest level
that covers it (the end of a live session is covered by lower levels) and
merges the buckets into at most ``max_points`` points. With fewer than
:data:`BUCKET` samples per point it reads the samples themselves (at most
``BUCKET * max_points``). Buckets are whole: the first and last point may
reach up to one bucket beyond the requested window.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import zstandard
from sqlalchemy import select
from sqlalchemy.orm import Session as DB

from app.store import samples
from app.store.models import SampleEnvelope, SessionStats

#: Samples per level-0 bucket.
BUCKET = 64
#: Rows of level k-1 per row of level k (and buckets per row of level k >= 1).
FANOUT = 16
NCH = len(samples.CHANNELS)
_HEADER = struct.Struct("<4sI")
_MAGIC = b"RE01"


@dataclass
class Envelope:
    """``m`` buckets: first chunk seq, first sample index, sample count, first/last time, and per channel
    (m, 18) min, max, sum and count of the finite values."""

    seq: np.ndarray
    first: np.ndarray
    n: np.ndarray
    t0: np.ndarray
    t1: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    sum: np.ndarray
    finite: np.ndarray

    def __len__(self) -> int:
        return int(self.n.size)

    @classmethod
    def of_samples(
        cls, seq: int, first_index: int, t: np.ndarray, arrays: dict[str, np.ndarray], size: int = BUCKET
    ) -> "Envelope":
        """Buckets of ``size`` consecutive samples of one chunk (the last may be shorter), of the values as
        stored (float32)."""
        vals = np.concatenate(
            [np.asarray(arrays[f], dtype=np.float32).reshape(-1, 3) for f in samples.FIELDS], axis=1
        ).astype(float)
        n = t.size
        edges = np.arange(0, n, max(1, int(size)))
        if n == 0:
            return empty()
        ok = np.isfinite(vals)
        counts = np.diff(np.append(edges, n))
        return cls(
            seq=np.full(edges.size, seq, dtype=np.int64),
            first=first_index + edges.astype(np.int64),
            n=counts.astype(np.int64),
            t0=np.asarray(t, float)[edges],
            t1=np.asarray(t, float)[edges + counts - 1],
            lo=np.fmin.reduceat(np.where(ok, vals, np.inf), edges, axis=0),
            hi=np.fmax.reduceat(np.where(ok, vals, -np.inf), edges, axis=0),
            sum=np.add.reduceat(np.where(ok, vals, 0.0), edges, axis=0),
            finite=np.add.reduceat(ok.astype(np.int64), edges, axis=0),
        )

    def merge(self, edges: np.ndarray) -> "Envelope":
        """Buckets ``edges[i]:edges[i+1]`` (the last to the end) merged into one each."""
        if len(self) == 0:
            return self
        edges = np.asarray(edges, dtype=np.int64)
        last = np.append(edges[1:], len(self)) - 1
        return Envelope(
            seq=self.seq[edges],
            first=self.first[edges],
            n=np.add.reduceat(self.n, edges),
            t0=self.t0[edges],
            t1=self.t1[last],
            lo=np.fmin.reduceat(self.lo, edges, axis=0),
            hi=np.fmax.reduceat(self.hi, edges, axis=0),
            sum=np.add.reduceat(self.sum, edges, axis=0),
            finite=np.add.reduceat(self.finite, edges, axis=0),
        )

    def whole(self) -> "Envelope":
        """All buckets merged into one."""
        return self.merge(np.zeros(1, dtype=np.int64))

    def take(self, idx: np.ndarray) -> "Envelope":
        """The buckets at ``idx`` (indices or a boolean mask)."""
        return Envelope(**{k: getattr(self, k)[idx] for k in _FIELDS})

    def rebin(self, max_points: int) -> "Envelope":
        """At most ``max_points`` buckets, merging neighbours evenly."""
        m = len(self)
        if m <= max_points:
            return self
        return self.merge(np.unique(np.floor(np.linspace(0, m, max_points + 1)[:-1]).astype(np.int64)))

    def mean(self) -> np.ndarray:
        """(m, 18) mean of the finite values (NaN where a bucket has none)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.finite > 0, self.sum / np.maximum(self.finite, 1), np.nan)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(m, 18) min and max of the finite values (NaN where a bucket has none)."""
        fin = self.finite > 0
        return np.where(fin, self.lo, np.nan), np.where(fin, self.hi, np.nan)

    def encode(self) -> bytes:
        """Stored form: magic, bucket count, zstd of the buckets as :data:`_RECORD` rows (min / max as float32:
        exact for float32 samples)."""
        rec = np.empty(len(self), dtype=_RECORD)
        for k in _FIELDS:
            rec[k] = getattr(self, k)
        return _HEADER.pack(_MAGIC, len(self)) + zstandard.ZstdCompressor(level=3).compress(rec.tobytes())

    @classmethod
    def decode(cls, blob: bytes) -> "Envelope":
        """Inverse of :meth:`encode`."""
        return decode_many([blob])


_FIELDS = ("seq", "first", "n", "t0", "t1", "lo", "hi", "sum", "finite")
#: One stored bucket.
_RECORD = np.dtype(
    [
        ("seq", "<i8"),
        ("first", "<i8"),
        ("n", "<i8"),
        ("t0", "<f8"),
        ("t1", "<f8"),
        ("lo", "<f4", NCH),
        ("hi", "<f4", NCH),
        ("sum", "<f8", NCH),
        ("finite", "<u4", NCH),
    ]
)
_ZSTD = zstandard.ZstdDecompressor()


def decode_many(blobs: list[bytes]) -> Envelope:
    """The buckets of many stored rows, one after the other (one array conversion for all of them)."""
    raw = []
    for blob in blobs:
        magic, m = _HEADER.unpack_from(blob)
        if magic != _MAGIC:
            raise ValueError("not an envelope block")
        raw.append(_ZSTD.decompress(blob[_HEADER.size :], max_output_size=m * _RECORD.itemsize))
    rec = np.frombuffer(b"".join(raw), dtype=_RECORD)
    ints = ("seq", "first", "n", "finite")
    return Envelope(**{k: rec[k].astype(np.int64 if k in ints else float) for k in _FIELDS})


def empty() -> Envelope:
    """No buckets."""
    z, zc = np.zeros(0, dtype=np.int64), np.zeros((0, NCH))
    return Envelope(
        seq=z,
        first=z,
        n=z,
        t0=np.zeros(0),
        t1=np.zeros(0),
        lo=zc,
        hi=zc,
        sum=zc,
        finite=np.zeros((0, NCH), dtype=np.int64),
    )


def concat(parts: list[Envelope]) -> Envelope:
    """Buckets of ``parts`` one after the other."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return empty()
    return Envelope(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in _FIELDS})


# ---------------------------------------------------------------- writing
class PyramidIndexer:
    """The pyramid rows each new chunk of a session adds, from the chunks alone: it keeps the merged buckets
    of the groups not yet complete at every level. A runner keeps one (nothing to read from the store, so
    its write transaction is only writes); :meth:`resume` rebuilds one from the stored rows."""

    def __init__(self) -> None:
        self._open: dict[int, list[Envelope]] = {}  # level -> whole() of its rows in the open group

    @classmethod
    def resume(cls, db: DB, sid: int, next_seq: int) -> "PyramidIndexer":
        """The indexer for a session whose chunks up to ``next_seq - 1`` are stored and indexed."""
        ix = cls()
        level, s = 0, next_seq
        while s > 0:
            start = (s // FANOUT) * FANOUT
            if start < s:
                blobs = db.scalars(
                    select(SampleEnvelope.data)
                    .where(
                        SampleEnvelope.session_id == sid,
                        SampleEnvelope.level == level,
                        SampleEnvelope.seq.between(start, s - 1),
                    )
                    .order_by(SampleEnvelope.seq)
                ).all()
                ix._open[level] = [Envelope.decode(b).whole() for b in blobs]
            level, s = level + 1, s // FANOUT
        return ix

    def rows(
        self, sid: int, seq: int, first_index: int, t: np.ndarray, arrays: dict[str, np.ndarray]
    ) -> list[SampleEnvelope]:
        """The chunk's level-0 row and every higher-level row that this chunk completes."""
        env = Envelope.of_samples(seq, first_index, t, arrays)
        out = [_row(sid, 0, seq, env)]
        self._open.setdefault(0, []).append(env.whole())
        level, s = 1, seq
        while (s + 1) % FANOUT == 0:
            group = s // FANOUT
            merged = concat(self._open.pop(level - 1, []))
            out.append(_row(sid, level, group, merged))
            self._open.setdefault(level, []).append(merged.whole())
            level, s = level + 1, group
        return out


def index_chunk(db: DB, sid: int, seq: int, first_index: int, t: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
    """Add the chunk's level-0 row and every higher-level row that this chunk completes (the caller commits)."""
    db.add_all(PyramidIndexer.resume(db, sid, seq).rows(sid, seq, first_index, t, arrays))


def _row(sid: int, level: int, seq: int, env: Envelope) -> SampleEnvelope:
    return SampleEnvelope(
        session_id=sid,
        level=level,
        seq=seq,
        first_index=int(env.first[0]),
        n=int(env.n.sum()),
        t0=float(env.t0[0]),
        t1=float(env.t1[-1]),
        data=env.encode(),
    )


# ---------------------------------------------------------------- reading
def read(
    db: DB, sid: int, max_points: int, first: int = 0, t_from: float | None = None, t_to: float | None = None
) -> Envelope:
    """At most ``max_points`` buckets covering the samples with index >= ``first`` in [t_from, t_to]."""
    st = db.get(SessionStats, sid)
    if st is None or not st.chunks:
        return empty()
    lo_seq = start_seq(db, sid, first, t_from)
    hi_seq = st.last_seq if t_to is None else _seq_at(db, sid, SampleEnvelope.t0, t_to)
    if hi_seq is None or hi_seq < lo_seq:
        return empty()
    edges = {
        seq: (a, n)
        for seq, a, n in db.execute(
            select(SampleEnvelope.seq, SampleEnvelope.first_index, SampleEnvelope.n).where(
                SampleEnvelope.session_id == sid, SampleEnvelope.level == 0, SampleEnvelope.seq.in_((lo_seq, hi_seq))
            )
        )
    }
    end_a, end_n = edges.get(hi_seq, (st.samples, 0))
    wanted = end_a + end_n - max(first, edges.get(lo_seq, (0, 0))[0])  # samples in the window's chunks
    per_point = wanted / max_points
    per_chunk = st.samples / st.chunks
    if per_point < BUCKET:
        env = _from_samples(db, sid, first, t_from, t_to, max(1, int(per_point)))
    else:
        level = 0 if per_point < per_chunk else 1 + int(math.floor(math.log(per_point / per_chunk, FANOUT)))
        env = _units(db, sid, level, lo_seq, hi_seq + 1)
    keep = env.first + env.n > first
    if t_from is not None:
        keep &= env.t1 >= t_from
    if t_to is not None:
        keep &= env.t0 <= t_to
    return env.take(keep).rebin(max_points)


def bounds_since(db: DB, sid: int, t_from: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Exact (18,) minimum and maximum of the finite stored values of every channel over the samples at or after
    ``t_from`` (``inf`` / ``-inf`` where there is none), from the pyramid: the samples ``crud.iter_chunks(db, sid,
    t_from=t_from)`` yields with ``t >= t_from``, without decoding more than the chunk that holds ``t_from``.

    That chunk (the one :func:`start_seq` seeks) is decoded and cut at ``t_from``; every later chunk is wholly
    after it (sample times increase with the index, which the time seek assumes too) and is taken from the
    fewest pyramid rows that tile it exactly (:func:`_tiles`; a bucket's min / max are the float32 values
    themselves, so nothing is rounded). ``None`` when the rows cannot show that: the session is not indexed,
    or a row starts before ``t_from`` (the caller then reads the samples).
    """
    from app.store.crud import iter_chunks

    st = db.get(SessionStats, sid)
    if st is None:
        return None
    lo, hi = np.full(NCH, np.inf), np.full(NCH, -np.inf)
    s0 = start_seq(db, sid, 0, t_from)
    for row, t, arrs in iter_chunks(db, sid, t_from=t_from, batch=1):
        keep = t >= t_from
        if row.seq == s0 and keep.any():
            env = Envelope.of_samples(row.seq, row.first_index, t[keep], {f: a[keep] for f, a in arrs.items()})
            lo, hi = np.minimum(lo, env.lo.min(axis=0)), np.maximum(hi, env.hi.max(axis=0))
        break  # the later chunks are the pyramid's
    rest = concat(_tiles(db, sid, s0 + 1, st.last_seq + 1))
    if len(rest):
        if rest.t0.min() < t_from:
            return None
        lo, hi = np.minimum(lo, rest.lo.min(axis=0)), np.maximum(hi, rest.hi.max(axis=0))
    return lo, hi


def _tiles(db: DB, sid: int, a: int, b: int) -> list[Envelope]:
    """The buckets of the pyramid rows that hold, each once, every stored chunk of seq ``[a, b)``.

    The range is cut into aligned groups, each as large as fits (the level-k row of group g holds chunks
    ``[g * FANOUT**k, (g + 1) * FANOUT**k)``). A group whose row is missing (not complete yet, or a chunk of it
    was lost) or holds a chunk outside its group (a lost last chunk carries its group's chunks into the next
    row) is replaced by its ``FANOUT`` subgroups; a missing level-0 row is a chunk that was never stored.
    """
    todo: list[tuple[int, int]] = []
    while a < b:
        level = 0
        while a % FANOUT ** (level + 1) == 0 and a + FANOUT ** (level + 1) <= b:
            level += 1
        todo.append((level, a // FANOUT**level))
        a += FANOUT**level
    out: list[Envelope] = []
    while todo:
        wanted: dict[int, list[int]] = {}
        for level, g in todo:
            wanted.setdefault(level, []).append(g)
        todo = []
        for level, groups in wanted.items():
            found: dict[int, bytes] = {}
            for k in range(0, len(groups), 500):  # bound the statement's parameters
                rows = db.execute(
                    select(SampleEnvelope.seq, SampleEnvelope.data).where(
                        SampleEnvelope.session_id == sid,
                        SampleEnvelope.level == level,
                        SampleEnvelope.seq.in_(groups[k : k + 500]),
                    )
                )
                found.update({seq: data for seq, data in rows})
            span = FANOUT**level
            for g in groups:
                env = Envelope.decode(found[g]) if g in found else None
                if env is not None and len(env) and g * span <= env.seq.min() and env.seq.max() < (g + 1) * span:
                    out.append(env)
                elif level > 0:
                    todo += [(level - 1, g * FANOUT + k) for k in range(FANOUT)]
    return out


def start_seq(db: DB, sid: int, first: int = 0, t_from: float | None = None) -> int:
    """The seq of the chunk holding sample ``first`` or time ``t_from``, whichever is later (0 if unknown)."""
    seqs = [
        _seq_at(db, sid, SampleEnvelope.first_index, first) if first else None,
        _seq_at(db, sid, SampleEnvelope.t0, t_from) if t_from is not None else None,
    ]
    return max([s for s in seqs if s is not None], default=0)


def _seq_at(db: DB, sid: int, column: Any, value: float) -> int | None:
    """Seq of the last level-0 row whose ``column`` is <= ``value`` (an index seek)."""
    return db.scalar(
        select(SampleEnvelope.seq)
        .where(SampleEnvelope.session_id == sid, SampleEnvelope.level == 0, column <= value)
        .order_by(column.desc())
        .limit(1)
    )


def _from_samples(db: DB, sid: int, first: int, t_from: float | None, t_to: float | None, size: int) -> Envelope:
    from app.store.crud import iter_chunks

    parts = []
    for row, t, arrs in iter_chunks(db, sid, first, None, t_from, t_to):
        gi = row.first_index + np.arange(row.n)
        sel = gi >= first
        if t_from is not None:
            sel &= t >= t_from
        if t_to is not None:
            sel &= t <= t_to
        if sel.any():
            idx = np.nonzero(sel)[0]
            parts.append(
                Envelope.of_samples(row.seq, int(gi[idx[0]]), t[idx], {f: a[idx] for f, a in arrs.items()}, size)
            )
    return concat(parts)


def _units(db: DB, sid: int, level: int, lo_seq: int, hi_seq: int) -> Envelope:
    """Buckets of ``level`` over chunks [lo_seq, hi_seq): each part from the highest level row that covers it."""
    todo = np.ones(hi_seq - lo_seq, dtype=bool)  # chunks not covered yet
    blobs: list[bytes] = []
    for j in range(level, -1, -1):
        left = np.flatnonzero(todo)
        if not left.size:
            break
        span = FANOUT**j
        rows = db.execute(
            select(SampleEnvelope.seq, SampleEnvelope.data)
            .where(
                SampleEnvelope.session_id == sid,
                SampleEnvelope.level == j,
                SampleEnvelope.seq.between(int(lo_seq + left[0]) // span, int(lo_seq + left[-1]) // span),
            )
            .order_by(SampleEnvelope.seq)
        ).all()
        if not rows:
            continue
        g = np.array([r[0] for r in rows], dtype=np.int64)
        a = np.clip(g * span - lo_seq, 0, todo.size)
        b = np.clip((g + 1) * span - lo_seq, 0, todo.size)
        open_before = np.concatenate([[0], np.cumsum(todo)])
        use = open_before[b] - open_before[a] > 0  # rows that cover a chunk nothing above covered
        blobs += [rows[k][1] for k in np.flatnonzero(use)]
        edge = np.zeros(todo.size + 1, dtype=np.int64)
        np.add.at(edge, a[use], 1)
        np.add.at(edge, b[use], -1)
        todo &= np.cumsum(edge[:-1]) == 0
    if not blobs:
        return empty()
    env = decode_many(blobs)
    order = np.argsort(env.first, kind="stable")
    if np.any(np.diff(order) != 1):
        env = env.take(order)
    if level == 0:
        return env
    unit = env.seq // FANOUT ** (level - 1)
    starts = np.flatnonzero(np.diff(unit, prepend=unit[0] - 1))
    return env if starts.size == len(env) else env.merge(starts)
