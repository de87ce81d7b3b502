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
