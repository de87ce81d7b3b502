"""Figures of a rehabilitation run (matplotlib, Agg): the paper's plots plus tracking.

- `rehab_joints.png`: 7 x 2 grid, joint positions (left) and velocities (right) against their
  limits, reference and measured, switch times marked.
- `rehab_ee_paths.png`: end-effector path in 3-D for each figure window, with the previous
  (dashed blue) and new (dashed green) desired paths; postures as points.
- `rehab_phase.png`: phi - t.
- `rehab_tracking.png`: measured vs reference errors (joints, end effector).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments.rehab import RehabRun  # noqa: E402

DPI = 90
#: Joint plots draw every k-th sample so that a 120 s run has at most this many points per line
#: (still several per pixel column; the tracking figure keeps every sample to show the peaks).
MAX_LINE_POINTS = 4000


def _switches(ax, run: RehabRun) -> None:
    for ev in run.timeline.events:
        if ev.t > 0:
            ax.axvline(ev.t, color="0.75", lw=0.6, zorder=0)


def joints_figure(run: RehabRun, path: str) -> None:
    n = run.robot.n
    lim = run.robot.limits
    k = max(1, int(np.ceil(len(run.t) / MAX_LINE_POINTS)))
    t = run.t[::k]
    fig, axes = plt.subplots(n, 2, figsize=(11, 1.45 * n + 1), sharex=True)
    for j in range(n):
        for col, (ref, meas, lo, hi, unit) in enumerate((
            (run.q[::k, j], run.mq[::k, j], lim.lower[j], lim.upper[j], "deg"),
            (run.dq[::k, j], run.mdq[::k, j], -lim.max_velocity[j], lim.max_velocity[j], "deg/s"),
        )):
            ax = axes[j, col]
            _switches(ax, run)
            ax.plot(t, np.degrees(meas), color="tab:orange", lw=2.2, alpha=0.55, label="measured")
            ax.plot(t, np.degrees(ref), color="k", lw=0.8, label="reference (CPG)")
            ax.axhline(np.degrees(lo), color="tab:red", ls="--", lw=0.9)
            ax.axhline(np.degrees(hi), color="tab:red", ls="--", lw=0.9, label="limit")
            name = f"q{j + 1}" if col == 0 else f"dq{j + 1}"
            ax.set_ylabel(f"{name} ({unit})", fontsize=8)
            ax.tick_params(labelsize=7)
            span = np.degrees(hi - lo)
            ax.set_ylim(np.degrees(lo) - 0.05 * span, np.degrees(hi) + 0.05 * span)
    axes[0, 0].set_title("joint positions", fontsize=9)
    axes[0, 1].set_title("joint velocities", fontsize=9)
    axes[0, 1].legend(loc="upper right", fontsize=7, ncol=3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)", fontsize=8)
    fig.suptitle("iiwa rehabilitation: CPG reference and simulated arm against the paper's limits", fontsize=10)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.05, top=0.94, wspace=0.18, hspace=0.18)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _draw_desired(ax, run: RehabRun, name: str, color: str, label: str) -> None:
    entry = run.library.get(name)
    if entry.periodic:
        p = entry.task_path(count=400)
        p = np.vstack([p, p[:1]])
        ax.plot(p[:, 0], p[:, 1], p[:, 2], ls="--", color=color, lw=1.3, label=label)
    else:
        p = entry.task_path(count=1)[0]
        ax.scatter([p[0]], [p[1]], [p[2]], color=color, s=30, depthshade=False, label=label)


def ee_paths_figure(run: RehabRun, path: str) -> None:
    windows = run.timeline.figure_windows
    cols = 3
    rows = int(np.ceil(len(windows) / cols))
    fig = plt.figure(figsize=(4.2 * cols, 3.9 * rows))
    lo, hi = run.ee.min(axis=0), run.ee.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.1
    for i, (a, b) in enumerate(windows):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        previous = run.motion_at(a - 1e-9) if a > 0 else run.timeline.start_posture
        new = run.motion_at(b - 1e-9)
        if previous == new:  # e.g. a period change only: show the motion active at the window start
            previous = run.motion_at(a)
        sel = (run.t >= a) & (run.t <= b)
        _draw_desired(ax, run, previous, "tab:blue", f"previous: {previous}")
        if new != previous:
            _draw_desired(ax, run, new, "tab:green", f"new: {new}")
        ax.plot(run.ee[sel, 0], run.ee[sel, 1], run.ee[sel, 2], color="k", lw=0.8, label="end effector")
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_title(f"t = ({a:g}, {b:g}) s", fontsize=9)
        ax.set_xlabel("x (m)", fontsize=7)
        ax.set_ylabel("y (m)", fontsize=7)
        ax.set_zlabel("z (m)", fontsize=7)
        ax.tick_params(labelsize=6)
        ax.view_init(elev=22, azim=-60)
        ax.legend(loc="upper left", fontsize=6)
    fig.suptitle("end-effector path (reference), previous and new desired paths", fontsize=10)
    fig.subplots_adjust(left=0.02, right=0.96, bottom=0.04, top=0.92, wspace=0.12, hspace=0.12)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def phase_figure(run: RehabRun, path: str) -> None:
    fig, ax = plt.subplots(figsize=(8, 3))
    _switches(ax, run)
    ax.plot(run.t, run.phase - run.t, color="k", lw=1.0)
    for ev in run.timeline.events:
        label = ev.motion if ev.period is None else f"{ev.motion}, T = {ev.period:g} s"
        ax.annotate(label, (ev.t + 0.6, 0.04), xycoords=("data", "axes fraction"), fontsize=6, rotation=90,
                    va="bottom", ha="left", color="0.3")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("phi - t (s)")
    ax.set_title("CPG phase offset (gamma = 10: limit-cycle tracking)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def tracking_figure(run: RehabRun, path: str) -> None:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 4.4), sharex=True)
    for ax in (a1, a2):
        _switches(ax, run)
    a1.plot(run.t, np.degrees(np.abs(run.mq - run.q).max(axis=1)), color="tab:orange", lw=0.8)
    a1.set_ylabel("max_i |mq_i - q_i| (deg)", fontsize=8)
    a2.plot(run.t, np.linalg.norm(run.mee - run.ee, axis=1) * 1e3, color="tab:orange", lw=0.8)
    a2.set_ylabel("|ee_measured - ee_ref| (mm)", fontsize=8)
    a2.set_xlabel("t (s)")
    a1.set_title(f"simulated arm (computed torque, {run.payload_mass:g} kg unmodelled payload) vs CPG reference",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def write_figures(run: RehabRun, directory: str) -> list[str]:
    """Write the four PNGs into `directory`; returns their paths."""
    os.makedirs(directory, exist_ok=True)
    out = []
    for name, fn in (("rehab_joints.png", joints_figure), ("rehab_ee_paths.png", ee_paths_figure),
                     ("rehab_phase.png", phase_figure), ("rehab_tracking.png", tracking_figure)):
        p = os.path.join(directory, name)
        fn(run, p)
        out.append(p)
    return out
