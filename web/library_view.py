"""What the console shows of the motions: their desired paths, the tabs' motion list, the centre
marker and the paper's program, and which previous path stays on screen after a switch.

`LibraryView(controller)` reads the controller's library once (its entries' task paths) and, for a
motion added while the service runs (a saved exercise), the end effector of its joint motion;
paths are cached by motion name (the geometric path does not depend on the period). Positions
are in the robot base frame, in m; periods and T_min in s.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from motions.paper import REHAB_STEPS
from web import words

if TYPE_CHECKING:
    from cpg import Motion
    from motions.robots import Robot
    from server.controller import Controller
    from server.records import MotionInfo as ListedMotion
    from web.state_view import StateView

log = logging.getLogger(__name__)

#: The previous desired path stays on screen after a switch for at least one cycle of the new
#: motion, longer while the controller does not report convergence, at most 3 cycles.
PREVIOUS_PATH_MIN_CYCLES = 1.0
PREVIOUS_PATH_MAX_CYCLES = 3.0
#: Length of a "cycle" for a posture, s (how long the previous path stays after going to rest).
POSTURE_CYCLE_S = 10.0
#: Points of a drawn desired path.
PATH_POINTS = 200


@dataclass(frozen=True)
class MotionInfo:
    """What the controls need to know about one motion. Times in s, length in m."""

    name: str
    periodic: bool
    t_min: float
    nominal_period: float | None
    path_m: float = 0.0


class ProgramStep(TypedDict):
    """One entry of a timeline program, as `Controller.start_program` takes it: t (s from the
    start), the motion's name, the period (s, None for a posture)."""

    t: float
    motion: str
    period: float | None


def paper_rehabilitation_program(horizontal: str, vertical: str, centre: str) -> list[ProgramStep]:
    """The paper's rehabilitation timeline (`motions.paper.REHAB_STEPS`) as program entries,
    with this library's names for its horizontal and vertical circles and its centre posture."""
    names = {"horizontal_circle": horizontal, "vertical_circle": vertical, "centre": centre}
    return [{"t": step.t, "motion": names[step.motion], "period": step.period}
            for step in REHAB_STEPS]


def motion_key(listed: Sequence[ListedMotion]) -> tuple[tuple[str, float], ...]:
    """What the tabs' motion lists depend on: each motion's name and T_min, in order (the bounds
    change T_min; the controller updates one motion after the other)."""
    return tuple((m.name, float(m.t_min)) for m in listed)


class LibraryView:
    """The library's motions and the ones added later, as the console draws and lists them.

    Only the console thread (and `Console.start`, before it runs) calls it: the paths are cached
    without a lock, and the robot model that draws an added motion is this object's own
    (Pinocchio data is not shared between threads).
    """

    def __init__(self, controller: Controller) -> None:
        self._controller = controller
        library = controller.library
        self._entries = {name: library.get(name) for name in library.names}
        self._paths: dict[str, np.ndarray] = {}
        self._fk_robot: Robot | None = None
        #: `motion_key` of the list `motion_infos` last made
        self.key: tuple[tuple[str, float], ...] | None = None

    def centre_position(self) -> np.ndarray | None:
        """End-effector position (3,) m of the library's first constant posture, if any."""
        for entry in self._entries.values():
            if entry.kind == "posture":
                return np.asarray(entry.task_path(count=1), dtype=np.float64).reshape(-1, 3)[0]
        return None

    def program(self) -> list[ProgramStep]:
        """The paper's rehabilitation timeline with this library's motion names."""
        names = list(self._entries)
        periodic = [n for n in names if self._entries[n].kind == "periodic"]
        postures = [n for n in names if self._entries[n].kind == "posture"]
        horizontal = next((n for n in periodic if "horizontal" in n),
                          periodic[0] if periodic else names[0])
        vertical = next((n for n in periodic if "vertical" in n), horizontal)
        centre = postures[0] if postures else horizontal
        return paper_rehabilitation_program(horizontal, vertical, centre)

    def task_path(self, motion: str, period: float | None) -> np.ndarray | None:
        """The desired end-effector path (200, 3) m of a periodic motion, None for a posture:
        a library motion's task path, or for a motion added later (an exercise) the end
        effector of its joint motion over one period."""
        if motion in self._paths:  # the geometric path does not depend on the period
            return self._paths[motion]
        entry = self._entries.get(motion)
        if entry is not None:
            if entry.kind != "periodic":
                return None
            path = np.asarray(entry.task_path(period=period, count=PATH_POINTS), dtype=np.float64)
        else:
            info = self._controller.motions.get(motion)
            if info is None or info.kind != "periodic":
                return None
            path = self._joint_motion_path(info.motion)
        self._paths[motion] = path
        return path

    def _joint_motion_path(self, motion: Motion, count: int = PATH_POINTS) -> np.ndarray:
        """End-effector points (count, 3) m of a `cpg.FourierMotion` over one period, from this
        object's own robot model."""
        if self._fk_robot is None:
            from motions.robots import load_robot

            self._fk_robot = load_robot(self._controller.robot.name)
        _, q, _ = motion.sample(None, count)
        return np.asarray(self._fk_robot.forward_kinematics_many(q), dtype=np.float64)

    def motion_infos(self, listed: Sequence[ListedMotion] | None = None) -> list[MotionInfo]:
        """Every motion the controller plays now (`listed`, default `controller.motion_list()`),
        in its order, with T_min under the bounds in force and the length of its path (m)."""
        out = []
        listed = self._controller.motion_list() if listed is None else listed
        for m in listed:
            periodic = m.kind == "periodic"
            path = self.task_path(m.name, None) if periodic else None
            out.append(MotionInfo(name=m.name, periodic=periodic,
                                  t_min=float(m.t_min) if periodic else 0.0,
                                  nominal_period=float(m.nominal_period) if periodic else None,
                                  path_m=words.path_length_m(path) if path is not None else 0.0))
        self.key = motion_key(listed)
        return out


class PathSwitch:
    """Which previous desired path stays on screen after the motion changes (see the
    PREVIOUS_PATH_* constants): the console thread tells it each state it shows."""

    def __init__(self) -> None:
        self._shown: str | None = None
        self._previous: str | None = None
        self._switched_at = 0.0

    def previous(self, view: StateView, now: float) -> str | None:
        """The motion whose path still shows beside `view.motion`'s, or None (`now`: monotonic s)."""
        if view.motion != self._shown:
            self._previous, self._shown = self._shown, view.motion
            self._switched_at = now
            log.debug("console: path switch %s -> %s", self._previous, view.motion)
        if self._previous is None or self._previous == view.motion:
            return None
        cycle = view.period or POSTURE_CYCLE_S
        age = now - self._switched_at
        settled = bool(view.converged) and age > PREVIOUS_PATH_MIN_CYCLES * cycle
        if age < PREVIOUS_PATH_MAX_CYCLES * cycle and not settled:
            return self._previous
        log.debug("console: previous path %s gone after %.2f s (settled %s)", self._previous, age,
                  settled)
        self._previous = None
        return None
