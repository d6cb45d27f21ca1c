"""The session log page: every export it offers downloads and reads back, and the printable report shows the
range of motion achieved against the prescription and the participation (headless Chromium)."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import ezc3d
import pandas as pd
import pytest

from tests.e2e.test_dashboard import real_errors, shot, watch_errors
from tests.support.browser import Service, login, new_context, wait_ready
from tests.support.records import store_session

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def stored(service: Service) -> dict[str, int]:
    """Sessions written into the running service's store, as its runner would have written them."""
    from app.store import crud
    from app.store.db import make_engine, make_sessionmaker

    engine = make_engine(f"sqlite:///{service.data_dir / 'rehab.db'}")
    sm = make_sessionmaker(engine)
    trip = {
        "kind": "safety",
        "message": "tracking error 15.2 deg above the limit 15 deg",
        "t": 50.0,
        "cause": "tracking_error",
    }
    out = {
        "long": store_session(sm, 70.0, code="LOG-LONG", events=[trip]),
        "active": store_session(sm, 12.0, code="LOG-ACTIVE"),
    }
    with sm() as db:  # a summary as the therapy modes of issue 13 will write it
        summ = dict(crud.get_session(db, out["active"]).summary or {})
    api = service.api()
    summ = api.get(f"/sessions/{out['active']}/summary").json()
    with sm() as db:
        crud.set_session_fields(db, out["active"], summary={**summ, "participation": {"active_share": 37.5}})
    engine.dispose()
    return out


def _download(page: Any, selector: str) -> bytes:
    with page.expect_download() as dl:
        page.click(selector)
    return Path(dl.value.path()).read_bytes()


def test_log_page_offers_every_format(service: Service, browser: Any, artifacts: Path, stored, tmp_path) -> None:
    from fhir.resources.R4B.bundle import Bundle

    sid = stored["long"]
    ctx = new_context(browser, viewer=False)
    page = ctx.new_page()
    errors = watch_errors(page)
    login(page, service)
    page.goto(f"{service.base}/static/log.html?session={sid}")
    wait_ready(page)
    assert page.text_content("#n-total") == "70000"
    assert 750 <= int(page.text_content("#n-points")) <= 3000
    shot(page, artifacts, "10-log-exports")
    assert len(pd.read_csv(io.BytesIO(_download(page, "#export-csv")))) == 70000
    assert len(json.loads(_download(page, "#export-json"))["samples"]["rows"]) == 70000
    df = pd.read_parquet(io.BytesIO(_download(page, "#export-parquet")))
    assert len(df) == 70000 and df["tau_hip"].dtype == "float32"
    # 70 000 samples do not fit C3D's 65 535 frames: the page asks for every 2nd sample and says so
    assert "one sample in 2" in page.text_content("#c3d-note")
    (tmp_path / "s.c3d").write_bytes(_download(page, "#export-c3d"))
    c = ezc3d.c3d(str(tmp_path / "s.c3d"))
    assert c["data"]["points"].shape[2] == 35000 and c["parameters"]["POINT"]["RATE"]["value"][0] == 500
    b = Bundle.model_validate_json(_download(page, "#export-fhir"))
    assert b.entry[0].resource.identifier[0].value == "LOG-LONG"
    assert any(e.resource.__resource_type__ == "DetectedIssue" for e in b.entry)
    assert not real_errors(errors), errors
    ctx.close()


def test_printable_report_has_rom_and_participation(service: Service, browser: Any, artifacts: Path, stored) -> None:
    ctx = new_context(browser, viewer=False)
    page = ctx.new_page()
    login(page, service)
    for key, participation in (("active", "active share 37.5 %"), ("long", "not measured")):
        page.goto(f"{service.base}/static/log.html?session={stored[key]}")
        wait_ready(page)
        assert participation in page.text_content("#participation")
        hip = page.text_content("#rom-table tbody tr:first-child")
        assert "0 … 40" in hip and "%" in hip  # prescribed range and the share of it achieved
        assert page.locator("#rom-figure rect").count() >= 4  # prescribed and achieved bars
    page.emulate_media(media="print")
    assert page.locator("#report").is_visible() and page.locator("#rom-figure").is_visible()
    assert not page.locator("#exports").is_visible() and not page.locator("#export-parquet").is_visible()
    shot(page, artifacts, "10-log-report-print")
    page.pdf(path=str(artifacts / "10-log-report.pdf"), format="A4")
    assert (artifacts / "10-log-report.pdf").stat().st_size > 20_000
    ctx.close()
