"""The clinical record's range of motion within the exercise comes from the sample pyramid, and is the answer
the full pass over the samples gives (app.clinic.record.rom_from against rom_from_samples)."""

from __future__ import annotations

import numpy as np
from sqlalchemy import text

from app.clinic import record
from app.store import crud, pyramid, samples
from tests.support.records import CHUNK, store_session

#: 300 s at 1 kHz: 1200 chunks, pyramid levels 0 to 2.
SECONDS = 300.0


def _plant(first: int, t: np.ndarray, a: dict) -> None:
    """Non-finite angles, a joint with no finite angle in a chunk, and extremes the periodic run never reaches,
    in chunks on both sides of the windows below."""
    if first == 4 * CHUNK:
        a["q"][:, 2] = np.nan
    if first == 245 * CHUNK:  # before the 62.6 s window: must not count there
        a["q"][7] = [2.0, -2.5, 3.0]
    if first == 1000 * CHUNK:
        a["q"][3] = [np.nan, np.inf, -np.inf]
        a["q"][9] = [-1.5, 0.7, 0.2]
    if first == 1199 * CHUNK:  # in the last chunk
        a["q"][200] = [1.9, -2.4, 2.9]


#: Windows: before the first sample, at it, inside a bucket, on a chunk's first sample, on a level-1 and a
#: level-2 group's first chunk, inside the last chunk, after the planted last sample, after the end.
T_FROM = (-5.0, 0.0, 0.0105, 3.25, 4.0, 62.6, 64.0, 100.0123, 249.875, 299.8, 299.95, 300.0, 1e9)


def _counting(monkeypatch) -> list[int]:
    calls: list[int] = []
    real = samples.decode

    def decode(blob: bytes):
        calls.append(1)
        return real(blob)

    monkeypatch.setattr(samples, "decode", decode)
    return calls


def test_the_record_rom_is_the_full_pass_answer_from_one_decoded_chunk(store, monkeypatch) -> None:
    sid = store_session(store, SECONDS, edit=_plant)
    with store() as db:
        want = {t: record.rom_from_samples(db, sid, t) for t in T_FROM}
        calls = _counting(monkeypatch)
        for t in T_FROM:
            calls.clear()
            assert record.rom_from(db, sid, t) == want[t], t
            assert len(calls) <= 1, (t, len(calls))  # the chunk holding t_from, never the session
    assert want[62.6]["hip_flexion"]["max_deg"] < want[0.0]["hip_flexion"]["max_deg"]  # the planted chunk 245
    assert want[1e9] == {n: None for n in want[1e9]}


def test_the_record_rom_is_right_when_a_chunk_was_lost(store, monkeypatch) -> None:
    """A lost last chunk of a group (seq 255: level-1 group 15 and level-2 group 0) carries its group's chunks
    into the next group's rows; those rows hold chunk 245 and its planted extremes, which a window starting in
    chunk 250 must not see: their subgroups are read instead (still one chunk decoded)."""
    sid = store_session(store, SECONDS, edit=_plant)
    with store() as db:
        db.execute(text("delete from sample_envelopes where session_id = :s"), {"s": sid})
        db.execute(text("delete from sample_chunks where session_id = :s and seq = 255"), {"s": sid})
        indexer = pyramid.PyramidIndexer()  # the rows a runner whose write of chunk 255 failed wrote
        for row, t, arrs in crud.iter_chunks(db, sid):
            db.add_all(indexer.rows(sid, row.seq, row.first_index, t, arrs))
        db.commit()
        first_chunk = [
            int(pyramid.Envelope.decode(b).seq.min())
            for b in db.execute(
                text("select data from sample_envelopes where session_id = :s and level = 2 and seq = 1"), {"s": sid}
            ).scalars()
        ]
        want = {t: record.rom_from_samples(db, sid, t) for t in (62.6, 63.9, 64.0, 0.0, 70.0)}
        calls = _counting(monkeypatch)
        for t in want:
            calls.clear()
            assert record.rom_from(db, sid, t) == want[t], t
            assert len(calls) <= 1, (t, len(calls))
    assert first_chunk == [0]  # level-2 group 1 (chunks 256-511) holds chunks 0-254 too


def test_the_record_of_a_finished_session_reads_one_chunk(store, monkeypatch) -> None:
    """``session_record`` (``GET /record``) of a session the service did not finish computes the range within the
    exercise without a pass over the samples, and stores it."""
    sid = store_session(store, SECONDS, state="interrupted", edit=_plant)
    with store() as db:
        t0 = record.exercise_start(
            crud.get_prescription(db, crud.get_session(db, sid).prescription_id).derived,
            list(crud.list_events(db, sid, None, 0, 100000)[1]),
            SECONDS,
        )
        want = record.rom_from_samples(db, sid, t0)
    calls = _counting(monkeypatch)
    with store() as db:
        rec = record.session_record(db, sid)
        assert crud.get_session(db, sid).summary["rom_exercise"] == {"t_from": t0, "joints": want}
    assert rec["achieved_deg"] == want and len(calls) <= 1
