"""`rehab export`: every format written from the store, read back; bad input is one line and a non-zero exit."""

from __future__ import annotations

import json

import ezc3d
import pandas as pd
import pytest

from app.store.db import make_engine, make_sessionmaker, migrate
from tests.app.test_cli_science import rehab
from tests.support.records import store_session


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("store")
    engine = make_engine(f"sqlite:///{d / 'rehab.db'}")
    migrate(engine)
    sid = store_session(make_sessionmaker(engine), 8.0, code="CLI-001")
    engine.dispose()
    return d, sid


def test_every_format_is_written_and_reads_back(data_dir, tmp_path) -> None:
    d, sid = data_dir
    for fmt, name in (
        ("parquet", "s.parquet"),
        ("csv", "s.csv"),
        ("json", "s.json"),
        ("c3d", "s.c3d"),
        ("fhir", "s.fhir.json"),
    ):
        code, _, err = rehab("export", str(sid), "--format", fmt, "--out", str(tmp_path / name), "--data-dir", str(d))
        assert code == 0, err
        assert "wrote" in err and not list(tmp_path.glob(".*partial"))
    assert len(pd.read_parquet(tmp_path / "s.parquet")) == 8000
    assert len(pd.read_csv(tmp_path / "s.csv")) == 8000
    assert len(json.loads((tmp_path / "s.json").read_text())["samples"]["rows"]) == 8000
    assert ezc3d.c3d(str(tmp_path / "s.c3d"))["data"]["points"].shape[2] == 8000
    assert (
        json.loads((tmp_path / "s.fhir.json").read_text())["entry"][0]["resource"]["identifier"][0]["value"]
        == "CLI-001"
    )
    code, _, _ = rehab(
        "export",
        str(sid),
        "--format",
        "c3d",
        "--decimate",
        "4",
        "--t-from",
        "1",
        "--t-to",
        "2",
        "--out",
        str(tmp_path / "w.c3d"),
        "--data-dir",
        str(d),
    )
    assert code == 0 and ezc3d.c3d(str(tmp_path / "w.c3d"))["data"]["points"].shape[2] == 251
    # audited, with the operating-system user
    import sqlite3

    rows = (
        sqlite3.connect(d / "rehab.db")
        .execute("select action, detail from audit_log where action like 'export_%'")
        .fetchall()
    )
    assert {r[0] for r in rows} == {"export_parquet", "export_csv", "export_json", "export_c3d", "export_fhir"}
    assert json.loads(rows[0][1])["via"] == "cli"


@pytest.mark.parametrize(
    "argv, code, words",
    [
        (["999", "--format", "csv"], 1, "session 999 not found"),
        (["{sid}", "--format", "xlsx"], 2, "invalid choice"),
        (["{sid}", "--format", "csv", "--decimate", "0"], 2, "outside 1..10000000"),
        (["{sid}", "--format", "csv", "--t-from", "1"], 2, "c3d only"),
        (["{sid}", "--format", "c3d", "--t-from", "3", "--t-to", "1"], 2, "before --t-from"),
        (["0", "--format", "csv"], 2, "outside"),
    ],
)
def test_bad_input_is_one_line_and_non_zero(data_dir, tmp_path, argv, code, words) -> None:
    d, sid = data_dir
    argv = [a.format(sid=sid) for a in argv]
    got, _, err = rehab("export", *argv, "--out", str(tmp_path / "x"), "--data-dir", str(d))
    assert got == code and words in err and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()


def test_unwritable_out_and_missing_store(data_dir, tmp_path) -> None:
    d, sid = data_dir
    code, _, err = rehab(
        "export", str(sid), "--format", "csv", "--out", str(tmp_path / "no" / "x.csv"), "--data-dir", str(d)
    )
    assert code == 2 and "not a writable directory" in err
    code, _, err = rehab(
        "export", "1", "--format", "csv", "--out", str(tmp_path / "x.csv"), "--data-dir", str(tmp_path / "empty")
    )
    assert code == 1 and "no store" in err


def test_a_c3d_too_long_names_the_decimation(tmp_path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'rehab.db'}")
    migrate(engine)
    sid = store_session(make_sessionmaker(engine), 66.0)
    engine.dispose()
    code, _, err = rehab(
        "export", str(sid), "--format", "c3d", "--out", str(tmp_path / "x.c3d"), "--data-dir", str(tmp_path)
    )
    assert code == 2 and "66000 frames" in err and "--decimate >= 2" in err and not (tmp_path / "x.c3d").exists()
