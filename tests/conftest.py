"""Test-wide settings: hypothesis draws the same examples on every run (CI is reproducible; a failure
repeats), unless HYPOTHESIS_PROFILE=explore asks for fresh random examples (how the trailing-newline key
of tests/test_config_toml.py was found); and the user cache (dense maps, compiled solvers, run history) is a
directory of this session's temp tree, shared by its tests and the commands they start, never the user's
own (``BRANCHBENCH_CACHE_DIR``, :mod:`branchbench.io.user_cache`)."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, database=None, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))


@pytest.fixture(scope="session", autouse=True)
def _session_user_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    before = os.environ.get("BRANCHBENCH_CACHE_DIR")
    os.environ["BRANCHBENCH_CACHE_DIR"] = str(tmp_path_factory.mktemp("user-cache"))
    yield
    if before is None:
        os.environ.pop("BRANCHBENCH_CACHE_DIR", None)
    else:
        os.environ["BRANCHBENCH_CACHE_DIR"] = before
