#!/usr/bin/env bash
# The main job: the paper's experiment end to end, from the committed lock of exact versions.
#   1. safety map (paper Fig. 4 / Fig. 2a)                 -> results/safety-map/
#   2. campaign on configs/paper.toml and its report       -> results/paper/ (trials.csv, run.json, report/)
#   3. the previous, preloaded semantics for comparison    -> results/preloaded/   (configs/preloaded.toml)
#   4. a stiffer, slightly variable branch                 -> results/stiff/       (configs/stiff.toml)
#   5. a branch of unknown stiffness (E +-30 % per trial)  -> results/unknown-stiffness/
#   6. a sweep of branch stiffness, 3.4-13.6 GPa           -> results/sweep-stiffness/
#   7. what pointing the flower costs (load at the goal against the camera's direction)
#                                                           -> results/calibration/camera_cost.csv
#   8. check: the regenerated start-1 rows of results/paper/trials.csv equal the committed ones (outcomes and
#      replans exactly, numbers to the 10 % measured between two machines; timing columns aside)
# Creates .venv when absent and installs scripts/requirements-lock.txt into it (exact versions), then the
# package without dependencies. RESUME=1 resumes interrupted campaigns instead of starting afresh;
# WORKERS=N sets the worker count (default: all cores); EXTRA=0 runs only steps 1, 2 and 8.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -r scripts/requirements-lock.txt
.venv/bin/python -m pip install -q --no-deps -e .
BB=.venv/bin/branchbench
MODE=--fresh
[ "${RESUME:-0}" = "1" ] && MODE=--resume
CACHE=(--set model.cache_dir=results/cache)  # one dense-map cache for every step (default: per output dir)
start=$(date +%s)
campaign() {  # config, out dir
  $BB run-trials --config "$1" "${CACHE[@]}" $MODE ${WORKERS:+--workers "$WORKERS"}
  $BB report "$2"
}
$BB safety-map --config configs/paper.toml "${CACHE[@]}"
campaign configs/paper.toml results/paper
if [ "${EXTRA:-1}" = "1" ]; then
  campaign configs/preloaded.toml results/preloaded
  campaign configs/stiff.toml results/stiff
  campaign configs/unknown-stiffness.toml results/unknown-stiffness
  $BB sweep --config configs/paper.toml --set branch.youngs_modulus_pa=3.4e9,4.8e9,6.8e9,9.6e9,13.6e9 \
    "${CACHE[@]}" --trials 3 --out results/sweep-stiffness $MODE ${WORKERS:+--workers "$WORKERS"}
  $BB report results/sweep-stiffness
  .venv/bin/python scripts/camera_cost.py --sim
fi
.venv/bin/python scripts/check_reproduction.py results/paper/trials.csv --starts 1
echo "done in $(( $(date +%s) - start )) s: results/safety-map/, results/paper/, results/preloaded/," \
  "results/stiff/, results/unknown-stiffness/, results/sweep-stiffness/"
