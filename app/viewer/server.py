"""The viser server: one per process, one GUI and scene per browser tab, one render thread.

Design (docs/viewer.md, "The 3D view and the live comparison demo"):

* **Per-viewer scenes with a session selector.** Every browser tab gets its
  own copy of the scene and GUI (``client.scene`` / ``client.gui``) and a
  *View* dropdown listing the live (and recently ended) sessions and, when
  enabled, the controller comparison. Two therapists can watch the same
  session or different ones. A tab opened with ``?session=<id>`` or
  ``?view=comparison`` in its URL starts on that view (that is how the
  dashboard embeds a given session); otherwise it shows the newest live session.
* **Late joiners see the present.** The viewer keeps each session's latest
  state and a rolling 10 s history, so a new tab is drawn at the current pose
  with full plots at once.
* **The viewer only reads.** One render thread polls the state bus (a
  non-blocking read of a latest-value mailbox), advances the comparison
  engine and refreshes every tab at ``fps`` (60) with plots at ``plot_hz``
  (30). Nothing here is ever called by a session runner, so a slow or
  stalled browser cannot hold up a control loop.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from app.viewer.comparison import ComparisonEngine
from app.viewer.session import Feeds
from app.viewer.views import ComparisonView, IdleView, SessionView, View, made_by_person

log = logging.getLogger("rehab.viewer")

COMPARISON_LABEL = "Live comparison (controllers · therapy modes)"
IDLE_LABEL = "No live session"
PANEL_WIDTH = 400  # px, the docked control panel (plots, tables)
MIN_PANEL_WIDTH = 250
MIN_SLEEP_S = 0.002  # the render loop sleeps at least this long per frame (never starves the runners)
PENDING_S = 30.0  # how long a tab opened with ?session=<id> waits for that session to appear
#: Looking at the patient's right side (the model's plane is the world x-z plane; the patient's right is -y).
SESSION_CAMERA = ((0.55, -1.95, 0.8), (0.45, 0.0, 0.02))
CMP_CAMERA = ((1.6, -2.2, 1.35), (0.3, 0.15, -0.05))

#: JavaScript run in a new tab: copy ?session= / ?view= of the page URL into viser's localStorage namespace.
URL_PARAMS_JS = (
    "try{var p=new URLSearchParams(window.location.search);"
    "localStorage.setItem('viser-user:rehab_view',(p.get('view')||'')+'|'+(p.get('session')||''));"
    "}catch(e){}"
)


@dataclass
class ClientContext:
    """One browser tab."""

    client: Any
    lock: threading.RLock = field(default_factory=threading.RLock)
    view: View | None = None
    view_key: str = ""
    selector: Any = None
    labels: dict[str, str] = field(default_factory=dict)  # dropdown label -> view key
    list_version: int = -1
    auto: bool = True  # follow the newest live session until the user picks a view
    errors: int = 0
    pending: str | None = None  # asked for (URL) but not known yet: switch when its first state arrives
    pending_since: float = 0.0
    camera_for: tuple[str, str] = ("", "")  # (view, leg side) the camera was last placed for


class Viewer:
    """The viser viewer (see the module docstring). ``start()`` returns once the port is bound."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        bus: Any | None = None,
        comparison: bool = True,
        default_view: str = "auto",
        fps: float = 60.0,
        plot_hz: float = 30.0,
        window_s: float = 10.0,
        label: str = "Rehab robot",
        verbose: bool = False,
        engine: ComparisonEngine | None = None,
        suspend_idle_engine: bool = True,
    ) -> None:
        self.host, self.port = host, port
        self.fps, self.plot_hz = fps, plot_hz
        self.default_view = default_view
        self.label = label
        self.verbose = verbose
        self.feeds = Feeds(bus, window_s)
        self.engine = (engine or ComparisonEngine(window_s=window_s)) if comparison else None
        self.suspend_idle_engine = suspend_idle_engine
        self.clients: dict[int, ClientContext] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.server: Any = None
        self.frame_count = 0
        self.frame_time = 0.0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "Viewer":
        import warnings

        import viser

        # a tab that closes mid-frame leaves a few updates for a dead connection: expected, not worth a warning each
        warnings.filterwarnings("ignore", message=r"Queued a \w+ on a closed connection")

        self.server = viser.ViserServer(host=self.host, port=self.port, label=self.label, verbose=self.verbose)
        self.port = self.server.get_port()
        cam = CMP_CAMERA if self.default_view == "comparison" else SESSION_CAMERA
        self.server.initial_camera.position = cam[0]
        self.server.initial_camera.look_at = cam[1]
        self.server.gui.configure_theme(
            control_width="large", dark_mode=False, show_logo=False, show_share_button=False, brand_color=(37, 99, 235)
        )
        try:
            # dock the controls beside the 3D view instead of floating over it (the dashboard's iframe is small)
            panel = self.server.gui.main_panel
            panel.dock_right()
            panel.set_width(PANEL_WIDTH)
        except Exception:  # noqa: BLE001 - cosmetic
            log.debug("viewer: could not dock the control panel", exc_info=True)
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self._thread = threading.Thread(target=self._loop, name="rehab-viewer-render", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.engine is not None:
            self.engine.stop()
        self.feeds.close()
        if self.server is not None:
            try:
                self.server.stop()
            except Exception:  # noqa: BLE001
                log.exception("viser server did not stop cleanly")

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # ------------------------------------------------------------------ clients
    def _on_connect(self, client: Any) -> None:
        ctx = ClientContext(client)
        try:
            self._fit_panel(client)
            want = self._url_view(client)
            with ctx.lock:
                g = client.gui
                ctx.selector = g.add_dropdown("View", (IDLE_LABEL,), initial_value=IDLE_LABEL)
                ctx.selector.on_update(lambda e, c=ctx: self._on_select(c, e))
                g.add_divider()
                self._refresh_selector(ctx)
                key = want or self._default_key()
                ctx.auto = want is None
                self._switch(ctx, key)
                self._camera(ctx)
            with self._lock:
                self.clients[client.client_id] = ctx
        except Exception:  # noqa: BLE001 - one broken tab must not take the viewer down
            log.exception("viewer: setting up client %s failed", client.client_id)

    @staticmethod
    def _fit_panel(client: Any) -> None:
        """A narrower control panel in a small window (the dashboard's iframe is ~760 px wide)."""
        try:
            width = float(client.camera.image_width)
        except Exception:  # noqa: BLE001 - no camera report yet: keep the default
            return
        if width > 0 and width < PANEL_WIDTH / 0.36:
            try:
                client.gui.main_panel.set_width(max(MIN_PANEL_WIDTH, int(0.36 * width)))
            except Exception:  # noqa: BLE001 - cosmetic
                log.debug("viewer: could not size the panel", exc_info=True)

    def _on_disconnect(self, client: Any) -> None:
        with self._lock:
            ctx = self.clients.pop(client.client_id, None)
        if ctx is not None:
            ctx.view = None

    def _url_view(self, client: Any) -> str | None:
        """The view asked for in the tab's URL (``?session=<id>`` or ``?view=comparison``), if any."""
        try:
            from viser import _messages

            client._websock_connection.queue_message(_messages.RunJavascriptMessage(source=URL_PARAMS_JS))
            raw = client.local_storage.get_item("rehab_view", timeout=2.0) or ""
        except Exception:  # noqa: BLE001 - no answer: use the default view
            return None
        view, _, sid = raw.partition("|")
        if sid.strip().isdigit():
            return f"session:{int(sid)}"
        if view.strip() == "comparison" and self.engine is not None:
            return "comparison"
        return None

    def _default_key(self) -> str:
        if self.default_view == "comparison" and self.engine is not None:
            return "comparison"
        sid = self.feeds.newest_live()
        if sid is not None:
            return f"session:{sid}"
        return "comparison" if (self.default_view == "auto-comparison" and self.engine is not None) else "idle"

    def _camera(self, ctx: ClientContext) -> None:
        """Place the tab's camera for its view: a left leg is seen from the patient's left side (the camera
        mirrored across the leg's plane), so it does not look like a right one."""
        cam = ctx.client.camera
        side = getattr(ctx.view, "side", "right")
        ctx.camera_for = (ctx.view_key, side)
        if ctx.view_key == "comparison":
            cam.position = CMP_CAMERA[0]
            cam.look_at = CMP_CAMERA[1]
        else:
            (x, y, z), look = SESSION_CAMERA
            cam.position = (x, -y, z) if side == "left" else (x, y, z)
            cam.look_at = look

    def _options(self) -> dict[str, str]:
        opts: dict[str, str] = {}
        for sid, lab in self.feeds.options():
            opts[lab] = f"session:{sid}"
        if self.engine is not None:
            opts[COMPARISON_LABEL] = "comparison"
        if not opts or not any(k.startswith("session:") for k in opts.values()):
            opts = {IDLE_LABEL: "idle", **opts}
        return opts

    def _refresh_selector(self, ctx: ClientContext) -> None:
        if ctx.list_version == self.feeds.list_version:
            return
        ctx.list_version = self.feeds.list_version
        opts = self._options()
        ctx.labels = opts
        current = next((lab for lab, k in opts.items() if k == ctx.view_key), None)
        ctx.selector.options = tuple(opts)
        if current is not None and ctx.selector.value != current:
            ctx.selector.value = current

    def _on_select(self, ctx: ClientContext, event: Any) -> None:
        if not made_by_person(event):
            return
        key = ctx.labels.get(ctx.selector.value)
        if key is None or key == ctx.view_key:
            return
        with ctx.lock:
            ctx.auto = False
            self._switch(ctx, key)
            self._camera(ctx)

    def _switch(self, ctx: ClientContext, key: str) -> None:
        """Replace the tab's view (called with ``ctx.lock`` held)."""
        if ctx.view is not None:
            ctx.view.close()
            ctx.view = None
        client = ctx.client
        ctx.pending = None
        # one batch: the tab sees the view's controls only once their callbacks exist (a choice made in between
        # would be lost)
        with client.atomic():
            if key.startswith("session:"):
                feed = self.feeds.get(int(key.split(":", 1)[1]))
                if feed is None:
                    ctx.pending, ctx.pending_since = key, time.monotonic()
                    key = "idle"
                else:
                    ctx.view = SessionView(client, self.plot_hz, feed)
            elif key == "comparison" and self.engine is not None:
                ctx.view = ComparisonView(client, self.plot_hz, self.engine)
            else:
                key = "idle"
            if ctx.view is None:
                waiting = ctx.pending.split(":", 1)[1] if ctx.pending else None
                ctx.view = IdleView(client, self.plot_hz, has_comparison=self.engine is not None, waiting_for=waiting)
        ctx.view_key = key
        label = next((lab for lab, k in ctx.labels.items() if k == key), None)
        if label is None:
            ctx.list_version = -1
            self._refresh_selector(ctx)
        elif ctx.selector.value != label:
            ctx.selector.value = label

    # ------------------------------------------------------------------ the render loop
    def _loop(self) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                self._frame(t0)
            except Exception:  # noqa: BLE001
                log.exception("viewer frame failed")
            self.frame_time = time.monotonic() - t0
            self.frame_count += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay < MIN_SLEEP_S:
                # late: do not catch up; always leave the interpreter to the other threads for a moment
                next_t = time.monotonic() + MIN_SLEEP_S
                delay = MIN_SLEEP_S
            self._stop.wait(delay)

    def _should_follow(self, ctx: ClientContext, newest: int) -> bool:
        """A tab that never chose a view follows the newest live session (after its own one ended)."""
        if ctx.view_key == "idle":
            return ctx.pending is None
        if ctx.view_key.startswith("session:") and ctx.view_key != f"session:{newest}":
            feed = self.feeds.get(int(ctx.view_key.split(":", 1)[1]))
            return feed is None or feed.ended
        return False

    def _frame(self, now: float) -> None:
        self.feeds.poll()
        with self._lock:
            ctxs = list(self.clients.values())
        if self.engine is not None:
            watched = any(c.view_key == "comparison" for c in ctxs)
            if watched or not self.suspend_idle_engine:
                self.engine.start()
                self.engine.active.set()
            else:
                self.engine.active.clear()  # nobody watches: the comparison costs nothing
        newest = self.feeds.newest_live()
        for ctx in ctxs:
            if not ctx.lock.acquire(blocking=False):
                continue  # the tab is switching views in a GUI callback: skip one frame
            try:
                self._refresh_selector(ctx)
                if ctx.pending is not None and self.feeds.get(int(ctx.pending.split(":", 1)[1])) is not None:
                    self._switch(ctx, ctx.pending)
                    self._camera(ctx)
                elif ctx.pending is not None and now - ctx.pending_since > PENDING_S:
                    ctx.pending = None
                    ctx.auto = True  # it never came: behave as a tab without a choice
                if ctx.auto and newest is not None and self._should_follow(ctx, newest):
                    self._switch(ctx, f"session:{newest}")
                    self._camera(ctx)
                if ctx.view is not None:
                    with ctx.client.atomic():
                        ctx.view.render(now)
                    if ctx.camera_for != (ctx.view_key, getattr(ctx.view, "side", "right")):
                        self._camera(ctx)  # the session's patient (its leg side) became known
            except Exception:  # noqa: BLE001 - a tab that went away mid-frame
                ctx.errors += 1
                if ctx.errors < 3:
                    log.exception("viewer: rendering client %s failed", ctx.client.client_id)
            finally:
                ctx.lock.release()
