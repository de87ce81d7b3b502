"""Live panels: joint angles and speeds against their limits, the position in the lap, the
status line, the event feed and the (folded) engineer panel with the loop timing.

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
from server.controller.progress import STOPPED_WORDS
from web import words
from web.state_view import StateView

#: GUI order of the shared parts (the tab's own parts sit between, see web.controls).
ORDER_STATUS, ORDER_FEED, ORDER_LIVE, ORDER_ENGINEER = 1.0, 5.0, 6.0, 7.0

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


#: the station's state in one or two words, the first line of the status (the page shows it
#: beside its floating STOP button, always in view)
STATION_WORDS = {"still": "Still", "moving": "Moving", "stopped": "&#x25A0; STOPPED",
                 "settling": "Moving into the patient's range", "fault": "&#x25A0; RESTARTING"}


def headline(view: StateView) -> str:
    """"STOPPED · Set 2 of 3 · repetition 4 of 5 · press Resume to continue": the state, and where the
    sets are (the runtime's count) while a program of sets runs."""
    word = STATION_WORDS.get(view.station, view.station)
    progress = view.program["text"] if view.program["active"] and view.program["sets"] else ""
    progress = progress.removesuffix(STOPPED_WORDS)     # said here by the state word
    line = word + (f" · {progress}" if progress else "")
    if view.station == "stopped" and view.resumable:
        line += " · press Resume to continue"
    return line


class LivePanels:
    """The charts, the status line and the engineer panel, on the viser server's GUI (one copy
    for every tab: they show the service, not a tab's drafts).

    Args:
        gui: the server's GUI.
        limits: the CPG's joint limits (rad, rad/s).
        joint_names: the URDF's joint names, one per joint (shown shortened, see
            `words.joint_labels`).
        timing_window_s: the time the loop timing statistics cover, s (shown with them).
    """

    def __init__(self, gui: viser.GuiApi, limits: JointLimits, joint_names: Sequence[str],
                 timing_window_s: float = 10.0) -> None:
        self._limits = limits
        self._n = limits.n
        self.joint_names = list(joint_names)
        self.joint_labels = words.joint_labels(self.joint_names)
        self.timing_window_s = float(timing_window_s)
        self._history = History()
        empty = np.zeros(2)
        self.status_text = gui.add_markdown("", order=ORDER_STATUS)
        with gui.add_folder("What happened", order=ORDER_FEED):
            self.feed_text = gui.add_markdown("")
        with gui.add_folder("Live", order=ORDER_LIVE):
            limit_series = (_series("limit", LIMIT_COLOUR, dash=(6.0, 4.0), width=1.0),
                            _series("limit", LIMIT_COLOUR, dash=(6.0, 4.0), width=1.0))
            joint_series = tuple(_series(label, JOINT_COLOURS[i % len(JOINT_COLOURS)])
                                 for i, label in enumerate(self.joint_labels))
            x_axis = {"label": "session time (s)", "space": 70, "size": 36}
            y_axis = {"space": 30, "size": 44}
            fixed = {"x": {"time": False, "auto": True}, "y": {"auto": False, "range": (-1.1, 1.1)}}
            time_series = ({"label": "session time (s)"},)
            self.position_plot = gui.add_uplot(
                (empty,) * (self._n + 3), time_series + joint_series + limit_series,
                title="Joint angles (share of range)", scales=fixed,
                aspect=1.6, axes=(x_axis, y_axis))
            self.velocity_plot = gui.add_uplot(
                (empty,) * (self._n + 3), time_series + joint_series + limit_series,
                title="Joint speeds (share of limit)", scales=fixed,
                aspect=1.6, axes=(x_axis, y_axis))
            self.phase_plot = gui.add_uplot(
                (empty, empty), time_series + (_series("position in the lap (%)", "#1f77b4",
                                                       scale="lap"),),
                title="Position in the lap (%)", aspect=2.4,
                scales={"x": {"time": False, "auto": True},
                        "lap": {"auto": False, "range": (-5.0, 105.0)}},
                axes=(x_axis, {"scale": "lap", "space": 24, "size": 44, "incrs": (25.0, 50.0)}))
        with gui.add_folder("Engineer", order=ORDER_ENGINEER, expand_by_default=False):
            self.engineer_text = gui.add_markdown("")

    def append(self, t: float, phase: float, period: float | None, q: np.ndarray, dq: np.ndarray) -> None:
        """Record one loop sample: time t (s), phase phi (s), period (s or None), q (n,) rad, dq (n,) rad/s."""
        position, velocity = fraction_of_limits(q, dq, self._limits)
        lap = 100.0 * (phase % period) / period if period else np.nan
        self._history.append(t, np.concatenate([position, velocity, [lap]]))

    def draw(self) -> None:
        """Send the charts' data to the page."""
        t, rows = self._history.arrays()
        if t.size < 2:
            return
        n = self._n
        ones = np.ones_like(t)
        self.position_plot.data = (t, *rows[:, :n].T, ones, -ones)
        self.velocity_plot.data = (t, *rows[:, n:2 * n].T, ones, -ones)
        self.phase_plot.data = (t, rows[:, 2 * n])

    def show_feed(self, markdown: str) -> None:
        if self.feed_text.content != markdown:
            self.feed_text.content = markdown

    def show_status(self, view: StateView, path_m: float, console_rate_hz: float) -> None:
        """The status line (moving or STOPPED, in words) and the engineer panel (loop timing
        over the last `timing_window_s`, Lyapunov value, the console's own update rate)."""
        posture = view.period is None
        resume = "" if not view.resumable else (
            f" **Resume** goes back to the posture {words.display_name(view.motion)}." if posture
            else f" **Resume** continues {words.display_name(view.motion)} at "
                 f"{words.period_text(view.period, path_m)}.")
        if view.station == "still":
            status = ("The arm holds its posture; nothing moves until you play an "
                      "exercise." + resume)
        elif view.station == "settling":
            status = ("The arm holds a posture inside the patient's range; their limits take "
                      "effect once it is there (a few seconds).")
        elif view.station == "fault":
            status = ("The loop process is restarting; the arm comes back still, where it "
                      "was.")
        elif view.held:
            status = "The arm holds its posture." + resume
        elif posture:          # a posture has no period: the arm goes there and holds it
            status = (f"To the posture {words.display_name(view.motion)} · "
                      f"{words.settled_text(view.converged)}")
        else:
            status = (f"{words.display_name(view.motion)} at "
                      f"{words.period_text(view.period, path_m)} · {words.mode_text(view.gamma)} · "
                      f"{words.settled_text(view.converged)}")
        status = f"### {headline(view)}\n{status}"
        if self.status_text.content != status:
            self.status_text.content = status
        lines = []
        timing = view.timing
        if timing:
            missed = int(timing.get("window_overruns", 0))
            window = int(timing.get("window", 0))
            lines.append(
                f"**Loop timing, last {self.timing_window_s:g} s** ({window} ticks): "
                f"{timing.get('rate_hz', 0.0):.0f} Hz (target {timing.get('target_rate_hz', 0.0):.0f}); "
                f"work {timing.get('mean_work_ms', 0.0):.3f} ms mean, "
                f"{timing.get('p99_work_ms', 0.0):.3f} ms p99; "
                f"late ticks {missed} ({100.0 * float(timing.get('window_overrun_share', 0.0)):.2f} %)")
        if view.lyapunov is not None:
            threshold = ("" if view.converged_threshold is None
                         else f" (settled below {view.converged_threshold:g})")
            lines.append(f"Lyapunov V = {view.lyapunov:.2e}{threshold}; "
                         f"gamma = {view.gamma:g} ({'AS' if view.gamma == 0 else 'AOS'})")
        lines.append(f"Robot view: {console_rate_hz:.0f} updates/s")
        text = "  \n".join(lines)
        if self.engineer_text.content != text:
            self.engineer_text.content = text
