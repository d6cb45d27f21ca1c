"""The viser 3D viewer: live sessions and the live controller comparison (see :mod:`app.viewer.server`).

The service calls :func:`start` from its lifespan (see :mod:`app.viewer.hook`);
``rehab demo`` calls :func:`start_demo`. Both bind 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import logging
from typing import Any

from app.live.gc_pause import freeze_startup_objects

log = logging.getLogger("rehab.viewer")


class ViewerHandle:
    """What :func:`start` returns: ``.stop()``, ``.url``, ``.viewer``."""

    def __init__(self, viewer: Any) -> None:
        self.viewer = viewer

    @property
    def url(self) -> str:
        return self.viewer.url

    @property
    def port(self) -> int:
        return self.viewer.port

    def stop(self) -> None:
        self.viewer.stop()


def start(*, settings: Any, bus: Any, hub: Any = None) -> ViewerHandle:
    """Start the viewer of the service on ``settings.viewer_host`` (default 127.0.0.1) : ``settings.viewer_port``.

    The viewer host is deliberately *not* ``settings.host``: binding the API to
    a public address must not expose the unauthenticated 3D view as well (see
    docs/viewer.md on restricting access). ``REHAB_VIEWER_HOST`` overrides it.
    """
    from app.viewer.server import Viewer

    import os

    host = getattr(settings, "viewer_host", None) or os.environ.get("REHAB_VIEWER_HOST") or "127.0.0.1"
    viewer = Viewer(
        host=host, port=int(getattr(settings, "viewer_port", 8080)), bus=bus, comparison=True, default_view="auto"
    )
    viewer.start()
    log.info("viewer on %s", viewer.url)
    return ViewerHandle(viewer)


def start_demo(
    *, host: str = "127.0.0.1", port: int = 8080, exercise: str = "sine", scenario: str = "ideal", verbose: bool = False
) -> ViewerHandle:
    """The stand-alone live comparison (no service, no database): ``rehab demo``."""
    from app.viewer.comparison import ComparisonEngine
    from app.viewer.server import Viewer

    engine = ComparisonEngine(exercise=exercise, scenario=scenario)
    engine.warm()  # load the compiled kernels before anyone watches (seconds on a cold cache)
    viewer = Viewer(
        host=host,
        port=port,
        comparison=True,
        default_view="comparison",
        engine=engine,
        verbose=verbose,
        label="Rehab robot: live comparison",
    )
    viewer.start()
    freeze_startup_objects()
    return ViewerHandle(viewer)
