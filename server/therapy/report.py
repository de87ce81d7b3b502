"""Session reports: a recording and its exercise segments -> measures, PNG figures and an HTML page.

Plain functions, meant for a worker thread or process (never the real-time loop or the event
loop): `read_recording` parses the service's recording CSV (columns t, phase, motion, period,
q_<joint>..., dq_..., ddq_..., ee_x, ee_y, ee_z, mq_..., mdq_...); `exercise_metrics` and
`session_metrics` compute the measures of `server.therapy.metrics` for each exercise and the
session; `render_session_report` writes the figures (matplotlib, Agg backend, no pyplot state)
into a folder and returns an HTML page that links them and the CSV; `render_patient_trend` plots
a patient's sessions (one panel per measure).

The arm measured: the measured joints mq (their end effector by the robot's forward kinematics,
its speed |J(mq) mdq| from the Jacobian); when any mq or mdq sample is missing (not finite), the
reference q, dq of the whole recording instead (and the report says so).
"""

from __future__ import annotations

import csv
import html
import io
import math
import os
from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from server.therapy import metrics as M

#: Figure resolution (dots per inch); figures are sized in inches for a 1000-1200 px wide page.
DPI = 100


# -- the recording --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Recording:
    """A session's samples, oldest first.

    Attributes:
        joint_names: the n joints.
        t, phase, period: (N,) s (period NaN where a posture was held).
        motion: (N,) motion name per sample (object array of str).
        q, dq, ddq: (N, n) reference (rad, rad/s, rad/s^2). ee: (N, 3) reference end effector (m).
        mq, mdq: (N, n) measured joints (rad, rad/s); NaN where not recorded.
    """

    joint_names: tuple[str, ...]
    t: np.ndarray
    phase: np.ndarray
    motion: np.ndarray
    period: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    ee: np.ndarray
    mq: np.ndarray
    mdq: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def rate(self) -> float:
        """Sampling rate (Hz): 1 / the median sample spacing."""
        if len(self) < 2:
            raise ValueError("a recording of fewer than 2 samples has no rate")
        return float(1.0 / np.median(np.diff(self.t)))

    def window(self, t_start: float, t_end: float) -> "Recording":
        """The samples with t_start <= t <= t_end (s)."""
        keep = (self.t >= t_start) & (self.t <= t_end)
        return Recording(self.joint_names, *(getattr(self, f.name)[keep] for f in fields(self)[1:]))


def parse_recording(text: str) -> Recording:
    """Parse the recording CSV text (header row, then one row per sample). Raises ValueError naming the line."""
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise ValueError("the recording CSV is empty (no header row)") from None
    col = {name: k for k, name in enumerate(header)}
    for need in ("t", "phase", "motion", "period", "ee_x", "ee_y", "ee_z"):
        if need not in col:
            raise ValueError(f"the recording CSV has no column {need!r}; its columns are {header}")
    joints = tuple(name[2:] for name in header if name.startswith("q_"))
    if not joints:
        raise ValueError("the recording CSV has no joint columns q_<joint>")
    rows: list[list[str]] = [row for row in reader if row]
    N, n = len(rows), len(joints)
    numeric = [h for h in header if h != "motion"]
    data = {h: np.full(N, np.nan) for h in numeric}
    motion = np.empty(N, dtype=object)
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise ValueError(f"recording CSV line {i + 2}: {len(row)} values for {len(header)} columns")
        motion[i] = row[col["motion"]]
        for h in numeric:
            cell = row[col[h]]
            if cell != "":
                try:
                    data[h][i] = float(cell)
                except ValueError:
                    raise ValueError(f"recording CSV line {i + 2}, column {h!r}: {cell!r} is not a number") from None

    def mat(prefix: str) -> np.ndarray:
        names = [f"{prefix}_{j}" for j in joints]
        if all(c in data for c in names):
            return np.column_stack([data[c] for c in names]) if N else np.zeros((0, n))
        return np.full((N, n), np.nan)

    return Recording(
        joint_names=joints, t=data["t"], phase=data["phase"], motion=motion, period=data["period"],
        q=mat("q"), dq=mat("dq"), ddq=mat("ddq"),
        ee=np.column_stack([data["ee_x"], data["ee_y"], data["ee_z"]]) if N else np.zeros((0, 3)),
        mq=mat("mq"), mdq=mat("mdq"),
    )


