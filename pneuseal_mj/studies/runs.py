"""The studies' shared plumbing: a run, the process pool that simulates runs, the output folder,
and the Rerun recording that compares a study's runs.

Every simulating study is a list of ``Run`` on the bundled MuJoCo model, simulated by
``runner.run`` with the default trajectory ``theta_d = 0.5 (1 - cos(pi t))`` rad (the paper's
own was in its lost figures), 10 s, all uncertainties on. Independent runs go to a small process
pool (2 workers by default).
"""

import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

from ..errors import ParameterError, SimulationError
from ..files import check_writable
from .tables import metrics_rows

DURATION_S = 10.0
TRAJECTORY = "cosine:0.5:3.141592653589793"


@dataclass
class Run:
    label: str
    controller: str
    options: dict = field(default_factory=dict)
    noise: bool = False
    settings: dict = field(default_factory=dict)  # Settings overrides besides duration and noise
    group: str = ""  # which table/figure of the study it belongs to
    overrides: dict = field(
        default_factory=dict
    )  # model parameters (overrides.apply_overrides names)
    reference: str = TRAJECTORY
    initial: str = "rest"  # or "equilibrium" (runner.run)


def video_path(video_dir, study, index, label):
    """``<video_dir>/<study>/<index>-<label>.mp4`` (index: unique when labels repeat across a
    study's groups), the label made a file name; None without a directory."""
    if video_dir is None:
        return None
    name = "".join(c if c.isalnum() or c in "-_.=" else "_" for c in label).strip("_")
    return os.path.join(video_dir, study, f"{index:02d}-{name}.mp4")


def _execute(run, duration_s, keep_result=False, video=None):
    """Worker: one simulation; returns plain arrays (picklable) and metrics, and with
    ``keep_result`` the whole SimulationResult as "result". ``video``: also write the run's
    MP4 there (``video.Video``, default size and frame rate)."""
    from .. import runner
    from ..model import PneumaticModel
    from ..simulation import Settings

    settings = Settings(duration_s=duration_s, noise=run.noise, **run.settings)
    pmodel = PneumaticModel.load(None)
    if video is not None:
        from ..video import Video

        video = Video(video, pmodel, settings)
    try:
        r = runner.run(
            model=pmodel,
            controller=run.controller,
            controller_options=run.options,
            references=run.reference,
            settings=settings,
            overrides=run.overrides or None,
            initial=run.initial,
            on_sample=video.sampler if video is not None else None,
        )
    except SimulationError as exc:
        r = exc.result
    if video is not None:
        video.write(r)
    # a run stopped before the settle time has no samples after it: report its whole span
    m = r.metrics()[0] if r.status == "completed" else r.metrics(settle_time_s=0.0)[0]
    return {
        "label": run.label,
        "controller": run.controller,
        "options": run.options,
        "noise": run.noise,
        "settings": run.settings,
        "group": run.group,
        "overrides": run.overrides,
        "status": r.status,
        "t": r.t,
        "theta": r.theta[:, 0],
        "theta_ref": r.theta_ref[:, 0],
        "force": r.force[:, 0],
        "metrics": m,
        **({"result": r} if keep_result else {}),
    }


def simulate_runs(runs, duration_s=DURATION_S, workers=2, log=sys.stderr, rrd=None, videos=None):
    """Results in the order of ``runs``. ``rrd``: also write a Rerun recording comparing the
    runs there (``rerun.compare``). ``videos``: one MP4 path per run (or None)."""
    out = [None] * len(runs)
    keep = rrd is not None
    videos = videos or [None] * len(runs)
    t0 = time.perf_counter()
    if workers <= 1:
        for i, r in enumerate(runs):
            out[i] = _execute(r, duration_s, keep, videos[i])
            _log(log, i + 1, len(runs), out[i], t0)
    else:
        # forkserver, not fork: a mujoco.batch.Batch alive in this process (a test's, an
        # environment's) would be freed in a forked child, which hangs it.
        with ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("forkserver")
        ) as pool:
            futs = {
                pool.submit(_execute, r, duration_s, keep, v): i
                for i, (r, v) in enumerate(zip(runs, videos, strict=False))
            }
            for n, f in enumerate(as_completed(futs), 1):
                out[futs[f]] = f.result()
                _log(log, n, len(runs), out[futs[f]], t0)
    if keep:
        record_runs(rrd, out)
    return out


def run_label(res):
    return res["label"] + (" + noise" if res["noise"] else "")


def record_runs(path, results):
    """The Rerun comparison of a study's results (which then drop their full results)."""
    from ..rerun.compare import write_comparison

    write_comparison(
        path,
        [(run_label(r), r.pop("result")) for r in results],
        metrics=metrics_rows(results),
        title=f"pneuseal reproduce: {os.path.splitext(os.path.basename(path))[0]}",
    )


def _log(log, i, n, res, t0):
    if log is not None:
        st = "ok" if res["status"] == "completed" else "STOPPED: " + res["status"]
        log.write(f"  [{i}/{n}] {run_label(res)}: {st} ({time.perf_counter() - t0:.1f} s)\n")
        log.flush()


def check_outdir(outdir, what="output directory"):
    """ParameterError unless ``outdir`` is a directory or could be created as one, without
    creating anything (so a second directory can be checked before the first is made)."""
    if os.path.exists(outdir) and not os.path.isdir(outdir):
        raise ParameterError(f"{what} {outdir} is an existing file, not a directory")
    ancestor = os.path.dirname(os.path.abspath(outdir))
    while not os.path.exists(ancestor):
        ancestor = os.path.dirname(ancestor)
    if not os.path.isdir(ancestor):
        raise ParameterError(f"cannot create {what} {outdir}: {ancestor} is a file")


def prepare_outdir(outdir, what="output directory"):
    """Create ``outdir`` if needed and check it takes files: ParameterError otherwise."""
    check_outdir(outdir, what)
    try:
        os.makedirs(outdir, exist_ok=True)
    except OSError as exc:
        raise ParameterError(f"cannot create {what} {outdir}: {exc.strerror}") from None
    check_writable(os.path.join(outdir, ".pneuseal-write-test"))


def rrd_path(rrd_dir, study):
    return None if rrd_dir is None else os.path.join(rrd_dir, f"{study}.rrd")
