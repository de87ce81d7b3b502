"""The paper's passive-rehabilitation experiment on the KUKA iiwa, end to end.

The CPG (bounded oscillator, B = 15, K = 10, D = 25, gamma = 10) starts at the centre posture and
follows the therapist's timeline of library motions; the simulated arm (`motions.sim`) follows the
CPG's reference. `run_rehab` returns the sampled run, `check_rehab` the paper's acceptance checks:

- in each settled window the reference end effector stays within 1 mm of its desired circle;
- at the end it is within 1 mm of the centre;
- every reference sample is strictly inside the position limits and under the speed limit.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cpg import BoundedOscillator, Gains, schema
from cpg import timeline as tl
from cpg.csvtable import write_csv as write_csv_table
from motions.library import Library, MotionEntry, load_library
from motions.paper import REHAB_STEPS
from motions.robots import Robot, load_robot
from motions.sim import SimulatedRobot


@dataclass(frozen=True)
class Event:
    """At time t (s) switch to `motion` played at `period` (s; None for a posture)."""

    t: float
    motion: str
    period: float | None = None


@dataclass(frozen=True)
class CheckWindow:
    """In [start, end) s the end effector must be within `tolerance` (m) of `motion`'s path."""

    start: float
    end: float
    motion: str
    tolerance: float = 1e-3


@dataclass(frozen=True)
class Timeline:
    """A scenario: events, duration (s), settled windows to check, 3-D figure windows (s)."""

    events: tuple[Event, ...]
    duration: float
    checks: tuple[CheckWindow, ...]
    figure_windows: tuple[tuple[float, float], ...]
    start_posture: str = "centre"
    end_tolerance: float = 1e-3


#: The paper's timeline (scenarios.md, A) with the issue's settled windows.
PAPER_TIMELINE = Timeline(
    events=tuple(Event(*step) for step in REHAB_STEPS),
    duration=120.0,
    checks=(
        CheckWindow(20.0, 26.0, "horizontal_circle"),
        CheckWindow(40.0, 48.0, "horizontal_circle"),
        CheckWindow(60.0, 72.0, "vertical_circle"),
        CheckWindow(90.0, 100.0, "horizontal_circle"),
    ),
    figure_windows=((0.0, 20.0), (20.0, 40.0), (40.0, 65.0), (65.0, 85.0), (85.0, 120.0)),
)

#: A shortened timeline with the same kinds of change (start from the centre, period change, motion
#: change, back to the centre) for tests and quick demos: 80 s instead of 120 s, with windows
#: 17-20 s after each change (with the paper's gains the CPG needs 12-18 s to come within 1 mm).
SHORT_TIMELINE = Timeline(
    events=(
        Event(0.0, "horizontal_circle", 10.0),
        Event(20.0, "horizontal_circle", 7.0),
        Event(40.0, "vertical_circle", 7.0),
        Event(60.0, "centre"),
    ),
    duration=80.0,
    checks=(
        CheckWindow(17.0, 20.0, "horizontal_circle"),
        CheckWindow(37.0, 40.0, "horizontal_circle"),
        CheckWindow(57.0, 60.0, "vertical_circle"),
    ),
    figure_windows=((0.0, 20.0), (20.0, 40.0), (40.0, 60.0), (60.0, 80.0)),
)

TIMELINES = {"paper": PAPER_TIMELINE, "short": SHORT_TIMELINE}

#: The paper's gains for the arm.
PAPER_GAINS = Gains(B=15.0, K=10.0, D=25.0, gamma=10.0)

#: Patient's forearm and hand resting on the handle, unknown to the controller (ours).
DEFAULT_PAYLOAD_KG = 2.0


