"""``--engine`` / ``--scheduler`` of ``rehab sweep`` and ``rehab population``: refused cleanly when incomplete."""

from __future__ import annotations

import pytest

from test_cli_science import rehab  # the in-process CLI runner (pytest puts tests/app on sys.path)


@pytest.mark.parametrize(
    "command", [["sweep", "--kp", "100:400:2", "--kd", "10:40:2", "--duration", "0.1"], ["population", "--n", "2"]]
)
def test_dask_without_a_scheduler_is_refused(command, tmp_path):
    code, _, err = rehab(*command, "--out", str(tmp_path), "--engine", "dask")
    assert code == 2 and "--scheduler" in err
    assert not any(tmp_path.iterdir())  # nothing ran, nothing written


def test_an_unknown_engine_is_an_argument_error(tmp_path):
    code, _, err = rehab("sweep", "--engine", "spark", "--out", str(tmp_path))
    assert code == 2 and "invalid choice" in err
