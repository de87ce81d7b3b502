"""Example 1: a two-joint bounded CPG, switched online from a loop to a posture.

Run: .venv/bin/python examples/01_bounded_oscillator.py
Prints the phase offset phi - t, the Lyapunov value and the extreme outputs against the limits.
"""

import numpy as np

import cpg


def main() -> None:
    limits = cpg.JointLimits(lower=[-1.2, -1.2], upper=[1.2, 1.2], max_velocity=[2.0, 2.0])  # rad, rad/s
    loop = cpg.FourierMotion(offset=[0.1, 0.0], cos=[[0.3, 0.05], [0.0, 0.1]], sin=[[0.0, 0.02], [0.4, 0.0]],
                             period=4.0, name="loop")
    rest = cpg.ConstantMotion([0.2, -0.3], name="rest")
    print(f"T_min of loop: {loop.t_min(limits):.3f} s; Theorem 2 holds at 4 s: {loop.theorem2_holds(limits, 4.0)}")

    osc = cpg.BoundedOscillator(limits, cpg.Gains(B=15, K=10, D=25, gamma=10), loop, period=4.0, dt=0.001,
                                position=[1.0, -1.0], velocity=[0.0, 0.5])
    y_max = np.zeros(2)
    for step in range(20_000):                      # 20 s at 1 kHz
        if step == 10_000:
            print(f"t = {osc.t:5.2f} s  phi - t = {osc.phase - osc.t:+.4f} s  V3 = {osc.lyapunov:.2e}  -> rest")
            osc.set_motion(rest)                    # y and dy are continuous across the switch
        osc.step()
        y_max = np.maximum(y_max, np.abs(osc.y))
    print(f"t = {osc.t:5.2f} s  y = {np.round(osc.y, 6)}  V3 = {osc.lyapunov:.2e}  psi: {osc.psi_mode}")
    print(f"max |y| = {np.round(y_max, 4)} rad (limit 1.2)")


if __name__ == "__main__":
    main()
