"""Periods as the page shows and reads them (s): the slider's bounds, typed text to a number and back.

Periods are typed as text and parsed here: "1e3" is 1000 s (which the service refuses as too long),
never 13 s; a value out of range is refused with the service's reason, never rewritten.
"""

from __future__ import annotations

import math

#: The slider moves in steps of this many s; it starts just above T_min on this grid.
PERIOD_STEP = 0.1


def slider_bounds(t_min: float, nominal: float | None, current: float | None = None
                  ) -> tuple[float, float]:
    """(lowest, highest) period the slider offers, s.

    The lowest is T_min rounded up to the next multiple of PERIOD_STEP, strictly above T_min
    (a period equal to T_min reaches the velocity limit, which the CPG does not allow); the
    highest is 3 nominal periods, at least 30 s, and at least the `current` period (so a long
    period set elsewhere is shown where it is, not pinned at the end). Longer periods can be typed.
    """
    low = (math.floor(t_min / PERIOD_STEP + 1e-9) + 1) * PERIOD_STEP
    high = max(30.0, 3.0 * (nominal or 10.0))
    if current is not None and math.isfinite(current) and current > high:
        high = math.ceil(current)
    return round(low, 6), round(max(high, low + PERIOD_STEP), 6)


def parse_period(text: str) -> float | None:
    """The period a user typed, s, or None when it is not a number. No rounding, no clamping."""
    cleaned = text.strip().replace(",", ".").removesuffix("s").strip()
    try:
        return float(cleaned)
    except ValueError:
        return None


def format_period(period: float | None) -> str:
    """A period (s) as the page writes it: "12", "7.25"; "" for none (a posture)."""
    return "" if period is None else f"{round(period, 6):g}"
