"""``python -m tests.support.warm_kernels``: compile (or load) every numba kernel before the tests run.

numba caches compiled kernels beside their sources (``cache=True``). On a fresh clone the cache is empty, and
the first service a test starts would compile them inside its runners' forkserver (``app.live.preload``)
while the test waits with a start timeout. ``make test`` runs this first, so that the tests measure the
service, not the compiler: it imports ``app.live.preload``, which does what a service's forkserver does
(the runners' kernels, then the stability checks' that the API runs on each prescription).
"""

from __future__ import annotations

import time


def main() -> None:
    t0 = time.perf_counter()
    import app.live.preload  # noqa: F401 - every kernel, compiled or loaded by importing it

    print(f"kernels ready in {time.perf_counter() - t0:.1f} s", flush=True)


if __name__ == "__main__":
    main()
