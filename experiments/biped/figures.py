"""Figures of the biped runs (matplotlib, Agg). Every function writes one PNG and returns its path."""

from __future__ import annotations


import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from experiments.biped import model as M  # noqa: E402

DPI = 100
SNAPSHOT_TIMES = ((0.0, 0.9), (12.0, 12.9), (23.0, 23.9), (68.0, 68.5))


def _switch_lines(ax, result):
    """Blue: where each switch took effect; grey dotted: the timeline time that asked for it."""
    for t in result.switch_times[1:]:
        ax.axvline(t, color="tab:blue", lw=0.6, alpha=0.6)
    for t in getattr(result, "requested_times", [])[1:]:
        ax.axvline(t, color="0.5", lw=0.6, ls=":")


def joints(result, path: str) -> str:
    fig, axes = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True)
    for j, ax in enumerate(axes.T.ravel()):
        ax.plot(result.t, np.degrees(result.y[:, j]), lw=0.7, color="k")
        ax.axhline(M.LOWER_DEG[j], color="tab:red", ls="--", lw=0.8)
        ax.axhline(M.UPPER_DEG[j], color="tab:red", ls="--", lw=0.8)
        _switch_lines(ax, result)
        ax.set_ylabel(f"{M.JOINT_NAMES[j]} (deg)")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle("Biped joint references from the CPG (dashed: the paper's bounds; blue: switches, grey dotted: asked)")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def phase_portraits(result, path: str) -> str:
    lib = result.library
    k_count = len(result.names)
    fig, axes = plt.subplots(k_count, 2, figsize=(8.5, 2.3 * k_count))
    axes = np.atleast_2d(axes)
    for k, name in enumerate(result.names):
        m = result.window(k)
        old = lib[result.names[k - 1]].motion if k > 0 else lib["standing"].motion
        new = lib[name].motion
        for col, j in enumerate((0, 5)):
            ax = axes[k, col]
            ax.plot(np.degrees(result.y[m, j]), np.degrees(result.dy[m, j]), color="0.2", lw=0.6, label="CPG output")
            for motion, style, color, label in ((old, "--", "tab:blue", "previous desired"),
                                                (new, ":", "tab:orange", "new desired")):
                if motion.is_periodic:
                    _, f, f1 = motion.sample(count=400)
                    ax.plot(np.degrees(f[:, j]), np.degrees(f1[:, j]), style, color=color, lw=1.6, label=label)
                else:
                    ax.plot(np.degrees(motion.offset[j]), 0.0, "o", color=color, ms=6, label=label)
            lo, hi = result.switch_times[k], (result.switch_times[k + 1] if k + 1 < k_count else result.t[-1])
            ax.set_title(f"{M.JOINT_NAMES[j]}, t in ({lo:.2f}, {hi:.2f}) s: {name}", fontsize=8)
            ax.set_xlabel("deg", fontsize=7)
            ax.set_ylabel("deg/s", fontsize=7)
            ax.tick_params(labelsize=7)
    axes[min(1, k_count - 1), 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def wrapped_phase_offset(result) -> np.ndarray:
    """(N,) phi - t wrapped into (-P/2, P/2] of the active gait's stride P (NaN while standing):
    adding whole strides to phi changes nothing, and 'nearest' re-anchors phi at each switch."""
    out = np.full(result.t.shape, np.nan)
    for k, name in enumerate(result.names):
        entry = result.library[name]
        if entry.kind != "periodic":
            continue
        m = result.motion == k
        P = entry.nominal_period
        out[m] = (result.phase[m] - result.t[m] + P / 2) % P - P / 2
    return out


def phase_offset(result, offsets, path: str) -> str:
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(result.t, wrapped_phase_offset(result), lw=0.8, color="k")
    _switch_lines(ax, result)
    for o in offsets:
        ax.annotate(f"{o['offset']:+.2f} s", (o["start"] + 1, o["offset"] + 0.1), fontsize=8, color="tab:green")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("phi - t (s), modulo the stride")
    ax.set_title("Phase minus time: settles to a constant offset in every gait window")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def zmp(result, path: str) -> str:
    rep = result.replay
    ref = rep.root_x
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.fill_between(result.t, rep.support_min - ref, rep.support_max - ref, color="tab:green", alpha=0.25,
                    label="support polygon")
    ax.plot(result.t, rep.support_min - ref, color="tab:green", lw=0.6)
    ax.plot(result.t, rep.support_max - ref, color="tab:green", lw=0.6)
    ax.plot(result.t, rep.zmp_x - ref, color="k", lw=0.6, label="zmp_x")
    _switch_lines(ax, result)
    ax.set_ylim(-1.2, 1.4)
    ax.set_ylabel("x - support ankle x (m)")
    ax.set_title("ZMP along the walking direction against the support polygon (blue: switches, grey dotted: asked)")
    ax.legend(fontsize=8, loc="upper right")
    margin = 100 * rep.zmp_margin
    ax2.plot(result.t, np.clip(margin, -20, 30), color="k", lw=0.6)
    ax2.axhline(0.0, color="tab:red", lw=0.8)
    out = margin <= 0
    ax2.plot(result.t[out], np.clip(margin[out], -20, 30), "r.", ms=2, label="outside")
    _switch_lines(ax2, result)
    ax2.set_ylim(-21, 31)
    ax2.set_ylabel("margin (cm, clipped)")
    ax2.set_xlabel("t (s)")
    ax2.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _stick(ax, points, color):
    P = {n: points[i] for i, n in enumerate(M.POINT_NAMES)}
    a_heel = P["ankle_a"] + np.array([-M.HEEL_LENGTH, 0.0])
    a_toe = P["ankle_a"] + np.array([M.TOE_LENGTH, 0.0])
    chains = [[a_heel, a_toe], [P["ankle_a"], P["knee_a"], P["hip"]], [P["hip"], P["knee_b"], P["ankle_b"]],
              [P["heel_b"], P["toe_b"]], [P["hip"], P["head"]]]
    for c in chains:
        c = np.array(c)
        ax.plot(c[:, 0], c[:, 1], color=color, lw=1.2)


def switch_windows(result, windows=SNAPSHOT_TIMES) -> list[tuple[float, float, float]]:
    """The paper's snapshot windows (lo, hi) moved to where the switch asked at lo took effect:
    [(start s, end s, asked s)], same lengths; a window at no timeline time stays."""
    out = []
    for lo, hi in windows:
        start = lo
        for asked, took in zip(getattr(result, "requested_times", []), result.switch_times):
            if abs(asked - lo) < 1e-9:
                start = took
        out.append((start, start + (hi - lo), lo))
    return out


def snapshots(result, path: str, windows=None) -> str:
    """Stick figures 0.1 s apart in each window; default: the paper's instants (0.0-0.9, 12.0-12.9,
    23.0-23.9, 68.0-68.5 s) moved to where those switches took effect (`switch_windows`)."""
    rep = result.replay
    if windows is None:
        windows = switch_windows(result)
    windows = [(w[0], w[1], w[2] if len(w) > 2 else w[0]) for w in windows if w[0] <= result.t[-1]]
    fig, axes = plt.subplots(len(windows), 1, figsize=(11, 2.6 * len(windows)))
    axes = np.atleast_1d(axes)
    h = result.t[1] - result.t[0]
    for ax, (lo, hi, asked) in zip(axes, windows):
        times = np.arange(lo, hi + 1e-9, 0.1)
        base = rep.root_x[int(round(lo / h))]
        for n, tt in enumerate(times):
            i = min(int(round(tt / h)), result.t.size - 1)
            pts = rep.points[i].copy()
            pts[:, 0] += -base + 0.9 * n           # spread the frames along x, like a film strip
            _stick(ax, pts, plt.cm.viridis(n / max(len(times) - 1, 1)))
            ax.text(pts[M.POINT_NAMES.index("head"), 0], 1.75, f"{tt:.2f}", fontsize=7, ha="center")
            zx = rep.zmp_x[i] - base + 0.9 * n
            ax.plot([zx], [0.0], "r^", ms=4)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_aspect("equal")
        ax.set_ylim(-0.1, 1.85)
        when = f"from the switch asked at {asked:g} s, " if abs(asked - lo) > 1e-9 else ""
        ax.set_title(f"t = {lo:.2f} .. {hi:.2f} s ({when}frames 0.1 s apart, shifted 0.9 m each; red: ZMP)",
                     fontsize=9)
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def modes(runs: dict, path: str) -> str:
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for label, r in runs.items():
        axes[0].plot(r["t"], r["e1_norm"], lw=0.9, label=f"{label} (converged at {r['t_conv']:.2f} s)")
        axes[1].plot(r["t_tau"], r["tau_norm"], lw=0.6, label=label)
        axes[2].plot(r["t_tau"], r["tau_error_norm"], lw=0.8, label=f"{label}, effort {r['effort']:.3g} N^2 m^2 s")
    axes[0].set_yscale("log")
    axes[0].set_ylim(1e-8, 2.0)
    axes[0].set_ylabel("|e1| = |s1 - g_p|")
    axes[0].axhline(runs[next(iter(runs))]["threshold"], color="0.5", ls="--", lw=0.8)
    axes[1].set_ylabel("|tau| (N m)")
    axes[2].set_ylabel("|tau - tau_d| (N m)")
    axes[2].set_xlabel("t (s)")
    axes[2].set_xlim(-0.1, 4.0)
    for ax in axes:
        ax.legend(fontsize=8)
    axes[0].set_title("Standing -> 50 cm / 2 s: trajectory tracking (AS) vs limit-cycle tracking (AOS)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