@dataclass
class RehabRun:
    """A sampled run. Arrays have one row per sample (every `sample_every` control steps).

    Attributes:
        t (N,) s; phase (N,) s; motion (N,) int index into `motion_names`; period (N,) s (nan: posture);
        q, dq, ddq (N, n) reference rad, rad/s, rad/s^2; ee (N, 3) reference end effector m;
        mq, mdq (N, n) measured rad, rad/s; mee (N, 3) measured end effector m;
        faults: CPG steps that did not return OK; wall_s: seconds the simulation took.
    """

    robot: Robot
    library: Library
    timeline: Timeline
    motion_names: list[str]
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
    mee: np.ndarray
    faults: int
    wall_s: float
    dt: float
    payload_mass: float

    def motion_at(self, t: float) -> str:
        """Name of the motion commanded at time t (s)."""
        active = sorted((e for e in self.timeline.events if e.t <= t), key=lambda e: e.t)
        return active[-1].motion if active else self.timeline.start_posture


def run_rehab(
    timeline: Timeline = PAPER_TIMELINE,
    *,
    robot: Robot | None = None,
    library: Library | None = None,
    gains: Gains = PAPER_GAINS,
    dt: float = 0.001,
    sample_every: int = 10,
    payload_mass: float = DEFAULT_PAYLOAD_KG,
    progress: bool = False,
) -> RehabRun:
    """Run `timeline` with the CPG and the simulated iiwa; sample every `sample_every` steps of dt (s)."""
    robot = load_robot("iiwa") if robot is None else robot
    library = load_library(robot.name) if library is None else library
    start = library.get(timeline.start_posture)
    if start.periodic:
        raise ValueError(f"start posture {timeline.start_posture!r} is a periodic motion, not a posture")
    for ev in timeline.events:
        entry = library.get(ev.motion)
        if entry.periodic:
            entry.check_period(ev.period if ev.period is not None else entry.nominal_period)
    events = sorted(timeline.events, key=lambda e: e.t)
    motion_names = sorted({timeline.start_posture, *(e.motion for e in events)})
    code = {name: i for i, name in enumerate(motion_names)}

    q0 = start.motion.position
    osc = BoundedOscillator(robot.limits, gains, start.motion, dt=dt, position=q0, velocity=np.zeros(robot.n))
    sim = SimulatedRobot(robot, dt=dt, q0=q0, payload_mass=payload_mass)
    sim.settle(q0)  # the arm holds the start posture, payload carried, before t = 0

    entries = []
    for ev in events:
        entry = library.get(ev.motion)
        period = None if not entry.periodic else (ev.period or entry.nominal_period)
        entries.append(tl.Entry(ev.t, entry.motion, period))
    total_steps = int(round(timeline.duration / dt))
    hook = _ArmHook(osc, sim, total_steps // sample_every + 1, sample_every, dt,
                    [code[e.motion] for e in events], code[start.name], progress and timeline.duration)
    wall0 = time.perf_counter()
    playback = tl.play(osc, tl.Timeline(tuple(entries), timeline.duration), hook=hook, stop_on_fault=False)
    hook.close()
    faults = playback.faults
    rows, out = hook.row, hook.out
    t_arr, phase, motion_idx, period = hook.t, hook.phase, hook.motion, hook.period
    wall = time.perf_counter() - wall0
    ee = robot.forward_kinematics_many(out["q"][:rows])
    mee = robot.forward_kinematics_many(out["mq"][:rows])
    return RehabRun(
        robot=robot, library=library, timeline=timeline, motion_names=motion_names,
        t=t_arr[:rows], phase=phase[:rows], motion=motion_idx[:rows], period=period[:rows],
        q=out["q"][:rows], dq=out["dq"][:rows], ddq=out["ddq"][:rows], ee=ee,
        mq=out["mq"][:rows], mdq=out["mdq"][:rows], mee=mee, faults=faults, wall_s=wall, dt=dt,
        payload_mass=payload_mass,
    )


