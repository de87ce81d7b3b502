"""The named slots of the kernel's arrays and the Python side of the kernel: `pack` builds a
`Model` from a `cpg.reference.Model` at every switch, `make_data` the reused work arrays, and the
accessors are all the oscillators read of them (the layout is described in `cpg.kernel`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpg.numba_hooks import NO_REFCOUNT

#: How every kernel function is compiled: cached (see `cpg.kernel`), free of the GIL, a division by
#: zero giving inf (caught as NONFINITE, never an exception), and without numba's reference counting
#: (`cpg.numba_hooks.NO_REFCOUNT`: the kernel allocates nothing).
KERNEL_JIT = dict(cache=True, nogil=True, error_model="numpy", **NO_REFCOUNT)

STIFF = 3  # internal: RK4 declined the step (dt beyond its stability region); never returned to callers
BOUNDED, UNBOUNDED = 0, 1

# slots of a Model (and the blend row of scal)
ACTIVE, PREVIOUS, BLEND = 0, 1, 2
# params rows: the limits and gains, then constants made of them alone (packed once per switch
# instead of computed at every evaluation): 1/d_y, 1/d_v, (D/B) d_v, 2 d_v/d_y, 2 d_v^2/d_y
P_Y_AVG, P_D_Y, P_D_V, P_B, P_K, P_D, P_INV_DY, P_INV_DV, P_FAST, P_2DV_DY, P_2DV2_DY = range(11)
P_ROWS = 11
# coef rows (each n wide: the joints contiguous, so a step sums each harmonic over the joints in
# one vector loop): the offset, then cos (M rows), then sin (M rows)
C_OFFSET, C_COS = 0, 1
# scal entries; S_P_ROOTS: log2 p when p is a power of two up to 2^MAX_P_ROOTS (the saturation by
# squarings and square roots), else -1 (by pow)
S_OMEGA, S_GAMMA, S_P, S_KIND, S_HARMONICS, S_P_ROOTS = range(6)
S_SIZE = 6
MAX_P_ROOTS = 6
# entries of the blend row
B_ACTIVE, B_WEIGHT, B_PHASE_OFFSET, B_ELAPSED, B_DURATION = range(5)
# aux entries
A_V, A_U_MAX, A_FAST = range(3)
AUX_SIZE = 3
# trig rows: cos and sin of the harmonics (M wide), then a blend's scratch (2n+1 wide): the old
# motion's derivative and its aux, then per-joint intermediates of `rhs` (n wide; see there)
TRIG_COS, TRIG_SIN, TRIG_K, TRIG_AUX = range(4)
(R_F, R_F1, R_F2, R_A, R_B, R_INV_GP, R_G_P, R_E1, R_E2, R_T1, R_T2, R_SECH2, R_SAT, R_DSAT,
 R_PSI) = range(4, 19)
TRIG_ROWS = 19
# work rows, backup rows
W_XS, W_K2, W_K3, W_K4, W_KN, W_AUX = range(6)   # W_AUX: a candidate state's aux (AUX_SIZE of it)
WORK_ROWS = 6
BK_X, BK_K, BK_AUX = range(3)
BACKUP_ROWS = 3


class Model(NamedTuple):
    """The motions a step follows (see the module docstring for the named slots)."""

    params: np.ndarray   # (2, P_ROWS, n)
    coef: np.ndarray     # (2, 1 + 2M, n)
    scal: np.ndarray     # (3, S_SIZE): ACTIVE, PREVIOUS, BLEND rows


class Data(NamedTuple):
    """Work arrays of a step for n joints and up to M harmonics."""

    trig: np.ndarray     # (TRIG_ROWS, max(M, 2n+1))
    work: np.ndarray     # (WORK_ROWS, 2n+1)
    backup: np.ndarray   # (BACKUP_ROWS, 2n+1): the stiff fallback's saved x, k, aux
    jac: np.ndarray      # (2n+1, 2n+1): implicit Euler's matrix


def pack(model, kind: int, previous: Model | None = None, blend_duration: float = 0.0,
         phase_offset: float = 0.0) -> Model:
    """The kernel `Model` of the active `cpg.reference.Model`; with `previous` (the packed model in
    use so far) and blend_duration > 0 (s), the PREVIOUS slot holds the motion blended out of, seen
    at phase phi + phase_offset (s)."""
    m = model.cos.shape[1]
    M = m
    blending = previous is not None and blend_duration > 0
    if blending:
        M = max(m, int(previous.scal[ACTIVE, S_HARMONICS]))
    n = model.offset.shape[0]
    params = np.zeros((2, P_ROWS, n))
    coef = np.zeros((2, 1 + 2 * M, n))
    scal = np.zeros((3, S_SIZE))
    scal[BLEND, B_WEIGHT] = 1.0
    params[ACTIVE, P_Y_AVG], params[ACTIVE, P_D_Y], params[ACTIVE, P_D_V] = model.y_avg, model.d_y, model.d_v
    params[ACTIVE, P_B], params[ACTIVE, P_K], params[ACTIVE, P_D] = model.B, model.K, model.D
    coef[ACTIVE, C_OFFSET] = model.offset
    coef[ACTIVE, C_COS:C_COS + m] = model.cos.T
    coef[ACTIVE, C_COS + M:C_COS + M + m] = model.sin.T
    scal[ACTIVE, S_OMEGA], scal[ACTIVE, S_GAMMA], scal[ACTIVE, S_P] = model.omega, model.gamma, model.p
    scal[ACTIVE, S_KIND], scal[ACTIVE, S_HARMONICS] = kind, m
    scal[ACTIVE, S_P_ROOTS] = _p_roots(float(model.p))
    _derived(params[ACTIVE])
    if blending:
        pm = int(previous.scal[ACTIVE, S_HARMONICS])
        pM = harmonics_of(previous)
        old = previous.coef[ACTIVE]
        params[PREVIOUS] = previous.params[ACTIVE]
        coef[PREVIOUS, C_OFFSET] = old[C_OFFSET]
        coef[PREVIOUS, C_COS:C_COS + pm] = old[C_COS:C_COS + pm]
        coef[PREVIOUS, C_COS + M:C_COS + M + pm] = old[C_COS + pM:C_COS + pM + pm]
        scal[PREVIOUS] = previous.scal[ACTIVE]
        scal[BLEND, B_ACTIVE], scal[BLEND, B_WEIGHT], scal[BLEND, B_PHASE_OFFSET] = 1.0, 0.0, phase_offset
        scal[BLEND, B_ELAPSED], scal[BLEND, B_DURATION] = 0.0, blend_duration
    return Model(params, coef, scal)


def _p_roots(p: float) -> int:
    """log2 p for p = 2, 4, ..., 2^MAX_P_ROOTS (p = 1 too: no root), else -1."""
    for roots in range(MAX_P_ROOTS + 1):
        if p == 2.0 ** roots:
            return roots
    return -1


def _derived(rows: np.ndarray) -> None:
    """Fill the derived params rows of one slot (P_ROWS, n) from its limits and gains."""
    with np.errstate(divide="ignore", invalid="ignore"):   # the unbounded model has no D (zeros)
        rows[P_INV_DY] = 1.0 / rows[P_D_Y]
        rows[P_INV_DV] = 1.0 / rows[P_D_V]
        rows[P_FAST] = rows[P_D] / rows[P_B] * rows[P_D_V]
        rows[P_2DV_DY] = 2.0 * rows[P_D_V] / rows[P_D_Y]
        rows[P_2DV2_DY] = 2.0 * rows[P_D_V] ** 2 / rows[P_D_Y]


def make_data(n: int, harmonics: int) -> Data:
    """Fresh work arrays for n joints and up to `harmonics` harmonics."""
    N = 2 * n + 1
    return Data(np.zeros((TRIG_ROWS, max(int(harmonics), N))), np.zeros((WORK_ROWS, N)),
                np.zeros((BACKUP_ROWS, N)), np.zeros((N, N)))


def harmonics_of(model: Model) -> int:
    """Columns of the trig table a step with `model` needs (M)."""
    return (model.coef.shape[1] - 1) // 2


def make_aux(count: int | None = None) -> np.ndarray:
    """A zeroed aux vector (AUX_SIZE,), or (count, AUX_SIZE) for a batch."""
    return np.zeros(AUX_SIZE if count is None else (count, AUX_SIZE))


# -- accessors for the oscillators (Python side) ---------------------------------------------------
def psi_exponent(model: Model) -> float:
    """The saturation exponent p of the active motion; 0.0 means the exact psi."""
    return float(model.scal[ACTIVE, S_P])


def blend_weight(model: Model) -> float:
    """Weight of the active motion during a blended switch; 1.0 when no blend is active."""
    return float(model.scal[BLEND, B_WEIGHT]) if model.scal[BLEND, B_ACTIVE] else 1.0


def set_gamma(model: Model, gamma: float) -> None:
    """Change gamma of both slots in place (a blend in progress goes on)."""
    model.scal[ACTIVE, S_GAMMA] = model.scal[PREVIOUS, S_GAMMA] = gamma


def lyapunov(aux: np.ndarray) -> float:
    """V at the state `aux` was measured at."""
    return float(aux[A_V])


def fast_rate(aux: np.ndarray) -> float:
    """The stiff rate (1/s) at the state `aux` was measured at (see `rhs`)."""
    return float(aux[A_FAST])
