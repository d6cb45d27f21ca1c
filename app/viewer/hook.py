"""Extension points of the service process: the viser viewer.

The viewer lives in its own module (``app.viewer``, written separately). The
service calls :func:`start_viewer` from its lifespan and ``handle.stop()`` on
shutdown. A viewer module provides::

    def start(*, settings, bus, hub) -> handle   # handle has .stop()

where ``settings`` is :class:`app.settings.Settings` (``viewer_port``,
``host``), ``bus`` this process's :class:`app.live.bus.StateBus`, on which
every live session's messages arrive, wherever its runner runs (subscribe
with ``bus.subscribe(None)`` for every session), and ``hub`` the
:class:`app.live.hub.LiveHub`. ``start`` must return quickly (run the server
in its own thread) and never block the bus. Another implementation can
be installed with :func:`register_viewer` (e.g. by tests).
"""

from __future__ import annotations

import importlib
import logging
from typing import Any, Callable

log = logging.getLogger("rehab.hooks")

_viewer_factory: Callable[..., Any] | None = None


def register_viewer(factory: Callable[..., Any] | None) -> None:
    """Use ``factory(settings=, bus=, hub=)`` instead of ``app.viewer.start`` (``None`` restores the default)."""
    global _viewer_factory
    _viewer_factory = factory


def start_viewer(settings: Any, bus: Any, hub: Any) -> Any | None:
    """Start the viewer if enabled; returns its handle or ``None`` (disabled, or it failed to start)."""
    if not getattr(settings, "viewer", True):
        return None
    factory = _viewer_factory
    if factory is None:
        factory = importlib.import_module("app.viewer").start  # imported here: viser is loaded only when used
    try:
        return factory(settings=settings, bus=bus, hub=hub)
    except Exception:  # noqa: BLE001 - the clinic service must come up without its 3D view
        log.exception("viewer failed to start; the service runs without it")
        return None


def stop_viewer(handle: Any | None) -> None:
    """Stop a viewer handle returned by :func:`start_viewer`."""
    if handle is None:
        return
    try:
        handle.stop()
    except Exception:  # noqa: BLE001
        log.exception("viewer failed to stop cleanly")
