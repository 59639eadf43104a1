#!/usr/bin/env bash
# Lint and format check ([tool.ruff] in pyproject.toml). scripts/test.sh (the README's test
# command, so CI) runs it first and stops when it fails; both checks run, so one run shows all.
set -euo pipefail
cd "$(dirname "$0")/.."
status=0
.venv/bin/ruff check . || status=1
.venv/bin/ruff format --check . || status=1
exit $status
