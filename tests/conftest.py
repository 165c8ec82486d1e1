"""Test configuration: hypothesis profiles and the slow marker.

* ``ci`` (default): 200 examples per property.
* ``deep``: 2000 examples per property — ``MPCVERIFY_HYPOTHESIS=deep``.
* tests marked ``slow`` run only with ``MPCVERIFY_SLOW=1`` (or ``-m slow``).
"""

import os

import matplotlib
import pytest
from hypothesis import HealthCheck, settings

matplotlib.use("Agg")

settings.register_profile(
    "ci", max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.register_profile(
    "deep", max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow],
)


def pytest_collection_modifyitems(config, items):
    if os.environ.get("MPCVERIFY_SLOW") == "1" or "slow" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="slow: set MPCVERIFY_SLOW=1 to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)

settings.register_profile(
    "smoke", max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile(os.environ.get("MPCVERIFY_HYPOTHESIS", "ci"))
