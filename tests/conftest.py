"""Test-wide settings: hypothesis draws the same examples on every run (CI is reproducible; a failure
repeats), unless HYPOTHESIS_PROFILE=explore asks for fresh random examples (how the trailing-newline key
of tests/test_config_toml.py was found)."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, database=None, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
