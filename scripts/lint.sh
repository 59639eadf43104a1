#!/usr/bin/env bash
# Lint and format check ([tool.ruff] in pyproject.toml). Not yet part of scripts/test.sh: the
# code is reformatted and the findings fixed in one mechanical pass first; then test.sh runs it.
set -euo pipefail
cd "$(dirname "$0")/.."
status=0
.venv/bin/ruff check . || status=1
.venv/bin/ruff format --check . || status=1
exit $status