def read_recording(path: str | os.PathLike) -> Recording:
    """`parse_recording` of a CSV file."""
    with open(path, newline="") as fh:
        return parse_recording(fh.read())


# -- measures -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ExerciseSegment:
    """One exercise within the session's recording.

    Attributes:
        name: what the therapist reads (e.g. "Circle 7 cm, tilted 30 deg").
        t_start, t_end: recording times (s) of its start and end.
        desired_path: (M, 3) m, the designed end-effector path (e.g. `ExerciseBuild.path` or
            `MotionEntry.task_path()`); None: the reference end effector (ee columns) is the target.
        closed: the desired path is a closed loop (its last point joins the first).
        interruptions: stops or restarts inside it (a stop does not split a set).
        settle_s: seconds after t_start left out of the path error and the smoothness (the arm
            joining the new motion); duration, repetitions, range and peak speed count them.
    """

    name: str
    t_start: float
    t_end: float
    desired_path: np.ndarray | None = None
    closed: bool = True
    settle_s: float = 0.0
    #: stops or restarts inside the exercise (its samples then hold between its parts)
    interruptions: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.t_start) and math.isfinite(self.t_end) and self.t_end > self.t_start):
            raise ValueError(f"exercise {self.name!r}: t_end ({self.t_end}) must be after t_start ({self.t_start})")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(f"exercise {self.name!r}: settle_s must be >= 0 s")
        if self.desired_path is not None:
            p = np.asarray(self.desired_path, dtype=np.float64)
            if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1 or not np.all(np.isfinite(p)):
                raise ValueError(f"exercise {self.name!r}: desired_path must be finite rows of [x, y, z] m")


@dataclass(frozen=True)
class ArmTrace:
    """The arm the measures use, over some samples: end effector (N, 3) m, speed (N,) m/s, joints (N, n) rad."""

    t: np.ndarray
    points: np.ndarray
    speed: np.ndarray
    q: np.ndarray
    source: str  # "measured" or "reference"


def arm_trace(rec: Recording, robot) -> ArmTrace:
    """The measured arm of `rec` (reference where mq is not finite), with a motions.robots.Robot's kinematics."""
    measured = len(rec) > 0 and bool(np.all(np.isfinite(rec.mq)) and np.all(np.isfinite(rec.mdq)))
    q, dq = (rec.mq, rec.mdq) if measured else (rec.q, rec.dq)
    import pinocchio as pin

    points = robot.forward_kinematics_many(q) if len(rec) else np.zeros((0, 3))
    model, data = robot.model, robot.data
    fid = model.getFrameId(robot.ee_frame)
    speed = np.empty(len(rec))
    for k in range(len(rec)):
        J = pin.computeFrameJacobian(model, data, q[k], fid, pin.LOCAL_WORLD_ALIGNED)
        speed[k] = np.linalg.norm(J[:3] @ dq[k])
    return ArmTrace(rec.t, points, speed, q, "measured" if measured else "reference")


