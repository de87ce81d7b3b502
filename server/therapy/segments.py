"""The exercises of a session's recording: each set of one periodic motion at one period, named
in plain words, with its designed path when known (what a report measures, one per exercise).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from server.storage.therapy import PatientStore

if TYPE_CHECKING:
    from motions.library import Library
    from server.therapy.report import ExerciseSegment, Recording


def exercise_segments(rec: Recording, patients: PatientStore,
                      library: Library) -> list[ExerciseSegment]:
    """The exercises of a recording: each run of samples of one periodic motion at one
    period (a set; holds, rests and postures left out), named in plain words, with the
    designed path when known (`describe_motion`)."""
    from server.therapy.report import ExerciseSegment

    motion = rec.motion
    periodic = np.isfinite(rec.period)
    runs: list[tuple[int, int]] = []           # [k, j] of samples of one motion and period
    k, N = 0, len(rec)
    while k < N:
        j = k
        while j + 1 < N and motion[j + 1] == motion[k] and periodic[j + 1] == periodic[k] \
                and (not periodic[k] or rec.period[j + 1] == rec.period[k]):
            j += 1
        runs.append((k, j))
        k = j + 1
    merged: list[tuple[int, int, int]] = []    # [k, j] and the interruptions inside
    for k, j in runs:
        if not periodic[k]:
            continue
        if merged:
            pk, pj, pn = merged[-1]
            # the same set, interrupted by a stop or a restart (only holds between, no
            # rest of the program): one exercise, its repetitions counted across the stop
            if motion[pk] == motion[k] and rec.period[pk] == rec.period[k] \
                    and all(m == "hold" for m in motion[pj + 1:k]):
                merged[-1] = (pk, j, pn + 1)
                continue
        merged.append((k, j, 0))
    segments = []
    for k, j, interruptions in merged:
        # from the sample before the first of the set: the phase the CPG travels while it
        # joins the motion counts, as the runtime counts a set's repetitions
        t0, t1 = float(rec.t[max(k - 1, 0)]), float(rec.t[j])
        if j > k and t1 > t0:
            period = float(np.median(rec.period[k:j + 1][periodic[k:j + 1]]))
            name, path = describe_motion(str(motion[k]), period, patients, library)
            duration = t1 - t0
            segments.append(ExerciseSegment(name=name, t_start=t0, t_end=t1, desired_path=path,
                                            settle_s=min(period, 0.5 * duration),
                                            interruptions=interruptions))
    return segments


def describe_motion(name: str, period: float, patients: PatientStore,
                    library: Library) -> tuple[str, np.ndarray | None]:
    """(name and description, designed end-effector path (M, 3) m at `period` s or None): a
    patient's saved exercise first, then the motion library."""
    saved = patients.exercise_named(name)
    if saved is not None and saved.path:
        return f"{name}: {saved.description}", np.asarray(saved.path, dtype=np.float64)
    if name in library:
        entry = library.get(name)
        try:
            return f"{name}: {entry.description}", entry.task_path(period)
        except Exception:  # noqa: BLE001 - the reference is the target then
            return f"{name}: {entry.description}", None
    return name, None


__all__ = ["describe_motion", "exercise_segments"]
