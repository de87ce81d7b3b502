"""A URDF robot in the viser scene, drawn and moved from Pinocchio's models.

Pinocchio parses the URDF once (`pin.buildModelsFromUrdf`): the kinematic `Model` and the visual
`GeometryModel`, whose objects carry the meshes (loaded by coal, scale applied), the joint each
is fixed to and their placement in that joint's frame. The scene mirrors Pinocchio's joint tree:
one scene frame per joint, nested like the tree, with each visual mesh under its joint's frame at
its fixed placement. `set_joints(q)` runs `pin.forwardKinematics` and writes each joint's local
placement (`Data.liMi`) into its frame, and only the part that moves: the rotation of a revolute
joint, the position of a prismatic one. That is one small message per degree of freedom (7 for
the iiwa, about 0.3 ms per update here); writing every mesh's world pose
(`updateGeometryPlacements`' `oMg`, position and rotation) sends twice as many (see
bench/bench_console.py). `reference_poses(q)` gives those world poses from
`updateGeometryPlacements`, and `drawn_poses()` composes the poses the scene was sent, so tests
check one against the other.

Conventions: positions in m, joint positions in rad (m for prismatic joints), quaternions wxyz,
poses as 4x4 homogeneous matrices in the robot base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import viser

#: Random postures tried at start-up to find which part of each joint's local placement moves.
_PROBES = 3


def rotation_to_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) wxyz of a rotation matrix (3, 3)."""
    x, y, z, w = pin.Quaternion(np.asarray(rotation, dtype=np.float64)).coeffs()
    return np.array([w, x, y, z])


