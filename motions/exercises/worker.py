"""The build worker: `build_exercise` in a separate process (a lazily created one-worker
`ProcessPoolExecutor`, spawn context), so neither a service's event loop nor its real-time loop
process ever builds; `start_worker` spawns and warms it up ahead of the first request.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from cpg import JointLimits
from motions.exercises.build import ExerciseBuild, _robot, build_exercise
from motions.exercises.spec import Exercise

_POOL: ProcessPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _exit_with_parent(parent: int) -> None:
    """Worker thread: end the worker when the process that started it is gone (killed)."""
    import time

    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(0)


def _worker_init(robots: tuple[str, ...], parent: int) -> None:
    # `parent` comes from the process that made the pool: it may be gone before this runs
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    from motions import fitting, ik  # noqa: F401 - the build's modules (SciPy's LAPACK: 0.3 s)

    for name in robots:  # import Pinocchio, load the model, solve once: the first build pays nothing of it
        robot = _robot(name)
        rest = robot.ee_pose(robot.rest_posture)
        ik.solve_pose(robot, rest.translation, rest.rotation)


def _worker_ready() -> bool:
    return True


def _pool(robots: tuple[str, ...] = ("iiwa",)) -> ProcessPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_worker_init,
                                        initargs=(robots, os.getpid()))
        return _POOL


def start_worker(robots: tuple[str, ...] = ("iiwa",), timeout: float = 120.0) -> None:
    """Spawn the build worker now and wait until it has loaded `robots` (call once at service start)."""
    _pool(robots).submit(_worker_ready).result(timeout)


def worker_pid(timeout: float = 120.0) -> int:
    """The build worker's process id (starting the worker if none runs)."""
    return int(_pool().submit(os.getpid).result(timeout))


def submit_build(spec: Exercise | dict, limits: JointLimits | None = None) -> Future[ExerciseBuild]:
    """Start `build_exercise(spec, limits)` in the worker process; a Future of an ExerciseBuild.

    From asyncio: `await asyncio.wrap_future(submit_build(spec, limits))`. The future raises what
    the build raises (ExerciseRefused with its fields). A worker that died is replaced on the next call.
    """
    global _POOL
    try:
        return _pool().submit(build_exercise, spec, limits)
    except BrokenProcessPool:
        with _POOL_LOCK:
            _POOL = None
        return _pool().submit(build_exercise, spec, limits)


def build_in_worker(spec: Exercise | dict, limits: JointLimits | None = None,
                    timeout: float | None = 120.0) -> ExerciseBuild:
    """`build_exercise` in the worker process (blocking): same result, same refusals.

    A worker that died (before or during the build) is replaced and the build tried once more.

    Raises:
        ExerciseRefused: as build_exercise. TimeoutError: no result within `timeout` s.
        concurrent.futures.process.BrokenProcessPool: the worker died twice on this build.
    """
    global _POOL
    for attempt in (1, 2):
        future = submit_build(spec, limits)
        try:
            return future.result(timeout)
        except BrokenProcessPool:
            with _POOL_LOCK:
                _POOL = None
            if attempt == 2:
                raise
    raise AssertionError("unreachable")


def shutdown_worker() -> None:
    """Stop the worker process (a later build starts a new one)."""
    global _POOL
    with _POOL_LOCK:
        pool, _POOL = _POOL, None
    if pool is not None:
        pool.shutdown(wait=True, cancel_futures=True)
