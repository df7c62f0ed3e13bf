"""Hypothesis settings shared by the fuzz tests (``test_fuzz_*.py``, ``test_journal.py``).

Profiles, chosen by environment variables:

``CAMCAL_FUZZ_PROFILE=ci`` (default)
    ``ci_examples`` derandomized examples per property and no shrinking, so a
    run is bounded and repeatable even while a bug is open (set
    ``CAMCAL_FUZZ_SHRINK=1`` for a minimal counterexample).
``CAMCAL_FUZZ_PROFILE=long``
    ``CAMCAL_FUZZ_LONG_FACTOR`` (default 50) times the examples, random,
    shrinking; what ``bench/fuzz_long.py`` runs.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, Phase, settings

PROFILE = os.environ.get("CAMCAL_FUZZ_PROFILE", "ci")


def fuzz(ci_examples: int) -> settings:
    """Hypothesis settings for one property with ``ci_examples`` examples in the ``ci`` profile."""
    long = PROFILE == "long"
    shrink = long or os.environ.get("CAMCAL_FUZZ_SHRINK") == "1"
    return settings(
        max_examples=ci_examples * (int(os.environ.get("CAMCAL_FUZZ_LONG_FACTOR", "50")) if long else 1),
        deadline=None,
        derandomize=not long,
        database=None,
        phases=tuple(p for p in Phase if shrink or p not in (Phase.shrink, Phase.explain)),
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    )