@dataclass(frozen=True)
class ExerciseMetrics:
    """The measures of one exercise.

    Attributes:
        name: the segment's name. motion: the motion played most in it.
        t_start, t_end, duration_s: s. period_s: median period (s; NaN for a posture).
        repetitions: whole cycles of the phase completed. cycles: the same, fractional.
        rom: per-joint range used against the patient's limits (metrics.RangeOfMotion, rad).
        path_error_mean_mm, path_error_max_mm: end-effector distance to the desired path (mm).
        peak_speed_cm_s, mean_speed_cm_s: end-effector speed (cm/s).
        sparc: median SPARC of the whole repetitions (that of the whole exercise when none is
            complete); None without enough samples. sparc_repetitions: each repetition's.
        source: "measured" or "reference" (which arm the measures describe). samples: N.
    """

    name: str
    motion: str
    t_start: float
    t_end: float
    duration_s: float
    period_s: float
    repetitions: int
    cycles: float
    rom: M.RangeOfMotion
    path_error_mean_mm: float
    path_error_max_mm: float
    peak_speed_cm_s: float
    mean_speed_cm_s: float
    sparc: float | None
    sparc_repetitions: tuple[float, ...]
    source: str
    samples: int

    def to_dict(self) -> dict:
        """JSON-ready: scalars, the range of motion in deg."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "rom"}
        out["sparc_repetitions"] = list(self.sparc_repetitions)
        out["rom"] = self.rom.to_dict()
        return _json_floats(out)


@dataclass(frozen=True)
class SessionSummary:
    """One session as a point of a patient's trend (JSON-storable with to_dict / from_dict).

    Attributes:
        label: x-axis label (e.g. the date). duration_s: s. repetitions: all exercises'.
        rom_share_mean: mean over joints of the share of the allowed range used (0..1).
        path_error_mean_mm, path_error_max_mm: mm. peak_speed_cm_s: cm/s. sparc: median of the
        exercises' (None when none has one).
    """

    label: str
    duration_s: float
    repetitions: int
    rom_share_mean: float
    path_error_mean_mm: float
    path_error_max_mm: float
    peak_speed_cm_s: float
    sparc: float | None

    def to_dict(self) -> dict:
        return _json_floats({f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def from_dict(cls, data: dict) -> "SessionSummary":
        return cls(**{f.name: data.get(f.name) for f in fields(cls)})


@dataclass(frozen=True)
class SessionMetrics:
    """The measures of a session: its exercises' and the whole session's.

    Attributes:
        label: the session's label. duration_s: first to last sample (s).
        exercises: one ExerciseMetrics per segment, in order.
        repetitions: sum over the exercises. rom: range used over the whole session (rad).
        path_error_mean_mm: sample-weighted mean over the exercises; path_error_max_mm: the max.
        peak_speed_cm_s: the max. sparc: median of the exercises' values (None when none).
    """

    label: str
    duration_s: float
    exercises: tuple[ExerciseMetrics, ...]
    repetitions: int
    rom: M.RangeOfMotion
    path_error_mean_mm: float
    path_error_max_mm: float
    peak_speed_cm_s: float
    sparc: float | None

    def summary(self) -> SessionSummary:
        return SessionSummary(self.label, self.duration_s, self.repetitions, float(np.mean(self.rom.share)),
                              self.path_error_mean_mm, self.path_error_max_mm, self.peak_speed_cm_s, self.sparc)

    def to_dict(self) -> dict:
        return {"label": self.label, "summary": self.summary().to_dict(), "rom": self.rom.to_dict(),
                "exercises": [e.to_dict() for e in self.exercises]}


def _json_floats(d: dict) -> dict:
    """NaN -> None (JSON has no NaN); numpy scalars -> Python."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (float, np.floating)):
            v = float(v)
            out[k] = None if not math.isfinite(v) else v
        elif isinstance(v, np.integer):
            out[k] = int(v)
        else:
            out[k] = v
    return out


def _most_common(values: np.ndarray) -> str:
    if values.size == 0:
        return ""
    names, counts = np.unique(values.astype(str), return_counts=True)
    return str(names[int(np.argmax(counts))])


