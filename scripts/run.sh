#!/usr/bin/env bash
# Set up, then run the default simulation (TDE, 10 s, the paper's uncertainties, no noise).
# Results: out/default.npz and the Rerun recording out/default.rrd. Extra arguments go to `pneuseal simulate`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
exec .venv/bin/pneuseal simulate --out out/default.npz --rrd out/default.rrd "$@"
