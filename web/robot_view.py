"""A URDF robot in the viser scene, moved by setting one rotation per joint.

viser's `ViserUrdf.update_cfg` recomputes every link transform through yourdfpy's scene graph and
converts each to a quaternion (about 1.8 ms per update for the iiwa here). This view keeps one scene
frame per joint, nested like the kinematic tree, and moves a revolute joint by writing
`origin_quaternion * axis_angle(axis, q)` into its frame: about 0.35 ms per update, which keeps
the page at its update rate on a loaded 2-core machine.

Conventions: positions in m, joint positions in rad (m for prismatic joints), quaternions wxyz.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import viser
import viser.transforms as tf


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions a, b of shape (..., 4), wxyz."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def axis_angle_quaternion(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) wxyz of rotations by `angles` (n,) rad about unit `axes` (n, 3)."""
    half = 0.5 * np.asarray(angles, dtype=np.float64)
    return np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * axes], axis=1)


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str               # revolute | continuous | prismatic | fixed | ...
    parent: str             # parent link
    child: str              # child link
    origin_wxyz: np.ndarray  # (4,)
    origin_xyz: np.ndarray   # (3,), m
    axis: np.ndarray         # (3,), unit, in the joint frame
    mimic: tuple[str, float, float] | None  # (joint copied, multiplier, offset)


class UrdfRobotView:
    """Draw the robot of `urdf_path` under the scene node `root` and move its joints.

    Args:
        server: the viser server (scene shared by all clients).
        urdf_path: URDF file; mesh paths are resolved relative to it.
        root: scene node name of the robot base.
        color: one RGB colour (0-1) for every visual mesh.

    Attributes:
        joint_names: every movable joint of the URDF, parents first (the order `set_joints` and
            `link_transforms` use).
    """

    def __init__(self, server: viser.ViserServer, urdf_path: str | Path, *, root: str = "/robot",
                 color: tuple[float, float, float] = (0.86, 0.86, 0.88)) -> None:
        import yourdfpy

        urdf_path = Path(urdf_path)
        self._urdf = yourdfpy.URDF.load(
            urdf_path, build_scene_graph=True, load_meshes=True,
            filename_handler=partial(yourdfpy.filename_handler_magic, dir=urdf_path.parent))
        self._server = server
        joints = []
        for joint in self._urdf.robot.joints:
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=np.float64)
            axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None else np.asarray(joint.axis, dtype=np.float64)
            mimic = None if joint.mimic is None else (
                joint.mimic.joint, float(joint.mimic.multiplier or 1.0), float(joint.mimic.offset or 0.0))
            joints.append(_Joint(name=joint.name, kind=joint.type, parent=joint.parent,
                                 child=joint.child, origin_wxyz=tf.SO3.from_matrix(origin[:3, :3]).wxyz,
                                 origin_xyz=origin[:3, 3].copy(), axis=axis / np.linalg.norm(axis),
                                 mimic=mimic))
        # parents before children (URDF files may list joints in any order)
        ordered, placed, pending = [], {self._urdf.base_link}, list(joints)
        while pending:
            ready = [j for j in pending if j.parent in placed]
            if not ready:
                raise ValueError(f"URDF {urdf_path}: joints {[j.name for j in pending]} do not "
                                 f"connect to the base link {self._urdf.base_link!r}")
            for joint in ready:
                ordered.append(joint)
                placed.add(joint.child)
                pending.remove(joint)
        joints = ordered
        self._joints = joints
        # scene node name of each link: the chain of links from the base, under `root`
        parent_of = {j.child: j.parent for j in joints}
        self._node: dict[str, str] = {}

        def node(link: str) -> str:
            if link not in self._node:
                self._node[link] = root if link not in parent_of else f"{node(parent_of[link])}/{link}"
            return self._node[link]

        server.scene.add_frame(root, show_axes=False)
        self._frames = []
        for joint in joints:
            self._frames.append(server.scene.add_frame(
                node(joint.child), show_axes=False, wxyz=joint.origin_wxyz, position=joint.origin_xyz))
        scene = self._urdf.scene
        for geometry_name, mesh in scene.geometry.items():
            link = scene.graph.transforms.parents[geometry_name]
            mesh = mesh.copy()
            mesh.apply_transform(self._urdf.get_transform(geometry_name, link))
            server.scene.add_mesh_simple(f"{node(link)}/{geometry_name}", mesh.vertices, mesh.faces,
                                         color=color)
        moving = [i for i, j in enumerate(joints) if j.kind not in ("fixed", "floating", "planar")]
        self.joint_names = [joints[i].name for i in moving]
        self._moving = np.array(moving, dtype=int)
        self._rotating = np.array([joints[i].kind in ("revolute", "continuous") for i in moving])
        self._axes = np.stack([joints[i].axis for i in moving]) if moving else np.zeros((0, 3))
        self._origin_wxyz = (np.stack([joints[i].origin_wxyz for i in moving]) if moving
                             else np.zeros((0, 4)))
        # mimic joints (e.g. a gripper's second finger) follow another joint: q_k = m q_j + c
        self._mimic = [(k, self.joint_names.index(joints[i].mimic[0]), *joints[i].mimic[1:])
                       for k, i in enumerate(moving)
                       if joints[i].mimic is not None and joints[i].mimic[0] in self.joint_names]

    def _with_mimic(self, q: np.ndarray) -> np.ndarray:
        q = np.array(q, dtype=np.float64)
        if q.shape != (self._moving.size,):
            raise ValueError(f"expected {self._moving.size} joint values ({self.joint_names}), "
                             f"got shape {q.shape}")
        for k, source, multiplier, offset in self._mimic:
            q[k] = multiplier * q[source] + offset
        return q

    def set_joints(self, q: np.ndarray) -> None:
        """Move every movable joint: q has shape (len(joint_names),), rad (m for prismatic).

        A mimic joint's entry is ignored: it follows the joint it mimics.
        """
        q = self._with_mimic(q)
        wxyz = quaternion_multiply(self._origin_wxyz,
                                   axis_angle_quaternion(self._axes, np.where(self._rotating, q, 0.0)))
        for k, index in enumerate(self._moving):
            frame = self._frames[index]
            if self._rotating[k]:
                frame.wxyz = wxyz[k]
            else:  # prismatic: slide along the axis, expressed in the parent frame
                joint = self._joints[index]
                frame.position = joint.origin_xyz + tf.SO3(joint.origin_wxyz).apply(joint.axis * q[k])

    def link_transforms(self) -> dict[str, np.ndarray]:
        """Pose (4x4, robot base frame) of every link, composed from the poses now set on the
        scene frames, i.e. what the page draws (for checking against `reference_transforms`)."""
        poses: dict[str, np.ndarray] = {self._urdf.base_link: np.eye(4)}
        for joint, frame in zip(self._joints, self._frames):
            local = np.eye(4)
            local[:3, :3] = tf.SO3(np.asarray(frame.wxyz, dtype=np.float64)).as_matrix()
            local[:3, 3] = np.asarray(frame.position, dtype=np.float64)
            poses[joint.child] = poses[joint.parent] @ local
        return poses

    def reference_transforms(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """Pose (4x4, base frame) of every link computed by yourdfpy (the URDF library) at q."""
        value = dict(zip(self.joint_names, np.asarray(q, dtype=np.float64).tolist()))
        self._urdf.update_cfg({name: value[name] for name in self._urdf.actuated_joint_names})
        return {j.child: self._urdf.get_transform(j.child, self._urdf.base_link) for j in self._joints}
