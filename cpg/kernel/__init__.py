"""The compiled (numba) oscillator kernel: the same equations as `cpg.reference`, written as loops.

Its arguments come in two named records, in the style of Pinocchio's Model/Data:

- `Model` (built by `pack` at every switch): what a step reads about the motions in use. Two
  slots, ACTIVE (the motion now followed) and PREVIOUS (the motion a blended switch comes from):
      params (2, P_ROWS, n): per joint P_Y_AVG, P_D_Y, P_D_V (limits) and P_B, P_K, P_D (gains),
             then what `rhs` needs of them alone, packed once here instead of computed at every
             evaluation: P_INV_DY, P_INV_DV, P_FAST ((D/B) d_v), P_2DV_DY, P_2DV2_DY;
      coef   (2, 1 + 2M, n): row C_OFFSET, then the cos rows C_COS + k, then the sin rows
             C_COS + M + k (M >= each slot's harmonics, zero padded; the joints contiguous);
      scal   (3, S_SIZE): rows ACTIVE and PREVIOUS: S_OMEGA (rad/s), S_GAMMA, S_P (0 = exact
             psi), S_KIND (BOUNDED or UNBOUNDED), S_HARMONICS, S_P_ROOTS (log2 p for p a power of
             two, else -1); row BLEND: B_ACTIVE (0/1), B_WEIGHT of the active slot, B_PHASE_OFFSET
             of the previous slot (s), B_ELAPSED and B_DURATION (s).
- `Data` (`make_data`, reused): the work arrays a step writes: trig (TRIG_ROWS, max(M, 2n+1)) rows
  TRIG_COS/TRIG_SIN, a blend's scratch TRIG_K/TRIG_AUX and the per-joint intermediates of `rhs`
  (R_*); work (WORK_ROWS, 2n+1) rows W_XS, W_K2, W_K3, W_K4, W_KN, W_AUX; backup (BACKUP_ROWS,
  2n+1) rows BK_X, BK_K, BK_AUX (the stiff fallback's saved state); jac (2n+1, 2n+1).
- The state x (2n+1,) = [s1 (n), s2 (n), phi] and its derivative k travel together: RK4's last
  evaluation at the new state is kept as the next step's first stage (first-same-as-last), and it
  gives the outputs (ddy) at no extra cost. aux (AUX_SIZE,) holds A_V, A_U_MAX, A_FAST at the
  current state.

The compiled functions take the records' arrays as separate arguments (`*model, *data`): a
namedtuple or a structured array crossing from Python into numba costs about 1 us per array to
type-check, and inside numba a tuple of arrays costs reference counting at every access; flat
float arrays with named slots keep the step as fast as plain arrays. Nothing outside this package
indexes them: the oscillators use the accessors (`psi_exponent`, `blend_weight`, `set_gamma`,
`lyapunov`, `fast_rate`).
Kernels are compiled with `KERNEL_JIT`: error_model="numpy" (a division by zero gives inf, caught as
NONFINITE, never raises) and no reference counting (the kernel allocates nothing: every scratch
array is the Data's). It needs no BLAS or LAPACK (see `cpg.cli` for why that matters).

Modules, one job each: `layout` (the named slots, `pack`, `make_data`, the accessors), `equations`
(the right-hand side `rhs`), `steps` (RK4, implicit Euler, `robust_step`, the blend clock), `loops`
(`outputs`, `advance`, `step_batch`). Every compiled function is cached (`cache=True`); numba
checks a cached function only against the file it is defined in, and bakes in the constants
it reads, so after editing one of these modules delete `cpg/kernel/__pycache__` (or the
NUMBA_CACHE_DIR folder) before trusting a run of the others.
"""

from cpg.kernel.equations import rhs
from cpg.kernel.layout import (A_FAST, A_U_MAX, A_V, ACTIVE, AUX_SIZE, B_ACTIVE, B_DURATION, B_ELAPSED,
                               B_PHASE_OFFSET, B_WEIGHT, BACKUP_ROWS, BK_AUX, BK_K, BK_X, BLEND, BOUNDED,
                               C_COS, C_OFFSET, KERNEL_JIT, P_B, P_D, P_D_V, P_D_Y, P_K, P_ROWS, P_Y_AVG,
                               PREVIOUS, S_GAMMA, S_HARMONICS, S_KIND, S_OMEGA, S_P, S_SIZE, STIFF,
                               TRIG_COS, TRIG_ROWS, TRIG_SIN, UNBOUNDED, W_AUX, W_K2, W_K3, W_K4, W_KN, W_XS,
                               WORK_ROWS, Data, Model,
                               blend_weight, fast_rate, harmonics_of, lyapunov, make_aux, make_data, pack,
                               psi_exponent, set_gamma)
from cpg.kernel.loops import advance, outputs, step_batch
from cpg.kernel.steps import (MAX_HARMONIC_ADVANCE, MAX_SUBSTEP_CHANGE, MAX_SUBSTEPS, MIN_RK4_FRACTION,
                              RK4_STABLE, begin_step, end_step, implicit_euler_step, rk4_step, robust_step,
                              smoothstep)
from cpg.status import NONFINITE, OK, PSI_DOMAIN

__all__ = [
    "A_FAST", "A_U_MAX", "A_V", "ACTIVE", "AUX_SIZE", "B_ACTIVE", "B_DURATION", "B_ELAPSED",
    "B_PHASE_OFFSET", "B_WEIGHT", "BACKUP_ROWS", "BK_AUX", "BK_K", "BK_X", "BLEND", "BOUNDED", "C_COS",
    "C_OFFSET", "KERNEL_JIT", "MAX_HARMONIC_ADVANCE", "MAX_SUBSTEP_CHANGE", "MAX_SUBSTEPS",
    "MIN_RK4_FRACTION", "NONFINITE", "OK", "P_B", "P_D", "P_D_V", "P_D_Y", "P_K", "P_ROWS", "P_Y_AVG",
    "PREVIOUS", "PSI_DOMAIN", "RK4_STABLE", "S_GAMMA", "S_HARMONICS", "S_KIND", "S_OMEGA", "S_P",
    "S_SIZE", "STIFF", "TRIG_COS", "TRIG_ROWS", "TRIG_SIN", "UNBOUNDED", "W_AUX", "W_K2", "W_K3", "W_K4",
    "W_KN", "W_XS", "WORK_ROWS", "Data", "Model", "advance", "begin_step", "blend_weight", "end_step",
    "fast_rate", "harmonics_of", "implicit_euler_step", "lyapunov", "make_aux", "make_data", "outputs",
    "pack", "psi_exponent", "rhs", "rk4_step", "robust_step", "set_gamma", "smoothstep", "step_batch",
]
