"""Run the integrated CPG on the biped over a timeline of library motions and replay the
support: the numbers behind `icpg scenario biped` and `biped-modes`.

    from experiments.biped.run import PAPER_TIMELINE, run_timeline
    result = run_timeline(PAPER_TIMELINE, t_end=70.0)
    result.replay.zmp_margin.min()      # > 0: the ZMP stayed inside the support polygon
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cpg import timeline as tl
from experiments.biped import catalog, contact
from experiments.biped import model as M

#: the paper's timeline: (switch time s, library motion)
PAPER_TIMELINE: tuple[tuple[float, str], ...] = (
    (0.0, "walk_L50_T2"), (12.0, "walk_L50_T1"), (23.0, "walk_L80_T1.7"), (37.0, "walk_L50_T2"),
    (48.0, "walk_L20_T4"), (58.0, "walk_L10_T4"), (68.0, "standing"),
)
PAPER_T_END = 70.0
PAPER_GAINS = {"B": 40.0, "K": 30.0, "D": 60.0, "gamma": 10.0}
#: RK4 step (s). With the paper's gains and gamma = 10 the fast gaits are stiff near the joint
#: bounds; the kernel covers a step beyond RK4's stability region by stable sub-steps, so 1 ms
#: runs (before that fallback the phase froze at >= 0.1 ms and the scenario needed 20 us), but
#: at 1 ms the 80 cm / 1.7 s gait can show a one-step spike of ddy (~140 rad/s^2, seen 6.5 s
#: into steady walking after some switch times); at 0.5 ms none was seen (see README).
DT = 5e-4
SAMPLE_EVERY = 1           # every 0.5 ms step is a sample of the ZMP replay


@dataclass
class TimelineResult:
    """Every CPG step of a run (N = steps + 1 samples, the first at t = 0).

    Attributes:
        t (N,) s; phase (N,) s: the phase of the entry's gait (the CPG's phi plus the shift a
            'support' switch put on it; during a morph the stride share times the new stride);
        motion (N,) index into `names` (-1: the start posture);
        y, dy, ddy (N, 6) rad, rad/s, rad/s^2; e1 (N, 6) s1 - g_p (shape space, 1);
        names: motion names in timeline order (the entries that took effect before the end);
        switch_times: (s) when each entry took effect; requested_times: (s) its timeline time;
        blends: (s) blend length of each switch; switch_at: the scheduling rule (run_timeline);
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
    requested_times: list
    blends: list
    switch_at: str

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


#: when a timeline entry takes effect: "time" (at its time, the paper) or the first sample after
#: it at which the walking gait in use is at this share of a step. Phase 0 is the middle of A's
#: single support, double support spans shares 0.45-0.55 of every step (B lands at 0.45, A at
#: 1.45): 0.7 = early single support, 0.15 T after a landing (of B: its stance; 1.7: A's stance),
#: 0.0 = mid-stance, 0.5 = the middle of a double support.
#: name -> (share of a step, counted modulo this many steps: 1 = either leg, 2 = one leg). With
#: "early-single-support" a switch to a longer step waits for B's stance (0.7 modulo 2): entered
#: in A's, 50/1 -> 80/1.7 leaves the ZMP outside (README).
SWITCH_FRACTIONS = {"early-single-support": (0.7, 1), "early-single-support-a": (1.7, 2),
                    "early-single-support-b": (0.7, 2), "mid-stance": (0.0, 1), "double-support": (0.5, 1)}
SWITCH_AT = "early-single-support"
PHASE_ON_SWITCH = "support"
#: blend of the right-hand side at a switch: this share of the shorter step time (s) of the two gaits
BLEND_STEP_SHARE = 0.2
BLEND_POSTURE = 0.2       # s, when one side is the standing posture
#: gait -> gait: the desired motion morphs from the old gait to the new one over this many steps
#: (of the faster gait), through MORPH_PIECES intermediate gaits, each blended in over its piece
MORPH_STEPS = 0.7
MORPH_PIECES = 7


