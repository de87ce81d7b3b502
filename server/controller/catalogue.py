"""The motion catalogue: the motions every client can play and the bounds every check uses.

It holds the library's motions (T_min recomputed from the bounds in force, never trusted from
the library), the motions added while the service runs (exercises), every bound set by id (0:
the robot's, then +1 per change) and the `Validator` that checks requests against them. The
runtime process keeps its own copy; `add` and `use_limits` update the supervisor's, which a
restarted runtime is built from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from server.records import MotionInfo
from server.runtime.commands import MotionData
from server.limits import check_limits
from server.validation import CommandError, LibraryMotion, Validator

if TYPE_CHECKING:
    from cpg import FourierMotion, JointLimits
    from motions.library import Library
    from motions.robots import Robot
    from server.runtime.supervisor import RuntimeSupervisor
    from server.therapy.recovery import SavedMotion

__all__ = ["MotionCatalogue"]


class MotionCatalogue:
    """The motions (name -> `LibraryMotion`, in id order) and the bounds in force.

    Args:
        robot: the loaded robot (its limits are the widest bounds, its joint names name them).
        library: the motion library; empty is refused (ValueError).
        max_period, max_gamma: the largest period (s) and gamma a client may set.
    """

    def __init__(self, robot: Robot, library: Library, *, max_period: float,
                 max_gamma: float) -> None:
        self.robot = robot
        self.robot_limits: JointLimits = robot.limits
        self.limits: JointLimits = robot.limits
        self.limits_id = 0
        self.motions: dict[str, LibraryMotion] = {}
        for index, name in enumerate(library.names):
            entry = library.get(name)
            periodic = entry.kind == "periodic"
            # never trust the stored T_min: recompute it from the motion and our limits
            self.motions[name] = LibraryMotion(
                id=index, name=name, kind=entry.kind,
                nominal_period=float(entry.nominal_period) if periodic else None,
                t_min=float(entry.motion.t_min(self.limits)) if periodic else 0.0,
                description=entry.description, motion=entry.motion)
        #: the names in id order (what crosses to the runtime is the index)
        self.names = list(self.motions)
        #: the motions added while the service ran, in id order after the library's
        self.added: list[MotionData] = []
        #: every bound set by id (0: the robot's), to follow the runtime's after a fault
        self.limits_by_id: dict[int, JointLimits] = {0: self.limits}
        self.validator = Validator(self.motions, self.limits, max_period=max_period,
                                   max_gamma=max_gamma)

    def motion_list(self) -> list[MotionInfo]:
        """Every motion as clients see it (GET /api/motions)."""
        return [MotionInfo(name=m.name, kind=m.kind, nominal_period=m.nominal_period,
                           t_min=m.t_min, description=m.description)
                for m in self.motions.values()]

    def new_motion(self, motion: FourierMotion, description: str,
                   owner: int | None) -> LibraryMotion:
        """`motion` as the next motion, checked (not added yet): 409 when its name is taken, 422
        when it does not fit the bounds in force (naming the joint, the time and the value)."""
        if motion.name in self.motions:
            raise CommandError(409, f"a motion named {motion.name!r} exists already; "
                                    "choose another name", {"key": "name"})
        if motion.n != self.limits.n:
            raise CommandError(422, f"motion {motion.name!r} has {motion.n} joints; the "
                                    f"robot has {self.limits.n}", {"key": "motion"})
        info = LibraryMotion(id=len(self.names), name=motion.name, kind="periodic",
                             nominal_period=float(motion.period),
                             t_min=float(motion.t_min(self.limits)),
                             description=description, motion=motion, owner=owner)
        self.validator.resolve_period(info, None)
        return info

    def add(self, info: LibraryMotion, data: MotionData,
            supervisor: RuntimeSupervisor | None) -> None:
        """Add `info` (the runtime has it as `data` already) and tell `supervisor`."""
        self.motions[info.name] = info
        self.names.append(info.name)
        self.added.append(data)
        self.publish_motions(supervisor)

    def restore(self, saved: Iterable[SavedMotion]) -> None:
        """Add the motions a crash-interrupted session had added (those not known already);
        their T_min follows at the next `use_limits`, the supervisor's copy at
        `publish_motions`."""
        for one in saved:
            data = MotionData(name=one.name, offset=tuple(one.offset),
                              cos=tuple(map(tuple, one.cos)), sin=tuple(map(tuple, one.sin)),
                              period=one.period)
            if one.name in self.motions:
                continue
            motion = data.build()
            self.motions[one.name] = LibraryMotion(
                id=len(self.names), name=one.name, kind="periodic",
                nominal_period=float(motion.period), t_min=0.0, description=one.description,
                motion=motion, owner=one.owner)
            self.names.append(one.name)
            self.added.append(data)

    def publish_motions(self, supervisor: RuntimeSupervisor | None) -> None:
        """Give `supervisor` the names and the added motions a restarted runtime needs."""
        if supervisor is not None:
            supervisor.motion_names = tuple(self.names)
            supervisor.added_motions = tuple(self.added)

    def check_limits(self, lower: object, upper: object, max_velocity: object) -> JointLimits:
        """(lower, upper, max_velocity) checked against the robot's (`server.limits`)."""
        return check_limits(self.robot_limits, list(self.robot.joint_names), lower, upper,
                            max_velocity)

    def next_limits_id(self) -> int:
        return max(self.limits_by_id) + 1

    def use_limits(self, limits: JointLimits, limits_id: int,
                   supervisor: RuntimeSupervisor | None) -> None:
        """Checks from now on use `limits` (kept as set `limits_id`): T_min and feasibility are
        the patient's; `supervisor` restarts a runtime with them."""
        self.limits_by_id[limits_id] = limits
        # the motions' T_min first, swapped in whole, then the id: a reader that sees the new
        # limits_id never sees an old T_min
        motions = {name: dataclasses.replace(info, t_min=float(info.motion.t_min(limits))
                                             if info.kind == "periodic" else 0.0)
                   for name, info in self.motions.items()}
        self.motions = self.validator.motions = motions
        self.limits = limits
        self.validator.limits = limits
        self.limits_id = limits_id
        if supervisor is not None:
            supervisor.limits = (limits_id, tuple(limits.lower.tolist()),
                                 tuple(limits.upper.tolist()),
                                 tuple(limits.max_velocity.tolist()))

    def as_lists(self) -> dict[str, list[float]]:
        """The bounds in force as JSON: {"lower", "upper" (rad), "max_velocity" (rad/s)}."""
        return self.limits.to_dict()
