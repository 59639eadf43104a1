#!/usr/bin/env bash
# Set up, lint (scripts/lint.sh: a finding fails the run before any test), then run the whole
# test suite on two workers (pytest-xdist; each test file stays in one worker, pyproject's
# --dist loadfile). Extra arguments go to pytest (-n 0: one process).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --viewer
bash scripts/lint.sh
exec .venv/bin/python -m pytest -q -n 2 "$@"
