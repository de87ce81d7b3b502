"""The arm a report measures: end-effector path and speed of a recording, by the robot's kinematics.

The measured joints mq (their end effector by the robot's forward kinematics, its speed
|J(mq) mdq| from the Pinocchio frame Jacobian); when any mq or mdq sample is missing (not
finite), the reference q, dq of the whole recording instead (and the report says so).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from server.therapy.report.recording import Recording

if TYPE_CHECKING:
    from motions.robots import Robot

#: which arm the measures describe
Source = Literal["measured", "reference"]


@dataclass(frozen=True)
class ArmTrace:
    """The arm the measures use, over some samples: t (N,) s, end effector (N, 3) m, speed (N,) m/s,
    joints (N, n) rad, and which arm that is."""

    t: np.ndarray
    points: np.ndarray
    speed: np.ndarray
    q: np.ndarray
    source: Source

    def select(self, keep: np.ndarray) -> "ArmTrace":
        """The samples where the (N,) bool mask `keep` is true."""
        return ArmTrace(self.t[keep], self.points[keep], self.speed[keep], self.q[keep], self.source)


def arm_trace(rec: Recording, robot: Robot) -> ArmTrace:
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
