"""Run the integrated CPG on the biped over a timeline of library motions and replay the
support: the numbers behind `icpg scenario biped` and `biped-modes`.

    from motions.biped.run import PAPER_TIMELINE, run_timeline
    result = run_timeline(PAPER_TIMELINE, t_end=70.0)
    result.replay.zmp_margin.min()      # > 0: the ZMP stayed inside the support polygon
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from motions.biped import catalog, contact
from motions.biped import model as M

#: the paper's timeline: (switch time s, library motion)
PAPER_TIMELINE: tuple[tuple[float, str], ...] = (
    (0.0, "walk_L50_T2"), (12.0, "walk_L50_T1"), (23.0, "walk_L80_T1.7"), (37.0, "walk_L50_T2"),
    (48.0, "walk_L20_T4"), (58.0, "walk_L10_T4"), (68.0, "standing"),
)
PAPER_T_END = 70.0
PAPER_GAINS = {"B": 40.0, "K": 30.0, "D": 60.0, "gamma": 10.0}
#: RK4 step (s). With the paper's gains and gamma = 10 the phase equation of the fast gaits
#: (50 cm / 1 s, 80 cm / 1.7 s) is stiff: at dt >= 0.1 ms RK4 leaves the cycle and the phase
#: freezes (phi stops, V3 stays ~2); at 50 us it converges (see README).
DT = 2e-5
SAMPLE_EVERY = 25          # keep every 25th step: 0.5 ms samples for the ZMP replay


@dataclass
class TimelineResult:
    """Every CPG step of a run (N = steps + 1 samples, the first at t = 0).

    Attributes:
        t (N,) s; phase (N,) phi in s; motion (N,) index into `names`;
        y, dy, ddy (N, 6) rad, rad/s, rad/s^2; e1 (N, 6) s1 - g_p (shape space, 1);
        names: motion names in timeline order; switch_times: (s) per timeline entry;
        replay: the support replay (ZMP, polygon) of every sample.
    """

    t: np.ndarray
    phase: np.ndarray
    motion: np.ndarray
    y: np.ndarray
    dy: np.ndarray
    ddy: np.ndarray
    e1: np.ndarray
    names: list
    switch_times: list
    replay: contact.SupportReplay
    library: catalog.GaitLibrary
    phase_on_switch: str

    def window(self, k: int) -> np.ndarray:
        """bool mask (N,) of the samples of timeline entry k (its switch up to the next)."""
        lo = self.switch_times[k]
        hi = self.switch_times[k + 1] if k + 1 < len(self.switch_times) else np.inf
        return (self.t >= lo) & (self.t < hi)

    def phase_offsets(self, tail: float = 1.0) -> list[dict]:
        """phi - t at the end of every periodic window: mean over the last `tail` s, wrapped into
        (-P/2, P/2] of that gait's stride P, and its spread (max - min) there (s)."""
        out = []
        for k, name in enumerate(self.names):
            entry = self.library[name]
            if entry.kind != "periodic":
                continue
            m = self.window(k)
            end = self.t[m].max()
            sel = m & (self.t > end - tail)
            d = self.phase[sel] - self.t[sel]
            P = entry.nominal_period
            wrapped = (d - d[0] + P / 2) % P - P / 2 + d[0]
            mean = float(np.mean(wrapped))
            out.append({"window": k, "motion": name, "start": self.switch_times[k], "offset": (mean + P / 2) % P - P / 2,
                        "spread": float(wrapped.max() - wrapped.min())})
        return out