def exercise_metrics(rec: Recording, segment: ExerciseSegment, limits, robot,
                     trace: ArmTrace | None = None) -> ExerciseMetrics:
    """Measures of one exercise.

    Args:
        rec: the session recording. segment: the exercise's time window and desired path.
        limits: the patient's cpg.JointLimits (rad): the range of motion is measured against them.
        robot: motions.robots.Robot (kinematics of the measured arm).
        trace: `arm_trace(rec, robot)` when already computed (a session computes it once).

    Raises:
        ValueError: fewer than 2 samples in the segment's window.
    """
    keep = (rec.t >= segment.t_start) & (rec.t <= segment.t_end)
    if int(keep.sum()) < 2:
        raise ValueError(f"exercise {segment.name!r}: fewer than 2 recorded samples between "
                         f"{segment.t_start:g} and {segment.t_end:g} s")
    win = rec.window(segment.t_start, segment.t_end)
    if trace is None:
        trace = arm_trace(win, robot)
    else:
        trace = ArmTrace(trace.t[keep], trace.points[keep], trace.speed[keep], trace.q[keep], trace.source)
    fs = win.rate
    c = M.cycles(win.phase, win.period)
    settled = win.t >= segment.t_start + segment.settle_s
    if int(settled.sum()) < 2:
        settled = np.ones(len(win), dtype=bool)
    if segment.desired_path is not None:
        err = M.path_error(trace.points[settled], segment.desired_path, closed=segment.closed)
    else:
        err = M.path_error(trace.points[settled], win.ee[settled], closed=False)
    speed_settled = trace.speed[settled]
    reps_sparc = M.sparc_per_repetition(speed_settled, fs, c[settled] - c[settled][0])  # whole cycles once settled
    if reps_sparc.size:
        smooth: float | None = float(np.median(reps_sparc))
    elif speed_settled.size >= 8 and np.max(speed_settled) > 0:
        smooth = M.sparc(speed_settled, fs)
    else:
        smooth = None
    period = win.period[np.isfinite(win.period)]
    return ExerciseMetrics(
        name=segment.name, motion=_most_common(win.motion), t_start=float(segment.t_start), t_end=float(segment.t_end),
        duration_s=float(win.t[-1] - win.t[0]), period_s=float(np.median(period)) if period.size else math.nan,
        repetitions=M.repetitions(win.phase, win.period, segment.interruptions),
        cycles=float(c[-1]),
        rom=M.range_of_motion(trace.q, limits.lower, limits.upper),
        path_error_mean_mm=err.mean_mm, path_error_max_mm=err.max_mm,
        peak_speed_cm_s=M.peak_speed_cm_s(trace.speed), mean_speed_cm_s=float(np.mean(trace.speed) * 100.0),
        sparc=smooth, sparc_repetitions=tuple(float(v) for v in reps_sparc), source=trace.source, samples=len(win),
    )


def session_metrics(rec: Recording, segments: Sequence[ExerciseSegment], limits, robot, *, label: str = "",
                    trace: ArmTrace | None = None) -> SessionMetrics:
    """Measures of every exercise (`exercise_metrics`) and of the whole session (see SessionMetrics)."""
    if len(rec) < 2:
        raise ValueError("the session recording has fewer than 2 samples")
    trace = arm_trace(rec, robot) if trace is None else trace
    ex = tuple(exercise_metrics(rec, s, limits, robot, trace) for s in segments)
    weights = np.array([e.samples for e in ex], dtype=np.float64)
    sparcs = [e.sparc for e in ex if e.sparc is not None]
    return SessionMetrics(
        label=label, duration_s=float(rec.t[-1] - rec.t[0]), exercises=ex,
        repetitions=int(sum(e.repetitions for e in ex)),
        rom=M.range_of_motion(trace.q, limits.lower, limits.upper),
        path_error_mean_mm=float(np.average([e.path_error_mean_mm for e in ex], weights=weights)) if ex else math.nan,
        path_error_max_mm=float(max(e.path_error_max_mm for e in ex)) if ex else math.nan,
        peak_speed_cm_s=float(max(e.peak_speed_cm_s for e in ex)) if ex else M.peak_speed_cm_s(trace.speed),
        sparc=float(np.median(sparcs)) if sparcs else None,
    )


# -- figures --------------------------------------------------------------------------------------

_BLUE, _GREEN, _GREY, _ORANGE, _RED = "#1f5fa8", "#cfe8cf", "#e4e4e4", "#d9661f", "#c0282d"


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _fig_title(ex: ExerciseMetrics, what: str) -> str:
    """A figure's title: the exercise's short name (its description is the section's heading),
    then `what`, wrapped to the figure's width."""
    import textwrap

    return textwrap.fill(f"{ex.name.split(': ', 1)[0]}: {what}", 95)


def _save(fig, path: str) -> str:
    fig.savefig(path, dpi=DPI, facecolor="white")
    return path


