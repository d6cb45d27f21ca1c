"""Where a study's batches run: in this process (the default) or on a dask.distributed cluster.

A gain sweep or a population study is a list of independent batches (:func:`core.simulate.simulate_batch`
calls), each a pure function of its inputs. :class:`LocalRunner` runs them here, one after the
other, each on all cores (numba threads). :class:`DaskRunner` sends them to the workers of a
dask.distributed scheduler (``pip install 'rehab-robot[cluster]'``; nothing here imports dask
until one is made), gathers the results in order and reports progress as they complete.

Results are identical: a row of a batch does not depend on the other rows (the scalar engine
equals a single run bit for bit; the SIMD engine computes each lane alone), so cutting a batch
into pieces changes nothing, provided every piece uses the engine the whole batch would have used
(:func:`batch_engine`; the ``"auto"`` choice depends on the batch size). Pieces are whole lane
groups (:func:`piece_size`), so the SIMD kernel sees full vectors.

Each worker warms its numba cache on connection (:func:`warm_up`, through ``client.run``), so the
first pieces do not each pay a compilation; a piece runs with ``threads_per_piece`` numba threads
(1 by default: a dask worker thread per core is the parallelism).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from core.lanes import LANES

#: progress(done, total, label), as :func:`core.population.run_population` reports it.
Progress = Callable[[int, int, str], None]
#: Lane groups in a cluster piece: 8 groups (64 runs) keep a worker busy for a fraction of a second
#: to seconds per piece, long against dask's per-task overhead (about 1 ms), short enough to balance.
GROUPS_PER_PIECE = 8


def batch_engine(kind: int, n_rows: int) -> str:
    """The engine ``simulate_batch(engine="auto")`` picks for ``n_rows`` runs of controller ``kind``
    (see :func:`core.simulate.simulate_batch`), to hand to each piece of that batch explicitly."""
    from core.kernels import FUZZY_KIND

    return "simd" if n_rows >= LANES and kind != FUZZY_KIND else "scalar"


def piece_size(n_rows: int, n_workers: int, groups: int = GROUPS_PER_PIECE) -> int:
    """Runs per piece: ``groups`` lane groups, fewer when that would leave workers idle (at least
    two pieces per worker when the work allows), always a whole number of lane groups."""
    per_worker = -(-n_rows // max(1, 2 * n_workers))  # ceil: two pieces per worker
    g = max(1, min(groups, -(-per_worker // LANES)))
    return g * LANES


def pieces(items: Sequence[Any], size: int) -> list[Sequence[Any]]:
    """``items`` cut into consecutive pieces of ``size`` (the last may be shorter)."""
    return [items[i : i + size] for i in range(0, len(items), size)]


def warm_up() -> str:
    """Compile or load from the numba cache the kernels a study uses (every law on the scalar and the
    SIMD engine, continuous and sampled), so that no piece pays for it; returns a short report."""
    import time

    from core.control import CGPD, IDPD, AdaptiveFuzzy
    from core.plant import Plant
    from core.simulate import simulate_batch
    from core.trajectory import Sine

    t = time.perf_counter()
    ref = Sine()
    for make in (CGPD, IDPD, AdaptiveFuzzy):
        for rate in (None, 1000.0):
            for engine in ("scalar", "simd"):
                simulate_batch(
                    [make()] * 2,
                    ref,
                    2e-3,
                    dt=2.5e-4,
                    control_rate=rate,
                    engine=engine,
                    plants=Plant(),
                    keep_results=False,
                )
    return f"warm in {time.perf_counter() - t:.2f} s"


class LocalRunner:
    """Runs the pieces in this process, in order (each on all cores)."""

    n_workers = 1

    def map(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        progress: Progress | None = None,
        label: str = "",
        sizes: Sequence[int] | None = None,
    ) -> list[Any]:
        """``[fn(item) for item in items]``; ``progress(done, total, label)`` after each, counted in
        ``sizes[i]`` (default 1) per item."""
        sizes = list(sizes) if sizes is not None else [1] * len(items)
        out, done = [], 0
        for item, k in zip(items, sizes):
            out.append(fn(item))
            done += k
            if progress:
                progress(done, sum(sizes), label)
        return out


def _in_worker(fn: Callable[[Any], Any], item: Any, threads: int) -> Any:
    """A piece on a worker, with ``threads`` numba threads (thread-local in numba: set in the task's thread)."""
    import numba

    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    return fn(item)


class DaskRunner:
    """Runs the pieces on a dask.distributed cluster.

    ``scheduler`` is an address (``tcp://host:8786``) or a ``distributed.Client``. On creation
    the workers are warmed (:func:`warm_up`). ``threads_per_piece`` numba threads per piece.
    """

    def __init__(self, scheduler: Any, *, threads_per_piece: int = 1, warm: bool = True) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # the engine is an optional extra
            raise RuntimeError("the dask engine needs dask.distributed: pip install 'rehab-robot[cluster]'") from exc
        self.client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        self._own = not isinstance(scheduler, Client)
        self.threads_per_piece = threads_per_piece
        self.warm_report = self.client.run(warm_up) if warm else {}

    @property
    def n_workers(self) -> int:
        """Worker threads the scheduler knows (the pieces that can run at once)."""
        return max(1, sum(w["nthreads"] for w in self.client.scheduler_info()["workers"].values()))

    def map(
        self,
        fn: Callable[[Any], Any],
        items: Sequence[Any],
        progress: Progress | None = None,
        label: str = "",
        sizes: Sequence[int] | None = None,
    ) -> list[Any]:
        """``[fn(item) for item in items]`` on the workers, in order; ``progress`` as pieces complete."""
        from distributed import as_completed

        sizes = list(sizes) if sizes is not None else [1] * len(items)
        futures = [self.client.submit(_in_worker, fn, item, self.threads_per_piece, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        done = 0
        for f in as_completed(futures):
            done += sizes[index[f.key]]
            if progress:
                progress(done, sum(sizes), label)
        return self.client.gather(futures)

    def close(self) -> None:
        """Close the client if this runner opened it."""
        if self._own:
            self.client.close()


def runner(engine: str = "local", scheduler: Any = None, **kw: Any) -> LocalRunner | DaskRunner:
    """The runner for ``engine`` (``"local"`` or ``"dask"``, which needs ``scheduler``)."""
    if engine == "local":
        return LocalRunner()
    if engine == "dask":
        if scheduler is None:
            raise ValueError("engine 'dask': give the scheduler's address (--scheduler tcp://host:8786)")
        return DaskRunner(scheduler, **kw)
    raise ValueError(f"engine: expected 'local' or 'dask', got {engine!r}")
