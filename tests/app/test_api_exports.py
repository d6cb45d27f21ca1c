"""The export routes: Parquet (pyarrow, pandas), CSV and JSON, C3D (read back by ezc3d), FHIR (validated by
fhir.resources), the envelope behind ``samples?max_points``, audit, bad input, and a store failing mid-stream."""

from __future__ import annotations

import io
import json

import ezc3d
import httpx
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from app.export import c3d, parquet, table
from app.store import crud, samples
from tests.support.records import store_session
from tests.support.service import Server

SAFETY = {
    "kind": "safety",
    "message": "torque 80.1 N m above the limit 75 N m",
    "t": 9.5,
    "cause": "torque",
    "data": {"joint": "hip"},
}


def _nasty(first: int, t: np.ndarray, a: dict) -> None:
    if first == 2000:
        a["q"][3, 1] = np.nan
        a["tau"][4, 0] = np.inf
        a["error"][5, 2] = -np.inf


@pytest.fixture(scope="module")
def sessions(srv: Server) -> dict[str, int]:
    sm = srv.app.state.sessionmaker
    return {
        "short": store_session(sm, 12.0, edit=_nasty, events=[SAFETY], leg_side="left", code="EXP-SHORT"),
        "long": store_session(sm, 70.0, code="EXP-LONG"),
    }


def _stored(srv: Server, sid: int) -> tuple[np.ndarray, dict]:
    with srv.app.state.sessionmaker() as db:
        t, arrs, _ = crud.read_samples(db, sid, 0, 10**7, 1, None, None)
    return t, arrs


def _values(arrs: dict) -> np.ndarray:
    """The stored channels as float32 (what every export must reproduce bit for bit)."""
    return np.concatenate([arrs[f] for f in samples.FIELDS], axis=1).astype(np.float32)


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def test_parquet_round_trip_with_pyarrow_and_pandas(srv: Server, sessions) -> None:
    sid = sessions["short"]
    r = srv.client.get(f"/api/v1/sessions/{sid}/export.parquet")
    assert r.status_code == 200 and r.headers["content-type"] == "application/vnd.apache.parquet"
    t, arrs = _stored(srv, sid)
    df = pd.read_parquet(io.BytesIO(r.content))
    assert list(df.columns) == ["index", "t", *table.VALUE_COLUMNS] and len(df) == t.size == 12_000
    assert df["t"].dtype == np.float64 and df["q_hip"].dtype == np.float32 and df["index"].dtype == np.int64
    assert df["t"].to_numpy().tobytes() == t.tobytes()
    assert _same(df[list(samples.CHANNELS)].to_numpy(), _values(arrs))
    assert np.isnan(df["q_knee"][2003]) and df["tau_hip"][2004] == np.inf and df["error_ankle"][2005] == -np.inf
    assert df["hip_flexion_deg"].to_numpy() == pytest.approx(np.degrees(arrs["q"][:, 0]), abs=1e-4, nan_ok=True)
    f = pq.ParquetFile(io.BytesIO(r.content))
    sch = f.schema_arrow
    assert sch.field("tau_knee").metadata[b"unit"] == b"N.m" and sch.field("t").metadata[b"unit"] == b"s"
    assert sch.field("knee_flexion_deg").metadata[b"unit"] == b"deg"
    meta = json.loads(sch.metadata[b"rehab.session"])
    assert meta["patient_code"] == "EXP-SHORT" and meta["controller"] == "cgpd" and meta["plant"] == "patient"
    assert meta["sample_rate_hz"] == 1000.0 and meta["software_version"] and meta["prescription"]["period_s"] == 4.0
    assert json.loads(sch.metadata[b"rehab.events"])[-1]["cause"] == "torque"
    assert json.loads(sch.metadata[b"rehab.summary"])["samples"] == t.size - 3


