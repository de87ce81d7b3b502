"""Suite-wide settings.

Hypothesis: during development every run draws new examples (exploration); under CI (CI set) the
examples are derandomized, so a submission's result does not depend on the draw of the day. A
failure found while exploring is kept in .hypothesis/ and replayed first on the next local run.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")

# The service starts still (nothing moves until an operator plays something). Most tests here
# were written for a station that plays at once; they run in the demo mode
# (`--start-moving horizontal_circle`, inherited by every `icpg serve` subprocess too). The tests
# of the default (tests/test_station*.py) pass `start_moving=None` or clear the variable.
os.environ.setdefault("ICPG_START_MOVING", "horizontal_circle")
