"""Robot profiles: a maintained URDF, the joints the CPG drives, their limits, the end-effector frame.

Each robot is one declarative `RobotProfile` in the `ROBOTS` registry; `load_robot(name)` turns it
into a `Robot` with a Pinocchio model. Adding an arm means adding one profile (see the panda entry:
a URDF resolver, joint names, an end-effector frame, limits, a rest posture, a tool orientation).

Limits are the CPG's (the paper's for the iiwa), not the URDF's: pybullet's iiwa URDF allows
+-175 deg on q7 and 10 rad/s on every joint, the paper +-170 deg and 40 deg/s.
"""

from __future__ import annotations

import importlib.metadata
import os
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pinocchio as pin

from cpg import Gains, JointLimits


def _pybullet_data_file(relative: str) -> str:
    """Path of a file shipped in the pybullet wheel's `pybullet_data` folder."""
    import pybullet_data

    path = os.path.join(pybullet_data.getDataPath(), relative)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"pybullet_data has no {relative!r} (looked at {path}); is pybullet installed?")
    return path


def _example_robot_data_file(relative: str) -> str:
    """Path of a file under example-robot-data's `robots/` folder (the wheel has no Python loader)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise FileNotFoundError("example-robot-data is not installed (pip install example-robot-data)") from exc
    path = str(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{relative}"))
    if not os.path.isfile(path):
        raise FileNotFoundError(f"example-robot-data has no robots/{relative} (looked at {path})")
    return path


@dataclass(frozen=True)
class RobotProfile:
    """A declarative description of one arm.

    Attributes:
        name: registry key.
        description: one line for listings.
        urdf: callable returning the URDF path (resolved through the installed package, never a machine path).
        joint_names: the joints the CPG drives, base to tip; every other URDF joint is locked at 0.
        ee_frame: the Pinocchio frame whose position is the end effector.
        lower_deg, upper_deg: CPG position limits (deg), strict.
        max_velocity_deg: CPG speed limits (deg/s), strict.
        rest_posture_deg: the posture the redundancy resolution pulls toward (deg).
        tool_rpy_deg: default constant tool orientation (roll, pitch, yaw in deg, world frame).
        gains: default CPG gains (keywords of `cpg.Gains`).
    """

    name: str
    description: str
    urdf: Callable[[], str]
    joint_names: tuple[str, ...]
    ee_frame: str
    lower_deg: tuple[float, ...]
    upper_deg: tuple[float, ...]
    max_velocity_deg: tuple[float, ...]
    rest_posture_deg: tuple[float, ...]
    tool_rpy_deg: tuple[float, float, float]
    gains: dict = field(default_factory=lambda: {"B": 15.0, "K": 10.0, "D": 25.0, "gamma": 10.0})


ROBOTS: dict[str, RobotProfile] = {
    # KUKA LBR iiwa: the URDF bundled with pybullet; limits are the paper's (scenarios.md, A).
    "iiwa": RobotProfile(
        name="iiwa",
        description="KUKA LBR iiwa (pybullet_data/kuka_iiwa/model.urdf), the paper's rehabilitation arm",
        urdf=lambda: _pybullet_data_file("kuka_iiwa/model.urdf"),
        joint_names=tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8)),
        ee_frame="lbr_iiwa_link_7",
        lower_deg=(-170, -120, -170, -120, -170, -120, -170),
        upper_deg=(170, 120, 170, 120, 170, 120, 170),
        max_velocity_deg=(40,) * 7,
        rest_posture_deg=(0, 40, 0, -80, 0, 60, 0),
        tool_rpy_deg=(180, 0, 180),  # flange pointing straight down
    ),
    # Franka Emika Panda from example-robot-data; limits are the URDF's shrunk by 5 deg (ours).
    "panda": RobotProfile(
        name="panda",
        description="Franka Emika Panda (example-robot-data panda_description), fingers locked",
        urdf=lambda: _example_robot_data_file("panda_description/urdf/panda.urdf"),
        joint_names=tuple(f"panda_joint{i}" for i in range(1, 8)),
        ee_frame="panda_hand_tcp",
        lower_deg=(-161, -96, -161, -171, -161, 4, -161),
        upper_deg=(161, 96, 161, -9, 161, 210, 161),
        max_velocity_deg=(40,) * 7,
        rest_posture_deg=(0, -45, 0, -135, 0, 90, 45),
        tool_rpy_deg=(180, 0, 0),
    ),
}


class Robot:
    """A loaded robot: Pinocchio model reduced to the CPG's joints, limits, gains, kinematics.

    Attributes:
        name, description, urdf_path, ee_frame: as in the profile.
        joint_names: list[str], the n driven joints in CPG order.
        model: pinocchio.Model with exactly those n joints (nq = nv = n).
        limits: cpg.JointLimits (rad, rad/s), the CPG's limits.
        gains: cpg.Gains, the default CPG gains.
        rest_posture: (n,) rad. tool_rotation: (3, 3) default constant tool orientation.

    Kinematics methods are safe to call from several threads (each thread gets its own
    pinocchio.Data).
    """

    def __init__(self, profile: RobotProfile):
        self.profile = profile
        self.name = profile.name
        self.description = profile.description
        self.urdf_path: str = profile.urdf()
        full = pin.buildModelFromUrdf(self.urdf_path)
        names = [full.names[i] for i in range(1, full.njoints)]
        missing = [j for j in profile.joint_names if j not in names]
        if missing:
            raise ValueError(f"robot {profile.name!r}: URDF {self.urdf_path} has no joint(s) {missing}; it has {names}")
        locked = [full.getJointId(j) for j in names if j not in profile.joint_names]
        self.model: pin.Model = (
            pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        )
        self.joint_names: list[str] = [self.model.names[i] for i in range(1, self.model.njoints)]
        if self.joint_names != list(profile.joint_names) or self.model.nq != len(profile.joint_names):
            raise ValueError(
                f"robot {profile.name!r}: model joints {self.joint_names} do not match the profile's "
                f"{list(profile.joint_names)} (only 1-DoF joints are supported)"
            )
        if not self.model.existFrame(profile.ee_frame):
            raise ValueError(f"robot {profile.name!r}: URDF has no frame {profile.ee_frame!r}")
        self.ee_frame: str = profile.ee_frame
        self._ee_id = self.model.getFrameId(profile.ee_frame)
        self.limits = JointLimits(
            lower=np.radians(profile.lower_deg),
            upper=np.radians(profile.upper_deg),
            max_velocity=np.radians(profile.max_velocity_deg),
        )
        self.gains = Gains(**profile.gains)
        self.rest_posture = np.radians(np.asarray(profile.rest_posture_deg, dtype=np.float64))
        self.tool_rotation = pin.rpy.rpyToMatrix(*np.radians(profile.tool_rpy_deg))
        self._local = threading.local()

    @property
    def n(self) -> int:
        """Number of driven joints."""
        return self.model.nq

    @property
    def data(self) -> pin.Data:
        """This thread's pinocchio.Data for `model`."""
        d = getattr(self._local, "data", None)
        if d is None:
            d = self._local.data = self.model.createData()
        return d

    def _joint_vector(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n,):
            raise ValueError(f"robot {self.name!r}: expected q of shape ({self.n},) rad, got {q.shape}")
        return q

    def ee_pose(self, q) -> pin.SE3:
        """End-effector pose (world frame) at joint positions q (n,) rad."""
        d = self.data
        pin.framesForwardKinematics(self.model, d, self._joint_vector(q))
        return pin.SE3(d.oMf[self._ee_id])

    def forward_kinematics(self, q) -> np.ndarray:
        """End-effector position (3,) in m at joint positions q (n,) rad."""
        d = self.data
        pin.forwardKinematics(self.model, d, self._joint_vector(q))
        return pin.updateFramePlacement(self.model, d, self._ee_id).translation.copy()

    def forward_kinematics_many(self, qs) -> np.ndarray:
        """End-effector positions (N, 3) m for joint positions qs (N, n) rad."""
        qs = np.asarray(qs, dtype=np.float64)
        out = np.empty((qs.shape[0], 3))
        model, d, fid = self.model, self.data, self._ee_id
        for k in range(qs.shape[0]):
            pin.forwardKinematics(model, d, qs[k])
            out[k] = pin.updateFramePlacement(model, d, fid).translation
        return out

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, joints={self.n}, ee_frame={self.ee_frame!r})"


def load_robot(name: str) -> Robot:
    """Load the robot registered as `name` in `ROBOTS`.

    Raises:
        KeyError: unknown name; the message lists the valid names.
    """
    try:
        profile = ROBOTS[name]
    except KeyError:
        raise KeyError(f"unknown robot {name!r}; valid robots: {', '.join(sorted(ROBOTS))}") from None
    return Robot(profile)
