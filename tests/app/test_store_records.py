"""The stored record of a session: sample format 2 and old chunks, the migration, the min/max/mean pyramid and
the incremental summary."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import text

from app.export import record
from app.live.summary import SummaryAccumulator
from app.store import crud, pyramid, samples, stats
from app.store.db import make_engine, make_sessionmaker, migrate
from tests.support.records import simulated_run, store_session

DATA = Path(__file__).parent / "data"


def _nasty(first: int, t: np.ndarray, a: dict) -> None:
    """Plant non-finite values in the chunk holding samples 1000-1249."""
    if first == 1000:
        a["q"][3, 1] = np.nan
        a["tau"][4, 0] = np.inf
        a["error"][5, 2] = -np.inf


def _all(db, sid) -> tuple[np.ndarray, dict]:
    t, arrs, _ = crud.read_samples(db, sid, 0, 10**7, 1, None, None)
    return t, arrs


# ---------------------------------------------------------------- format
def test_format_2_keeps_every_bit_and_is_smaller_than_format_1() -> None:
    t, arrays, _, _ = simulated_run()
    t, arrays = t[:1000], {k: np.array(v[:1000]) for k, v in arrays.items()}
    arrays["q"][10] = [np.nan, np.inf, -np.inf]
    arrays["tau"][11] = [-0.0, 1e-45, 3.4e38]
    blob = samples.encode(t, arrays)
    assert samples.version(blob) == samples.FORMAT_VERSION == 2
    t2, back = samples.decode(blob)
    assert t2.tobytes() == t.tobytes()
    for f in samples.FIELDS:
        want = arrays[f].astype(np.float32)
        assert back[f].astype(np.float32).tobytes() == want.tobytes(), f  # NaN payloads and -0.0 included
    # smaller than what the release before wrote for the same samples (its real format-1 chunks)
    import sqlite3

    want = np.load(DATA / "store_v1_samples.npz")
    old = sqlite3.connect(DATA / "store_v1.sqlite").execute("select sum(length(data)) from sample_chunks").fetchone()[0]
    new = sum(
        len(samples.encode(want["t"][a : a + 250], {f: want[f][a : a + 250] for f in samples.FIELDS}))
        for a in range(0, want["t"].size, 250)
    )
    assert new < 0.8 * old


def test_a_store_written_before_format_2_migrates_and_reads_bit_for_bit(tmp_path) -> None:
    """tests/app/data/store_v1.sqlite was written by the release before (make_store_v1.py): format-1 chunks,
    schema revision 0001, an interrupted session without a stored summary."""
    path = tmp_path / "rehab.db"
    shutil.copy(DATA / "store_v1.sqlite", path)
    want = np.load(DATA / "store_v1_samples.npz")
    engine = make_engine(f"sqlite:///{path}")
    with engine.connect() as conn:
        assert conn.execute(text("select version_num from alembic_version")).scalar() == "0001"
        blob = conn.execute(text("select data from sample_chunks limit 1")).scalar()
    assert samples.version(blob) == 1
    migrate(engine)
    sm = make_sessionmaker(engine)
    with sm() as db:
        sid = db.execute(text("select id from sessions")).scalar()
        t, arrs = _all(db, sid)
        assert t.tobytes() == want["t"].tobytes()
        for f in samples.FIELDS:
            assert arrs[f].astype(np.float32).tobytes() == want[f].tobytes(), f
        assert np.isnan(arrs["q"][700, 1]) and arrs["tau"][701, 2] == np.inf and arrs["error"][702, 0] == -np.inf
        # the summary and the pyramid of the old session are built on first use, from the old chunks
        assert stats.get(db, sid) is None
        summ = record.summary(db, sid)
        acc = SummaryAccumulator()
        acc.update(want["t"], want["q"], want["tau"], want["error"])
        assert summ["samples"] == acc.n == want["t"].size - 3  # three rows hold a non-finite value
        assert summ["rms_error_deg"] == acc.result()["rms_error_deg"]
        env = pyramid.read(db, sid, 10)
        assert env.n.sum() == want["t"].size
        lo, hi = env.bounds()
        assert np.nanmax(hi[:, 0]) == np.nanmax(want["q"][:, 0])
    engine.dispose()


# ---------------------------------------------------------------- pyramid
def test_pyramid_envelope_is_exact_and_covers_every_sample(store) -> None:
    sid = store_session(store, 300.0, edit=_nasty)  # 1200 chunks: pyramid levels 0, 1, 2
    with store() as db:
        t, arrs = _all(db, sid)
        vals = np.concatenate([arrs[f] for f in samples.FIELDS], axis=1)
        for max_points, (first, t_from, t_to) in [
            (3000, (0, None, None)),
            (100, (0, None, None)),
            (500, (0, 30.0, 250.0)),
            (800, (123_456, None, None)),
            (50, (0, 10.0, 11.0)),
        ]:
            env = pyramid.read(db, sid, max_points, first, t_from, t_to)
            assert 0.25 * max_points <= len(env) <= max_points
            assert np.all(env.first[1:] == env.first[:-1] + env.n[:-1])  # consecutive runs, no sample twice
            lo, hi = env.bounds()
            for k in np.linspace(0, len(env) - 1, 25).astype(int):
                run = vals[env.first[k] : env.first[k] + env.n[k]]
                assert np.array_equal(lo[k], np.nanmin(np.where(np.isfinite(run), run, np.nan), axis=0))
                assert np.array_equal(hi[k], np.nanmax(np.where(np.isfinite(run), run, np.nan), axis=0))
                assert np.allclose(
                    env.mean()[k], np.nanmean(np.where(np.isfinite(run), run, np.nan), axis=0), rtol=1e-9, atol=1e-12
                )
            inside = (np.arange(t.size) >= first) & (t >= (t_from or 0)) & (t <= (t_to if t_to is not None else 1e9))
            covered = np.zeros(t.size, bool)
            for a, n in zip(env.first, env.n):
                covered[a : a + n] = True
            assert covered[inside].all()  # every sample of the window is in a point
            # the first and last points reach at most one bucket beyond the window
            assert covered.sum() - inside.sum() <= 2 * 16 * 250
        whole = pyramid.read(db, sid, 3000)
        assert whole.n.sum() == t.size and (whole.n[:, None] - whole.finite).sum() == 3  # the planted values


def test_pyramid_reads_o_of_n_data(store, monkeypatch) -> None:
    sid = store_session(store, 600.0)
    decoded = []
    real = pyramid.Envelope.decode.__func__

    def counting(cls, blob):
        env = real(cls, blob)
        decoded.append(len(env))
        return env

    monkeypatch.setattr(pyramid.Envelope, "decode", classmethod(counting))
    monkeypatch.setattr(samples, "decode", lambda blob: (_ for _ in ()).throw(AssertionError("read a chunk")))
    with store() as db:
        env = pyramid.read(db, sid, 1000)
    assert len(env) == 1000 and env.n.sum() == 600_000
    assert len(decoded) <= 1000 and sum(decoded) <= 16 * 1000  # rows and buckets in proportion to the points


def test_pyramid_of_a_live_session_and_one_with_a_lost_chunk(store) -> None:
    """The tail that no higher level covers yet, and a chunk whose write failed, are still right."""
    sid = store_session(store, 61.25)  # 245 chunks: 15 level-1 rows and a tail of 5 chunks
    with store() as db:
        env = pyramid.read(db, sid, 200)
        assert env.n.sum() == 61_250
        lost = 100  # as if chunk 100's transaction had failed: none of its rows exist
        db.execute(text("delete from sample_chunks where session_id = :s and seq = :q"), {"s": sid, "q": lost})
        db.execute(text("delete from sample_envelopes where session_id = :s and level > 0"), {"s": sid})
        db.execute(
            text("delete from sample_envelopes where session_id = :s and level = 0 and seq = :q"), {"s": sid, "q": lost}
        )
        db.commit()
        env = pyramid.read(db, sid, 200)
        assert env.n.sum() == 61_000
        assert not ((env.first <= lost * 250 + 10) & (env.first + env.n > lost * 250 + 10)).any()


# ---------------------------------------------------------------- summary
def test_summary_is_folded_as_chunks_arrive_and_read_without_the_samples(store, monkeypatch) -> None:
    sid = store_session(store, 120.0, state="interrupted", edit=_nasty)
    with store() as db:
        t, arrs = _all(db, sid)
    acc = SummaryAccumulator()
    for a in range(0, t.size, 250):  # what the runner folds, chunk by chunk
        acc.update(t[a : a + 250], arrs["q"][a : a + 250], arrs["tau"][a : a + 250], arrs["error"][a : a + 250])
    monkeypatch.setattr(samples, "decode", lambda blob: (_ for _ in ()).throw(AssertionError("read a chunk")))
    with store() as db:
        summ = record.summary(db, sid)
    want = acc.result(summ["repetitions"], [])
    for key in (
        "samples",
        "duration_s",
        "rom_achieved",
        "rms_error_deg",
        "max_error_deg",
        "peak_torque_nm",
        "rms_torque_nm",
    ):
        assert summ[key] == want[key], key
    assert summ["ise_rad2s"] == pytest.approx(want["ise_rad2s"], rel=1e-6)
    assert summ["repetitions"] == 3  # 20 s runs of 3 x 4 s cycles, repeated: the plan's 3 cycles
    with store() as db:  # stored once the session is final
        assert crud.get_session(db, sid).summary["samples"] == want["samples"]


@pytest.mark.timing
def test_a_long_session_opens_fast(store) -> None:
    """20 minutes at 1 kHz (bench.exports measures the hour): plot points and summary without a pass over the
    samples. The bounds are ten times the figures measured on a loaded 2-core machine."""
    import time

    sid = store_session(store, 1200.0, state="interrupted")
    with store() as db:
        t = time.perf_counter()
        env = pyramid.read(db, sid, 3000)
        read_s = time.perf_counter() - t
        t = time.perf_counter()
        summ = record.summary(db, sid)
        summary_s = time.perf_counter() - t
    assert len(env) == 3000 and summ["samples"] == 1_200_000
    assert read_s < 0.5 and summary_s < 0.3, (read_s, summary_s)


def test_the_summary_flags_motion_beyond_the_assessed_limits() -> None:
    """Joint, motion, degrees and time of the worst excursion beyond the patient's assessed limits, samples
    without a reference (the leg after a drive cut) included; nothing within the limits is flagged."""
    from app.live.summary import SummaryAccumulator
    from core.clinical import clinical_deg_to_joint

    t = np.arange(0.0, 2.0, 0.01)
    clin = np.zeros((t.size, 3))
    clin[:, 1] = 30.0 - 35.0 * np.clip(t - 1.0, 0.0, None)  # the knee extends to -5 deg at the end
    clin[:, 0] = 10.0
    q = clinical_deg_to_joint(clin)
    acc = SummaryAccumulator()
    half = t.size // 2
    acc.update(t[:half], q[:half], np.zeros((half, 3)), np.zeros((half, 3)))
    nan = np.full((t.size - half, 3), np.nan)
    acc.update(t[half:], q[half:], np.zeros_like(nan), nan)  # after the cut: no reference, no error
    assessed = np.array([[-10.0, 120.0], [0.0, 135.0], [-50.0, 20.0]])
    out = acc.result(assessed_deg=assessed)
    assert out["samples"] == half  # the statistics are the controlled run's
    (b,) = out["beyond_assessed"]
    assert (b["joint"], b["motion"], b["limit_deg"]) == ("knee", "extension", 0.0)
    assert b["beyond_deg"] == pytest.approx(5.0 - 35.0 * 0.01, abs=0.05)
    assert b["t"] == pytest.approx(t[-1])
    assert acc.result(assessed_deg=np.array([[-10.0, 120.0], [-10.0, 135.0], [-50.0, 20.0]]))["beyond_assessed"] == []
