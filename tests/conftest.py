"""Shared test settings."""

from __future__ import annotations

import os

from hypothesis import settings

# CI must not fail on a new random example the author never saw: there, Hypothesis runs the same
# derandomized examples every time (locally it keeps exploring, which is how bugs are found).
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
