"""Step outcomes, shared by the compiled kernel, the numpy reference and the oscillators."""

from __future__ import annotations

from enum import IntEnum

#: Plain integers for the compiled kernel (numba reads them as constants).
OK, NONFINITE, PSI_DOMAIN = 0, 1, 2


class StepStatus(IntEnum):
    """Outcome of a step. Anything but OK means the state was left as it was before the step."""

    OK = OK
    NONFINITE = NONFINITE      # a stage produced NaN/inf (e.g. stiff start at a limit)
    PSI_DOMAIN = PSI_DOMAIN    # exact psi asked for, but |u| >= 1 (use the saturation)
