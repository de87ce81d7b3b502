"""Benchmark of a session's report: how long after the end of a session its page is ready.

The session (synthetic, from the library's `vertical_circle` on the 7-joint iiwa, in the
service's recording format at 100 Hz): 3 sets of 5 repetitions at 6 s with 10 s rests (each set
settling 4 s onto the path first), then MINUTES minutes played by hand with the period changed
every 5 s (the case of a therapist turning the period slider: hundreds of changes). Prints the
time of each stage of `server.therapy.reports.Reports._make` (read the recording, cut it into
exercises, the arm's kinematics, the measures, the figures and the page) and the total, against
the 5 s the therapist should wait at most; and the number of sections and figures.

Run: .venv/bin/python bench/bench_report.py [MINUTES]   (default 8)
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from cpg import schema  # noqa: E402
from motions.library import load_library  # noqa: E402
from motions.robots import load_robot  # noqa: E402
from server.runtime.recording_format import RowFormat  # noqa: E402
from server.therapy.report import arm_trace, read_recording, render_session_report  # noqa: E402
from server.therapy.report.measures import session_metrics  # noqa: E402
from server.therapy.segments import exercise_segments  # noqa: E402
from server.records import ExerciseSet  # noqa: E402

RATE, MOTION, PERIOD, SETS, REPS, REST_S, SETTLE_S = 100.0, "vertical_circle", 6.0, 3, 5, 10.0, 4.0
TARGET_S = 5.0


class NoSavedExercises:
    """The patients' store as the segmenter asks it: this bench plays library motions only."""

    def exercise_named(self, name: str) -> None:
        return None


def session_rows(minutes: float) -> tuple[np.ndarray, list[str]]:
    """(N, W) recording rows and the motion names (id order) of the session above."""
    robot, library = load_robot("iiwa"), load_library("iiwa")
    motion = library.get(MOTION).motion
    hold = np.asarray(library.get("centre").motion.position)
    dt = 1.0 / RATE
    parts: list[dict[str, np.ndarray]] = []
    t0, phase0 = 0.0, 0.0

    def part(seconds: float, *, periods: np.ndarray | None, settled_after: float, program: int,
             set_no: int, count: bool) -> None:
        nonlocal t0, phase0
        k = np.arange(int(round(seconds * RATE)))
        t = t0 + k * dt
        if periods is None:                      # a rest: the posture held
            q = np.repeat(hold[None, :], k.size, axis=0)
            parts.append(dict(t=t, phase=np.full(k.size, phase0), motion=np.full(k.size, -2.0),
                              period=np.full(k.size, np.nan), q=q, dq=np.zeros_like(q),
                              ddq=np.zeros_like(q), settled=np.ones(k.size),
                              program=np.full(k.size, float(program)), set=np.zeros(k.size),
                              reps=np.zeros(k.size)))
        else:
            phase = phase0 + np.concatenate([[0.0], np.cumsum(np.full(k.size - 1, dt))])
            # the shape's own phase advances dt / T a step, whatever the period (s of phase at P)
            turns = np.concatenate([[0.0], np.cumsum(dt / periods[1:])])
            f, f1, f2, _ = motion.evaluate_many(turns * PERIOD, PERIOD)
            scale = (PERIOD / periods)[:, None]
            f1, f2 = f1 * scale, f2 * scale ** 2
            settled = (t - t0 >= settled_after).astype(float)
            reps = np.cumsum(np.where(settled > 0, dt / periods, 0.0)) if count else np.zeros(k.size)
            parts.append(dict(t=t, phase=phase, motion=np.zeros(k.size), period=periods, q=f, dq=f1,
                              ddq=f2, settled=settled, program=np.full(k.size, float(program)),
                              set=np.full(k.size, float(set_no)), reps=reps))
            phase0 = float(phase[-1] + dt)
        t0 = float(t[-1] + dt)

    for s in range(SETS):
        seconds = SETTLE_S + REPS * PERIOD
        part(seconds, periods=np.full(int(round(seconds * RATE)), PERIOD), settled_after=SETTLE_S,
             program=7, set_no=s + 1, count=True)
        part(REST_S, periods=None, settled_after=0.0, program=7, set_no=0, count=False)
    # by hand: the period changed every 5 s between 5 and 8 s
    seconds = 60.0 * minutes
    steps = int(round(seconds * RATE))
    changes = 5.0 + 3.0 * (0.5 + 0.5 * np.sin(np.arange(steps) // int(5 * RATE)))
    part(seconds, periods=changes, settled_after=SETTLE_S, program=0, set_no=0, count=False)
    cat = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    ee = robot.forward_kinematics_many(cat["q"])
    rows = np.column_stack([cat["t"], cat["phase"], cat["motion"], cat["period"], cat["q"],
                            cat["dq"], cat["ddq"], ee, cat["q"], cat["dq"], cat["settled"],
                            cat["program"], cat["set"], cat["reps"]])
    return rows, [MOTION]


def main() -> None:
    minutes = float(sys.argv[1]) if len(sys.argv) > 1 else 8.0
    robot, library = load_robot("iiwa"), load_library("iiwa")
    rows, names = session_rows(minutes)
    joints = list(robot.joint_names)
    fmt = RowFormat(schema.RECORDING, len(joints))
    motion_name = {-2: "rest", -1: "hold"}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "recording.csv"
        with open(path, "w", encoding="utf-8") as out:
            out.write(",".join(schema.header(schema.RECORDING, joints)) + "\n")
            out.write(fmt.lines(rows, lambda c: motion_name.get(int(c), names[int(max(c, 0))]), 0.0))
        size = path.stat().st_size
        print(f"session: {rows[-1, 0] / 60:.1f} min at {RATE:g} Hz, {len(rows)} rows, "
              f"{size / 1e6:.1f} MB; {SETS} sets of {REPS} at {PERIOD:g} s, then {minutes:g} min by "
              "hand with the period changed every 5 s")
        stages: list[tuple[str, float]] = []
        start = time.perf_counter()
        rec = read_recording(path)
        stages.append(("read the recording", time.perf_counter()))
        plans = {7: [ExerciseSet(exercise=MOTION, period=PERIOD, repetitions=REPS)] * SETS}
        segments = exercise_segments(rec, NoSavedExercises(), library, plans)
        stages.append(("cut into exercises", time.perf_counter()))
        trace = arm_trace(rec, robot)
        stages.append(("(of the render: arm kinematics, FK and Jacobian)", time.perf_counter()))
        metrics = session_metrics(rec, segments, robot.limits, robot, trace=trace)
        stages.append(("(of the render: the measures)", time.perf_counter()))
        report = render_session_report(rec, segments, robot.limits, robot, folder + "/figures",
                                       title="Session 1", patient="P-bench")
        stages.append(("render: kinematics, measures, figures, page", time.perf_counter()))
    last = start
    for what, when in stages:
        print(f"  {what:56s} {when - last:6.2f} s")
        last = when
    # what the service does after a session ends: read, cut, render (which measures again)
    total = (stages[1][1] - start) + (stages[4][1] - stages[3][1])
    print(f"sections: {len(segments)} ({', '.join(s.name for s in segments[:4])}"
          f"{', ...' if len(segments) > 4 else ''}); repetitions {metrics.repetitions}; "
          f"figures {len(report.figures)}")
    print(f"report ready {total:.2f} s after the end (read + cut + render; target {TARGET_S:g} s: "
          f"{'met' if total <= TARGET_S else 'NOT met'})")


if __name__ == "__main__":
    main()