def interpolate(old, old_period: float, new, new_period: float, alpha: float):
    """The gait (1 - alpha) old + alpha new, both taken as functions of the stride share (their
    k-th harmonics mixed), played at the stride (1 - alpha) old_period + alpha new_period (s).
    Returns (cpg.FourierMotion, its period s)."""
    from cpg import FourierMotion

    m = max(old.harmonics, new.harmonics)
    old_cos, new_cos = (np.pad(x.cos, ((0, 0), (0, m - x.harmonics))) for x in (old, new))
    old_sin, new_sin = (np.pad(x.sin, ((0, 0), (0, m - x.harmonics))) for x in (old, new))
    period = (1.0 - alpha) * old_period + alpha * new_period
    motion = FourierMotion((1.0 - alpha) * old.offset + alpha * new.offset,
                           (1.0 - alpha) * old_cos + alpha * new_cos,
                           (1.0 - alpha) * old_sin + alpha * new_sin, period, name=new.name)
    return motion, period


def shifted(motion, shift: float):
    """The FourierMotion g(phi) = motion(phi + shift) (shift in s): the same cycle entered
    `shift` s further on, so the oscillator's phi can run on ('keep') while the gait is entered
    at a chosen point of its cycle."""
    from cpg import FourierMotion

    w = 2.0 * math.pi / motion.period * np.arange(1, motion.harmonics + 1)
    c, s = np.cos(w * shift), np.sin(w * shift)
    a, b = motion.cos, motion.sin
    return FourierMotion(motion.offset, a * c + b * s, b * c - a * s, motion.period, name=motion.name)


def blend_time(old, new, share: float = BLEND_STEP_SHARE, posture: float = BLEND_POSTURE) -> float:
    """Blend length (s) of a switch from gait entry `old` to `new`: `share` of the shorter step
    time, or `posture` s when either is a posture."""
    steps = [e.step_time for e in (old, new) if e.kind == "periodic"]
    if len(steps) < 2:
        return float(posture)
    return float(share * min(steps))


