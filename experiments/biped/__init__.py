"""The seven-link planar biped of the paper's walking validation.

Submodules (import them directly):

- `experiments.biped.model`: link lengths and masses, the joint-angle convention, planar kinematics
  (vectorised numpy), link centres of mass, the multibody ZMP, and the Pinocchio chains used
  for inverse dynamics with the support foot on the ground.
- `experiments.biped.gait`: the ZMP gait design (hip and swing-foot paths, leg IK, ZMP plan,
  cart-table COM, torso angle, Fourier fit) and the gait-library JSON reader.
- `experiments.biped.contact`: which foot supports the robot, replayed from joint trajectories.
- `experiments.biped.build`: `icpg scenario biped-gaits` (writes `library/*.json`).
- `experiments.biped.scenario`: `icpg scenario biped` and `icpg scenario biped-modes`.

The coordinate convention is documented in `experiments/biped/README.md`.
"""