def test_parquet_is_streamed_by_row_groups(srv: Server, sessions) -> None:
    sid = sessions["long"]
    with srv.client.stream("GET", f"/api/v1/sessions/{sid}/export.parquet") as r:
        body = b"".join(r.iter_bytes())
    f = pq.ParquetFile(io.BytesIO(body))
    assert f.metadata.num_rows == 70_000 and f.metadata.num_row_groups == -(-70_000 // parquet.ROW_GROUP)
    d = srv.client.get(f"/api/v1/sessions/{sid}/export.parquet", params={"decimate": 7}).content
    assert pq.read_table(io.BytesIO(d)).column("index").to_pylist()[:3] == [0, 7, 14]


def test_csv_and_json_keep_every_value(srv: Server, sessions) -> None:
    sid = sessions["short"]
    t, arrs = _stored(srv, sid)
    r = srv.client.get(f"/api/v1/sessions/{sid}/export.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    df = pd.read_csv(io.StringIO(r.text))
    assert list(df.columns) == list(table.COLUMNS) and len(df) == t.size
    assert df["t"].to_numpy().tobytes() == t.tobytes()  # shortest round-trip decimals
    assert _same(df[list(samples.CHANNELS)].to_numpy().astype(np.float32), _values(arrs))
    lines = r.text.splitlines()
    assert lines[2004].split(",")[2] == "nan" and lines[2005].split(",")[13] == "inf"
    assert lines[2006].split(",")[18] == "-inf"
    d = json.loads(srv.client.get(f"/api/v1/sessions/{sid}/export.json").text)
    assert d["session"]["id"] == sid and d["patient"]["code"] == "EXP-SHORT" and d["metadata"]["plant"] == "patient"
    assert d["samples"]["columns"] == list(table.COLUMNS) and d["samples"]["units"][1] == "rad"
    rows = d["samples"]["rows"]
    assert len(rows) == t.size and rows[2003][2] == "NaN" and rows[2004][13] == "Infinity"
    assert rows[2005][18] == "-Infinity"
    ok = np.array(
        [[v if isinstance(v, float | int) else float(v.replace("Infinity", "inf")) for v in row[1:19]] for row in rows],
        dtype=np.float32,
    )
    assert _same(ok, _values(arrs))


def test_c3d_read_back_by_ezc3d(srv: Server, sessions, tmp_path) -> None:
    sid = sessions["short"]
    r = srv.client.get(f"/api/v1/sessions/{sid}/export.c3d")
    assert r.status_code == 200, r.text
    path = tmp_path / "s.c3d"
    path.write_bytes(r.content)
    f = ezc3d.c3d(str(path))
    t, arrs = _stored(srv, sid)
    prm = f["parameters"]
    assert prm["POINT"]["LABELS"]["value"] == c3d.point_labels("left") and prm["POINT"]["RATE"]["value"][0] == 1000
    assert prm["POINT"]["ANGLES"]["value"][0] == "LHipAngles" and prm["POINT"]["ANGLE_UNITS"]["value"] == ["deg"]
    assert prm["ANALOG"]["LABELS"]["value"] == list(c3d.ANALOG_LABELS)
    assert prm["ANALOG"]["UNITS"]["value"] == list(c3d.ANALOG_UNITS)
    pts, an = f["data"]["points"], f["data"]["analogs"]
    assert pts.shape == (4, 6, t.size) and an.shape == (1, 6, t.size)
    vals = table.values(type("B", (), {"t": t, "arrays": arrs})())  # the export's own clinical angles
    assert _same(pts[0, :3, :].T.astype(np.float32), vals[:, 18:21])  # hip, knee, ankle angles [deg]
    assert _same(pts[0, 3:, :].T.astype(np.float32), vals[:, 21:24])  # their reference
    assert np.isnan(pts[0, 1, 2003]) and f["data"]["meta_points"]["residuals"][0, 1, 2003] < 0
    assert _same(an[0, :3, :].T.astype(np.float32), arrs["tau"].astype(np.float32))
    assert an[0, 0, 2004] == np.inf
    assert an[0, 3:, :].T == pytest.approx(np.degrees(arrs["error"].astype(np.float32)), rel=1e-6, nan_ok=True)
    ev = prm["EVENT"]
    assert ev["LABELS"]["value"] == ["Repetition start"] * 3 + ["Safety trip"]
    assert list(ev["TIMES"]["value"][1]) == pytest.approx([0.0, 4.0, 8.0, 9.5])
    assert prm["SUBJECTS"]["NAMES"]["value"] == ["EXP-SHORT"] and prm["PROCESSING"]["Height"]["value"][0] == 1750
    assert prm["REHAB"]["CONTROLLER"]["value"] == ["cgpd"]
    assert json.loads("".join(prm["REHAB"]["PRESCRIPTION"]["value"]))["period_s"] == 4.0


def test_c3d_frame_limit_window_and_decimation(srv: Server, sessions, tmp_path) -> None:
    sid = sessions["long"]  # 70 000 samples: more frames than C3D counts
    r = srv.client.get(f"/api/v1/sessions/{sid}/export.c3d")
    assert r.status_code == 422
    err = r.json()["detail"][0]
    assert err["loc"] == ["query", "decimate"] and err["ctx"]["limit"] == 2 and "65535" in err["msg"]
    path = tmp_path / "w.c3d"
    path.write_bytes(srv.client.get(f"/api/v1/sessions/{sid}/export.c3d", params={"decimate": 2}).content)
    f = ezc3d.c3d(str(path))
    assert f["data"]["points"].shape[2] == 35_000 and f["parameters"]["POINT"]["RATE"]["value"][0] == 500
    path.write_bytes(
        srv.client.get(f"/api/v1/sessions/{sid}/export.c3d", params={"t_from": 10.0, "t_to": 20.0}).content
    )
    f = ezc3d.c3d(str(path))
    assert f["data"]["points"].shape[2] == 10_001
    t, arrs = _stored(srv, sid)
    assert f["data"]["analogs"][0, 0, 0] == np.float32(arrs["tau"][10_000, 0])
    assert srv.client.get(f"/api/v1/sessions/{sid}/export.c3d", params={"t_from": 20.0, "t_to": 10.0}).json()["detail"][
        0
    ]["loc"] == ["query", "t_to"]


def test_fhir_bundle_validates(srv: Server, sessions) -> None:
    from fhir.resources.R4B.bundle import Bundle

    sid = sessions["short"]
    r = srv.client.get(f"/api/v1/sessions/{sid}/export.fhir.json")
    assert r.status_code == 200 and r.headers["content-type"] == "application/fhir+json"
    b = Bundle.model_validate_json(r.content)  # raises on anything invalid
    res = [e.resource for e in b.entry]
    kinds = [x.__resource_type__ for x in res]
    assert kinds[:2] == ["Patient", "Procedure"] and kinds.count("DetectedIssue") == 1
    patient = res[0]
    assert patient.identifier[0].value == "EXP-SHORT"
    assert set(json.loads(patient.model_dump_json(exclude_none=True))) == {"resourceType", "identifier"}
    proc = res[1]
    assert proc.code.coding[0].system == "http://snomed.info/sct" and proc.code.coding[0].code == "229065009"
    assert proc.bodySite[0].coding[0].code == "24136001"  # hip joint structure: the hip ROM exercise
    obs = {
        (o.code.coding[0].code, o.bodySite.coding[0].code if o.bodySite else None): o
        for o in res
        if o.__resource_type__ == "Observation"
    }
    rom = obs[("rom-achieved", "24136001")]
    summ = srv.client.get(f"/api/v1/sessions/{sid}/summary").json()
    assert float(rom.valueQuantity.value) == pytest.approx(summ["rom_achieved"]["hip_flexion"]["range_deg"], abs=1e-3)
    assert rom.valueQuantity.system == "http://unitsofmeasure.org" and rom.valueQuantity.code == "deg"
    assert obs[("repetitions", None)].valueInteger == summ["repetitions"] == 2  # the third ends at 12 s
    rms = obs[("rms-tracking-error", "49076000")]
    assert float(rms.valueQuantity.value) == pytest.approx(summ["rms_error_deg"]["knee"], abs=1e-3)
    assert all(o.partOf[0].reference == b.entry[1].fullUrl for o in obs.values())
    issue = res[-1]
    assert issue.detail == SAFETY["message"] and issue.patient.reference == b.entry[0].fullUrl
    assert ("participation", None) not in obs


def test_fhir_includes_participation_when_the_summary_has_it(srv: Server, sessions) -> None:
    from fhir.resources.R4B.bundle import Bundle

    sid = sessions["long"]
    with srv.app.state.sessionmaker() as db:
        summ = dict(srv.client.get(f"/api/v1/sessions/{sid}/summary").json())
        crud.set_session_fields(db, sid, summary={**summ, "participation": {"active_share": 37.5}})
    b = Bundle.model_validate_json(srv.client.get(f"/api/v1/sessions/{sid}/export.fhir.json").content)
    part = [
        e.resource
        for e in b.entry
        if e.resource.__resource_type__ == "Observation" and e.resource.code.coding[0].code == "participation"
    ]
    assert len(part) == 1 and float(part[0].component[0].valueQuantity.value) == 37.5
    assert part[0].component[0].code.text == "active_share"


def test_exports_are_audited(srv: Server, sessions) -> None:
    sid = sessions["short"]
    for ext in ("csv", "json", "parquet", "c3d", "fhir.json"):
        srv.client.get(f"/api/v1/sessions/{sid}/export.{ext}")
    actions = {
        e["action"]
        for e in srv.client.get(
            "/api/v1/audit", params={"entity_type": "session", "entity_id": sid, "limit": 200}
        ).json()["items"]
    }
    assert {"export_csv", "export_json", "export_parquet", "export_c3d", "export_fhir"} <= actions


def test_bad_export_input_is_a_422(srv: Server, sessions) -> None:
    sid = sessions["short"]
    for ext in ("csv", "json", "parquet", "c3d"):
        r = srv.client.get(f"/api/v1/sessions/{sid}/export.{ext}", params={"decimate": 0})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "decimate"
    for ext in ("csv", "parquet", "c3d", "fhir.json"):
        assert srv.client.get(f"/api/v1/sessions/999999/export.{ext}").status_code == 404


def test_a_store_failing_mid_stream_breaks_the_download(srv: Server, sessions, monkeypatch) -> None:
    """Never a complete-looking file: the transfer is cut, and the client sees an error."""
    real, calls = samples.decode, []

    def failing(blob):
        calls.append(1)
        if len(calls) > 20:
            raise OSError("disk I/O error")
        return real(blob)

    monkeypatch.setattr(samples, "decode", failing)
    for ext in ("csv", "parquet"):
        calls.clear()
        with pytest.raises(httpx.HTTPError):
            with srv.client.stream("GET", f"/api/v1/sessions/{sessions['long']}/export.{ext}") as r:
                assert r.status_code == 200
                b"".join(r.iter_bytes())


def test_max_points_is_an_envelope_of_every_sample(srv: Server, sessions) -> None:
    sid = sessions["short"]
    t, arrs = _stored(srv, sid)
    d = srv.client.get(
        f"/api/v1/sessions/{sid}/samples", params={"max_points": 300, "envelope": "tau,q,clinical_deg"}
    ).json()
    assert d["n"] == 300 and sum(d["count"]) == d["total"] == t.size and d["next_offset"] is None
    assert sum(d["nonfinite"]) == 3
    hip = arrs["tau"][:, 0]
    finite = np.isfinite(hip)
    assert max(p[0] for p in d["max"]["tau"] if p[0] is not None) == pytest.approx(float(hip[finite].max()), abs=1e-6)
    knee_clin = -np.degrees(arrs["q"][:, 1])
    assert min(p[1] for p in d["min"]["clinical_deg"] if p[1] is not None) == pytest.approx(
        float(np.nanmin(knee_clin)), abs=1e-3
    )
    assert all(lo[0] <= m[0] + 1e-9 <= hi[0] + 2e-9 for lo, m, hi in zip(d["min"]["q"], d["q"], d["max"]["q"]))
    assert (
        "qd" not in d["max"]
        and "max" not in srv.client.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 300}).json()
    )
    r = srv.client.get(f"/api/v1/sessions/{sid}/samples", params={"max_points": 300, "envelope": "tau,speed"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "envelope"]
