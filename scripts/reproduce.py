#!/usr/bin/env python
r"""Same as ``pneuseal reproduce``:

    python scripts/reproduce.py \
        {fig1b,fig4,fig5,fig6,lpf,linear,polytropic,multijoint,all} --outdir DIR
"""

import sys

from pneuseal_mj.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