def run_timeline(timeline=PAPER_TIMELINE, *, t_end: float = PAPER_T_END, gains: dict | None = None,
                 dt: float = DT, sample_every: int = SAMPLE_EVERY, phase_on_switch: str = PHASE_ON_SWITCH,
                 switch_at: str = SWITCH_AT, blend_share: float | None = BLEND_STEP_SHARE,
                 blend_posture: float = BLEND_POSTURE, morph_steps: float = MORPH_STEPS,
                 morph_pieces: int = MORPH_PIECES,
                 library: catalog.GaitLibrary | None = None, start: str = "standing") -> TimelineResult:
    """Start at rest in the `start` posture, switch the desired motion as the timeline asks, and
    integrate the bounded CPG (RK4, dt) up to t_end; then replay the support from leg A.

    Args:
        timeline: [(time s, motion name)], times increasing, the first >= 0.
        gains: keywords of cpg.Gains (default the paper's B=40, K=30, D=60, gamma=10).
        dt: RK4 step (s); sample_every: keep one sample every so many steps (timeline times
            must fall on kept samples).
        phase_on_switch: 'support' (default): gait -> gait keeps the share of the stride (the
            same leg stands in the same part of its step) and morphs the desired motion from
            the old gait to the new one (see morph_steps); from or to a posture as 'nearest'.
            'nearest': the new cycle's point closest to the current state in the CPG's metric,
            switched at once (with a blend); 'keep': phi runs on (the paper).
        switch_at: 'time' (an entry takes effect at its time, the paper) or a key of
            SWITCH_FRACTIONS (default 'early-single-support'): it takes effect at the first
            sample from its time on at which the walking gait in use has crossed that share of
            a step, so at most one step time T of the old gait later; from a posture at its time.
        blend_share: 'nearest' / 'keep' switches between gaits blend the CPG's right-hand side
            over this share of the shorter step time (C2 weight: ddy continuous); None = no
            blends at all (ddy jumps at every switch, the paper).
        blend_posture: blend length (s) of a switch from or to a posture.
        morph_steps, morph_pieces: a 'support' switch between gaits installs morph_pieces
            intermediate gaits (Fourier coefficients and stride mixed linearly, weight j / pieces)
            one after the other over morph_steps steps of the faster gait, each blended in over
            its piece, the last one being the new gait.
    """
    from cpg import BoundedOscillator, Gains, StepStatus

    lib = catalog.load_gaits() if library is None else library
    limits = M.joint_limits()
    g = Gains(**(PAPER_GAINS if gains is None else gains))
    times = [float(t) for t, _ in timeline]
    names = [str(n) for _, n in timeline]
    if any(b <= a for a, b in zip(times, times[1:])) or times[0] < 0:
        raise ValueError(f"timeline times must increase from >= 0; got {times}")
    if phase_on_switch not in ("support", "nearest", "keep"):
        raise ValueError(f"phase_on_switch is {phase_on_switch!r}; allowed: 'support', 'nearest', 'keep'")
    if switch_at != "time" and switch_at not in SWITCH_FRACTIONS:
        raise ValueError(f"switch_at is {switch_at!r}; allowed: 'time', " + ", ".join(repr(k) for k in SWITCH_FRACTIONS))
    for n in names:
        lib[n]  # KeyError listing the valid names
    start_pos = lib[start].motion.offset.copy()
    osc = BoundedOscillator(limits, g, lib[start].motion, dt=dt, position=start_pos, velocity=np.zeros(6))
    h = dt * sample_every                                 # sample spacing (s)
    rows = int(round(t_end / h))
    hook = _SupportHook(lib, lib[start], names, rows * sample_every, sample_every, phase_on_switch, switch_at,
                        blend_share, blend_posture, morph_steps, morph_pieces)
    entries = tuple(tl.Entry(t, lib[name].motion) for t, name in zip(times, names))
    playback = tl.play(osc, tl.Timeline(entries, rows * h), sample_every=sample_every, hook=hook)
    if playback.status != StepStatus.OK:
        raise RuntimeError(f"CPG stopped at t = {osc.t:.4f} s with status {playback.status!r}")
    samples, motion_idx = playback.samples, playback.row_entry
    effective = [(s_ // sample_every) * h for s_ in playback.switch_steps]
    blends, segments = hook.blends, hook.segments
    t = np.arange(rows + 1) * h
    phase, y, dy, ddy = samples[:, 0].copy(), samples[:, 1:7], samples[:, 7:13], samples[:, 13:19]
    segments = [(step // sample_every, shift, scale) for step, shift, scale in segments]
    for (first, shift, scale), nxt in zip(segments, [s[0] for s in segments[1:]] + [rows]):
        phase[first + 1:nxt + 1] = (phase[first + 1:nxt + 1] + shift) * scale   # the library gait's phase
    names_run = names[:len(effective)]
    e1 = _shape_error(lib, names_run, motion_idx, phase, y, limits, start)
    rep = contact.replay(y, dy, ddy, root="a", root_x=0.0)
    return TimelineResult(t, phase, motion_idx, y, dy, ddy, e1, names_run, effective, rep, lib, phase_on_switch,
                          times[:len(effective)], blends, switch_at)


class _SupportHook(tl.Hook):
    """The biped's switching rule as a `cpg.timeline` hook: an entry takes effect at the next
    instant of the gait in use at the chosen share of a step (`due`), a gait -> gait 'support'
    switch installs the morph's intermediate gaits one piece after the other (`scheduled`), and the
    phase bookkeeping (shift and scale per segment) is kept for the library-phase column."""

    def __init__(self, lib, start, names, total: int, every: int, phase_on_switch: str, switch_at: str,
                 blend_share, blend_posture: float, morph_steps: float, morph_pieces: int):
        self.lib, self.names, self.total, self.every = lib, names, total, every
        self.phase_on_switch, self.switch_at = phase_on_switch, switch_at
        self.blend_share, self.blend_posture = blend_share, blend_posture
        self.morph_steps, self.morph_pieces = morph_steps, morph_pieces
        self.current = start
        self.cur_motion = start.motion        # unshifted motion in use (library phase)
        self.cur_period, self.cur_shift = None, 0.0   # stride played now (s, None = posture); phase shift (s)
        self.segments = [(0, 0.0, 1.0)]       # (first step, shift, scale): library phase = (phi + shift) scale
        self.blends: list[float] = []
        self.waiting: int | None = None       # entry whose switch instant is being waited for
        self.before = 0.0
        self.target, self.T = 0.0, 1.0
        self.pieces: list[tuple[int, int]] = []   # pending morph pieces: (step, j)
        self.morph = None

    # -- when an entry may take effect --------------------------------------------------------
    def due(self, osc, index, entry, step):
        if step >= self.total or self.pieces:
            return False
        if self.switch_at == "time" or self.cur_period is None:
            return True
        new = self.lib[self.names[index]]
        if self.waiting != index:
            # run on up to the next instant of the gait in use at the chosen share of a step
            share, modulo = SWITCH_FRACTIONS[self.switch_at]
            if new.kind != "periodic":                     # to a posture: either leg's stance
                share, modulo = share % 1.0, 1
            elif self.switch_at == "early-single-support" and new.step_length > self.current.step_length:
                share, modulo = share % 1.0, 2             # a longer step: in B's stance (see README)
            self.T = modulo * self.cur_period / 2.0
            self.target = share * self.cur_period / 2.0 - self.cur_shift
            self.before = (osc.phase - self.target) % self.T
            self.waiting = index
            return False
        after = (osc.phase - self.target) % self.T
        if after < self.before:                            # crossed a multiple of T (+ target)
            self.waiting = None
            return True
        self.before = after
        return False

    # -- how it is applied --------------------------------------------------------------------
    def switch(self, osc, index, entry, step):
        new = self.lib[self.names[index]]
        if self.phase_on_switch == "support" and self.cur_period is not None and new.kind == "periodic":
            # morph: intermediate gaits at the same stride share, each blended in over its piece
            pieces = max(1, int(self.morph_pieces))
            span = self.morph_steps * min(self.cur_period, new.nominal_period) / 2.0
            piece_rows = max(1, int(round(span / pieces / (osc.dt * self.every))))
            self.blends.append(piece_rows * (osc.dt * self.every) if self.blend_share is not None else 0.0)
            self.morph = (self.cur_motion, new)
            self.pieces = [(step + (j - 1) * piece_rows * self.every, j) for j in range(2, pieces + 1)]
            self._piece(osc, 1, pieces, step)
        else:
            b = 0.0 if self.blend_share is None else blend_time(self.current, new, self.blend_share, self.blend_posture)
            self.blends.append(b)
            osc.set_motion(new.motion, phase_on_switch="keep" if self.phase_on_switch == "keep" else "nearest", blend=b)
            self.cur_period, self.cur_motion = new.nominal_period, new.motion
            self.cur_shift = 0.0
            self.segments.append((step, 0.0, 1.0))
        self.current = new

    def _piece(self, osc, j: int, pieces: int, step: int) -> None:
        old_motion, new = self.morph
        # (as before the timeline runner: the stride mixed from the piece in use, not the old gait's)
        motion, period = interpolate(old_motion, self.cur_period, new.motion, new.nominal_period, j / pieces)
        share = ((osc.phase + self.cur_shift) % self.cur_period) / self.cur_period
        self.cur_shift = share * period - osc.phase
        osc.set_motion(shifted(motion, self.cur_shift), phase_on_switch="keep", blend=self.blends[-1])
        self.cur_period, self.cur_motion = period, motion
        self.segments.append((step, self.cur_shift, new.nominal_period / period))

    # -- the morph's later pieces -------------------------------------------------------------
    def wake(self, step):
        return self.pieces[0][0] if self.pieces and self.pieces[0][0] >= step else None

    def scheduled(self, osc, step):
        at, j = self.pieces.pop(0)
        if step < self.total:
            self._piece(osc, j, max(1, int(self.morph_pieces)), step)
        else:
            self.pieces = []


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
