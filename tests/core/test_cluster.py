"""Sweeps and populations on a dask.distributed LocalCluster (2 worker processes, 1 thread each) equal
the local run cell for cell; the pieces are whole lane groups and progress reaches the total.

Skipped when dask.distributed is not installed (it is in the ``test`` extra, so CI runs this)."""

from __future__ import annotations

import numpy as np
import pytest

from core.cluster import LANES, LocalRunner, batch_engine, piece_size, pieces, runner
from core.comparison import sweep_gains
from core.exercises import exercise
from core.kernels import CGPD_KIND, FUZZY_KIND
from core.population import run_population
from core.scenarios import scenario

distributed = pytest.importorskip("distributed")
pytestmark = pytest.mark.slow  # two worker processes start and warm their numba caches


@pytest.fixture(scope="module")
def dask_runner():
    from core.cluster import DaskRunner

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = distributed.Client(cluster)
    r = DaskRunner(client)
    yield r
    client.close()
    cluster.close()


def test_pieces_are_whole_lane_groups_and_the_engine_is_the_whole_batch_s():
    assert piece_size(1000, 2) == 8 * LANES  # capped at GROUPS_PER_PIECE groups
    assert piece_size(40, 2) == 2 * LANES  # two pieces per worker, rounded up to a group
    assert piece_size(3, 4) == LANES
    assert [len(p) for p in pieces(list(range(20)), 8)] == [8, 8, 4]
    assert batch_engine(CGPD_KIND, 20) == "simd" and batch_engine(CGPD_KIND, 7) == "scalar"
    assert batch_engine(FUZZY_KIND, 100) == "scalar"
    assert isinstance(runner("local"), LocalRunner)
    with pytest.raises(ValueError, match="scheduler"):
        runner("dask")
    with pytest.raises(ValueError, match="engine"):
        runner("spark")


def test_workers_are_warmed(dask_runner):
    assert len(dask_runner.warm_report) == 2
    assert all(v.startswith("warm in") for v in dask_runner.warm_report.values())


def test_sweep_on_the_cluster_equals_the_local_sweep(dask_runner):
    ex, sc = exercise("step"), scenario("ideal")
    kp, kd = np.linspace(200.0, 700.0, 5), np.linspace(20.0, 70.0, 6)  # 30 cells: 4 pieces, the last partial
    seen = []
    here = sweep_gains("cgpd", kp, kd, ex, sc, duration=0.5)
    there = sweep_gains(
        "cgpd",
        kp,
        kd,
        ex,
        sc,
        duration=0.5,
        runner=dask_runner,
        progress=lambda done, total, label: seen.append((done, total)),
    )
    np.testing.assert_array_equal(here.diverged, there.diverged)
    np.testing.assert_array_equal(here.unstable, there.unstable)
    for name in ("ise", "overshoot", "settling_time"):
        np.testing.assert_array_equal(getattr(here, name), getattr(there, name))
    assert np.isfinite(here.ise).sum() > 10  # most cells ran and converged
    assert seen[-1] == (30, 30) and len(seen) == 4


def test_population_on_the_cluster_equals_the_local_study(dask_runner):
    here = run_population(["idpd", "fuzzy"], 20, "ankle-rom", seed=3)
    ticks = []
    there = run_population(
        ["idpd", "fuzzy"],
        20,
        "ankle-rom",
        seed=3,
        runner=dask_runner,
        progress=lambda done, total, label: ticks.append((done, total)),
    )
    for name in ("idpd", "fuzzy"):
        np.testing.assert_array_equal(here.refused[name], there.refused[name])
        np.testing.assert_array_equal(here.diverged[name], there.diverged[name])
        for k, v in here.outcomes[name].items():
            np.testing.assert_array_equal(v, there.outcomes[name][k])
        assert np.isfinite(here.outcomes[name]["rms_error_deg"]).any()
    assert ticks[-1][0] == ticks[-1][1]
