"""The comparison page compares therapy modes, not only controllers (issue 13, item 6), in a real browser:
the modes chosen with their explanations, the simulated patient's strength, the table of participation and
work per mode in the modes' colours, and a refused choice named next to its field. Screenshot in
``test-artifacts/modes/``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app.vocabulary import MODE_COLOURS, rgb
from tests.e2e.test_clinic import INTERNAL, page_for, patient
from tests.e2e.test_dashboard import real_errors
from tests.support.browser import Service, wait_js

pytestmark = pytest.mark.e2e


def test_compare_three_modes_with_a_simulated_patient(service: Service, browser: Any, artifacts: Path) -> None:
    api = service.api()
    p = patient(api, "CMP-MODES", treated_joint="hip")
    ctx, page, errors = page_for(browser, service, (1280, 900))
    out = artifacts / "modes"
    out.mkdir(exist_ok=True)
    page.goto(f"{service.base}/static/compare.html?patient={p['id']}")
    page.wait_for_selector("input[name=c-mode]", state="attached")  # the page script is ready
    assert page.is_hidden("#modes-field") and page.is_visible("#scenario-field")
    page.select_option("#c-compare", "modes")
    assert page.is_visible("#modes-field") and page.is_hidden("#scenario-field")
    assert "helps only as much as needed" in page.inner_text("#modes-hint")
    # one mode alone is not a comparison: refused next to the modes, in words
    for m in ("active_assist", "assist_as_needed"):
        page.uncheck(f"input[name=c-mode][value={m}]")
    page.fill("#c-min", "0")
    page.fill("#c-max", "40")
    page.fill("#c-period", "6")
    page.fill("#c-reps", "1")
    page.fill("#c-duration", "6")
    page.click("#run")
    page.wait_for_selector("[data-err-for=modes]:not(:empty)")
    assert not INTERNAL.search(page.inner_text("[data-err-for=modes]"))
    for m in ("active_assist", "assist_as_needed"):
        page.check(f"input[name=c-mode][value={m}]")
    page.fill("#c-strength", "60")
    page.click("#run")
    wait_js(
        page,
        "!document.querySelector('#results').hidden && "
        "!!document.querySelector('#metrics td[data-mode=resistive][data-metric=participation_pct]')",
        60000,
    )
    heads = page.eval_on_selector_all("#metrics thead th[scope=col]", "els => els.map(e => e.textContent)")
    assert heads == ["Active assist", "Assist as needed", "Resistive"]
    colour = page.eval_on_selector("#metrics thead th[scope=col]", "el => el.style.color")
    r, g, b = rgb(MODE_COLOURS["active_assist"])
    assert colour == f"rgb({r}, {g}, {b})"

    def cell(mode: str, metric: str) -> str:
        return page.inner_text(f"#metrics td[data-mode={mode}][data-metric={metric}]")

    # what the page shows is what the API computed (the stored comparison)
    last = api.get("/comparisons").json()["items"][0]
    assert last["request"]["compare"] == "modes" and last["scenario"] == "patient"
    stored = api.get(f"/comparisons/{last['id']}").json()["metrics"]["modes"]
    assert float(cell("resistive", "participation_pct")) == pytest.approx(
        stored["resistive"]["participation_pct"], rel=0.01
    )
    assert float(cell("resistive", "participation_pct")) > float(cell("active_assist", "participation_pct"))
    assert cell("assist_as_needed", "guidance_pct").split()[0] == "100"  # it starts at full guidance
    assert page.is_visible("#cp-torque canvas") or page.query_selector("#cp-torque .uplot") is not None
    page.screenshot(path=str(out / "compare_modes.png"), full_page=True)
    assert real_errors(errors) == []
    ctx.close()
