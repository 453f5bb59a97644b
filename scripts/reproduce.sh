#!/usr/bin/env bash
# The main job: the paper's experiment end to end on configs/paper.toml.
#   1. safety map (paper Fig. 4 / Fig. 2a)      -> results/safety-map/
#   2. campaign: 3 variants x 5 starts x 10     -> results/paper/trials.csv, run.json, mcap/
#   3. report (Table I, Fig. 3, Fig. 5b, claims) -> results/paper/report/
#   4. the same campaign and report with a stiffer branch (configs/stiff.toml) -> results/stiff/
#      (skip with STIFF=0)
# Creates .venv when absent. CONFIG=... to use another config; RESUME=1 to resume an interrupted
# campaign instead of starting it afresh; WORKERS=N to set the worker count (default: all cores).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
CONFIG=${CONFIG:-configs/paper.toml}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -e .
BB=.venv/bin/branchbench
OUT=$(.venv/bin/python -c "from branchbench.config import load_config; print(load_config('$CONFIG').campaign.out_dir)")
MODE=--fresh
[ "${RESUME:-0}" = "1" ] && MODE=--resume
start=$(date +%s)
$BB safety-map --config "$CONFIG"
$BB run-trials --config "$CONFIG" $MODE ${WORKERS:+--workers "$WORKERS"}
$BB report "$OUT"
if [ "${STIFF:-1}" = "1" ] && [ "$CONFIG" = "configs/paper.toml" ]; then
  $BB run-trials --config configs/stiff.toml $MODE ${WORKERS:+--workers "$WORKERS"}
  $BB report results/stiff
fi
echo "done in $(( $(date +%s) - start )) s"
echo "safety map: results/safety-map/   campaign: $OUT/ (trials.csv, run.json, mcap/)   report: $OUT/report/"
[ "${STIFF:-1}" = "1" ] && [ "$CONFIG" = "configs/paper.toml" ] && echo "stiffer branch: results/stiff/report/"
exit 0
