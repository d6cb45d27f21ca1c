"""``rehab demo``: the stand-alone comparison (no login, no database), on 127.0.0.1."""

from __future__ import annotations

import threading

from app.cli import build_parser, main
from tests.support.viewer_probe import ViserProbe
from tests.support.service import free_port


def test_rehab_demo_serves_the_comparison_on_loopback(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # nothing is written: no database, no data directory
    args = build_parser().parse_args(["demo", "--viewer-port", "1234", "--exercise", "gait", "--scenario", "mismatch"])
    assert (args.viewer_port, args.host, args.exercise, args.scenario) == (1234, "127.0.0.1", "gait", "mismatch")
    port = free_port()
    th = threading.Thread(
        target=main,
        args=(["demo", "--viewer-port", str(port), "--duration", "6", "--scenario", "mismatch"],),
        daemon=True,
    )
    th.start()
    with ViserProbe(f"http://127.0.0.1:{port}") as p:  # no URL parameter: the demo opens on the comparison
        assert p.wait_for(lambda s: "/cmp/fuzzy/leg/hip/knee/ankle/foot" in s.scene, 20)
        assert p.wait_for(
            lambda s: (
                s.gui_by_label("Scenario") is not None and s.gui_by_label("Scenario")[1].get("value") == "mismatch"
            ),
            10,
        )
        assert p.wait_for(lambda s: any("t = " in t and "mismatch" in t for t in s.texts()), 10)
    th.join(15)
    assert not th.is_alive()
    assert list(tmp_path.iterdir()) == []