class _ArmHook(tl.Hook):
    """The simulated arm follows the CPG's reference after every step; a row (reference, measured
    state, motion in force) is recorded at every `every`-th boundary, after the switches there."""

    per_step = True

    def __init__(self, osc, sim: SimulatedRobot, rows: int, every: int, dt: float, codes: list[int], start_code: int,
                 progress_s: float | bool = False):
        n = osc.n
        self.sim, self.every, self.dt, self.codes = sim, every, dt, codes
        self.out = {k: np.empty((rows, n)) for k in ("q", "dq", "ddq", "mq", "mdq")}
        self.t, self.phase = np.empty(rows), np.empty(rows)
        self.motion, self.period = np.empty(rows, dtype=np.int64), np.empty(rows)
        self.current, self.current_period = start_code, math.nan
        self.mq, self.mdq = sim.q, sim.dq
        self.row = 0
        self.bar = None
        if progress_s:
            from tqdm import tqdm

            self.bar = tqdm(total=round(progress_s), desc="rehab scenario", unit="sim s", disable=None,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} s [{elapsed}<{remaining}]")

    def switch(self, osc, index, entry, step):
        super().switch(osc, index, entry, step)
        self.current = self.codes[index]
        self.current_period = math.nan if entry.period is None else entry.period

    def at(self, osc, step):
        if step % self.every:
            return
        r = self.row
        self.t[r], self.phase[r], self.motion[r], self.period[r] = step * self.dt, osc.phase, self.current, self.current_period
        self.out["q"][r], self.out["dq"][r], self.out["ddq"][r] = osc.y, osc.dy, osc.ddy
        self.out["mq"][r], self.out["mdq"][r] = self.mq, self.mdq
        self.row += 1
        if self.bar is not None and int(step * self.dt) > self.bar.n:
            self.bar.update(int(step * self.dt) - self.bar.n)

    def after_step(self, osc, step, status):
        self.mq, self.mdq = self.sim.step(osc.y, osc.dy, osc.ddy)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.update(self.bar.total - self.bar.n)
            self.bar.close()