def wxyz_to_rotation(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a unit quaternion (4,) wxyz."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64)
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


def pose_matrix(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    """4x4 homogeneous matrix of a rotation (4,) wxyz and a translation (3,) m."""
    pose = np.eye(4)
    pose[:3, :3] = wxyz_to_rotation(wxyz)
    pose[:3, 3] = np.asarray(position, dtype=np.float64)
    return pose


def package_dirs_for(urdf_path: Path) -> list[str]:
    """Folders where a `package://NAME/...` mesh of this URDF may live: every folder above it.

    A URDF inside `.../share/NAME/...` (ROS, example-robot-data) names its meshes
    `package://NAME/...`, which Pinocchio looks up as `DIR/NAME/...` for each DIR given.
    """
    return [str(parent) for parent in urdf_path.resolve().parents]


def geometry_mesh(geometry: object) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) m, faces (F, 3) int) of a coal collision geometry, in its own frame.

    Meshes (coal BVH models, scale already applied by Pinocchio's loader) are read as they are;
    boxes, spheres and cylinders (axis z, as in URDF) are triangulated.
    """
    import coal

    if isinstance(geometry, coal.BVHModelBase):
        vertices = np.asarray(geometry.vertices(), dtype=np.float64).reshape(-1, 3)
        faces = np.array([(t[0], t[1], t[2]) for t in map(geometry.tri_indices, range(geometry.num_tris))],
                         dtype=np.uint32).reshape(-1, 3)
        return vertices, faces
    import trimesh.creation

    if isinstance(geometry, coal.Box):
        mesh = trimesh.creation.box(extents=2.0 * np.asarray(geometry.halfSide))
    elif isinstance(geometry, coal.Sphere):
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=geometry.radius)
    elif isinstance(geometry, coal.Cylinder):
        mesh = trimesh.creation.cylinder(radius=geometry.radius, height=2.0 * geometry.halfLength)
    else:
        raise ValueError(f"cannot draw a visual geometry of type {type(geometry).__name__} "
                         f"(meshes, boxes, spheres and cylinders are drawn)")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.uint32)


@dataclass(frozen=True)
class _MovingJoint:
    """A joint whose frame is written on every update; which parts of its pose move."""

    joint_id: int      # Pinocchio joint index (1..njoints-1)
    frame: int         # index in UrdfRobotView._frames
    rotates: bool      # its local rotation depends on q
    translates: bool   # its local position depends on q


class UrdfRobotView:
    """Draw the robot of `urdf_path` under the scene node `root` and move its joints.

    Args:
        server: the viser server (scene shared by all clients).
        urdf_path: URDF file; relative mesh paths are resolved from its folder, `package://`
            ones from the folders above it (see `package_dirs_for`).
        root: scene node name of the robot base.
        color: one RGB colour (0-1) for every visual mesh.

    Attributes:
        joint_names: the URDF's independently movable joints in Pinocchio's order (the order of
            `set_joints`' q). A mimic joint is not among them: it follows the joint it mimics.
        geometry_names: the visual geometry objects drawn (Pinocchio names them LINK_k).
        geometry_links: link (URDF) of each drawn geometry object.
    """

    def __init__(self, server: viser.ViserServer, urdf_path: str | Path, *, root: str = "/robot",
                 color: tuple[float, float, float] = (0.86, 0.86, 0.88)) -> None:
        urdf_path = Path(urdf_path)
        self._server = server
        self._model, self._visual = pin.buildModelsFromUrdf(
            str(urdf_path), package_dirs=package_dirs_for(urdf_path),
            geometry_types=pin.GeometryType.VISUAL, mimic=True)
        model = self._model
        self._data = model.createData()
        self._geometry_data = pin.GeometryData(self._visual)
        several = [model.names[j] for j in range(1, model.njoints) if model.joints[j].nv > 1]
        if several:
            raise ValueError(f"URDF {urdf_path}: joints {several} have more than one degree of "
                             f"freedom (floating, planar); the view moves 1-DoF joints only")
        self.joint_names: list[str] = [model.names[j] for j in range(1, model.njoints)
                                       if model.joints[j].nv == 1]
        self._neutral = pin.neutral(model)
        # scene node of each joint: nested like the kinematic tree, under `root`
        self._node = [root]
        for j in range(1, model.njoints):
            self._node.append(f"{self._node[model.parents[j]]}/{model.names[j]}")
        neutral = self._neutral
        pin.forwardKinematics(model, self._data, neutral)
        server.scene.add_frame(root, show_axes=False)
        self._frames = [server.scene.add_frame(
            self._node[j], show_axes=False, wxyz=rotation_to_wxyz(self._data.liMi[j].rotation),
            position=self._data.liMi[j].translation.copy()) for j in range(1, model.njoints)]
        self._moving = self._classify_joints(neutral)
        self._rotating = [joint for joint in self._moving if joint.rotates]
        self._sliding = [joint for joint in self._moving if joint.translates]
        self._meshes = []
        self.geometry_names: list[str] = []
        self.geometry_links: dict[str, str] = {}
        for obj in self._visual.geometryObjects:
            vertices, faces = geometry_mesh(obj.geometry)
            self._meshes.append(server.scene.add_mesh_simple(
                f"{self._node[obj.parentJoint]}/{obj.name}", vertices, faces, color=color,
                wxyz=rotation_to_wxyz(obj.placement.rotation), position=obj.placement.translation.copy()))
            self.geometry_names.append(obj.name)
            self.geometry_links[obj.name] = model.frames[obj.parentFrame].name
        self._parent_joint = [obj.parentJoint for obj in self._visual.geometryObjects]

    def _classify_joints(self, neutral: np.ndarray) -> list[_MovingJoint]:
        """Which part (rotation, translation) of each joint's local placement changes with q."""
        model, data = self._model, self._data
        base = [pin.SE3(data.liMi[j]) for j in range(model.njoints)]
        rotates = np.zeros(model.njoints, dtype=bool)
        translates = np.zeros(model.njoints, dtype=bool)
        rng = np.random.default_rng(0)
        for _ in range(_PROBES):
            q = pin.integrate(model, neutral, rng.uniform(-1.0, 1.0, model.nv))
            pin.forwardKinematics(model, data, q)
            for j in range(1, model.njoints):
                rotates[j] |= not np.allclose(data.liMi[j].rotation, base[j].rotation, atol=1e-12)
                translates[j] |= not np.allclose(data.liMi[j].translation, base[j].translation,
                                                 atol=1e-12)
        return [_MovingJoint(j, j - 1, bool(rotates[j]), bool(translates[j]))
                for j in range(1, model.njoints) if rotates[j] or translates[j]]

    def _joint_vector(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (nq,) for one value per joint q (nv,) rad or m.

        `pin.integrate` from the neutral posture: q itself for revolute and prismatic joints,
        (cos, sin) for a continuous one.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self._model.nv,):
            raise ValueError(f"expected {self._model.nv} joint values ({self.joint_names}), "
                             f"got shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"joint values must be finite, got {q}")
        return pin.integrate(self._model, self._neutral, q)

    def set_joints(self, q: np.ndarray) -> None:
        """Move every movable joint: q has shape (len(joint_names),), rad (m for prismatic)."""
        pin.forwardKinematics(self._model, self._data, self._joint_vector(q))
        liMi = self._data.liMi
        with self._server.atomic():   # the page applies the whole posture at once
            for joint in self._rotating:
                # SE3ToXYZQUAT: (x, y, z, qx, qy, qz, qw), the cheapest matrix -> quaternion here
                _, _, _, qx, qy, qz, qw = pin.SE3ToXYZQUAT(liMi[joint.joint_id]).tolist()
                self._frames[joint.frame].wxyz = (qw, qx, qy, qz)
            for joint in self._sliding:
                self._frames[joint.frame].position = liMi[joint.joint_id].translation

    def drawn_poses(self) -> dict[str, np.ndarray]:
        """World pose (4x4, base frame) of every drawn geometry object, composed from the poses
        now set on the scene nodes (joint frames down the tree, then the mesh), i.e. what the
        page draws."""
        model = self._model
        joint_pose = [np.eye(4)]
        for j in range(1, model.njoints):
            frame = self._frames[j - 1]
            joint_pose.append(joint_pose[model.parents[j]] @ pose_matrix(frame.wxyz, frame.position))
        return {name: joint_pose[parent] @ pose_matrix(mesh.wxyz, mesh.position)
                for name, parent, mesh in zip(self.geometry_names, self._parent_joint, self._meshes)}

    def reference_poses(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World pose (4x4, base frame) of every visual geometry object at q, from Pinocchio's
        `updateGeometryPlacements` (GeometryData.oMg); does not touch the scene."""
        data = self._model.createData()
        pin.forwardKinematics(self._model, data, self._joint_vector(q))
        pin.updateGeometryPlacements(self._model, data, self._visual, self._geometry_data)
        return {name: self._geometry_data.oMg[i].homogeneous.copy()
                for i, name in enumerate(self.geometry_names)}

    def mesh_vertices(self, name: str) -> np.ndarray:
        """Vertices (V, 3) m, in the geometry object's own frame, of the mesh drawn for `name`."""
        return np.asarray(self._meshes[self.geometry_names.index(name)].vertices, dtype=np.float64)
