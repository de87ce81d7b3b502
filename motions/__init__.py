"""Robots, task-space motions and the motion library that feeds the CPG.

Submodules (import them directly; this package import stays light, no Pinocchio):

- `motions.robots`: robot profiles (`ROBOTS`, `load_robot`), kinematics.
- `motions.paths`: task-space path definitions (circle, line, waypoints, posture).
- `motions.ik`: periodic inverse kinematics with a constant tool orientation.
- `motions.fitting`: Fourier fit of a sampled joint loop, harmonics chosen by a tolerance.
- `motions.build`: spec files -> library JSON (`icpg motions build`).
- `motions.library`: `load_library(robot)` reads the generated JSON.
- `motions.sim`: `SimulatedRobot`, rigid-body dynamics under a computed-torque controller.

The paper's experiments (rehabilitation, biped walking) live in the `experiments` package, on top
of this one; nothing here imports them.
"""