def plot_joints(ex: ExerciseMetrics, limits, path: str, *, robot_limits=None) -> str:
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
               settle_s: float = 0.0) -> str:
    """PNG: the hand's speed (cm/s) over the exercise, repetitions marked, the peak labelled."""
    tt = t - t[0]
    v = speed * 100.0
    fig = _figure(10.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    if settle_s > 0:
        ax.axvspan(0, settle_s, color="#f3f3f3", label="joining the exercise")
    ax.plot(tt, v, color=_BLUE, lw=1.3, label="hand speed")
    starts = np.flatnonzero(np.diff(np.floor(cycle_count + 1e-9)) > 0) + 1
    for k, i in enumerate(starts):
        ax.axvline(tt[i], color="#bbbbbb", lw=0.8, ls=":")
        ax.text(tt[i], 0.02, f" {k + 1}", transform=ax.get_xaxis_transform(), va="bottom", fontsize=8, color="#666666")
    i = int(np.argmax(v))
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


# -- pages ----------------------------------------------------------------------------------------

_CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;max-width:1100px;margin:24px auto;padding:0 16px;
color:#222}
h1{font-size:1.6em;margin-bottom:0} .sub{color:#666;margin-top:4px}
.cards{display:flex;flex-wrap:wrap;gap:12px;margin:16px 0}
.card{background:#f5f8fc;border:1px solid #dbe5f1;border-radius:10px;padding:10px 14px;min-width:120px}
.card .v{font-size:1.7em;font-weight:600;color:#1f5fa8} .card .k{font-size:.85em;color:#555}
section{border-top:1px solid #ddd;margin-top:28px;padding-top:8px} img{max-width:100%;display:block;margin:10px 0}
.note{color:#666;font-size:.85em} .warn{color:#c0282d;font-weight:600}
table.events{border-collapse:collapse;font-size:.9em} .events td,.events th{padding:3px 10px;
border-bottom:1px solid #eee;text-align:left} .events tr.warn{font-weight:400}
"""


def _card(value: str, label: str) -> str:
    return f'<div class="card"><div class="v">{html.escape(value)}</div><div class="k">{html.escape(label)}</div></div>'


def _fmt_duration(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    return f"{int(seconds // 60)} min {int(round(seconds % 60)):02d} s" if seconds >= 60 else f"{seconds:.0f} s"


def _img(src: str, alt: str) -> str:
    return f'<img src="{html.escape(src, quote=True)}" alt="{html.escape(alt, quote=True)}">'


def _outside_note(ex: ExerciseMetrics) -> str:
    joints = [int(j) + 1 for j in np.flatnonzero(ex.rom.outside)]
    if not joints:
        return ""
    which = ", ".join(str(j) for j in joints)
    return (f'<p class="warn">Joint{"s" if len(joints) > 1 else ""} {which} went outside the patient\'s range '
            "in this exercise (red in the joints figure).</p>")


#: history kinds that are faults of the service (shown in red and counted on the report)
FAULT_KINDS = frozenset({"fault", "runtime_died"})
#: most history lines listed on a report (the rest are counted)
MAX_EVENT_ROWS = 300


@dataclass(frozen=True)
class SessionEvent:
    """One line of the service's history during a session: ts (unix s), kind (command, hold,
    program_step, fault, ...), whether it took effect, who (client) and what (message)."""

    ts: float
    kind: str
    accepted: bool
    client: str
    message: str

    @property
    def is_fault(self) -> bool:
        return self.kind in FAULT_KINDS


def _who_words(client: str) -> str:
    return client.split(" from ")[0] if client else ""


def _events_section(events: Sequence[SessionEvent], t0: float) -> str:
    """The "What happened" table: every command, refusal, program step and fault, with the
    time from the session's start."""
    if not events:
        return ('<section><h2>What happened</h2><p class="note">No command, refusal or fault was '
                "recorded during the session.</p></section>")
    rows = []
    for e in list(events)[:MAX_EVENT_ROWS]:
        dt = max(0.0, e.ts - t0)
        result = "fault" if e.is_fault else ("done" if e.accepted else "refused")
        cls = ' class="warn"' if e.is_fault or not e.accepted else ""
        rows.append(f"<tr{cls}><td>{int(dt // 60)}:{dt % 60:04.1f}</td><td>{html.escape(e.kind.replace('_', ' '))}</td>"
                    f"<td>{html.escape(e.message)}</td><td>{html.escape(_who_words(e.client))}</td>"
                    f"<td>{result}</td></tr>")
    more = (f'<p class="note">... and {len(events) - MAX_EVENT_ROWS} more (see the history, '
            "GET /api/history).</p>" if len(events) > MAX_EVENT_ROWS else "")
    return ('<section><h2>What happened</h2><table class="events"><tr><th>time</th><th>what</th>'
            "<th>details</th><th>who</th><th>result</th></tr>" + "".join(rows) + "</table>" + more
            + "</section>")


@dataclass(frozen=True)
class SessionReport:
    """What `render_session_report` made: the measures, the PNG files written (paths), the HTML page."""

    metrics: SessionMetrics
    figures: tuple[str, ...]
    html: str


def render_session_report(rec: Recording, segments: Sequence[ExerciseSegment], limits, robot, out_dir: str, *,
                          title: str = "Session report", patient: str = "", label: str = "",
                          csv_href: str = "recording.csv", img_prefix: str = "", robot_limits=None,
                          events: Sequence[SessionEvent] = (), started: float | None = None) -> SessionReport:
    """Measures, figures and the HTML page of one session.

    Args:
        rec, segments, limits, robot: as `session_metrics` (limits: the patient's, rad).
        out_dir: folder the PNG files are written to (created if missing): ex<k>_joints.png,
            ex<k>_path.png, ex<k>_speed.png for exercise k = 1, 2, ...
        title, patient, label: page heading, the patient's code, the session's label (e.g. its date).
        csv_href: the link to the recording CSV on the page. img_prefix: prepended to each PNG file
            name in the <img> tags (e.g. "figures/" or a URL path).
        robot_limits: the robot's cpg.JointLimits, drawn behind the patient's (None: not drawn).
        events: the history during the session (commands, refusals, program steps, faults),
            listed with their time from `started` (unix s; default the first event's).

    Returns:
        SessionReport(metrics, figures (absolute paths), html (a complete page, UTF-8 text)).
    """
    os.makedirs(out_dir, exist_ok=True)
    trace = arm_trace(rec, robot)
    sm = session_metrics(rec, segments, limits, robot, label=label, trace=trace)
    figures: list[str] = []
    sections: list[str] = []
    for k, (seg, ex) in enumerate(zip(segments, sm.exercises), start=1):
        keep = (rec.t >= seg.t_start) & (rec.t <= seg.t_end)
        win = rec.window(seg.t_start, seg.t_end)
        names = {kind: f"ex{k}_{kind}.png" for kind in ("joints", "path", "speed")}
        figures.append(plot_joints(ex, limits, os.path.join(out_dir, names["joints"]), robot_limits=robot_limits))
        desired = None if seg.desired_path is None else np.asarray(seg.desired_path, dtype=np.float64)
        settled = win.t >= seg.t_start + seg.settle_s
        hand = trace.points[keep][settled]
        target = desired if desired is not None else win.ee[settled]
        closed = seg.closed and desired is not None
        figures.append(plot_path(ex, hand, target, os.path.join(out_dir, names["path"]), closed=closed,
                                 t=win.t[settled], error_mm=M.distance_to_polyline(hand, target, closed=closed) * 1e3,
                                 t0=float(win.t[0])))
        figures.append(plot_speed(ex, win.t, trace.speed[keep], M.cycles(win.phase, win.period),
                                  os.path.join(out_dir, names["speed"]), settle_s=seg.settle_s))
        period = "" if not math.isfinite(ex.period_s) else f", one repetition every {ex.period_s:.1f} s"
        cards = "".join([
            _card(f"{ex.repetitions}", "repetitions"), _card(_fmt_duration(ex.duration_s), "time"),
            _card(f"{ex.peak_speed_cm_s:.1f} cm/s", "peak hand speed"),
            _card("-" if ex.sparc is None else f"{ex.sparc:.2f}", "smoothness (SPARC)"),
            _card(f"{ex.path_error_mean_mm:.1f} mm", "average path error"),
            _card(f"{100 * float(np.mean(ex.rom.share)):.0f} %", "range used (average over joints)"),
        ])
        sections.append(
            f"<section><h2>{k}. {html.escape(ex.name)}</h2>"
            f'<p class="sub">motion {html.escape(ex.motion)}{html.escape(period)}; '
            f"from {ex.t_start:.0f} s to {ex.t_end:.0f} s of the recording</p>"
            f'<div class="cards">{cards}</div>'
            + _outside_note(ex)
            + _img(img_prefix + names["path"], f"{ex.name}: hand path against the target path")
            + _img(img_prefix + names["speed"], f"{ex.name}: hand speed")
            + _img(img_prefix + names["joints"], f"{ex.name}: joints used against the patient's range")
            + "</section>"
        )
    who = " · ".join(html.escape(s) for s in (f"patient {patient}" if patient else "", label) if s)
    source = ("" if all(e.source == "measured" for e in sm.exercises) else
              '<p class="note">No measured arm in this recording: the measures describe the commanded reference.</p>')
    session_cards = "".join([
        _card(_fmt_duration(sm.duration_s), "session time"), _card(f"{sm.repetitions}", "repetitions"),
        _card(f"{len(sm.exercises)}", "exercises"), _card(f"{sm.peak_speed_cm_s:.1f} cm/s", "peak hand speed"),
        _card("-" if sm.sparc is None else f"{sm.sparc:.2f}", "smoothness (SPARC)"),
        _card(f"{sm.path_error_mean_mm:.1f} mm", "average path error"),
        _card(f"{sum(e.is_fault for e in events)}", "faults"),
    ])
    faults = [e for e in events if e.is_fault]
    fault_note = ("" if not faults else
                  f'<p class="warn">{len(faults)} fault{"s" if len(faults) > 1 else ""} during the session '
                  f"(the arm held its last safe output each time): see What happened below.</p>")
    t0 = started if started is not None else (events[0].ts if events else 0.0)
    page = (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{_CSS}</style></head><body>"
        f"<h1>{html.escape(title)}</h1><p class=\"sub\">{who}</p>"
        f'<div class="cards">{session_cards}</div>{source}{fault_note}'
        + "".join(sections)
        + _events_section(events, t0)
        + '<section><p class="note">Smoothness is SPARC, the spectral arc length of the hand speed '
        "(Balasubramanian et al. 2015), per repetition: closer to 0 is smoother; compare it for the same "
        "exercise across sessions. Path error is the hand's distance to the target path. Range used is the "
        "share of the patient's allowed range each joint covered.</p>"
        f'<p><a href="{html.escape(csv_href, quote=True)}">Download the recording (CSV)</a></p></section>'
        "</body></html>"
    )
    return SessionReport(sm, tuple(os.path.abspath(f) for f in figures), page)


@dataclass(frozen=True)
class TrendReport:
    """What `render_patient_trend` made: the PNG written and the HTML page."""

    figure: str
    html: str


def render_patient_trend(summaries: Sequence[SessionSummary], out_dir: str, *, patient: str = "",
                         report_links: Sequence[str] | None = None, img_prefix: str = "",
                         file_name: str = "trend.png") -> TrendReport:
    """A patient's page: the trend over sessions (one panel per measure) and a table of the sessions.

    summaries: oldest first (SessionMetrics.summary() of each session, or SessionSummary.from_dict
    of stored ones). report_links: one href per session (its report page), or None.
    """
    os.makedirs(out_dir, exist_ok=True)
    figure = plot_trend(summaries, os.path.join(out_dir, file_name))
    if report_links is not None and len(report_links) != len(summaries):
        raise ValueError(f"{len(report_links)} report links for {len(summaries)} sessions")
    rows = []
    for k, s in enumerate(summaries):
        name = html.escape(s.label or f"#{k + 1}")
        if report_links is not None:
            name = f'<a href="{html.escape(report_links[k], quote=True)}">{name}</a>'
        rows.append(
            f"<tr><td>{name}</td><td>{_fmt_duration(s.duration_s)}</td><td>{s.repetitions}</td>"
            f"<td>{100 * s.rom_share_mean:.0f} %</td><td>{s.path_error_mean_mm:.1f} mm</td>"
            f"<td>{s.peak_speed_cm_s:.1f} cm/s</td><td>{'-' if s.sparc is None else f'{s.sparc:.2f}'}</td></tr>")
    heading = f"Patient {patient}" if patient else "Patient"
    page = (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(heading)}</title>'
        f"<style>{_CSS} table{{border-collapse:collapse}} td,th{{padding:4px 12px;border-bottom:1px solid #eee;"
        f"text-align:right}} td:first-child,th:first-child{{text-align:left}}</style></head><body>"
        f"<h1>{html.escape(heading)}</h1><p class=\"sub\">{len(summaries)} sessions</p>"
        + _img(img_prefix + file_name, "progress over sessions")
        + "<table><tr><th>session</th><th>time</th><th>repetitions</th><th>range used</th><th>path error</th>"
        "<th>peak speed</th><th>smoothness</th></tr>" + "".join(rows) + "</table></body></html>"
    )
    return TrendReport(os.path.abspath(figure), page)
