"""Suite-wide test settings.

Hypothesis profiles (``HYPOTHESIS_PROFILE=<name>`` picks one explicitly):

- ``dev`` (default): hypothesis's usual 100 examples per property;
- ``ci`` (loaded when ``CI`` is set and not "0"/"false", as ``.ci/run`` does): 50 examples, so
  the properties still sweep their input space on every push while the suite stays short.

Both profiles switch off hypothesis's per-example ``deadline`` (200 ms) and its ``too_slow``
health check: they measure wall-clock time, and on a shared, preempted 2-core machine an example
can take longer for reasons that have nothing to do with the code under test. Tests that pass
their own ``@settings(max_examples=...)`` keep that number.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

_NOT_TIMED = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("dev", max_examples=100, **_NOT_TIMED)
settings.register_profile("ci", max_examples=50, **_NOT_TIMED)


def _profile() -> str:
    explicit = os.environ.get("HYPOTHESIS_PROFILE")
    if explicit:
        return explicit
    ci = os.environ.get("CI", "").strip().lower()
    return "ci" if ci not in ("", "0", "false", "no") else "dev"


settings.load_profile(_profile())
