"""Suite-wide settings.

Hypothesis profiles (the number of examples is the profile's, never a test's): during development
every run draws new examples (exploration); `fast` draws fewer (the developer's tier); under CI (CI
set) the examples are derandomized, so a submission's result does not depend on the draw of the day. A
failure found while exploring is kept in .hypothesis/ and replayed first on the next local run.
"""

import os

import pytest
from hypothesis import settings

#: examples per property in the whole suite (what CI runs) and in the developer's tier
#: (`make test-fast` passes `--hypothesis-profile=fast`): the same properties, fewer draws
EXAMPLES, FAST_EXAMPLES = 25, 5
# no per-example deadline: several properties integrate seconds of the oscillator per example,
# and on a shared 2-core host how long that takes says nothing about the code
settings.register_profile("ci", derandomize=True, print_blob=True, max_examples=EXAMPLES,
                          deadline=None)
settings.register_profile("dev", print_blob=True, max_examples=EXAMPLES, deadline=None)
settings.register_profile("fast", print_blob=True, max_examples=FAST_EXAMPLES, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")

# The service starts still (nothing moves until an operator plays something). Most tests here
# were written for a station that plays at once; they run in the demo mode
# (`--start-moving horizontal_circle`, inherited by every `icpg serve` subprocess too). The tests
# of the default (tests/test_station*.py) pass `start_moving=None` or clear the variable.
os.environ.setdefault("ICPG_START_MOVING", "horizontal_circle")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Files with slow or browser tests first, those with the longest `timeout` mark ahead of the
    rest, the order within a file kept: on several workers the longest files then start at once
    instead of last, so no worker waits alone at the end."""
    slow_files: dict[object, float] = {}
    for item in items:
        if item.get_closest_marker("slow") or item.get_closest_marker("browser"):
            mark = item.get_closest_marker("timeout")
            limit = float(mark.args[0]) if mark is not None and mark.args else 0.0
            slow_files[item.path] = max(slow_files.get(item.path, 0.0), limit)
    items.sort(key=lambda item: (item.path not in slow_files, -slow_files.get(item.path, 0.0)))
