#!/usr/bin/env bash
# Build the reference documentation (docs/*.md and the API reference from the docstrings) into
# out/site/ (open out/site/index.html). Warnings are errors. Needs the docs extra, which
# scripts/setup.sh installs. tests/test_docs.py runs the same build, so scripts/test.sh and CI do.
# No --quiet: it hides the warnings from --strict's count (a broken link would pass).
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m mkdocs build --strict "$@"
