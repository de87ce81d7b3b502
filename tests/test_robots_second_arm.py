"""The robot-agnostic path: the panda (example-robot-data) gets a library motion through the same code."""

from __future__ import annotations

import numpy as np

from cpg import BoundedOscillator
from motions.build import build_motion
from motions.library import entry_from_record, load_library
from motions.robots import load_robot
from motions.spec import MotionSpec


def test_panda_builds_a_circle_and_the_cpg_plays_it():
    panda = load_robot("panda")
    assert panda.joint_names == [f"panda_joint{i}" for i in range(1, 8)]  # fingers locked away
    spec = MotionSpec.model_validate({
        "name": "small_circle", "robot": "panda", "period": 8.0,
        "path": {"type": "circle", "centre": [0.45, 0.05, 0.4], "radius": 0.06, "normal": [0, 0, 1]},
    })
    record = build_motion(spec, panda)
    entry = entry_from_record(record)
    assert entry.kind == "periodic" and entry.robot == "panda"
    assert record["fit_error_mm"] <= 0.05
    assert 0 < entry.t_min < 8.0
    # the fitted joint motion really draws the circle with the panda
    _, f, _ = entry.motion.sample(count=300)
    d = np.linalg.norm(panda.forward_kinematics_many(f) - [0.45, 0.05, 0.4], axis=1)
    assert np.all(np.abs(d - 0.06) < 0.06e-3)
    # and the CPG accepts it under the panda's limits
    osc = BoundedOscillator(panda.limits, panda.gains, entry.motion, dt=0.002)
    osc.advance(500)
    assert np.all(osc.y > panda.limits.lower) and np.all(osc.y < panda.limits.upper)


def test_committed_panda_library_loads():
    lib = load_library("panda")
    assert {"horizontal_circle", "centre"} <= set(lib.names)
