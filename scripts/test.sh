#!/usr/bin/env bash
# The test command: creates .venv when absent, installs with the test extras, runs ruff, mypy, the layer
# contracts (lint-imports), the layout check (no import circle, no function over 80 lines, no module over
# 500: scripts/check_layout.py) and the suite.
#
#   scripts/test.sh [PYTEST ARGS]          everything (about 20 min on 2 quiet cores, 30 beside other work)
#   scripts/test.sh --quick [PYTEST ARGS]  the checks and the fast test files below, for day-to-day work
#                                          (under 3 min on 2 cores; the pip step is skipped when .venv exists)
#
# --quick leaves out the files that run trials, campaigns, sweeps, MuJoCo scenes or subprocess faults
# (test_campaign*, test_trial, test_simulation, test_fidelity, test_faults, test_sweep, test_report*,
# test_variants's pip install of README's plugin, test_feasible_sets's grids, ...):
# run those before a merge, with the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
QUICK=0
if [ "${1:-}" = "--quick" ]; then
  QUICK=1
  shift
fi
QUICK_TESTS=(
  tests/test_atomic.py tests/test_cli.py tests/test_config.py tests/test_config_keys.py
  tests/test_config_toml.py tests/test_cost_terms.py tests/test_edge_points.py tests/test_kinematics.py
  tests/test_log.py tests/test_model.py tests/test_orientation.py tests/test_plan_file.py
  tests/test_progress.py tests/test_public_names.py tests/test_rrt_tree.py tests/test_spatial_index.py
  tests/test_user_cache.py tests/test_zones.py
)
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  QUICK=${QUICK/1/2}  # a new .venv needs the install even with --quick
fi
if [ "$QUICK" != 1 ]; then
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null
  .venv/bin/python -m pip install -q -e '.[test,bench]'
fi
.venv/bin/ruff check branchbench tests scripts
.venv/bin/ruff format --check branchbench tests scripts
.venv/bin/mypy branchbench
.venv/bin/lint-imports --no-cache
.venv/bin/python scripts/check_layout.py
if [ "$QUICK" != 0 ]; then
  .venv/bin/python -m pytest -q "${QUICK_TESTS[@]}" "$@"
else
  .venv/bin/python -m pytest -q "$@"
fi
