"""Periodic signals on a uniform grid: spectral derivatives, the periodic cart-table solution,
and Fourier fits in the `cpg.FourierMotion` coefficient layout."""

from __future__ import annotations

import numpy as np


def angular_frequencies(count: int, period: float) -> np.ndarray:
    """(count//2 + 1,) angular frequencies (rad/s) of the rfft bins of `count` samples over `period` s."""
    return 2.0 * np.pi * np.fft.rfftfreq(count, d=period / count)


def derivative(samples: np.ndarray, period: float, order: int = 1) -> np.ndarray:
    """d^order/dt^order of a periodic signal sampled at t_j = j period / N (axis 0), by FFT.

    Args:
        samples: (N, ...) one period, uniform grid, N even.
        period: its length (s).
    Returns: (N, ...) the derivative (units per s^order). The Nyquist bin is dropped.
    """
    n = samples.shape[0]
    spec = np.fft.rfft(samples, axis=0)
    w = angular_frequencies(n, period).reshape((-1,) + (1,) * (samples.ndim - 1))
    spec = spec * (1j * w) ** order
    if n % 2 == 0:
        spec[-1] = 0.0
    return np.fft.irfft(spec, n=n, axis=0)


def cart_table_com(zmp_periodic: np.ndarray, period: float, com_height: float, gravity: float) -> np.ndarray:
    """The periodic COM path x with  g zmp = g x - h x''  (cart-table model), by FFT.

    Args:
        zmp_periodic: (N,) periodic part of the ZMP path (m) on a uniform grid over `period` (s).
        com_height: h, mean COM height (m).
    Returns: (N,) the unique periodic solution x (m).
    """
    n = zmp_periodic.shape[0]
    w = angular_frequencies(n, period)
    spec = np.fft.rfft(zmp_periodic) / (1.0 + (com_height / gravity) * w ** 2)
    return np.fft.irfft(spec, n=n)


def fourier_coefficients(samples: np.ndarray, harmonics: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares Fourier fit of one period (uniform grid) with `harmonics` harmonics.

    Args:
        samples: (N, n) one period per column, N > 2 harmonics.
    Returns: offset (n,), cos (n, harmonics), sin (n, harmonics) such that
        f(t) = offset + sum_k cos[:, k-1] cos(2 pi k t / P) + sin[:, k-1] sin(2 pi k t / P).
    """
    n = samples.shape[0]
    if n <= 2 * harmonics:
        raise ValueError(f"{n} samples cannot carry {harmonics} harmonics (need more than {2 * harmonics})")
    spec = np.fft.rfft(samples, axis=0)
    offset = spec[0].real / n
    cos = (2.0 / n) * spec[1:harmonics + 1].real.T
    sin = -(2.0 / n) * spec[1:harmonics + 1].imag.T
    return offset, np.ascontiguousarray(cos), np.ascontiguousarray(sin)


def shift_coefficients(cos: np.ndarray, sin: np.ndarray, period: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of g(t) = f(t + shift) from those of f (same layout as `fourier_coefficients`)."""
    k = np.arange(1, cos.shape[1] + 1)
    c, s = np.cos(2 * np.pi * k * shift / period), np.sin(2 * np.pi * k * shift / period)
    return cos * c + sin * s, sin * c - cos * s