def run_timeline(timeline=PAPER_TIMELINE, *, t_end: float = PAPER_T_END, gains: dict | None = None,
                 dt: float = DT, sample_every: int = SAMPLE_EVERY, phase_on_switch: str = "nearest",
                 library: catalog.GaitLibrary | None = None, start: str = "standing") -> TimelineResult:
    """Start at rest in the `start` posture, switch the desired motion at each timeline time, and
    integrate the bounded CPG (RK4, dt) up to t_end; then replay the support from leg A.

    Args:
        timeline: [(time s, motion name)], times increasing, the first >= 0.
        gains: keywords of cpg.Gains (default the paper's B=40, K=30, D=60, gamma=10).
        dt: RK4 step (s); sample_every: keep one sample every so many steps (switch times
            must fall on kept samples).
        phase_on_switch: 'nearest' (default: the new cycle is entered at its point closest to
            the current state, so the same leg keeps the support) or 'keep' (phi runs on).
    """
    from cpg import BoundedOscillator, Gains

    lib = catalog.load_gaits() if library is None else library
    limits = M.joint_limits()
    g = Gains(**(PAPER_GAINS if gains is None else gains))
    times = [float(t) for t, _ in timeline]
    names = [str(n) for _, n in timeline]
    if any(b <= a for a, b in zip(times, times[1:])) or times[0] < 0:
        raise ValueError(f"timeline times must increase from >= 0; got {times}")
    for n in names:
        lib[n]  # KeyError listing the valid names
    start_pos = lib[start].motion.offset.copy()
    osc = BoundedOscillator(limits, g, lib[start].motion, dt=dt, position=start_pos, velocity=np.zeros(6))
    h = dt * sample_every                                 # sample spacing (s)
    rows = int(round(t_end / h))
    cols = 3 * 6 + 2
    samples = np.empty((rows + 1, cols))
    samples[0, 0] = osc.phase
    samples[0, 1:7], samples[0, 7:13], samples[0, 13:19] = osc.y, osc.dy, osc.ddy
    motion_idx = np.full(rows + 1, -1, dtype=int)
    bounds = [int(round(t / h)) for t in times] + [rows]
    done = 0
    for k in range(len(names)):
        first, last = bounds[k], min(bounds[k + 1], rows)
        if first >= rows:
            break
        if done < first:  # before the first switch: still the start posture
            _advance(osc, first - done, sample_every, samples, done)
            done = first
        osc.set_motion(lib[names[k]].motion, phase_on_switch=phase_on_switch)
        motion_idx[done + 1:last + 1] = k
        _advance(osc, last - done, sample_every, samples, done)
        done = last
    if done < rows:
        _advance(osc, rows - done, sample_every, samples, done)
    t = np.arange(rows + 1) * h
    phase, y, dy, ddy = samples[:, 0], samples[:, 1:7], samples[:, 7:13], samples[:, 13:19]
    e1 = _shape_error(lib, names, motion_idx, phase, y, limits, start)
    start_root_x = 0.0
    rep = contact.replay(y, dy, ddy, root="a", root_x=start_root_x)
    return TimelineResult(t, phase, motion_idx, y, dy, ddy, e1, names, times, rep, lib, phase_on_switch)


def _advance(osc, rows: int, every: int, samples: np.ndarray, row: int) -> None:
    """rows * every RK4 steps; rows row+1 .. row+rows of `samples` = [phi, y, dy, ddy, V] after
    every `every`-th step."""
    if rows <= 0:
        return
    from cpg import StepStatus

    buf = np.empty((rows, samples.shape[1]))
    done, got, status = osc.advance_sampled(rows * every, every, buf, 0)
    if status != StepStatus.OK or done != rows * every or got != rows:
        raise RuntimeError(f"CPG stopped at t = {osc.t:.4f} s with status {status!r} ({done}/{rows * every} steps)")
    samples[row + 1: row + 1 + rows] = buf


def _shape_error(lib, names, motion_idx, phase, y, limits, start) -> np.ndarray:
    """e1 = atanh((y - y_avg)/d_y) - atanh((f(phi) - y_avg)/d_y), (N, 6)."""
    c, d = limits.center, limits.half_range
    e1 = np.empty_like(y)
    s1 = np.arctanh(np.clip((y - c) / d, -1 + 1e-15, 1 - 1e-15))
    for k in range(-1, len(names)):
        m = motion_idx == k
        if not m.any():
            continue
        motion = lib[start if k < 0 else names[k]].motion
        f = motion.evaluate_many(phase[m])[0]
        e1[m] = s1[m] - np.arctanh((f - c) / d)
    return e1


def limit_margins(result: TimelineResult) -> dict:
    """Smallest distance to the position bounds (deg) and largest speed (deg/s) per joint."""
    lo, hi = np.radians(M.LOWER_DEG), np.radians(M.UPPER_DEG)
    margin = np.degrees(np.minimum(result.y - lo, hi - result.y).min(axis=0))
    speed = np.degrees(np.abs(result.dy).max(axis=0))
    return {"position_margin_deg": margin, "max_speed_deg_s": speed}


def convergence_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float:
    """First time after which err (N,) stays below threshold; inf if it never settles."""
    above = np.nonzero(err >= threshold)[0]
    if above.size == 0:
        return float(t[0])
    if above[-1] + 1 >= t.size:
        return math.inf
    return float(t[above[-1] + 1])
