"""Decentralised TDE on the two-joint arm versus the same controllers on single joints.

The study is pneuseal_mj.studies.multijoint (also ``pneuseal reproduce multijoint --outdir DIR``).

    python scripts/multijoint_study.py [--duration 10] [--figure docs/figures/multijoint.png]

Prints a Markdown table (the one in docs/MULTIJOINT.md) and writes the figure.
"""

import argparse
import sys

from pneuseal_mj.studies import multijoint


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--figure", default="docs/figures/multijoint.png")
    args = p.parse_args(argv)
    lines, series, joints = multijoint.study(args.duration)
    print("\n".join(lines))
    if args.figure:
        multijoint.figure(series, joints, args.figure)
        print(f"\nwrote {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
