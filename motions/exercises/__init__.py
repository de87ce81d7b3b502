"""Exercises designed live from a form: a shape and its size -> a periodic joint motion.

A therapist fills in a shape (circle, line, figure-eight), its size, centre and plane, and a
period; `build_exercise` turns it into a `cpg.FourierMotion` with the library's pipeline:
sample the task path over one period (`motions.paths`), solve a closed joint loop by IK with the
tool orientation held (`motions.ik.solve_loop`, the robot's default tool orientation, as the
library's circles), fit it with the fewest Fourier harmonics that keep the end effector within
the tolerance (`motions.fitting.fit_loop`), then check the fitted motion against the given
limits (the robot's, or a patient's narrower ones). What cannot be done is refused with an
`ExerciseRefused` naming, in cm and plain words, the part of the shape ("the circle's top, at
(60, 0, 57) cm") and the joint and limit; its fields carry the sample index and the xyz (m).

A build takes about 0.05 s (more on a loaded machine; `bench/bench_preview.py`), yet always runs
elsewhere: `build_in_worker` / `submit_build` run it in a separate process
(a lazily created one-worker `ProcessPoolExecutor`, spawn context), so neither a service's event
loop nor its real-time loop process ever builds; `start_worker` spawns and warms it up ahead of
the first request.

Modules: `spec` (the forms, their paths and planes, `describe`), `refusal` (`ExerciseRefused`),
`build` (`build_exercise`, `ExerciseBuild`), `worker` (the build worker process).
"""

from motions.exercises.build import ExerciseBuild, build_exercise
from motions.exercises.refusal import ExerciseRefused, RefusalReason
from motions.exercises.spec import (DEFAULT_SAMPLES, DEFAULT_TOLERANCE_MM, EXERCISE_SPEC, CircleExercise,
                                    Exercise, ExerciseSpec, FigureEightExercise, FigureEightPath, LineExercise,
                                    Plane, Vector3, describe, parse_exercise, plane_basis, task_path)
from motions.exercises.worker import build_in_worker, shutdown_worker, start_worker, submit_build, worker_pid

__all__ = [
    "DEFAULT_SAMPLES", "DEFAULT_TOLERANCE_MM", "EXERCISE_SPEC", "CircleExercise", "Exercise", "ExerciseBuild",
    "ExerciseRefused", "ExerciseSpec", "FigureEightExercise", "FigureEightPath", "LineExercise", "Plane",
    "RefusalReason", "Vector3", "build_exercise", "build_in_worker", "describe", "parse_exercise", "plane_basis",
    "shutdown_worker", "start_worker", "submit_build", "task_path", "worker_pid",
]
