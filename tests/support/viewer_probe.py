"""A headless viser client: speaks viser 1.1's websocket protocol without a browser.

Used by the tests (``tests/app/test_viewer*.py``) and the benchmark
(``bench/viewer_pace.py``) to be a real connected viewer. The wire format
(viser ``infra/_infra.py``):

* the client connects with the subprotocol ``viser-v<version>`` and is
  registered once it sends its first ``ViewerCameraMessage``;
* client -> server frames are one msgpack map ``{"type": <class name>, ...fields}``;
* server -> client frames are ``[u64 raw size][u64 zstd size][zstd(msgpack)]
  [padding to 8][binary buffers]``; the msgpack holds ``{"messages": [...],
  "timestampSec", "binaryBufferLengths"}`` and numpy arrays appear as
  ``{"__binary_index": i, "dtype": "<f8"}`` placeholders into the buffers.

The probe keeps a simple model of what a browser would show: scene nodes by
name (type, props, position, wxyz) and GUI elements by uuid (type, props,
value), and it answers localStorage reads (so ``?session=``/``?view=`` URL
parameters can be simulated with ``url_params``).
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

import msgspec
import numpy as np
import zstandard


def _unplace(obj: Any, buffers: list[memoryview]) -> Any:
    if isinstance(obj, dict):
        if "__binary_index" in obj and "dtype" in obj:
            return np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"]))
        return {k: _unplace(v, buffers) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unplace(v, buffers) for v in obj]
    return obj


def decode_frame(data: bytes) -> tuple[list[dict[str, Any]], float]:
    """One server frame -> (messages, server timestamp)."""
    raw_size = int.from_bytes(data[0:8], "little")
    comp_size = int.from_bytes(data[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[16 : 16 + comp_size], max_output_size=raw_size)
    payload = msgspec.msgpack.decode(inner)
    off = 16 + comp_size
    buffers: list[memoryview] = []
    mv = memoryview(data)
    for n in payload.get("binaryBufferLengths", ()):
        off += (8 - off % 8) % 8
        buffers.append(mv[off : off + n])
        off += n
    msgs = [_unplace(m, buffers) for m in payload["messages"]]
    return msgs, float(payload.get("timestampSec", 0.0))


class ViserProbe:
    """Connect to ``url`` (``http://host:port`` or ``ws://...``) and record everything the server sends."""

    def __init__(self, url: str, *, url_params: dict[str, str] | None = None, keep_messages: bool = True) -> None:
        self.url = url.replace("http://", "ws://").replace("https://", "wss://")
        self.url_params = url_params or {}
        self.keep_messages = keep_messages
        self.messages: list[tuple[float, dict[str, Any]]] = []
        self.counts: dict[str, int] = {}
        self.scene: dict[str, dict[str, Any]] = {}
        self.gui: dict[str, dict[str, Any]] = {}
        self.frames = 0
        self.bytes = 0
        self.replay_done = threading.Event()
        self.closed = threading.Event()
        self.error: BaseException | None = None
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._ws: Any = None
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ connection
    def connect(self, timeout: float = 20.0) -> "ViserProbe":
        import viser
        from websockets.sync.client import connect

        deadline = time.monotonic() + timeout
        while True:  # the server may still be starting: retry until ``timeout``
            try:
                self._ws = connect(
                    self.url,
                    subprotocols=[f"viser-v{viser.__version__}"],
                    max_size=None,
                    open_timeout=timeout,
                    compression=None,
                )
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self._send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": [1.0, 0.0, 0.0, 0.0],
                "position": [0.0, -2.0, 1.0],
                "fov": 1.0,
                "near": 0.01,
                "far": 100.0,
                "image_height": 720,
                "image_width": 1280,
                "look_at": [0.0, 0.0, 0.0],
                "up_direction": [0.0, 0.0, 1.0],
            }
        )
        self._thread = threading.Thread(target=self._recv_loop, name="viser-probe", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001
                pass
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> "ViserProbe":
        return self.connect()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _send(self, msg: dict[str, Any]) -> None:
        self._ws.send(msgspec.msgpack.encode(msg))

    def _recv_loop(self) -> None:
        try:
            while True:
                data = self._ws.recv()
                if isinstance(data, str):
                    continue
                now = time.monotonic()
                msgs, _ = decode_frame(data)
                with self._cond:
                    self.frames += 1
                    self.bytes += len(data)
                    for m in msgs:
                        self._apply(now, m)
                    self._cond.notify_all()
        except Exception as exc:  # noqa: BLE001 - the connection closed
            self.error = exc
        finally:
            self.closed.set()
            with self._cond:
                self._cond.notify_all()

    # ------------------------------------------------------------------ the model of the page
    def _apply(self, now: float, m: dict[str, Any]) -> None:
        typ = m.get("type", "")
        self.counts[typ] = self.counts.get(typ, 0) + 1
        if self.keep_messages:
            self.messages.append((now, m))
        if typ == "ReplayDoneMessage":
            self.replay_done.set()
        elif typ == "LocalStorageGetItemRequestMessage":
            value = None
            if m.get("key") == "rehab_view" and self.url_params:
                value = f"{self.url_params.get('view', '')}|{self.url_params.get('session', '')}"
            threading.Thread(
                target=self._send,
                args=(
                    {
                        "type": "LocalStorageGetItemResponseMessage",
                        "value": value,
                        "error": None,
                        "request_uuid": m["request_uuid"],
                    },
                ),
                daemon=True,
            ).start()
        elif typ == "RemoveSceneNodeMessage":
            self.scene.pop(m["name"], None)
        elif typ == "SetPositionMessage":
            self.scene.setdefault(m["name"], {})["position"] = tuple(m["position"])
        elif typ == "SetSceneNodeVisibilityMessage":
            self.scene.setdefault(m["name"], {})["visible"] = bool(m["visible"])
        elif typ == "SetOrientationMessage":
            self.scene.setdefault(m["name"], {})["wxyz"] = tuple(m["wxyz"])
        elif typ == "SceneNodeUpdateMessage":
            self.scene.setdefault(m["name"], {}).setdefault("props", {}).update(m.get("updates", {}))
        elif typ == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif typ == "GuiUpdateMessage":
            node = self.gui.setdefault(m["uuid"], {})
            for k, v in m.get("updates", {}).items():
                if k == "value":
                    node["value"] = v
                else:
                    node.setdefault("props", {})[k] = v
            node.setdefault("updates", 0)
            node["updates"] = node["updates"] + 1
            node.setdefault("update_times", []).append(now)
        elif "name" in m and "props" in m:  # a scene node was created (at the identity pose)
            node = self.scene[m["name"]] = {
                "type": typ,
                "props": dict(m["props"]),
                "position": (0.0, 0.0, 0.0),
                "wxyz": (1.0, 0.0, 0.0, 0.0),
            }
            for k in ("position", "wxyz"):
                if k in m:
                    node[k] = tuple(m[k])
        elif "uuid" in m and "props" in m and typ.startswith("Gui"):
            self.gui[m["uuid"]] = {
                "type": typ,
                "props": dict(m["props"]),
                "value": m.get("value"),
                "container": m.get("container_uuid"),
                "updates": 0,
                "update_times": [],
                "created": now,
                "frame": self.frames,
            }

    # ------------------------------------------------------------------ queries
    def wait_for(self, predicate: Callable[["ViserProbe"], bool], timeout: float = 10.0) -> bool:
        """Wait until ``predicate(self)`` holds (evaluated under the probe's lock)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if predicate(self):
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or self.closed.is_set():
                    return predicate(self)
                self._cond.wait(min(left, 0.1))

    def node(self, name: str) -> dict[str, Any] | None:
        with self._lock:
            n = self.scene.get(name)
            return dict(n) if n is not None else None

    def names(self, prefix: str = "/") -> list[str]:
        with self._lock:
            return sorted(n for n in self.scene if n.startswith(prefix))

    def gui_by_label(self, label: str) -> tuple[str, dict[str, Any]] | None:
        """The first GUI element whose label or title is ``label``."""
        with self._lock:
            for uuid, g in self.gui.items():
                p = g.get("props", {})
                if p.get("label") == label or p.get("title") == label:
                    return uuid, g
        return None

    def guis(self, typ: str) -> list[tuple[str, dict[str, Any]]]:
        with self._lock:
            return [(u, g) for u, g in self.gui.items() if g.get("type") == typ]

    def texts(self) -> list[str]:
        """The content of every visible Markdown / HTML element."""
        with self._lock:
            out = []
            for g in self.gui.values():
                p = g.get("props", {})
                txt = p.get("_markdown", p.get("content"))
                if isinstance(txt, str) and p.get("visible", True):
                    out.append(txt)
            return out

    def set_gui(self, uuid: str, **updates: Any) -> None:
        """What a browser sends when the user changes a control (a button click is ``value=True``)."""
        self._send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    def click(self, label: str) -> None:
        hit = self.gui_by_label(label)
        if hit is None:
            raise KeyError(f"no GUI element labelled {label!r}")
        self.set_gui(hit[0], value=True)


def _main() -> int:
    """``python -m tests.support.viewer_probe URL [--n N] [--seconds S] [--session ID | --view comparison]``:
    connect N headless viewers (a separate process stands in for N browsers), print JSON stats."""
    import argparse
    import json

    ap = argparse.ArgumentParser(description=_main.__doc__)
    ap.add_argument("url")
    ap.add_argument("--n", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--session")
    ap.add_argument("--view")
    args = ap.parse_args()
    params = {k: v for k, v in (("session", args.session), ("view", args.view)) if v}
    probes = [ViserProbe(args.url, url_params=params, keep_messages=False).connect() for _ in range(args.n)]
    for p in probes:
        p.wait_for(lambda s: any(g.get("type") == "GuiUplotMessage" for g in s.gui.values()), 30)
    time.sleep(1.0)
    start = [
        (p.frames, p.bytes, sum(g.get("updates", 0) for g in p.gui.values() if g.get("type") == "GuiUplotMessage"))
        for p in probes
    ]
    t0 = time.monotonic()
    print(json.dumps({"ready": True}), flush=True)
    time.sleep(args.seconds)
    dt = time.monotonic() - t0
    out = []
    for p, (f0, b0, u0) in zip(probes, start):
        plots = [g for g in p.gui.values() if g.get("type") == "GuiUplotMessage"]
        u1 = sum(g.get("updates", 0) for g in plots)
        out.append(
            {
                "frames_per_s": (p.frames - f0) / dt,
                "kbytes_per_s": (p.bytes - b0) / dt / 1e3,
                "plot_updates_per_s": (u1 - u0) / dt / max(len(plots), 1),
            }
        )
        p.close()
    print(json.dumps({"viewers": out}), flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_main())
