"""The console's robot view (web.robot_view): what it draws is where the URDF says it is.

The poses the scene is sent (composed down the scene tree from the nodes' wxyz/position) are
compared, for random joint values, with two computations: Pinocchio's own world poses of the
visual geometry (`updateGeometryPlacements`) and a forward kinematics written here from the URDF
XML alone (joint origins, axes, types, mimic), which shares no code with Pinocchio or viser.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import viser

from motions.robots import load_robot
from web.robot_view import UrdfRobotView


# ---------------------------------------------------------------- URDF forward kinematics (XML only)
def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation matrix (3, 3) by `angle` rad about the unit `axis` (3,)."""
    x, y, z = axis / np.linalg.norm(axis)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * k @ k


def _origin(element: ET.Element | None) -> np.ndarray:
    """4x4 pose of a URDF <origin xyz rpy> (fixed axes roll x, pitch y, yaw z: R = Rz Ry Rx)."""
    pose = np.eye(4)
    if element is None:
        return pose
    roll, pitch, yaw = (float(v) for v in element.get("rpy", "0 0 0").split())
    pose[:3, :3] = (_rotation_about(np.array([0.0, 0, 1]), yaw) @ _rotation_about(np.array([0.0, 1, 0]), pitch)
                    @ _rotation_about(np.array([1.0, 0, 0]), roll))
    pose[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
    return pose


@dataclass(frozen=True)
class _XmlJoint:
    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray   # 4x4
    axis: np.ndarray     # (3,)
    mimic: tuple[str, float, float] | None


class XmlKinematics:
    """Link and visual poses of a URDF computed from its XML, nothing else."""

    def __init__(self, urdf_path: str | Path) -> None:
        root = ET.parse(urdf_path).getroot()
        self.joints: dict[str, _XmlJoint] = {}
        for joint in root.findall("joint"):
            axis = joint.find("axis")
            mimic = joint.find("mimic")
            self.joints[joint.get("name")] = _XmlJoint(
                name=joint.get("name"), kind=joint.get("type"),
                parent=joint.find("parent").get("link"), child=joint.find("child").get("link"),
                origin=_origin(joint.find("origin")),
                axis=np.array([1.0, 0, 0]) if axis is None else np.array([float(v) for v in axis.get("xyz").split()]),
                mimic=None if mimic is None else (mimic.get("joint"), float(mimic.get("multiplier", 1)),
                                                  float(mimic.get("offset", 0))))
        self.by_child = {j.child: j for j in self.joints.values()}
        self.visual_origins = {link.get("name"): [_origin(v.find("origin")) for v in link.findall("visual")]
                               for link in root.findall("link")}

    def link_pose(self, link: str, q: dict[str, float]) -> np.ndarray:
        """4x4 pose of `link` in the root link's frame for joint values `q` (name -> rad or m)."""
        joint = self.by_child.get(link)
        if joint is None:
            return np.eye(4)
        value = q.get(joint.name, 0.0)
        if joint.mimic is not None:
            source, multiplier, offset = joint.mimic
            value = multiplier * q.get(source, 0.0) + offset
        motion = np.eye(4)
        if joint.kind in ("revolute", "continuous"):
            motion[:3, :3] = _rotation_about(joint.axis, value)
        elif joint.kind == "prismatic":
            motion[:3, 3] = joint.axis / np.linalg.norm(joint.axis) * value
        return self.link_pose(joint.parent, q) @ joint.origin @ motion

    def visual_poses(self, q: dict[str, float]) -> dict[tuple[str, int], np.ndarray]:
        """(link, k) -> 4x4 world pose of the link's k-th <visual>."""
        return {(link, k): self.link_pose(link, q) @ origin
                for link, origins in self.visual_origins.items() for k, origin in enumerate(origins)}


# ---------------------------------------------------------------- fixtures
@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server
    finally:
        server.stop()


def _check_against_references(view: UrdfRobotView, urdf: str | Path, q: np.ndarray) -> None:
    view.set_joints(q)
    drawn = view.drawn_poses()
    pinocchio = view.reference_poses(q)
    xml = XmlKinematics(urdf).visual_poses(dict(zip(view.joint_names, q.tolist())))
    assert set(drawn) == set(pinocchio) == set(view.geometry_names)
    visuals_per_link: dict[str, int] = {}
    for name in view.geometry_names:
        link = view.geometry_links[name]
        k = visuals_per_link.get(link, 0)
        visuals_per_link[link] = k + 1
        np.testing.assert_allclose(drawn[name], pinocchio[name], atol=1e-9, err_msg=f"{name} vs Pinocchio")
        np.testing.assert_allclose(drawn[name], xml[(link, k)], atol=1e-9, err_msg=f"{name} vs the URDF XML")
    assert len(view.geometry_names) == len(xml), "every <visual> of the URDF is drawn"


# ---------------------------------------------------------------- the shipped robots
@pytest.mark.parametrize("robot_name", ["iiwa", "panda"])
def test_drawn_poses_follow_the_urdf_kinematics(server: viser.ViserServer, robot_name: str) -> None:
    """iiwa (OBJ meshes) and panda (COLLADA meshes via package://, a fixed hand, a mimic finger):
    for random joint values the drawn mesh poses equal Pinocchio's and the XML's."""
    urdf = load_robot(robot_name).urdf_path
    view = UrdfRobotView(server, urdf)
    if robot_name == "panda":
        assert "panda_finger_joint2" not in view.joint_names, "a mimic joint follows, it is not driven"
    assert all(len(view.mesh_vertices(name)) > 100 for name in view.geometry_names), "meshes loaded"
    rng = np.random.default_rng(7)
    for _ in range(8):
        q = rng.uniform(-1.5, 1.5, len(view.joint_names))
        if robot_name == "panda":
            q[-1] = rng.uniform(0.0, 0.04)   # finger opening, m
        _check_against_references(view, urdf, q)


def test_bad_joint_vectors_are_refused(server: viser.ViserServer) -> None:
    view = UrdfRobotView(server, load_robot("iiwa").urdf_path)
    view.set_joints(np.zeros(7))
    before = view.drawn_poses()
    with pytest.raises(ValueError, match="joint values"):
        view.set_joints(np.zeros(8))
    with pytest.raises(ValueError, match="finite"):
        view.set_joints(np.array([0.0, np.nan, 0, 0, 0, 0, 0]))
    after = view.drawn_poses()
    assert all(np.array_equal(before[name], after[name]) for name in before), "nothing moved"


# ---------------------------------------------------------------- a robot written here
TETRAHEDRON_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"

SMALL_URDF = """<?xml version="1.0"?>
<robot name="small">
  <link name="base"><visual><geometry><box size="0.2 0.3 0.1"/></geometry></visual></link>
  <link name="turret">
    <visual><origin xyz="0 0 0.1" rpy="0.3 0 0"/><geometry><cylinder radius="0.05" length="0.2"/></geometry></visual>
    <visual><origin xyz="0.1 0 0" rpy="0 0 0"/><geometry><mesh filename="package://small_description/meshes/tet.obj" scale="0.1 0.2 0.3"/></geometry></visual>
  </link>
  <link name="slider"><visual><geometry><sphere radius="0.03"/></geometry></visual></link>
  <link name="wheel"><visual><origin xyz="0 0.02 0" rpy="0 1.2 0"/><geometry><mesh filename="../meshes/tet.obj"/></geometry></visual></link>
  <link name="follower"><visual><geometry><box size="0.01 0.01 0.01"/></geometry></visual></link>
  <link name="tip"><visual><geometry><sphere radius="0.01"/></geometry></visual></link>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="turret"/>
    <origin xyz="0 0 0.05" rpy="0 0 0.4"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="lift" type="prismatic"><parent link="turret"/><child link="slider"/>
    <origin xyz="0.1 0.05 0.2" rpy="0.2 -0.1 0.3"/><axis xyz="0.6 0 0.8"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="spin" type="continuous"><parent link="slider"/><child link="wheel"/>
    <origin xyz="0 0.1 0" rpy="0 0 0"/><axis xyz="1 1 0"/></joint>
  <joint name="copy" type="revolute"><parent link="slider"/><child link="follower"/>
    <origin xyz="0 -0.1 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="yaw" multiplier="-0.5" offset="0.1"/></joint>
  <joint name="tool" type="fixed"><parent link="wheel"/><child link="tip"/><origin xyz="0 0 0.07" rpy="0.5 0 0"/></joint>
</robot>
"""


@pytest.fixture
def small_urdf(tmp_path: Path) -> Path:
    """A package folder: small_description/{urdf/small.urdf, meshes/tet.obj}."""
    package = tmp_path / "share" / "small_description"
    (package / "urdf").mkdir(parents=True)
    (package / "meshes").mkdir()
    (package / "meshes" / "tet.obj").write_text(TETRAHEDRON_OBJ)
    urdf = package / "urdf" / "small.urdf"
    urdf.write_text(SMALL_URDF)
    return urdf


def test_primitives_prismatic_continuous_mimic_and_fixed_joints(server: viser.ViserServer,
                                                                small_urdf: Path) -> None:
    view = UrdfRobotView(server, small_urdf)
    assert view.joint_names == ["yaw", "lift", "spin"], "the mimic joint is not driven"
    rng = np.random.default_rng(3)
    for _ in range(6):
        _check_against_references(view, small_urdf, rng.uniform(-2.0, 2.0, 3))
    # mesh scale is applied (package:// and relative paths both resolved); primitives have their size
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    scaled = view.mesh_vertices("turret_1")
    np.testing.assert_allclose(np.sort(scaled, axis=0), np.sort(tet * [0.1, 0.2, 0.3], axis=0), atol=1e-12)
    np.testing.assert_allclose(np.sort(view.mesh_vertices("wheel_0"), axis=0), np.sort(tet, axis=0), atol=1e-12)
    box = view.mesh_vertices("base_0")
    np.testing.assert_allclose(box.max(axis=0) - box.min(axis=0), [0.2, 0.3, 0.1], atol=1e-12)
    cylinder = view.mesh_vertices("turret_0")
    np.testing.assert_allclose(cylinder[:, 2].max() - cylinder[:, 2].min(), 0.2, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(cylinder[:, :2], axis=1).max(), 0.05, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(view.mesh_vertices("slider_0"), axis=1), 0.03, atol=1e-12)


def test_an_unreadable_mesh_is_a_clear_error(server: viser.ViserServer, tmp_path: Path) -> None:
    urdf = tmp_path / "broken.urdf"
    urdf.write_text(SMALL_URDF.replace("package://small_description/meshes/tet.obj", "nowhere/missing.obj"))
    with pytest.raises(ValueError, match="missing.obj"):
        UrdfRobotView(server, urdf)
