"""Every ``make bench`` section can start: its module imports and its --help parses.

The benchmarks are not run by the normal tests (timing is measured, never
asserted), so a broken import in one of them (a helper moved to another module)
would otherwise only show when someone runs ``make bench --all``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MODULES = [
    "bench",
    "bench.faults",
    "bench.service_load",
    "bench.telemetry_latency",
    "bench.durability",
    "bench.viewer_pace",
    "bench.live_sessions",
    "bench.exports",
    "bench.live_load",
    "bench.estop_latency",
]


def test_the_list_covers_every_bench_module():
    found = {f"bench.{p.stem}" for p in (ROOT / "bench").glob("*.py") if p.stem not in ("__init__", "__main__")}
    # bench.engine and bench.modes are sections of `python -m bench` (imported by it), not entry points of their own
    assert found - {"bench.models", "bench.zero", "bench.engine", "bench.modes"} <= set(MODULES), (
        "a bench module is missing from MODULES"
    )


@pytest.mark.parametrize("module", MODULES)
def test_bench_section_starts(module):
    out = subprocess.run(
        [sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "usage:" in out.stdout
