"""Live panels: joint positions and velocities against their limits, the phase, and indicators.

Positions and velocities are plotted as a fraction of their limit, so all joints share one chart
and the limits are the lines at +-1: position (q - y_avg) / d_y, velocity dq / v_max (math.md 2).
"""

from __future__ import annotations

from collections import deque
from typing import Sequence

import numpy as np
import viser
import viser.uplot as uplot

from cpg import JointLimits
from web.state_view import StateView

#: Seconds of history the charts show.
WINDOW_S = 10.0
#: Most points per series sent to the page (older samples are decimated to this).
MAX_POINTS = 200
#: One colour per joint (matplotlib's tab10), then the limit colour.
JOINT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                 "#bcbd22", "#7f7f7f", "#aec7e8")
LIMIT_COLOUR = "#d62728"


def fraction_of_limits(q: np.ndarray, dq: np.ndarray, limits: JointLimits) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n,) rad and velocities (n,) rad/s as fractions of their limits, each (n,).

    Position: (q - y_avg) / d_y, in (-1, 1) strictly inside the position limits.
    Velocity: dq / v_max, in (-1, 1) strictly inside the velocity limits.
    """
    return (np.asarray(q) - limits.center) / limits.half_range, np.asarray(dq) / limits.max_velocity


def decimate(count: int, most: int) -> np.ndarray:
    """Indices (<= most,) that keep every k-th of `count` samples, always including the newest."""
    if count <= most:
        return np.arange(count)
    step = int(np.ceil(count / most))
    return np.arange(count - 1, -1, -step)[::-1]


def _series(label: str, colour: str, *, scale: str = "y", dash: tuple[float, ...] | None = None,
            width: float = 1.5) -> uplot.Series:
    series: uplot.Series = {"label": label, "stroke": colour, "width": width, "scale": scale}
    if dash is not None:
        series["dash"] = dash
    return series


class History:
    """The last WINDOW_S seconds of loop samples: time (s) and per-sample vectors."""

    def __init__(self, window_s: float = WINDOW_S) -> None:
        self.window_s = window_s
        self.t: deque[float] = deque()
        self.rows: deque[np.ndarray] = deque()

    def append(self, t: float, row: np.ndarray) -> None:
        """Add one sample at time t (s); a time going back (a restarted loop) clears the history."""
        if self.t and t < self.t[-1]:
            self.t.clear()
            self.rows.clear()
        self.t.append(float(t))
        self.rows.append(np.asarray(row, dtype=np.float64))
        while self.t and self.t[0] < t - self.window_s:
            self.t.popleft()
            self.rows.popleft()

    def arrays(self, most: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
        """(t (m,), rows (m, k)) with m <= most, oldest first."""
        if not self.t:
            return np.zeros(0), np.zeros((0, 0))
        index = decimate(len(self.t), most)
        t = np.fromiter(self.t, dtype=np.float64)[index]
        rows = np.stack([self.rows[i] for i in index])
        return t, rows


class LivePanels:
    """The charts and indicators, on the viser server's GUI (shared by every tab).

    Args:
        gui: the server's GUI.
        limits: the CPG's joint limits (rad, rad/s).
        joint_names: one label per joint.
    """

    def __init__(self, gui: viser.GuiApi, limits: JointLimits, joint_names: Sequence[str]) -> None:
        self._limits = limits
        self._n = limits.n
        labels = [f"q{i + 1}" for i in range(self._n)]
        self.joint_names = list(joint_names)
        self._history = History()
        empty = np.zeros(2)
        with gui.add_folder("Live"):
            self.converged_text = gui.add_markdown("")
            self.timing_text = gui.add_markdown("")
            limit_series = (_series("+limit", LIMIT_COLOUR, dash=(6.0, 4.0), width=1.0),
                            _series("-limit", LIMIT_COLOUR, dash=(6.0, 4.0), width=1.0))
            joint_series = tuple(_series(label, JOINT_COLOURS[i % len(JOINT_COLOURS)])
                                 for i, label in enumerate(labels))
            fixed = {"x": {"time": False, "auto": True}, "y": {"auto": False, "range": (-1.1, 1.1)}}
            self.position_plot = gui.add_uplot(
                (empty,) * (self._n + 3), ({"label": "t (s)"},) + joint_series + limit_series,
                title="Joint positions / position limit", scales=fixed, aspect=1.6)
            self.velocity_plot = gui.add_uplot(
                (empty,) * (self._n + 3), ({"label": "t (s)"},) + joint_series + limit_series,
                title="Joint velocities / velocity limit", scales=fixed, aspect=1.6)
            self.phase_plot = gui.add_uplot(
                (empty, empty, empty),
                ({"label": "t (s)"}, _series("phi - t (s)", "#1f77b4", scale="s"),
                 _series("phase / period", "#ff7f0e", scale="cycle")),
                title="Phase", aspect=2.0,
                scales={"x": {"time": False, "auto": True}, "s": {"auto": True},
                        "cycle": {"auto": False, "range": (0.0, 1.0)}},
                axes=({}, {"scale": "s", "label": "phi - t (s)"},
                      {"scale": "cycle", "side": 1, "label": "phase / period", "grid": {"show": False}}))

    def append(self, t: float, phase: float, period: float | None, q: np.ndarray, dq: np.ndarray) -> None:
        """Record one loop sample: time t (s), phase phi (s), period (s or None), q (n,) rad, dq (n,) rad/s."""
        position, velocity = fraction_of_limits(q, dq, self._limits)
        cycle = (phase % period) / period if period else np.nan
        self._history.append(t, np.concatenate([position, velocity, [phase - t, cycle]]))

    def draw(self) -> None:
        """Send the charts' data to the page."""
        t, rows = self._history.arrays()
        if t.size < 2:
            return
        n = self._n
        ones = np.ones_like(t)
        self.position_plot.data = (t, *rows[:, :n].T, ones, -ones)
        self.velocity_plot.data = (t, *rows[:, n:2 * n].T, ones, -ones)
        self.phase_plot.data = (t, rows[:, 2 * n], rows[:, 2 * n + 1])

    def show_status(self, view: StateView, console_rate_hz: float) -> None:
        """Write the converged indicator and the loop timing from the service's state, and the
        console's own robot update rate (updates/s)."""
        if view.converged is None:
            self.converged_text.content = "Convergence: unknown"
        else:
            mark = "&#x25CF; **Converged**" if view.converged else "&#x25CB; **Converging**"
            value = "" if view.lyapunov is None else f": Lyapunov V = {view.lyapunov:.2e}"
            limit = ("" if view.converged_threshold is None
                     else f" ({'<' if view.converged else '>='} {view.converged_threshold:g})")
            self.converged_text.content = f"{mark}{value}{limit}"
        timing = view.timing
        if timing:
            self.timing_text.content = (
                f"Loop: {timing.get('rate_hz', 0.0):.0f} Hz (target "
                f"{timing.get('target_rate_hz', 0.0):.0f}), work {timing.get('mean_work_ms', 0.0):.3f} ms "
                f"mean / {timing.get('p99_work_ms', 0.0):.3f} ms p99, overruns "
                f"{timing.get('overruns', 0)}; robot view {console_rate_hz:.0f} updates/s")
        else:
            self.timing_text.content = f"Robot view {console_rate_hz:.0f} updates/s"
