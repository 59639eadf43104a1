#!/usr/bin/env bash
# Create .venv (once) and install pneuseal-mj with its test extra and every optional extra
# (ray) into it, so the test suite exercises them all. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -e ".[test,ray]"
