"""Robustness of TDE against the stable ESO under Table 1 uncertainty (docs/SWEEP.md).

Runs (unless ``--no-run``) the two sweeps of docs/sweeps/robustness_{tde,eso}.toml, then compares
them (pneuseal_mj.studies.robustness) and writes docs/figures/sweep_robustness.png and
sweep_robustness.md.

    python scripts/robustness_study.py --workdir out/robustness
"""

import argparse
import sys
from pathlib import Path

from pneuseal_mj.studies import robustness

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--workdir", default=str(ROOT / "out" / "robustness"), help="sweep output folders"
    )
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    ap.add_argument("--no-run", action="store_true", help="use existing runs.csv in --workdir")
    args = ap.parse_args(argv)
    if not args.no_run:
        robustness.run_sweeps(ROOT / "docs" / "sweeps", args.workdir)
    print("\n".join(robustness.analyse(args.workdir, args.figures)))


if __name__ == "__main__":
    sys.exit(main())
