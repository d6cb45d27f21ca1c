"""`rehab reproduce`, `rehab compare`, `rehab sweep`: files written, numbers in them, bad input refused."""

from __future__ import annotations

import contextlib
import io
import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from core.control import CGPD, IDPD
from core.metrics import evaluate
from core.reproduction import PAPER_TABLE2
from core.simulate import simulate
from core.trajectory import Step

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = (
    "fig4_cgpd_hip.png",
    "fig5_cgpd_error_torque.png",
    "fig6_idpd_hip.png",
    "fig7_idpd_error_torque.png",
    "fig8_error_comparison.png",
    "fig9_fuzzy_sine.png",
)


def rehab(*argv: str) -> tuple[int, str, str]:
    """Run the CLI in-process: (exit code, stdout, stderr); argparse errors become their exit code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return code, out.getvalue(), err.getvalue()


def assert_png(path: Path, min_bytes: int = 10_000, min_px: int = 300) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert len(data) >= min_bytes, f"{path.name} is only {len(data)} bytes"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert width >= min_px and height >= min_px, (path.name, width, height)
    assert data.rstrip(b"\x00").endswith(b"IEND\xaeB`\x82"), f"{path.name} is truncated"


# ------------------------------------------------------------------ reproduce


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "out"
    code, stdout, stderr = rehab("reproduce", "--out", str(out))
    assert code == 0, stderr
    return out, stdout


def test_reproduce_writes_tables_report_and_six_figures(reproduced):
    out, stdout = reproduced
    names = {p.name for p in out.iterdir()}
    assert {"table2.md", "table2.json", "report.md", *FIGURES} <= names
    for fig in FIGURES:
        assert_png(out / fig)
    report = (out / "report.md").read_text()
    for fig in FIGURES:
        assert f"({fig})" in report
    # The report states the robot-only poses, the inconsistent motor pair and every choice with what it changes.
    assert "Robot-only poses" in report and "hyperextended by 57°" in report and "90° of plantarflexion" in report
    assert "Km = 0.08 N m/A and Ke = 0.287 V s/rad" in report
    assert "Choices and the figures they change" in report and report.count("- **") >= 7
    md = (out / "table2.md").read_text()
    assert "| Specification | Exercise | CGPD paper |" in md and "IDPD ours" in md
    assert "10.12" in md and "1.06" in md
    assert "| Specification |" in stdout  # the table is printed too


def test_reproduce_table2_is_like_for_like(reproduced):
    """Every controller on both the step and the sine, each row naming its exercise; the paper's numbers on
    the exercise its text attaches them to; a response that never settles says so (CGPD on the sine lags
    by ~0.1 rad for ever: before issue 16 its transient read 10.00 s, the window's length)."""
    out, _ = reproduced
    data = json.loads((out / "table2.json").read_text())
    rows = {(r["spec"], r["exercise"]): r for r in data["rows"]}
    assert set(rows) == set(PAPER_TABLE2)
    for key, r in rows.items():
        assert r["paper"] == PAPER_TABLE2[key]
        assert set(r["ours"]) == {"CGPD", "IDPD", "Fuzzy"}
    assert {e for _, e in rows} == {"step", "sine"}
    assert rows[("transient_time_s", "sine")]["paper"] == {"CGPD": 0.6, "IDPD": 0.5, "Fuzzy": 2.0}
    assert rows[("ise", "step")]["paper"] == {"CGPD": 1.06, "IDPD": 10.12, "Fuzzy": None}
    # Ours, analytically: IDPD hip step ISE = 5 / (4 * 12.5), no overshoot; on the sine e = t e^{-12.5 t},
    # whose ISE is 2 / 25^3.
    assert rows[("ise", "step")]["ours"]["IDPD"] == pytest.approx(0.1, rel=1e-3)
    assert rows[("overshoot_pct", "step")]["ours"]["IDPD"] == 0.0
    assert rows[("ise", "sine")]["ours"]["IDPD"] == pytest.approx(2 / 25**3, rel=1e-3)
    assert rows[("transient_time_s", "sine")]["ours"]["CGPD"] is None or not np.isfinite(
        rows[("transient_time_s", "sine")]["ours"]["CGPD"]
    )
    md = (out / "table2.md").read_text()
    assert "| Transient time [s] | hip sine (1 rad, 1 rad/s) | 0.60 | not settled |" in md
    assert data["extra"]["per_controller"]["Fuzzy"]["sine_max_error_after_2s"] < 0.04
    assert data["setting"]["dt_s"] == 2.5e-4
    assert data["motor"]["table1_Ke_V_s_per_rad"] == 0.287


def test_reproduce_numbers_are_what_the_core_computes(reproduced):
    """The CLI reports the core's numbers for the paper's setting (ideal plant, continuous, 10 s, 0.25 ms)."""
    out, _ = reproduced
    rows = {(r["spec"], r["exercise"]): r["ours"] for r in json.loads((out / "table2.json").read_text())["rows"]}
    for name, cls in (("CGPD", CGPD), ("IDPD", IDPD)):
        m = evaluate(simulate(cls(), Step([1.0, 0.0, 0.0]), 10.0, dt=2.5e-4))
        assert rows[("ise", "step")][name] == pytest.approx(float(m.ise[0]), rel=1e-12)
        assert rows[("transient_time_s", "step")][name] == pytest.approx(float(m.settling_time[0]), rel=1e-12)
        assert rows[("overshoot_pct", "step")][name] == pytest.approx(float(m.overshoot[0]), rel=1e-9, abs=1e-12)


# ------------------------------------------------------------------ compare


def test_compare_step_ideal_writes_three_controllers(tmp_path):
    out = tmp_path / "cmp"
    code, stdout, stderr = rehab("compare", "--exercise", "step", "--scenario", "ideal", "--out", str(out))
    assert code == 0, stderr
    data = json.loads((out / "step_ideal.json").read_text())
    assert data["exercise"] == "step" and data["scenario"] == "ideal"
    assert data["duration_s"] == 10.0
    assert set(data["controllers"]) == {"cgpd", "idpd", "fuzzy"}
    for name, c in data["controllers"].items():
        assert c["stable"] is True, c["stability"]
        m = c["metrics"]
        for key in ("ise", "iae", "overshoot", "settling_time", "steady_state_error", "peak_torque", "energy"):
            assert len(m[key]) == 3, (name, key)
    idpd = data["controllers"]["idpd"]["metrics"]
    assert idpd["ise"][0] == pytest.approx(0.1, rel=1e-3)
    assert idpd["overshoot"][0] == 0.0
    assert data["controllers"]["cgpd"]["metrics"]["steady_state_error"][0] < 1e-6
    assert_png(out / "step_ideal.png")
    md = (out / "step_ideal.md").read_text()
    # three metric rows and three margin rows per controller
    assert md.count("| CGPD |") == 6 and md.count("| IDPD |") == 6 and md.count("| Fuzzy |") == 6
    assert "| IDPD | hip |" in stdout
    # Loop margins (core.margins, python-control): continuous-time PD on a rigid body has no phase crossover.
    assert "Loop margins" in stdout and "| gain margin [dB] |" in md
    for name in ("cgpd", "idpd"):
        mg = data["controllers"][name]["margins"]
        assert set(mg) == {"hip", "knee", "ankle"}
        assert mg["hip"]["gm_db"] is None and 30.0 < mg["hip"]["pm_deg"] < 180.0 and mg["hip"]["ms"] >= 1.0


def test_compare_matrix(tmp_path):
    out = tmp_path / "matrix"
    code, stdout, stderr = rehab("compare", "--matrix", "--exercise", "step", "--duration", "2", "--out", str(out))
    assert code == 0, stderr
    data = json.loads((out / "matrix_step.json").read_text())
    assert set(data) == {"ideal", "realistic", "patient", "mismatch", "disturbance"}
    for sc, payload in data.items():
        assert payload["scenario"] == sc and payload["duration_s"] == 2.0
        assert set(payload["controllers"]) == {"cgpd", "idpd", "fuzzy"}
    assert data["realistic"]["control_rate_hz"] == 1000.0 and data["ideal"]["control_rate_hz"] is None
    ise = {sc: data[sc]["controllers"]["idpd"]["metrics"]["ise"][0] for sc in data}
    assert ise["ideal"] == pytest.approx(0.1, rel=1e-3)
    assert abs(ise["mismatch"] / ise["ideal"] - 1) > 0.05  # the scenarios really differ
    md = (out / "matrix_step.md").read_text()
    for lab in ("| CGPD |", "| IDPD |", "| Fuzzy |"):
        assert md.count(lab) == 1
    assert "| controller | ideal | realistic | patient | mismatch | disturbance |" in md
    assert_png(out / "matrix_step.png")


# ------------------------------------------------------------------ sweep


def test_sweep_marks_the_kd_80_column_unstable(tmp_path):
    out = tmp_path / "sweep"
    code, stdout, stderr = rehab("sweep", "--kp", "100:400:3", "--kd", "10:80:3", "--duration", "1", "--out", str(out))
    assert code == 0, stderr
    data = json.loads((out / "sweep_cgpd_step_ideal.json").read_text())
    assert data["kp"] == [100.0, 250.0, 400.0] and data["kd"] == [10.0, 45.0, 80.0]
    unstable = np.array(data["unstable_by_check"])
    assert unstable.shape == (3, 3)
    assert unstable[:, 2].all() and not unstable[:, :2].any()
    ise = data["hip_ise"]
    assert all(row[2] is None for row in ise)
    assert all(isinstance(v, float) and v > 0 for row in ise for v in row[:2])
    assert_png(out / "sweep_cgpd_step_ideal.png")
    assert "3 of 9 cells rejected" in stdout


# ------------------------------------------------------------------ population


def test_population_writes_table_json_and_figure(tmp_path):
    out = tmp_path / "pop"
    code, stdout, stderr = rehab(
        "population",
        "--n",
        "6",
        "--controller",
        "cgpd,idpd",
        "--exercise",
        "ankle-rom",
        "--seed",
        "2",
        "--out",
        str(out),
    )
    assert code == 0, stderr
    stem = "population_ankle-rom_n6_seed2"
    data = json.loads((out / f"{stem}.json").read_text())
    assert data["n"] == 6 and data["seed"] == 2 and set(data["controllers"]) == {"cgpd", "idpd"}
    for c in data["controllers"].values():
        for key in ("rms_error_deg", "peak_torque_nm", "time_over_limit_s"):
            assert c[key]["p5"] <= c[key]["median"] <= c[key]["p95"]
    assert 0.0 <= data["infeasible_share"] <= 1.0
    md = (out / f"{stem}.md").read_text()
    assert "| RMS tracking error [deg] |" in md and "cannot carry" in md
    assert_png(out / f"{stem}.png")
    assert "100%" in stderr or "population" in stderr  # the progress bar (tqdm writes to stderr)
    # The same seed draws the same patients and gives the same numbers.
    code, _, _ = rehab(
        "population",
        "--n",
        "6",
        "--controller",
        "cgpd,idpd",
        "--exercise",
        "ankle-rom",
        "--seed",
        "2",
        "--out",
        str(tmp_path / "again"),
    )
    assert code == 0 and json.loads((tmp_path / "again" / f"{stem}.json").read_text()) == data


# ------------------------------------------------------------------ bad input


def message_lines(stderr: str) -> list[str]:
    """stderr without argparse's usage block (``usage: ...`` and its indented continuation lines)."""
    lines, in_usage = [], False
    for line in stderr.splitlines():
        if line.startswith("usage:"):
            in_usage = True
            continue
        if in_usage and line.startswith(" "):
            continue
        in_usage = False
        if line.strip():
            lines.append(line)
    return lines


BAD = {
    "kp-reversed": (["sweep", "--kp", "5:1:3"], "--kp"),
    "kp-garbage": (["sweep", "--kd", "a:b:c"], "--kd"),
    "sweep-negative-duration": (["sweep", "--duration", "-1"], "--duration"),
    "compare-negative-duration": (["compare", "--duration", "-1"], "--duration"),
    "compare-unknown-scenario": (["compare", "--scenario", "moon"], "--scenario"),
    "sweep-unknown-scenario": (["sweep", "--scenario", "moon"], "--scenario"),
    "compare-unknown-exercise": (["compare", "--exercise", "dance"], "--exercise"),
    "reproduce-bad-dt": (["reproduce", "--dt", "0.01"], "--dt"),
    "population-zero-patients": (["population", "--n", "0"], "--n"),
    "population-too-many": (["population", "--n", "100000"], "--n"),
    "population-unknown-controller": (["population", "--controller", "cgpd,pid"], "--controller"),
    "population-unknown-exercise": (["population", "--exercise", "dance"], "--exercise"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_exits_non_zero_with_one_line_and_writes_nothing(tmp_path, case):
    argv, option = BAD[case]
    out = tmp_path / "out"
    code, stdout, stderr = rehab(*argv, "--out", str(out))
    assert code != 0
    lines = message_lines(stderr)
    assert len(lines) == 1, stderr
    assert option in lines[0]
    assert stdout == ""
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "command",
    [["reproduce"], ["compare", "--exercise", "step"], ["sweep", "--duration", "1"], ["population", "--n", "2"]],
    ids=["reproduce", "compare", "sweep", "population"],
)
def test_unwritable_out_exits_non_zero_with_one_line_and_writes_nothing(tmp_path, command):
    """--out under a regular file cannot be created (works as root too, unlike permissions)."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    out = blocker / "sub"
    code, stdout, stderr = rehab(*command, "--out", str(out))
    assert code != 0
    lines = message_lines(stderr)
    assert len(lines) == 1, stderr
    assert str(out) in lines[0]
    assert stdout == ""
    assert [p.name for p in tmp_path.iterdir()] == ["file"] and blocker.read_text() == "x"


def test_console_script_refuses_bad_grid():
    """The installed `rehab` script itself: non-zero exit, the reason on stderr, nothing on stdout."""
    exe = Path(sys.executable).with_name("rehab")
    proc = subprocess.run([str(exe), "sweep", "--kp", "5:1:3"], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert proc.stdout == ""
    lines = message_lines(proc.stderr)
    assert len(lines) == 1 and "--kp" in lines[0] and "LOW < HIGH" in lines[0]
