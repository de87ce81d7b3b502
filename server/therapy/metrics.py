"""Therapy measures from sampled signals: smoothness, repetitions, range of motion, path error, speed.

Pure numpy (no server, robot or plotting code), so a report can run in any worker. Units: s, m,
rad at the inputs; the results say theirs (mm, cm/s, deg where named so).

- `sparc(speed, fs)`: spectral arc length (Balasubramanian, Melendez-Calderon, Burdet 2012;
  Balasubramanian, Melendez-Calderon, Roby-Brami, Burdet 2015), the smoothness measure of the
  rehabilitation literature. Closer to 0 is smoother; a minimum-jerk bell scores about -1.41.
- `sparc_per_repetition(speed, fs, cycles)`: the same for every whole repetition.
- `cycles(phase, period)` / `repetitions(phase, period)`: repetitions from the CPG phase.
- `range_of_motion(q, lower, upper)`: per joint, the range used and its share of the allowed one.
- `path_error(points, desired)`: distance to a desired closed path (mm).
- `ee_speed(points, t)`, `peak_speed_cm_s(speed)`: end-effector speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

#: SPARC parameters (Balasubramanian et al. 2015): zero-padding levels, largest cut-off (Hz), amplitude threshold.
SPARC_PAD_LEVEL = 4
SPARC_FC_MAX = 10.0
SPARC_AMP_THRESHOLD = 0.05


def sparc(speed: ArrayLike, fs: float, *, pad_level: int = SPARC_PAD_LEVEL, fc_max: float = SPARC_FC_MAX,
          amp_threshold: float = SPARC_AMP_THRESHOLD) -> float:
    """Spectral arc length of a speed profile (dimensionless, <= 0; closer to 0 is smoother).

    The method of Balasubramanian et al. (2015, J NeuroEng Rehabil 12:112), as their reference code:
    the magnitude spectrum |V(f)| of the speed profile, zero-padded to
    nfft = 2^(ceil(log2 N) + pad_level) points, normalised by its maximum (its value at 0 Hz for a
    speed profile); the adaptive cut-off frequency fc is the highest frequency up to `fc_max` at
    which the normalised magnitude is still >= `amp_threshold` (the band starts at the first such
    frequency, 0 Hz for a speed profile); SPARC is minus the arc length of the normalised spectrum
    over [0, fc] with the frequency axis scaled by 1/fc:

        SPARC = - sum_k sqrt( (df_k / fc)^2 + (dV_k)^2 )

    Parameters as the paper's defaults: pad_level 4, fc_max 10 Hz, amp_threshold 0.05.
    A minimum-jerk bell gives about -1.41; sub-movements, tremor and noise make it more negative.

    Args:
        speed: (N,) speed samples (any unit: the spectrum is normalised), N >= 2, equally spaced.
        fs: sampling rate (Hz).

    Raises:
        ValueError: fewer than 2 samples, non-finite values, fs <= 0, or an all-zero profile.
    """
    v = np.asarray(speed, dtype=np.float64).ravel()
    if v.size < 2:
        raise ValueError(f"SPARC needs at least 2 speed samples, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError("SPARC: the speed profile has non-finite samples")
    if not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"SPARC: fs is {fs!r}; it must be a sampling rate > 0 Hz")
    nfft = int(2 ** (math.ceil(math.log2(v.size)) + pad_level))
    mag = np.abs(np.fft.rfft(v, nfft))
    peak = float(mag.max())
    if not peak > 0:
        raise ValueError("SPARC: the speed profile is zero everywhere")
    mag /= peak
    f = np.arange(mag.size) * (fs / nfft)
    keep = f <= fc_max
    f, mag = f[keep], mag[keep]
    above = np.flatnonzero(mag >= amp_threshold)
    f, mag = f[above[0]: above[-1] + 1], mag[above[0]: above[-1] + 1]
    if f.size < 2:
        return 0.0
    span = f[-1] - f[0]
    return -float(np.sum(np.sqrt((np.diff(f) / span) ** 2 + np.diff(mag) ** 2)))


def cycles(phase: ArrayLike, period: ArrayLike) -> np.ndarray:
    """Cumulative repetitions (N,) at each sample from the CPG phase (s) and period (s).

    phase: (N,) phi in s (it runs at rate 1 once converged; a motion with period T repeats every
    T of phase). period: a scalar or (N,) s; NaN (a posture) counts nothing. Each increment
    dphi_k / T_k is summed; increments outside [0, T/2) are re-anchorings of the phase at a
    motion switch, not movement, and count nothing (so samples must come faster than 2 per period).
    The first sample is 0.
    """
    phase = np.asarray(phase, dtype=np.float64).ravel()
    period = np.broadcast_to(np.asarray(period, dtype=np.float64), phase.shape)
    if phase.size == 0:
        return np.zeros(0)
    dphi = np.diff(phase)
    T = period[1:]
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(dphi) & np.isfinite(T) & (T > 0) & (dphi >= 0) & (dphi < 0.5 * T)
    inc = np.where(ok, dphi / np.where(ok, T, 1.0), 0.0)
    return np.concatenate([[0.0], np.cumsum(inc)])


def repetitions(phase: ArrayLike, period: ArrayLike, interruptions: int = 0) -> int:
    """Whole repetitions completed: floor of the phase travelled / period (see `cycles`), a
    repetition that ends within one sample of the last sample counted as complete (a set of N
    repetitions ends at the loop period its N-th cycle completes, up to one recording interval
    after the last sample of the set).

    The loop counts a set's cycles at every loop period; the samples miss what moved inside
    one sample interval where the phase re-anchored (a switch, a resume: that step counts
    nothing), and a stop or a restart inside the set (`interruptions`) may drop a sample: each
    allows one more sample of slack."""
    phase = np.asarray(phase, dtype=np.float64).ravel()
    c = cycles(phase, period)
    if c.size == 0:
        return 0
    steps = np.diff(c)
    steps = steps[steps > 0]
    last_step = float(np.median(steps)) if steps.size else 0.0
    T = np.broadcast_to(np.asarray(period, dtype=np.float64), phase.shape)[1:]
    dphi = np.diff(phase)
    with np.errstate(invalid="ignore"):
        reanchored = int(np.sum(np.isfinite(dphi) & np.isfinite(T) & (T > 0)
                                & ((dphi < 0) | (dphi >= 0.5 * T))))
    slack = 1.01 + interruptions + reanchored
    return int(math.floor(c[-1] + slack * last_step + 1e-9))


def sparc_per_repetition(speed: ArrayLike, fs: float, cycle_count: ArrayLike, *, min_samples: int = 8) -> np.ndarray:
    """SPARC of each whole repetition: (R,) for the R complete cycles in `cycle_count`.

    speed: (N,) samples at fs Hz; cycle_count: (N,) cumulative repetitions (`cycles`). Repetition
    r is the samples with r <= cycle_count < r + 1; the last, unfinished one is left out, and so
    is a repetition of fewer than `min_samples` samples.
    """
    speed = np.asarray(speed, dtype=np.float64).ravel()
    c = np.asarray(cycle_count, dtype=np.float64).ravel()
    if speed.shape != c.shape:
        raise ValueError(f"speed has {speed.size} samples but cycle_count has {c.size}")
    whole = int(math.floor(c[-1] + 1e-9)) if c.size else 0
    rep = np.floor(c + 1e-9).astype(np.int64)
    out = []
    for r in range(whole):
        seg = speed[rep == r]
        if seg.size >= min_samples and np.max(np.abs(seg)) > 0:
            out.append(sparc(seg, fs))
    return np.asarray(out)


@dataclass(frozen=True)
class RangeOfMotion:
    """Per joint (n,): the range used against the allowed one.

    Attributes:
        used_min, used_max: extremes reached (rad).
        used: used_max - used_min (rad).
        allowed: upper - lower (rad).
        share: used / allowed, 0..1 (may exceed 1 only if the samples leave the limits).
        lower, upper: the limits measured against (rad).
    """

    used_min: np.ndarray
    used_max: np.ndarray
    used: np.ndarray
    allowed: np.ndarray
    share: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def outside(self) -> np.ndarray:
        """(n,) bool: the joint went below its lower or above its upper limit."""
        return (self.used_min < self.lower) | (self.used_max > self.upper)

    def to_dict(self) -> dict[str, list[float] | list[int]]:
        """JSON-ready, in deg (share 0..1; outside: the joints' indices from 0)."""
        return {"used_min_deg": np.degrees(self.used_min).tolist(), "used_max_deg": np.degrees(self.used_max).tolist(),
                "used_deg": np.degrees(self.used).tolist(), "allowed_deg": np.degrees(self.allowed).tolist(),
                "share": self.share.tolist(), "outside": [int(j) for j in np.flatnonzero(self.outside)]}


def range_of_motion(q: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> RangeOfMotion:
    """Range of motion used per joint: q (N, n) rad against lower, upper (n,) rad (N >= 1)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    if q.shape[0] == 0:
        raise ValueError("range of motion needs at least one sample")
    if lower.shape != (q.shape[1],) or upper.shape != (q.shape[1],):
        raise ValueError(f"q has {q.shape[1]} joints but the limits have {lower.shape} and {upper.shape}")
    if not np.all(upper > lower):
        raise ValueError("every upper limit must be above its lower limit")
    lo, hi = np.nanmin(q, axis=0), np.nanmax(q, axis=0)
    allowed = upper - lower
    return RangeOfMotion(lo, hi, hi - lo, allowed, (hi - lo) / allowed, lower.copy(), upper.copy())


@dataclass(frozen=True)
class PathError:
    """Distance of sampled points to a desired path.

    Attributes:
        mean_mm, max_mm: over the points (mm).
        distances_mm: (N,) per point (mm).
    """

    mean_mm: float
    max_mm: float
    distances_mm: np.ndarray


def distance_to_polyline(points: ArrayLike, polyline: ArrayLike, *, closed: bool = True,
                         chunk: int = 4096) -> np.ndarray:
    """(N,) distance (m) from each point (N, 3) to the nearest point of the polyline (M, 3) m.

    closed: the last vertex joins the first (a periodic path). Exact segment distances, in chunks
    of `chunk` points (memory O(chunk * M)).
    """
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    v = np.atleast_2d(np.asarray(polyline, dtype=np.float64))
    if v.shape[0] == 0:
        raise ValueError("the desired path has no points")
    a = v
    b = np.roll(v, -1, axis=0) if closed else v[1:]
    a = a if closed else v[:-1]
    if a.shape[0] == 0:  # one vertex: distance to that point
        return np.linalg.norm(p - v[0], axis=1)
    ab = b - a                                            # (S, 3)
    ab2 = np.einsum("ij,ij->i", ab, ab)
    ab2 = np.where(ab2 > 0, ab2, 1.0)
    out = np.empty(p.shape[0])
    for s in range(0, p.shape[0], chunk):
        pc = p[s: s + chunk]
        ap = pc[:, None, :] - a[None, :, :]               # (C, S, 3)
        u = np.clip(np.einsum("csk,sk->cs", ap, ab) / ab2, 0.0, 1.0)
        d = ap - u[..., None] * ab[None, :, :]
        out[s: s + chunk] = np.sqrt(np.min(np.einsum("csk,csk->cs", d, d), axis=1))
    return out


def path_error(points: ArrayLike, desired: ArrayLike, *, closed: bool = True) -> PathError:
    """End-effector path error: points (N, 3) m against the desired path (M, 3) m, in mm."""
    d = distance_to_polyline(points, desired, closed=closed) * 1e3
    if d.size == 0:
        raise ValueError("path error needs at least one point")
    return PathError(float(np.mean(d)), float(np.max(d)), d)


def ee_speed(points: ArrayLike, t: ArrayLike) -> np.ndarray:
    """End-effector speed (N,) m/s from positions (N, 3) m at times t (N,) s (central differences)."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if p.shape[0] < 2:
        return np.zeros(p.shape[0])
    return np.linalg.norm(np.gradient(p, t, axis=0), axis=1)


def peak_speed_cm_s(speed: ArrayLike) -> float:
    """Largest speed in cm/s of a speed profile in m/s (0 for none)."""
    s = np.asarray(speed, dtype=np.float64)
    return float(np.nanmax(s) * 100.0) if s.size else 0.0
