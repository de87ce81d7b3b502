"""Benchmark of the console's robot view update, with viser's own node updates as the peer.

Prints, in one run, median microseconds per posture update of the iiwa (7 joints, 8 meshes):
  1. `web.robot_view.UrdfRobotView.set_joints` (Pinocchio forward kinematics, then each joint's
     local rotation written to its nested scene frame: 7 messages);
  2. the same posture drawn as world poses: `pin.updateGeometryPlacements`, then every moving
     mesh's `oMg` rotation and position written to a flat scene node (14 messages);
  3. the peer's floor: viser alone writing 7 axis-angle quaternions (numpy, from q) to 7 frames,
     which is what the previous, yourdfpy-loaded view sent per update; no view sends a 7-joint
     posture for much less through viser's API;
  4. Pinocchio alone: `forwardKinematics` + `updateGeometryPlacements` (no scene).
All four run on the same viser server in the same process, with no browser connected.

Run: .venv/bin/python bench/bench_console.py
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pinocchio as pin
import viser

from motions.robots import load_robot
from web.robot_view import UrdfRobotView, geometry_mesh, package_dirs_for

POSTURES = 400     # distinct random postures, cycled
REPEATS = 15


def median_us(update: Callable[[np.ndarray], None], postures: np.ndarray) -> float:
    """Median over REPEATS of the mean microseconds per `update(q)` over all postures."""
    update(postures[-1])
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        for q in postures:
            update(q)
        times.append((time.perf_counter() - start) / len(postures) * 1e6)
        postures = postures[::-1]   # every call is a new posture, also across repeats
    return statistics.median(times)


def flat_world_poses(server: viser.ViserServer, urdf: str) -> Callable[[np.ndarray], None]:
    """An update that writes updateGeometryPlacements' world poses to one flat node per mesh."""
    model, visual = pin.buildModelsFromUrdf(urdf, package_dirs=package_dirs_for(Path(urdf)),
                                            geometry_types=pin.GeometryType.VISUAL, mimic=True)
    data, geometry_data = model.createData(), pin.GeometryData(visual)
    handles = [server.scene.add_mesh_simple(f"/flat/{obj.name}", *geometry_mesh(obj.geometry))
               for obj in visual.geometryObjects]
    moving = [i for i, obj in enumerate(visual.geometryObjects) if obj.parentJoint != 0]

    def update(q: np.ndarray) -> None:
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, visual, geometry_data)
        with server.atomic():
            for i in moving:
                x, y, z, qx, qy, qz, qw = pin.SE3ToXYZQUAT(geometry_data.oMg[i]).tolist()
                handles[i].wxyz = (qw, qx, qy, qz)
                handles[i].position = (x, y, z)

    return update


def main() -> None:
    robot = load_robot("iiwa")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        view = UrdfRobotView(server, robot.urdf_path, root="/robot")
        rng = np.random.default_rng(3)
        postures = rng.uniform(-1.5, 1.5, (POSTURES, len(view.joint_names)))

        flat = flat_world_poses(server, robot.urdf_path)
        frames = [server.scene.add_frame(f"/peer/f{k}", show_axes=False)
                  for k in range(len(view.joint_names))]
        axis_z = np.array([0.0, 0.0, 1.0])

        def peer(q: np.ndarray) -> None:
            wxyz = np.concatenate([np.cos(q / 2)[:, None], np.sin(q / 2)[:, None] * axis_z], axis=1)
            with server.atomic():
                for frame, w in zip(frames, wxyz):
                    frame.wxyz = w

        model, visual = view._model, view._visual
        data, geometry_data = model.createData(), pin.GeometryData(visual)

        def kinematics(q: np.ndarray) -> None:
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, visual, geometry_data)

        results = {
            "UrdfRobotView.set_joints (nested joint frames, 7 messages)": median_us(view.set_joints, postures),
            "world poses via updateGeometryPlacements (flat, 14 messages)": median_us(flat, postures),
            "peer: viser alone, 7 axis-angle quaternions (no kinematics)": median_us(peer, postures),
            "Pinocchio alone: forwardKinematics + updateGeometryPlacements": median_us(kinematics, postures),
        }
    finally:
        server.stop()
    print(f"robot view update, iiwa ({len(view.joint_names)} joints, {len(view.geometry_names)} meshes), "
          f"median of {REPEATS} x {POSTURES} postures:")
    for name, us in results.items():
        print(f"  {us:8.1f} us  {name}")


if __name__ == "__main__":
    main()
