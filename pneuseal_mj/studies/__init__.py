"""The studies: reproduction of the paper's Section 4 (Figs. 1(b), 4, 5, 6, the low-pass form,
the linear analysis), and studies beyond it.

``pneuseal reproduce STUDY --outdir DIR`` (or ``scripts/reproduce.py``) runs one study, or
``all`` of ``STUDIES``, and prints the path of every file it wrote: PNG figures and, per study,
``<study>_metrics.csv`` and ``.md`` and its own tables. One module per study, each with
``runs()``, the list of simulations it needs (``runs.Run``; empty if it simulates nothing in the
pool), and ``write(results, outdir, duration_s)``, which writes its files from the results of
those runs and returns their paths (``duration_s`` [s] is for a study that simulates outside the
pool, multijoint, whose runs use models built in memory):

    fig1b        Fig. 1(b), the stiffness of a column of air (no simulation)
    fig4         Fig. 4, TDE against the ESO, per ESO discretisation and sensor start-up
    fig5         Fig. 5, the same with measurement noise
    fig6         Fig. 6, TDE with learning per reading of the gains, and the TDE-error split
    lpf          the TDE low-pass form and beta_bar as a low-pass on noise
    linear       spectral radii, learning-gain readings, the ESO stability map (no simulation)
    polytropic   beyond the paper: Figs. 4 and 6 and the linear analysis on an adiabatic gas
    multijoint   beyond the paper: decentralised TDE on the two-joint arm (not part of ``all``)

``runs``, ``tables`` and ``plots`` hold what the studies share (the process pool, the output
folder and recordings; the tables; the figures). Two studies take their inputs from elsewhere
and run from their scripts: ``robustness``, the comparison of the two robustness sweeps
(docs/SWEEP.md, ``scripts/robustness_study.py``), and ``fit_external``, ``pneuseal fit`` on
models nobody here wrote (docs/MULTIJOINT.md, ``scripts/fit_external.py``).
"""

import importlib
import os
import sys
import time

from ..errors import ParameterError
from ..files import check_writable
from ..video import ffmpeg_writer
from .runs import DURATION_S, check_outdir, prepare_outdir, rrd_path, simulate_runs, video_path

STUDIES = ("fig1b", "fig4", "fig5", "fig6", "lpf", "linear", "polytropic")  # what `all` runs
# also run by name: the two-joint arm is not the paper's single joint, and it has its own report
# (docs/MULTIJOINT.md)
NAMED_ONLY = ("multijoint",)


def _study(name):
    # each study's module is imported when it runs: the CLI's parser needs only the names
    return importlib.import_module(f".{name}", __name__)


def study_runs(study):
    """The runs ``study`` simulates in the process pool (none for the studies that do not)."""
    return _study(study).runs()


def run_study(
    study, outdir, workers=2, duration_s=DURATION_S, log=sys.stderr, rrd_dir=None, video_dir=None
):
    """Run one study into ``outdir``; returns the path of every file it wrote. With
    ``rrd_dir``, a study that simulates also writes ``<rrd_dir>/<study>.rrd`` comparing its runs;
    with ``video_dir``, an MP4 of every run, ``<video_dir>/<study>/<label>.mp4``."""
    prepare_outdir(outdir)
    module = _study(study)
    runs = module.runs()
    videos = [
        video_path(video_dir, study, i, r.label + (" + noise" if r.noise else ""))
        for i, r in enumerate(runs)
    ]
    if video_dir is not None and runs:
        prepare_outdir(os.path.join(video_dir, study), "video directory")
    results = (
        simulate_runs(runs, duration_s, workers, log, rrd=rrd_path(rrd_dir, study), videos=videos)
        if runs
        else []
    )
    paths = module.write(results, outdir, duration_s)
    return paths + [v for v in videos if v is not None]


def main_reproduce(which, outdir, workers=2, log=sys.stderr, rrd_dir=None, video_dir=None):
    """Run ``which`` (a name in STUDIES or NAMED_ONLY, or "all"); ``rrd_dir``: one Rerun recording
    per study that simulates, ``<rrd_dir>/<study>.rrd``; ``video_dir``: an MP4 of every run."""
    if which != "all" and which not in STUDIES + NAMED_ONLY:
        raise ParameterError(
            f"unknown study {which!r}; choose from {', '.join(STUDIES + NAMED_ONLY)}, all"
        )
    studies = STUDIES if which == "all" else (which,)
    # before any progress line: a bad directory is one line of error, and none is made
    if rrd_dir is not None:
        check_outdir(rrd_dir, "Rerun recording directory")
    prepare_outdir(outdir)
    if rrd_dir is not None:
        prepare_outdir(rrd_dir, "Rerun recording directory")
        for s in studies:
            if study_runs(s):
                check_writable(rrd_path(rrd_dir, s))
    if video_dir is not None:
        prepare_outdir(video_dir, "video directory")
        ffmpeg_writer()  # the video extra, checked before any run
    t0 = time.perf_counter()
    paths = []
    for s in studies:
        if log is not None:
            log.write(f"reproduce {s} ...\n")
            log.flush()
        paths += run_study(
            s, outdir, workers=workers, log=log, rrd_dir=rrd_dir, video_dir=video_dir
        )
        if rrd_dir is not None and study_runs(s):
            paths.append(rrd_path(rrd_dir, s))
    if log is not None:
        log.write(f"done in {time.perf_counter() - t0:.1f} s: {outdir}\n")
    return paths
