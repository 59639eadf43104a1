"""`pneuseal fit` on models nobody here wrote, and why TDE diverged on a UR5e
elbow with a 9x unit.

    python scripts/external_models.py ur5e PATH/universal_robots_ur5e/ur5e.xml -o /tmp/ur5e_arm.xml
    python scripts/external_models.py myoelbow PATH/myo_sim/elbow/assets -o /tmp/myoelbow_arm.xml
    python scripts/external_models.py menagerie PATH/franka_emika_panda/panda_nohand.xml \
        --joint joint2 --joint joint4 --joint joint6 -o /tmp/panda_arm.xml
    python scripts/fit_external.py --ur5e /tmp/ur5e_arm.xml --myoelbow /tmp/myoelbow_arm.xml \
        --panda /tmp/panda_arm.xml --outdir docs/figures

Writes each fit's report (``fit_<case>.fit.md/.csv``) and prints the tables of
docs/MULTIJOINT.md ("Models nobody here wrote"). Without --ur5e/--myoelbow only the bundled
models are fitted. The study is pneuseal_mj.studies.fit_external.
"""

import argparse
import sys

from pneuseal_mj.studies import fit_external


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ur5e", help="stripped UR5e (scripts/external_models.py ur5e ...)")
    p.add_argument(
        "--myoelbow", help="stripped myo_sim elbow (scripts/external_models.py myoelbow ...)"
    )
    p.add_argument(
        "--panda",
        help="stripped Franka Panda (scripts/external_models.py menagerie ... "
        "--joint joint2 --joint joint4 --joint joint6)",
    )
    p.add_argument(
        "--joints-only",
        action="store_true",
        help="only the fits of several joints at once and of the controller (joint_study)",
    )
    p.add_argument("--outdir", default="docs/figures")
    args = p.parse_args(argv)
    if not args.joints_only:
        for line in fit_external.study(args.outdir, args.ur5e, args.myoelbow):
            print(line, flush=True)
    for line in fit_external.joint_study(args.outdir, args.ur5e, args.panda):
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
