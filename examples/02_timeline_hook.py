"""Example 2: a timeline of switches run by `cpg.timeline.play`, with a hook that waits for the
right moment and a per-step follower.

Run: .venv/bin/python examples/02_timeline_hook.py
The switch to the posture is asked for at 6 s but takes effect only when joint 1 passes its
desired maximum (the hook's `due`); a first-order "actuator" follows the reference after every
step (`after_step`). Prints when the switch took effect and how closely the actuator followed.
"""

import numpy as np

import cpg
from cpg import timeline as tl


class WaitForPeak(tl.Hook):
    """Switch to a posture only once joint 1 has started down from a peak (dy changed sign from + to -), and let a
    lagging actuator (time constant 20 ms) follow y after every step."""

    per_step = True

    def __init__(self):
        self.last_dy = None
        self.actuator = None
        self.lag = 0.0

    def due(self, osc, index, entry, step):
        if entry.motion.is_periodic:
            return True                    # period changes take effect when asked
        dy = osc.dy[0]
        ready = self.last_dy is not None and self.last_dy > 0.0 >= dy
        self.last_dy = dy
        return ready

    def after_step(self, osc, step, status):
        y = osc.y
        self.actuator = y.copy() if self.actuator is None else self.actuator + osc.dt / 0.02 * (y - self.actuator)
        self.lag = max(self.lag, float(np.abs(y - self.actuator).max()))


def main() -> None:
    limits = cpg.JointLimits(lower=[-1.2, -1.2], upper=[1.2, 1.2], max_velocity=[2.0, 2.0])
    loop = cpg.FourierMotion([0.1, 0.0], [[0.3, 0.05], [0.0, 0.1]], [[0.0, 0.02], [0.4, 0.0]], 4.0, name="loop")
    rest = cpg.ConstantMotion([0.2, -0.3], name="rest")
    osc = cpg.BoundedOscillator(limits, cpg.Gains(B=15, K=10, D=25, gamma=10), loop, position=[1.0, -1.0])
    timeline = tl.Timeline((tl.Entry(3.0, loop, period=3.0), tl.Entry(6.0, rest, blend=0.3)), duration=12.0)
    hook = WaitForPeak()
    run = tl.play(osc, timeline, sample_every=100, hook=hook)
    for entry, step in zip(timeline.entries, run.switch_steps):
        print(f"{entry.motion.name:>5}: asked at {entry.t:4.1f} s, took effect at {step * osc.dt:6.3f} s")
    print(f"{run.rows} samples; actuator lag at most {hook.lag:.4f} rad; final y = {np.round(osc.y, 4)}")


if __name__ == "__main__":
    main()
