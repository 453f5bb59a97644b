#!/usr/bin/env bash
# Regenerate scripts/requirements-lock.txt: the exact versions of every runtime dependency that a fresh
# `pip install .` resolves today, from a throw-away venv (the committed results/ were made with these).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PY" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install -q --upgrade pip >/dev/null
"$tmp/venv/bin/python" -m pip install -q . >/dev/null
{
  echo "# Exact versions for scripts/reproduce.sh (regenerate with scripts/lock.sh)."
  echo "# $("$tmp/venv/bin/python" --version), $(uname -m), $(date -u +%Y-%m-%d)"
  "$tmp/venv/bin/python" -m pip freeze --exclude branchbench
} > scripts/requirements-lock.txt
echo "wrote scripts/requirements-lock.txt ($(grep -vc '^#' scripts/requirements-lock.txt) packages)"