def distance_to_path(points: np.ndarray, entry: MotionEntry, count: int = 4096) -> np.ndarray:
    """Distance (m) from each of points (N, 3) to `entry`'s closed task path (a polyline of `count` points).

    Exact point-to-segment distance on the two segments next to the nearest vertex; for a 10 cm
    circle the polyline is within r (1 - cos(pi / count)) = 3e-8 m of the curve.
    """
    from scipy.spatial import cKDTree

    path = entry.task_path(count=count)
    if not entry.periodic:
        return np.linalg.norm(points - path[0], axis=1)
    _, idx = cKDTree(path).query(points)
    best = np.full(points.shape[0], np.inf)
    for a_idx, b_idx in ((idx - 1) % count, idx), (idx, (idx + 1) % count):
        a, b = path[a_idx], path[b_idx]
        ab = b - a
        s = np.clip(np.einsum("ij,ij->i", points - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        d = np.linalg.norm(points - (a + s[:, None] * ab), axis=1)
        best = np.minimum(best, d)
    return best


@dataclass
class CheckResult:
    """One acceptance check: what, the measured value, the bound, passed."""

    name: str
    value: float
    bound: float
    unit: str
    passed: bool

    def line(self) -> str:
        mark = "PASS" if self.passed else "FAIL"
        return f"[{mark}] {self.name}: {self.value:.4g} {self.unit} (bound {self.bound:.4g} {self.unit})"


@dataclass
class RehabReport:
    """All checks plus tracking figures (reported, not bounded)."""

    checks: list[CheckResult]
    tracking: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def lines(self) -> list[str]:
        out = [c.line() for c in self.checks]
        out += [f"[info] {k}: {v:.4g}" for k, v in self.tracking.items()]
        return out


def check_rehab(run: RehabRun) -> RehabReport:
    """The issue's acceptance checks on a run, plus the measured-vs-reference tracking figures."""
    checks: list[CheckResult] = []
    tl = run.timeline
    for w in tl.checks:
        sel = (run.t >= w.start) & (run.t < w.end)
        if not sel.any():
            raise ValueError(f"check window [{w.start}, {w.end}) s has no samples (run lasts {run.t[-1]:.1f} s)")
        d = distance_to_path(run.ee[sel], run.library.get(w.motion))
        checks.append(CheckResult(f"ee distance to {w.motion} in [{w.start:g}, {w.end:g}) s", float(d.max()) * 1e3,
                                  w.tolerance * 1e3, "mm", bool(d.max() <= w.tolerance)))
    end_motion = run.motion_at(run.t[-1])
    end = run.library.get(end_motion)
    d_end = float(distance_to_path(run.ee[-1:], end)[0])
    checks.append(CheckResult(f"ee distance to {end_motion} at t = {run.t[-1]:g} s", d_end * 1e3,
                              tl.end_tolerance * 1e3, "mm", d_end <= tl.end_tolerance))
    lim = run.robot.limits
    margin = np.minimum(run.q - lim.lower, lim.upper - run.q).min()
    checks.append(CheckResult("smallest reference distance to a position limit", math.degrees(margin), 0.0, "deg",
                              bool(margin > 0)))
    speed = float(np.max(np.abs(run.dq) / lim.max_velocity))
    vmax = float(np.degrees(lim.max_velocity.min()))
    checks.append(CheckResult("largest reference joint speed", speed * vmax, vmax, "deg/s",
                              bool(np.all(np.abs(run.dq) < lim.max_velocity))))
    checks.append(CheckResult("CPG steps not OK", float(run.faults), 0.0, "steps", run.faults == 0))
    ee_err = np.linalg.norm(run.mee - run.ee, axis=1)
    q_err = np.abs(run.mq - run.q)
    tracking = {
        "measured vs reference: max |mq - q| (deg)": float(np.degrees(q_err.max())),
        "measured vs reference: RMS |mq - q| (deg)": float(np.degrees(np.sqrt(np.mean(q_err**2)))),
        "measured vs reference: max |mdq - dq| (deg/s)": float(np.degrees(np.abs(run.mdq - run.dq).max())),
        "measured vs reference: max end-effector distance (mm)": float(ee_err.max() * 1e3),
        "measured vs reference: RMS end-effector distance (mm)": float(np.sqrt(np.mean(ee_err**2)) * 1e3),
        "measured: max |mdq| (deg/s)": float(np.degrees(np.abs(run.mdq).max())),
        "simulated payload (kg)": run.payload_mass,
        "simulation wall time (s)": run.wall_s,
    }
    return RehabReport(checks, tracking)


#: the run's CSV: the recording's fields (`cpg.schema`) less the period and the acceleration
CSV_FIELDS = (schema.T, schema.PHASE, schema.MOTION, schema.Q, schema.DQ, schema.EE, schema.MQ, schema.MDQ)


def _joint_numbers(n: int) -> list[str]:
    """The CSV's joint labels: 1..n (columns q1..qn, not q_<joint name> as the service's)."""
    return [str(i) for i in range(1, n + 1)]


def csv_columns(n: int) -> list[str]:
    """CSV header: t, phase, motion, q1..qn, dq1..dqn, ee_x, ee_y, ee_z, mq1..mqn, mdq1..mdqn."""
    return schema.header(CSV_FIELDS, _joint_numbers(n), sep="")


def write_csv(run: RehabRun, path: str) -> None:
    """Write the run as CSV (units: s, s, name, rad, rad/s, m, rad, rad/s)."""
    values = {"t": run.t, "phase": run.phase, "motion": np.asarray(run.motion_names)[run.motion],
              "q": run.q, "dq": run.dq, "ee": run.ee, "mq": run.mq, "mdq": run.mdq}
    columns = schema.table(CSV_FIELDS, values, _joint_numbers(run.robot.n), sep="",
                           formats={"t": ".3f", "phase": ".9g"})
    write_csv_table(columns, path)
