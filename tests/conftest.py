"""Shared test configuration.

Hypothesis draws fresh random examples on every local run, so a property can find new
counterexamples over time. Under CI (the ``CI`` environment variable set) it runs derandomized:
the same examples on every run, so a landing is judged on a reproducible set.
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
