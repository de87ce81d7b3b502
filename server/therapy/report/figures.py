"""The report's figures: PNG files of an exercise (joints, hand path, hand speed) and of a patient's trend.

matplotlib with the Agg canvas and no pyplot state (safe in a worker thread); each `plot_*`
writes one PNG and returns its path. Figures are sized in inches at `DPI` for a 1000-1200 px
wide page.
"""

from __future__ import annotations

import textwrap
from typing import TYPE_CHECKING, Sequence

import numpy as np

from server.therapy.report.measures import ExerciseMetrics, SessionSummary

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from cpg import JointLimits

#: Figure resolution (dots per inch); figures are sized in inches for a 1000-1200 px wide page.
DPI = 100

_BLUE, _GREEN, _GREY, _ORANGE, _RED = "#1f5fa8", "#cfe8cf", "#e4e4e4", "#d9661f", "#c0282d"


def _figure(width: float, height: float) -> Figure:
    """A blank figure of width x height inches on its own Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _fig_title(ex: ExerciseMetrics, what: str) -> str:
    """A figure's title: the exercise's short name (its description is the section's heading),
    then `what`, wrapped to the figure's width."""
    return textwrap.fill(f"{ex.name.split(': ', 1)[0]}: {what}", 95)


#: at most this many points of a line are drawn (a figure is about 1200 px wide: more points
#: only cost drawing time; the measures use every sample)
MAX_DRAWN = 3000


def _thin(count: int, limit: int = MAX_DRAWN) -> slice:
    """Every k-th of `count` samples, so that at most about `limit` are drawn."""
    return slice(None, None, max(1, -(-count // limit)))


def _save(fig: Figure, path: str) -> str:
    # zlib level 3: the PNGs of a long session take half the time of the default 6, about 10 %
    # larger
    fig.savefig(path, dpi=DPI, facecolor="white", pil_kwargs={"compress_level": 3})
    return path


def plot_joints(ex: ExerciseMetrics, limits: JointLimits, path: str, *,
                robot_limits: JointLimits | None = None) -> str:
    """PNG: per joint, the range used (dark) inside the patient's range (green) inside the robot's (grey), deg."""
    rom = ex.rom
    n = rom.used.shape[0]
    labels = [f"Joint {j + 1}" for j in range(n)]
    fig = _figure(9.0, 0.55 * n + 1.6)
    ax = fig.add_subplot(1, 1, 1)
    y = np.arange(n)[::-1]
    lo, hi = np.degrees(limits.lower), np.degrees(limits.upper)
    if robot_limits is not None:
        rlo, rhi = np.degrees(robot_limits.lower), np.degrees(robot_limits.upper)
        ax.barh(y, rhi - rlo, left=rlo, height=0.8, color=_GREY, label="robot's range")
    ax.barh(y, hi - lo, left=lo, height=0.6, color=_GREEN, edgecolor="#6aa86a", label="patient's range")
    ulo, uhi = np.degrees(rom.used_min), np.degrees(rom.used_max)
    outside = rom.outside
    colours = [_RED if o else _BLUE for o in outside]
    ax.barh(y, np.maximum(uhi - ulo, 0.4), left=ulo, height=0.32, color=colours, label="used in this exercise")
    span_hi = max(float(np.max(hi)), float(np.max(np.degrees(robot_limits.upper)))) if robot_limits is not None else float(np.max(hi))
    for j in range(n):
        ax.text(span_hi * 1.02 + 2, y[j], f"{100 * rom.share[j]:.0f} %" + ("  outside!" if outside[j] else ""),
                va="center", fontsize=10, color=_RED if outside[j] else "black")
    ax.set_yticks(y, labels)
    ax.set_xlabel("joint angle (deg)")
    ax.set_title(_fig_title(ex, "joints used (share of the patient's range at the right)"), fontsize=11)
    ax.axvline(0, color="#999999", lw=0.6)
    lim_lo = min(float(np.min(lo)), float(np.min(np.degrees(robot_limits.lower))) if robot_limits is not None else 0.0)
    ax.set_xlim(lim_lo * 1.05 - 2, span_hi * 1.18 + (40 if outside.any() else 12))
    handles, names = ax.get_legend_handles_labels()
    if outside.any():
        from matplotlib.patches import Patch

        handles.append(Patch(color=_RED))
        names.append("used, outside the patient's range")
    ax.legend(handles, names, loc="lower center", bbox_to_anchor=(0.5, 1.08), ncol=4, frameon=False, fontsize=9)
    fig.subplots_adjust(left=0.1, right=0.97, top=0.78, bottom=0.14)
    return _save(fig, path)


def plot_path(ex: ExerciseMetrics, points: np.ndarray, desired: np.ndarray | None, path: str, *,
              closed: bool = True, t: np.ndarray | None = None, error_mm: np.ndarray | None = None,
              t0: float | None = None) -> str:
    """PNG: the hand's path (measured) against the target, seen from above, the front and the side (cm
    from the target's centre); below, when t (N,) s and error_mm (N,) are given, the distance to the
    target over the exercise (mm; time from t0 s, default t[0])."""
    ref = desired if desired is not None else points
    centre = 0.5 * (np.min(ref, axis=0) + np.max(ref, axis=0))
    drawn = _thin(len(points))
    points = points[drawn]
    if t is not None and error_mm is not None and len(t) == len(error_mm):
        t, error_mm = np.asarray(t)[drawn], np.asarray(error_mm)[drawn]
    p = (points - centre) * 100.0
    d = None if desired is None else (np.asarray(desired) - centre) * 100.0
    if d is not None and closed:
        d = np.vstack([d, d[:1]])
    with_error = t is not None and error_mm is not None and len(t) == len(error_mm) > 1
    fig = _figure(12.0, 6.6 if with_error else 4.4)
    grid = fig.add_gridspec(2 if with_error else 1, 3, height_ratios=[2.2, 1] if with_error else None)
    views = (("Seen from above", 1, 0, "sideways (cm)", "forward (cm)"),
             ("Seen from the front", 1, 2, "sideways (cm)", "height (cm)"),
             ("Seen from the side", 0, 2, "forward (cm)", "height (cm)"))
    everything = p if d is None else np.vstack([p, d])
    half = max(float(np.max(np.abs(everything))) * 1.15, 1.0)
    for k, (title, a, b, xl, yl) in enumerate(views):
        ax = fig.add_subplot(grid[0, k])
        if d is not None:
            ax.plot(d[:, a], d[:, b], color="#999999", lw=3.0, ls="--", label="target path")
        ax.plot(p[:, a], p[:, b], color=_BLUE, lw=1.2, alpha=0.85, label="hand (measured)")
        ax.plot(p[:1, a], p[:1, b], "o", color=_ORANGE, ms=6, label="start")
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.grid(True, color="#eeeeee")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xl, fontsize=9)
        ax.set_ylabel(yl, fontsize=9)
    fig.axes[0].legend(loc="upper left", fontsize=7, framealpha=0.9)
    if with_error:
        ax = fig.add_subplot(grid[1, :])
        tt = np.asarray(t) - (t[0] if t0 is None else t0)
        if tt[0] > 0:
            ax.axvspan(0, tt[0], color="#f3f3f3")
            ax.text(tt[0] / 2, 0.5, "joining", transform=ax.get_xaxis_transform(), ha="center", fontsize=8,
                    color="#888888")
        ax.fill_between(tt, 0, error_mm, color="#dbe5f1")
        ax.plot(tt, error_mm, color=_BLUE, lw=1.0)
        ax.set_xlim(min(0.0, float(tt[0])), tt[-1])
        ax.set_ylim(0, max(float(np.max(error_mm)) * 1.2, 0.5))
        ax.set_ylabel("off the path (mm)", fontsize=9)
        ax.set_xlabel("time in the exercise (s)", fontsize=9)
        ax.grid(True, color="#eeeeee")
    fig.suptitle(_fig_title(ex, f"hand path, on average {ex.path_error_mean_mm:.1f} mm and at most "
                                f"{ex.path_error_max_mm:.1f} mm from the target"), fontsize=11)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.9, bottom=0.09 if with_error else 0.12, wspace=0.32,
                        hspace=0.35)
    return _save(fig, path)


def plot_speed(ex: ExerciseMetrics, t: np.ndarray, speed: np.ndarray, cycle_count: np.ndarray, path: str, *,
               joining: np.ndarray | None = None) -> str:
    """PNG: the hand's speed (cm/s) over the exercise, repetitions marked, the peak labelled;
    `joining` (N,) bool: the samples where the arm joined the exercise (shaded, not counted)."""
    tt = t - t[0]
    v = speed * 100.0
    peak = int(np.argmax(v))
    fig = _figure(10.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    if joining is not None and joining.any():
        edges = np.flatnonzero(np.diff(np.concatenate([[0], joining.astype(np.int8), [0]])))
        for n, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
            ax.axvspan(tt[a], tt[min(b, len(tt) - 1)], color="#eeeeee",
                       label="settling (not counted)" if n == 0 else None)
    drawn = _thin(len(tt))
    ax.plot(tt[drawn], v[drawn], color=_BLUE, lw=1.3, label="hand speed")
    starts = np.flatnonzero(np.diff(np.floor(cycle_count + 1e-9)) > 0) + 1
    for k, i in enumerate(starts):
        ax.axvline(tt[i], color="#bbbbbb", lw=0.8, ls=":")
        ax.text(tt[i], 0.02, f" {k + 1}", transform=ax.get_xaxis_transform(), va="bottom", fontsize=8, color="#666666")
    i = peak
    ax.plot(tt[i], v[i], "o", color=_ORANGE)
    ax.annotate(f"peak {v[i]:.1f} cm/s", (tt[i], v[i]), xytext=(8, -4), textcoords="offset points", fontsize=9)
    ax.set_xlim(0, tt[-1])
    ax.set_ylim(0, max(float(v.max()) * 1.4, 0.1))
    ax.set_xlabel("time in the exercise (s); dotted lines: repetitions completed")
    ax.set_ylabel("speed (cm/s)")
    smooth = "" if ex.sparc is None else f", smoothness {ex.sparc:.2f}"
    ax.set_title(_fig_title(ex, f"hand speed, {ex.repetitions} repetitions{smooth}"), fontsize=11)
    ax.grid(True, color="#eeeeee")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.88, bottom=0.17)
    return _save(fig, path)


_TREND_PANELS = (
    ("repetitions", "Repetitions", 1.0, "{:.0f}"),
    ("duration_s", "Time (min)", 1 / 60.0, "{:.1f}"),
    ("rom_share_mean", "Range used (% of allowed, joints averaged)", 100.0, "{:.0f}"),
    ("path_error_mean_mm", "Path error (mm, average)", 1.0, "{:.1f}"),
    ("peak_speed_cm_s", "Peak hand speed (cm/s)", 1.0, "{:.1f}"),
    ("sparc", "Smoothness (SPARC, higher is smoother)", 1.0, "{:.2f}"),
)


def plot_trend(summaries: Sequence[SessionSummary], path: str) -> str:
    """PNG: one panel per measure, one point per session (in the order given)."""
    if not summaries:
        raise ValueError("a trend needs at least one session")
    fig = _figure(12.0, 6.4)
    x = np.arange(len(summaries))
    labels = [s.label or f"#{k + 1}" for k, s in enumerate(summaries)]
    for k, (key, title, scale, fmt) in enumerate(_TREND_PANELS, start=1):
        ax = fig.add_subplot(2, 3, k)
        vals = np.array([np.nan if getattr(s, key) is None else float(getattr(s, key)) * scale for s in summaries])
        ax.plot(x, vals, "-o", color=_BLUE, lw=1.8, ms=6)
        for xi, vi in zip(x, vals):
            if np.isfinite(vi):
                ax.annotate(fmt.format(vi), (xi, vi), xytext=(0, 7), textcoords="offset points", ha="center",
                            fontsize=8)
        finite = vals[np.isfinite(vals)]
        if finite.size:
            lo, hi = float(finite.min()), float(finite.max())
            pad = max((hi - lo) * 0.25, abs(hi) * 0.1, 0.5 if key != "sparc" else 0.1)
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(title, fontsize=10)
        ax.set_xticks(x, labels, rotation=30 if len(x) > 4 else 0, ha="right" if len(x) > 4 else "center",
                      fontsize=8)
        ax.set_xlim(-0.5, len(x) - 0.5)
        ax.grid(True, color="#eeeeee")
    fig.suptitle("Progress over sessions", fontsize=12)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.9, bottom=0.12, hspace=0.5, wspace=0.28)
    return _save(fig, path)
