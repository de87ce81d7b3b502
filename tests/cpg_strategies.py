"""Hypothesis strategies shared by the cpg tests: random limits, feasible motions, initial states."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

import cpg


@st.composite
def limits(draw, n: int | None = None) -> cpg.JointLimits:
    n = draw(st.integers(1, 7)) if n is None else n
    centre = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)))
    half = np.array(draw(st.lists(st.floats(0.3, 3.0), min_size=n, max_size=n)))
    vmax = np.array(draw(st.lists(st.floats(0.3, 4.0), min_size=n, max_size=n)))
    return cpg.JointLimits(centre - half, centre + half, vmax)


@st.composite
def feasible_motion(draw, lim: cpg.JointLimits, theorem2_target: float | None = None) -> tuple[cpg.FourierMotion, float]:
    """A random Fourier motion strictly inside `lim`, and a period at which |f'| < v_max.

    With theorem2_target (in (0, 1)) the period is chosen so Theorem 2's margin equals it, which makes
    the exact psi safe from every state.
    """
    n = lim.n
    m = draw(st.integers(1, 8))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    span = draw(st.floats(0.1, 0.8))                      # fraction of the half range used
    decay = 1.0 / np.arange(1, m + 1) ** 2
    cos = rng.normal(size=(n, m)) * decay
    sin = rng.normal(size=(n, m)) * decay
    amp = np.abs(cos).sum(axis=1) + np.abs(sin).sum(axis=1)
    room = lim.half_range * span
    centre_shift = rng.uniform(-0.2, 0.2, n) * lim.half_range * (1 - span)
    scale = room / np.maximum(amp, 1e-9) * 0.5
    cos *= scale[:, None]
    sin *= scale[:, None]
    offset = lim.center + centre_shift
    motion = cpg.FourierMotion(offset, cos, sin, period=draw(st.floats(2.0, 10.0)))
    if theorem2_target is None:
        period = motion.t_min(lim) * draw(st.floats(1.05, 3.0))
    else:
        margin = motion.theorem2_margin(lim, motion.period)
        period = motion.period * margin / theorem2_target
    # periods of real cyclic motions (0.5 s to 15 s); a longer period only makes it easier
    return motion, max(period, 1.0)


@st.composite
def inside_state(draw, lim: cpg.JointLimits, fraction: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Random (position, velocity) strictly inside the limits (within `fraction` of the range)."""
    n = lim.n
    a = np.array(draw(st.lists(st.floats(-fraction, fraction), min_size=n, max_size=n)))
    b = np.array(draw(st.lists(st.floats(-fraction, fraction), min_size=n, max_size=n)))
    return lim.center + a * lim.half_range, b * lim.max_velocity
