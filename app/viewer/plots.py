"""Rolling-window history and viser uPlot panels.

:class:`RollingHistory` is a fixed-size ring of (t, columns) samples that the
viewer fills from the bus (session view) or from the comparison engine; the
plots show its last ``window_s`` seconds. :class:`Plot` wraps one
``gui.add_uplot`` panel: setting ``data`` sends one ``GuiUpdateMessage`` with
all the series as binary arrays.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from app.vocabulary import JOINT_COLOURS, JOINTS

JOINT_COLORS = tuple(JOINT_COLOURS[j] for j in JOINTS)  # hip, knee, ankle
JOINT_LABELS = JOINTS


class RollingHistory:
    """Ring buffer of ``capacity`` samples of ``width`` columns, with time stamps."""

    def __init__(self, width: int, capacity: int = 1200) -> None:
        self.width = width
        self.capacity = capacity
        self._t = np.zeros(capacity)
        self._v = np.zeros((capacity, width))
        self._n = 0  # samples written in total
        self.version = 0

    def clear(self) -> None:
        self._n = 0
        self.version += 1

    def append(self, t: float, row: Sequence[float] | np.ndarray) -> None:
        i = self._n % self.capacity
        self._t[i] = t
        self._v[i] = row
        self._n += 1
        self.version += 1

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    @property
    def last_t(self) -> float:
        return float(self._t[(self._n - 1) % self.capacity]) if self._n else float("-inf")

    def window(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """(t, values) of the samples in the last ``seconds`` (oldest first), as contiguous copies."""
        n = len(self)
        if n == 0:
            return np.zeros(0), np.zeros((0, self.width))
        start = self._n - n
        idx = (np.arange(start, self._n)) % self.capacity
        t = self._t[idx]
        keep = t >= t[-1] - seconds
        return t[keep].copy(), self._v[idx][keep].copy()


def series(label: str, color: str, *, dash: tuple[float, ...] | None = None, width: float = 1.6) -> dict[str, Any]:
    s: dict[str, Any] = {"label": label, "stroke": color, "width": width}
    if dash:
        s["dash"] = dash
    return s


class Plot:
    """One uPlot panel over a rolling time window."""

    def __init__(
        self,
        gui: Any,
        title: str,
        y_label: str,
        series_list: Sequence[dict[str, Any]],
        *,
        height: int = 170,
        window_s: float = 10.0,
        max_points: int = 300,
    ) -> None:
        self.n = len(series_list)
        self.window_s = window_s
        self.max_points = max_points
        empty = tuple(np.zeros(1) for _ in range(self.n + 1))
        self.handle = gui.add_uplot(
            data=empty,
            series=({"label": "t [s]"}, *series_list),
            title=title,
            scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
            axes=({"label": "t [s]", "size": 30}, {"label": y_label, "size": 46}),
            legend={"show": True, "live": False},
            cursor={"show": False},
            height=height,
            aspect=2.0,
        )
        self.updates = 0

    def set(self, t: np.ndarray, columns: np.ndarray) -> None:
        """Show ``columns`` (n, k) against ``t`` (n,)."""
        if t.size == 0:
            return
        if t.size > self.max_points:  # a panel is ~300 px wide: keep every k-th sample, newest included
            k = -(-t.size // self.max_points)
            idx = np.arange(t.size - 1, -1, -k)[::-1]
            t, columns = t[idx], columns[idx]
        vals = np.where(np.isfinite(columns), columns, np.nan)
        self.handle.data = (
            np.ascontiguousarray(t, dtype=np.float64),
            *(np.ascontiguousarray(vals[:, j], dtype=np.float64) for j in range(self.n)),
        )
        self.updates += 1

    def remove(self) -> None:
        self.handle.remove()
