"""The measures of a session: a recording and its exercise segments -> per-exercise and session measures.

`exercise_metrics` and `session_metrics` compute the measures of `server.therapy.metrics` (pure
numpy) for each exercise and the session, on the arm of `server.therapy.report.kinematics`;
`SessionMetrics.summary()` is one session as a point of a patient's trend. Every `to_dict` is
JSON-ready (NaN as None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Sequence

import numpy as np
from pydantic import JsonValue as JSONValue  # a value of the measures' JSON dictionaries

from server.therapy import metrics as M
from server.therapy.report.kinematics import ArmTrace, Source, arm_trace
from server.therapy.report.recording import Recording

if TYPE_CHECKING:
    from cpg import JointLimits
    from motions.robots import Robot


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
        settle_s: seconds after t_start left out of the path error and the smoothness, besides
            the samples the recording marks as settling (`on_path`).
        motion: the motion it plays ("": any but a hold or a rest): samples of another (a stop's
            hold, a rest) are not the exercise's movement.
        description: its shape in words (a sub-heading).
        repetitions: the runtime's count of a set's repetitions (None: counted here, from the
            phase travelled on the path).
    """

    name: str
    t_start: float
    t_end: float
    desired_path: np.ndarray | None = None
    closed: bool = True
    settle_s: float = 0.0
    #: stops or restarts inside the exercise (its samples then hold between its parts)
    interruptions: int = 0
    motion: str = ""
    description: str = ""
    repetitions: int | None = None

    def on_path(self, win: Recording) -> np.ndarray:
        """(N,) bool over the samples of `win` (this segment's window): the exercise's own
        movement with the hand on its path: its motion, settled, after `settle_s`. What the
        path error, the smoothness and the count measure; the rest is settling or holding.
        All the samples when fewer than 2 are (too little to measure otherwise)."""
        mine = (win.motion == self.motion) if self.motion else win.moving
        on = mine & (win.settled > 0.5) & (win.t >= self.t_start + self.settle_s)
        return on if int(on.sum()) >= 2 else np.ones(len(win), dtype=bool)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_start) and math.isfinite(self.t_end) and self.t_end > self.t_start):
            raise ValueError(f"exercise {self.name!r}: t_end ({self.t_end}) must be after t_start ({self.t_start})")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(f"exercise {self.name!r}: settle_s must be >= 0 s")
        if self.desired_path is not None:
            p = np.asarray(self.desired_path, dtype=np.float64)
            if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1 or not np.all(np.isfinite(p)):
                raise ValueError(f"exercise {self.name!r}: desired_path must be finite rows of [x, y, z] m")



@dataclass(frozen=True)
class ExerciseMetrics:
    """The measures of one exercise.

    Attributes:
        name: the segment's name. motion: the motion played most in it. description: its
        shape in words.
        t_start, t_end, duration_s: s. period_s: median period (s; NaN for a posture).
        repetitions: whole repetitions with the hand on the path (a set's: the runtime's count).
        cycles: the phase travelled on the path, in periods.
        settling_s: time the arm moved while joining the exercise (left out of the measures).
        stops: how often the exercise was stopped (or the runtime restarted) and resumed.
        path_distances_mm: (K,) the hand's distance to the path at each sample on the path (the
            figure's; not in `to_dict`). cycle_count: (N,) cumulative repetitions at each
            sample of the window, counted on the path (`metrics.cycles`; not in `to_dict`).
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
    source: Source
    samples: int
    description: str = ""
    settling_s: float = 0.0
    stops: int = 0
    path_distances_mm: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    cycle_count: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    def to_dict(self) -> dict[str, JSONValue]:
        """JSON-ready: scalars, the range of motion in deg."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ("rom", "path_distances_mm", "cycle_count")}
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
        exercises' (None when none has one). A measure is NaN (None once stored: JSON has no
        NaN) for a session without an exercise.
    """

    label: str
    duration_s: float
    repetitions: int
    rom_share_mean: float | None
    path_error_mean_mm: float | None
    path_error_max_mm: float | None
    peak_speed_cm_s: float | None
    sparc: float | None

    def to_dict(self) -> dict[str, JSONValue]:
        return _json_floats({f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def from_dict(cls, data: dict[str, JSONValue]) -> "SessionSummary":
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
        t_first: recording time of the first sample (s): what the exercises' times count from.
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
    t_first: float = 0.0

    def summary(self) -> SessionSummary:
        return SessionSummary(self.label, self.duration_s, self.repetitions, float(np.mean(self.rom.share)),
                              self.path_error_mean_mm, self.path_error_max_mm, self.peak_speed_cm_s, self.sparc)

    def to_dict(self) -> dict[str, JSONValue]:
        return {"label": self.label, "summary": self.summary().to_dict(), "rom": self.rom.to_dict(),
                "exercises": [e.to_dict() for e in self.exercises]}


def _json_floats(d: dict[str, object]) -> dict[str, JSONValue]:
    """NaN -> None (JSON has no NaN); numpy scalars -> Python."""
    out: dict[str, JSONValue] = {}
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


def exercise_metrics(rec: Recording, segment: ExerciseSegment, limits: JointLimits, robot: Robot,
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
        trace = trace.select(keep)
    fs = win.rate
    settled = segment.on_path(win)
    # the phase travelled with the hand on the path: settling and holding count nothing
    c = M.cycles(win.phase, np.where(settled, win.period, np.nan))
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
        repetitions=(segment.repetitions if segment.repetitions is not None
                     else M.repetitions(win.phase, np.where(settled, win.period, np.nan),
                                        segment.interruptions)),
        cycles=float(c[-1]),
        rom=M.range_of_motion(trace.q, limits.lower, limits.upper),
        path_error_mean_mm=err.mean_mm, path_error_max_mm=err.max_mm,
        peak_speed_cm_s=M.peak_speed_cm_s(trace.speed), mean_speed_cm_s=float(np.mean(trace.speed) * 100.0),
        sparc=smooth, sparc_repetitions=tuple(float(v) for v in reps_sparc), source=trace.source, samples=len(win),
        description=segment.description, settling_s=float(np.sum(win.moving & ~settled) / fs),
        stops=segment.interruptions, path_distances_mm=err.distances_mm, cycle_count=c,
    )


def session_metrics(rec: Recording, segments: Sequence[ExerciseSegment], limits: JointLimits, robot: Robot, *,
                    label: str = "",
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
        sparc=float(np.median(sparcs)) if sparcs else None, t_first=float(rec.t[0]),
    )

