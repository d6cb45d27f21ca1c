"""The store's failures are seen and never lose a latch (issue 12, item 2).

A fault-injecting engine (every write of the API process fails as SQLite does on a full disk), a real 2 MB
tmpfs filled up, and the SQLite file deleted or replaced under the running service. Each case checks
the answer (503 with the reason, never a false 2xx), that reads are still answered, ``/health``, and for the
emergency stop: the drive is cut, the stop is journaled and the next start stores it (the latch holds).
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Iterator

import httpx
import pytest
from sqlalchemy import event, select

from app.store.guard import JOURNAL_NAME, PROBE_REUSE_S
from app.store.models import Session, SessionEvent
from tests.support.server import admin_client, free_port, serve_subprocess, stop_gracefully, wait_healthy
from tests.support.service import Server, new_patient, new_session, start_server, wait_ended

# the faults of a SQLite file (its disk, its identity, its journal beside it); PostgreSQL's are its server's
pytestmark = pytest.mark.skipif(
    bool(os.environ.get("TEST_DATABASE_URL")), reason="faults of the SQLite store file: the tests serve a SQLite file"
)


class DiskFull:
    """Makes every INSERT / UPDATE / DELETE of an engine fail as SQLite does on a full disk, while ``on``."""

    def __init__(self, engine: Any) -> None:
        self.on = False
        event.listen(engine, "before_cursor_execute", self._check)

    def _check(self, conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        if self.on and statement.lstrip().upper().startswith(("INSERT", "UPDATE", "DELETE")):
            raise sqlite3.OperationalError("database or disk is full")


def _live_session(srv: Server) -> tuple[int, int]:
    pid = new_patient(srv.client)["id"]
    sid = new_session(srv.client, patient_id=pid, period_s=4.0, repetitions=50)["id"]
    r = srv.client.post(f"/api/v1/sessions/{sid}/start")
    assert r.status_code == 200, r.text
    return pid, sid


def _full_disk_during_a_session(srv: Server) -> tuple[int, int, DiskFull]:
    """(patient, live session, the store's fault, switched on): the disk fills while a session runs."""
    pid, sid = _live_session(srv)
    fault = DiskFull(srv.app.state.engine)
    fault.on = True
    return pid, sid, fault


def _drive_cut(srv: Server, sid: int, timeout: float = 2.0) -> bool:
    """The runner acted on the stop: it cut the drive and ended, releasing its lease through the runner
    process's own connection to the store (not the API's failing engine), so no drive may be on any more.
    Without the pipe the runner would not know of the stop (the store has no command for it) and would keep
    renewing its lease."""
    from app.store.leases import drive_may_be_on

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with srv.store() as db:
            if not drive_may_be_on(db.get(Session, sid)):
                return True
        time.sleep(0.02)
    return False


def _runner_ended(srv: Server, sid: int, timeout: float = 10.0) -> bool:
    """The session's runner process has ended (its station saw it go), and its drive with it: what can be
    checked when the store is lost (the runner cannot record its end there, and must not)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not srv.hub.station.owns(sid):
            return True
        time.sleep(0.02)
    return False


def _journal(srv: Server) -> list[dict]:
    return _journal_at(Path(srv.app.state.settings.data_dir))


def _journal_at(data: Path) -> list[dict]:
    """The stops journaled in the data directory ``data`` (none once they were stored)."""
    path = data / JOURNAL_NAME
    return [json.loads(x) for x in path.read_bytes().split(b"\0", 1)[0].decode().splitlines()]


def test_full_disk_writes_503_reads_answered_estop_journaled_and_replayed(tmp_path: Path) -> None:
    data = tmp_path / "data"
    srv = start_server(data)
    try:
        pid, sid, fault = _full_disk_during_a_session(srv)
        # a write: 503 with the reason, and nothing stored
        r = srv.client.post(
            "/api/v1/patients", json={"code": "LOST-1", "leg_side": "left", "body_mass_kg": 70, "height_m": 1.7}
        )
        assert r.status_code == 503 and "disk holding the store is full" in r.json()["detail"], r.text
        # reads are answered; their audit rows wait in memory
        assert srv.client.get("/api/v1/sessions").status_code == 200
        assert srv.client.get(f"/api/v1/sessions/{sid}/record").status_code == 200
        assert srv.client.get(f"/api/v1/patients/{pid}/progress").status_code == 200
        time.sleep(max(0.3, PROBE_REUSE_S))  # (a probe from before the fault answers health that long)
        assert srv.app.state.read_audit.pending() >= 3
        # health says so
        h = srv.client.get("/api/v1/health")
        assert h.status_code == 503 and "full" in h.json()["store"] and "audit" in h.json(), h.text
        # the emergency stop: the drive is cut (pipe), 503 names what was not stored, the stop is journaled
        r = srv.client.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "disk full test"})
        assert r.status_code == 503, r.text
        detail = r.json()["detail"]
        assert "the drive was cut" in detail and "NOT stored: the latch" in detail and "journaled" in detail
        assert _drive_cut(srv, sid)
        assert [(e["session_id"], e["user_reason"]) for e in _journal(srv)] == [(sid, "disk full test")]
        fault.on = False
        # the store takes writes again: health recovers, the waiting audit rows are written
        deadline = time.monotonic() + 5
        while srv.client.get("/api/v1/health").status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert srv.client.get("/api/v1/health").status_code == 200
        assert srv.app.state.read_audit.flush() and srv.app.state.read_audit.pending() == 0
        assert srv.client.get("/api/v1/patients", params={"code": "LOST-1"}).status_code == 200
        wait_ended(srv, sid)
        password = srv.password
    finally:
        srv.stop()
    # the next start stores the journaled stop: latched, its event recorded; a new start of the patient waits
    srv = start_server(data, login_as=("admin", password))
    try:
        with srv.store() as db:
            s = db.get(Session, sid)
            assert s.estop_latched and s.state in ("aborted", "interrupted")
            evs = db.scalars(
                select(SessionEvent).where(SessionEvent.session_id == sid, SessionEvent.cause == "emergency_stop")
            ).all()
            assert any((e.data or {}).get("journal") and "disk full test" in e.message for e in evs), [
                e.message for e in evs
            ]
        assert not (data / JOURNAL_NAME).read_bytes().strip(b"\0")  # replayed once, a fresh reserve
        sid2 = new_session(srv.client, patient_id=pid)["id"]
        r = srv.client.post(f"/api/v1/sessions/{sid2}/start")
        assert r.status_code == 409 and "latched" in r.text
    finally:
        srv.stop()


def test_the_summary_of_an_ended_session_is_answered_while_the_store_refuses_writes(srv: Server) -> None:
    """An ended session without a final summary (its runner was killed: the last lease renewal's is stored) gets
    its summary computed at the first read, which stores it as final. A store that refuses that write must not
    turn the read into a 503: the summary is answered, and stored at a read once the store takes writes again."""
    _, sid = _live_session(srv)
    time.sleep(1.0)
    os.kill(srv.client.get(f"/api/v1/sessions/{sid}").json()["live"]["pid"], signal.SIGKILL)
    deadline = time.monotonic() + 10
    while srv.client.get(f"/api/v1/sessions/{sid}").json()["state"] != "interrupted":
        assert time.monotonic() < deadline, "the station did not end the killed runner's session"
        time.sleep(0.05)
    with srv.store() as db:
        stored = db.get(Session, sid).summary
    assert stored is None or not stored.get("final"), stored
    fault = DiskFull(srv.app.state.engine)
    fault.on = True
    try:
        assert (
            srv.client.post(
                "/api/v1/patients", json={"code": "S-FULL", "leg_side": "left", "body_mass_kg": 70, "height_m": 1.7}
            ).status_code
            == 503
        )  # writes refused
        r = srv.client.get(f"/api/v1/sessions/{sid}/summary")
        assert r.status_code == 200, r.text
        answered = r.json()
        assert answered["final"] and answered["state"] == "interrupted" and answered["samples"] > 500, answered
        assert srv.client.get(f"/api/v1/sessions/{sid}/export.csv").status_code == 200  # the record's too
        with srv.store() as db:
            assert not (db.get(Session, sid).summary or {}).get("final")  # not stored: the store refused it
    finally:
        fault.on = False
    r = srv.client.get(f"/api/v1/sessions/{sid}/summary")
    assert r.status_code == 200 and r.json() == answered
    with srv.store() as db:
        assert db.get(Session, sid).summary["final"]  # stored now


@pytest.mark.slow
def test_a_journaled_estop_is_stored_by_a_workers_deployment_at_its_start(tmp_path: Path) -> None:
    """``rehab serve --workers 2`` stores the emergency stops journaled while the store could not take them, at
    its start, before its workers serve: the latch holds and the event is recorded (its parent process replays
    the journal; the workers, which journal, never did, and nothing replayed it in that deployment)."""
    data = tmp_path / "data"
    srv = start_server(data)
    try:
        pid, sid, fault = _full_disk_during_a_session(srv)
        r = srv.client.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "journal for the workers"})
        assert r.status_code == 503 and "journaled in" in r.json()["detail"], r.text
        assert _drive_cut(srv, sid)
        fault.on = False
        wait_ended(srv, sid)
        password = srv.password
    finally:
        srv.stop()
    assert [e["session_id"] for e in _journal_at(data)] == [sid]
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    proc = serve_subprocess(data, port, "--workers", "2")
    try:
        wait_healthy(base, proc)
        c = admin_client(base, password)
        s = c.get(f"/api/v1/sessions/{sid}").json()
        assert s["estop_latched"] and s["state"] in ("aborted", "interrupted"), s
        evs = c.get(f"/api/v1/sessions/{sid}/events").json()["items"]
        assert any(
            e["cause"] == "emergency_stop"
            and (e["data"] or {}).get("journal")
            and "journal for the workers" in e["message"]
            for e in evs
        ), [e["message"] for e in evs]
        assert not _journal_at(data)  # stored once; the journal is a fresh reserve
        sid2 = new_session(c, patient_id=pid)["id"]
        r = c.post(f"/api/v1/sessions/{sid2}/start")
        assert r.status_code == 409 and "latched" in r.text, r.text
        c.close()
    finally:
        stop_gracefully(proc)


def test_estop_journaled_to_stderr_when_even_the_journal_fails(tmp_path: Path, capfd: Any) -> None:
    srv = start_server(tmp_path / "data")
    try:
        _, sid, _ = _full_disk_during_a_session(srv)
        srv.app.state.estop_journal.path = tmp_path / "no-such-dir" / JOURNAL_NAME
        r = srv.client.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "nowhere"})
        assert r.status_code == 503 and "could not be journaled either" in r.json()["detail"]
        assert _drive_cut(srv, sid)
        assert "EMERGENCY STOP NOT STORED AND NOT JOURNALED" in capfd.readouterr().err
    finally:
        srv.stop()


@pytest.mark.parametrize("how", ["deleted", "replaced"])
def test_database_file_deleted_or_replaced_under_the_service(tmp_path: Path, how: str) -> None:
    data = tmp_path / "data"
    srv = start_server(data)
    try:
        _, sid = _live_session(srv)
        db_file = data / "rehab.db"
        if how == "deleted":
            db_file.unlink()
        else:
            other = data / "other.db"
            sqlite3.connect(other).close()
            os.replace(other, db_file)
        r = srv.client.post(
            "/api/v1/patients", json={"code": "GONE-1", "leg_side": "left", "body_mass_kg": 70, "height_m": 1.7}
        )
        # (a deleted file may already have been re-created by a runner's new connection: then it is replaced)
        said = ("was deleted", "was replaced") if how == "deleted" else ("was replaced",)
        assert r.status_code == 503 and any(w in r.json()["detail"] for w in said), r.text
        assert "restart" in r.json()["detail"]
        h = srv.client.get("/api/v1/health")
        assert h.status_code == 503 and any(w in h.json()["store"] for w in said)
        r = srv.client.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": f"file {how}"})
        # the pipe cut the drive, or the runner had already brought the leg to rest on its own (it saw the file go)
        assert r.status_code == 503 and (
            "the drive was cut" in r.json()["detail"]
            or "had already ended, and its drive with it" in r.json()["detail"]
        ), r.text
        assert _runner_ended(srv, sid)
        assert [e["session_id"] for e in _journal(srv)] == [sid]
    finally:
        srv.stop()


@pytest.mark.timing
def test_runners_stop_and_nothing_recreates_a_deleted_file(tmp_path: Path) -> None:
    """The runner processes and the station's threads open the file themselves: a deleted file must not be
    re-created empty by any new connection (SQLite creates what it cannot find), and a runner must not go on
    reporting success into the deleted one (it did: 13 s and more, renewing its lease there). The runner brings
    the leg to rest with a controlled stop within a lease renewal and says why on the live stream."""
    data = tmp_path / "data"
    srv = start_server(data)
    sub = srv.hub.bus.subscribe(None)
    try:
        _, sid = _live_session(srv)
        db_file = data / "rehab.db"
        time.sleep(0.5)
        assert srv.hub.station.owns(sid)
        db_file.unlink()
        # every pooled connection of the API process closed: its next request must open the file anew
        srv.app.state.engine.dispose()
        r = srv.client.get(f"/api/v1/sessions/{sid}")
        assert r.status_code == 503 and "was deleted" in r.json()["detail"], r.text
        deadline = time.monotonic() + 10.0  # a renewal (0.5 s) and the controlled stop's 1 s, generously
        while srv.hub.station.owns(sid) and time.monotonic() < deadline:
            assert not db_file.exists(), "a new empty database file was created in place of the deleted one"
            srv.client.get("/api/v1/health")  # the API process and its threads keep working meanwhile
            time.sleep(0.05)
        assert not srv.hub.station.owns(sid), "the runner kept driving the leg after its store was deleted"
        assert not db_file.exists(), "a new empty database file was created in place of the deleted one"
        said = [m["message"] for m in sub.events() if m.get("type") == "event" and m.get("session_id") == sid]
        assert any("the store is lost" in m and "was deleted" in m and "controlled stop" in m for m in said), said
        last = srv.last_state(sid)
        assert last is not None and last["state"] != "running", last
    finally:
        sub.close()
        srv.stop()
    assert not db_file.exists()


# ------------------------------------------------------------------------------ /health's probe of the store
def _count_probe_writes(srv: Server) -> list[int]:
    """Counts the heartbeat writes of ``/health``'s probe (those of the process's housekeeper thread aside)."""
    n = [0]

    def count(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
        if (
            statement.lstrip().upper().startswith("UPDATE SERVICE_PROCESSES")
            and threading.current_thread().name != "rehab-housekeeper"
        ):
            n[0] += 1

    event.listen(srv.app.state.engine, "before_cursor_execute", count)
    return n


@pytest.mark.timing
def test_health_writes_the_store_at_most_once_a_second_whatever_the_pollers(tmp_path: Path) -> None:
    """Ten load balancers polling as fast as they can: the store's probe writes once per PROBE_REUSE_S
    (measured before: one write per call, 185 a second, and some of the calls answered 503 because the
    probes' own writes kept the SQLite file busy)."""
    srv = start_server(tmp_path / "data")
    try:
        writes = _count_probe_writes(srv)
        answers: list[int] = []

        def poll(until: float) -> None:
            with httpx.Client(base_url=srv.base, timeout=30) as c:
                while time.monotonic() < until:
                    answers.append(c.get("/api/v1/health").status_code)

        t0 = time.monotonic()
        pollers = [threading.Thread(target=poll, args=(t0 + 3.0,)) for _ in range(10)]
        for th in pollers:
            th.start()
        for th in pollers:
            th.join()
        elapsed = time.monotonic() - t0
        assert set(answers) == {200} and len(answers) >= 30, (len(answers), set(answers))
        assert 1 <= writes[0] <= elapsed / PROBE_REUSE_S + 1, (writes[0], elapsed, len(answers))
    finally:
        srv.stop()


@pytest.mark.timing
def test_health_never_says_ok_of_a_store_that_failed_more_than_the_reuse_interval_ago(tmp_path: Path) -> None:
    """A probe's ok is reused, but never for a request sent PROBE_REUSE_S or more after the store failed
    (the interval is counted from when the probe began, so this holds however loaded the machine is)."""
    srv = start_server(tmp_path / "data")
    try:
        fault = DiskFull(srv.app.state.engine)
        assert srv.client.get("/api/v1/health").status_code == 200  # a fresh ok, reused from now on
        fault.on = True
        failed_at = time.monotonic()
        seen = []
        while time.monotonic() < failed_at + PROBE_REUSE_S + 1.0:
            sent = time.monotonic()
            seen.append((sent - failed_at, srv.client.get("/api/v1/health").status_code))
        late = [code for since, code in seen if since >= PROBE_REUSE_S]
        assert late and set(late) == {503}, seen
        assert "full" in srv.client.get("/api/v1/health").json()["store"]
        fault.on = False
        time.sleep(PROBE_REUSE_S)
        assert srv.client.get("/api/v1/health").status_code == 200  # the store takes writes again
    finally:
        srv.stop()


# ------------------------------------------------------------------------------ a real full disk
@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def _fill(where: Path) -> Path:
    filler = where / "filler"
    try:
        with open(filler, "wb", buffering=0) as fh:
            while True:
                fh.write(b"\0" * 4096)
    except OSError:
        pass
    return filler


def test_a_real_full_disk_never_answers_a_false_success(tiny_disk: Path) -> None:
    """On a 2 MB tmpfs filled up (400 kB, the issue's, does not hold the migrated store): every create answers 201
    only if it was stored (it is read back after a restart), or 503; reads and health answer; an emergency stop's
    journal uses its reserved space."""
    data = tiny_disk / "data"
    srv = start_server(data)
    created, refused = [], 0
    try:
        pid = new_patient(srv.client)["id"]
        sid = new_session(srv.client, patient_id=pid)["id"]
        filler = _fill(tiny_disk)
        for i in range(40):
            r = srv.client.post(
                "/api/v1/patients",
                json={
                    "code": f"FULL-{i}",
                    "leg_side": "left",
                    "body_mass_kg": 70,
                    "height_m": 1.7,
                    "notes": "x" * 2000,
                },
            )
            assert r.status_code in (201, 503), r.text
            if r.status_code == 201:
                created.append(r.json()["id"])
            else:
                refused += 1
                assert "not stored" in r.json()["detail"]
        assert refused > 0, "the disk never filled"
        assert srv.client.get("/api/v1/sessions").status_code == 200
        assert srv.client.get(f"/api/v1/patients/{pid}").status_code == 200
        h = srv.client.get("/api/v1/health")
        assert h.status_code in (200, 503)
        r = srv.client.post(f"/api/v1/sessions/{sid}/emergency-stop", json={"reason": "full"})
        if r.status_code == 503:
            assert "journaled in" in r.json()["detail"], r.text  # into the reserved space
        else:
            assert r.status_code == 200  # it fitted in the store after all
        password = srv.password
    finally:
        srv.stop()
    filler.unlink()
    srv = start_server(data, login_as=("admin", password))
    try:
        for p in created:
            assert srv.client.get(f"/api/v1/patients/{p}").status_code == 200, p
        with srv.store() as db:
            assert db.get(Session, sid).estop_latched
    finally:
        srv.stop()
