"""``pneuseal sweep SPEC.toml --out DIR``: run a sweep file (``sweep.spec``) and keep its results.

Runs go in chunks to ``batch.run_batch``: on this machine's threads (``backend="local"``) or
as Ray tasks (``backend="ray"``), each task building its model and batch in its own process.
Only metrics come back unless series are kept, so memory is bounded by the chunk, not the sweep.

The results survive the sweep's end, however it ends: every chunk's rows are appended to
runs.csv and flushed to disk, sweep.json (replaced atomically) says whether the sweep is
running, interrupted or completed, and ``--resume`` runs only the rows runs.csv lacks (or holds
torn) after checking that the plan (its hash) and the package version are those of DIR.
A DIR holding another sweep's results is never written over without ``--overwrite``.
"""

import csv
import hashlib
import io
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

from .. import batch, progress, registry, runner
from ..errors import PneusealError, SweepSpecError
from ..model import PneumaticModel
from ..results import save_npz
from . import figures as sweep_figures
from . import recording as sweep_recording
from .spec import chunks, plan, row, run_of, simulate_command, simulate_options, simulate_parser

try:
    import fcntl
except ImportError:  # not POSIX: no lock against a second sweep in the same DIR
    fcntl = None

RAY_EXTRA = 'pip install "pneuseal-mj[ray]"'

# --- backends ---------------------------------------------------------------------------


def model_payload(path):
    """What a worker needs to build a model: its path and, for files, the MJCF text.

    Not a pickled MjModel: unpickling gives a model whose ``signature`` is 0, which the
    callback does not serve (it takes such models for the compiler's own calls).
    """
    return (path, None if path is None else Path(path).read_text())


def load_payload(payload):
    """The model of ``model_payload``: from the path where it exists (a local worker), else
    compiled from the shipped text (a worker on another machine; single-file models only)."""
    path, text = payload
    if path is None or Path(path).is_file():
        return PneumaticModel.load(path)
    return PneumaticModel.from_xml_string(text, source=path)


def _chunk_task(payload, jobs, nthread, keep_series):
    """Run one chunk in this process (a Ray worker): builds its own model and batch."""
    return batch.run_batch(load_payload(payload), jobs, nthread=nthread, keep_series=keep_series)


def local_backend(p, chunk_list, threads, keep_series):
    """Yields (chunk, outcomes) in order, each chunk a batch on this machine's threads."""
    for chunk in chunk_list:
        pmodel = p.models[chunk[0].point["model"]]
        yield (
            chunk,
            batch.run_batch(
                pmodel, [r.job() for r in chunk], nthread=threads, keep_series=keep_series
            ),
        )


def import_ray():
    try:
        import ray
    except ImportError:
        raise PneusealError(
            f"--backend ray needs Ray, which is not installed: {RAY_EXTRA}"
        ) from None
    return ray


REACH_TIMEOUT_S = 5.0
# Ray's own default for tasks, made explicit: how often a chunk whose worker process or node
# died is rerun before the sweep stops (its rows kept, for --resume).
RAY_TASK_RETRIES = 3


def check_reachable(address, timeout_s=REACH_TIMEOUT_S):
    """A ``host:port`` (or ``ray://host:port``) cluster address must accept a TCP connection
    within ``timeout_s`` [s]: Ray itself retries an unreachable head for minutes before it
    gives up. ``auto``/``local`` and addresses without a port are left to Ray."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise PneusealError(
            f"--backend ray: cannot reach the Ray cluster at {address}: {reason} "
            f"(no TCP connection within {timeout_s:g} s)"
        ) from None


class RayBackend:
    """Chunks as Ray tasks; at most two per CPU of the cluster in flight (bounded memory).

    What travels to a worker: the model's path and MJCF text (put once per model), the
    chunk's ``BatchJob`` list (settings, controller options, reference specs, overrides) and
    the thread count; what comes back: one ``BatchOutcome`` per run (metrics; series only with
    --keep-series). Each worker installs the MuJoCo callback in its own process.
    """

    def __init__(self, address=None, threads=None):
        self.ray = import_ray()
        self.address = address
        self.threads = threads or 1
        quiet = dict(log_to_driver=False, logging_level=logging.ERROR)
        # A process that already runs Ray (a notebook's session, a driver script's) keeps it:
        # the sweep's tasks go there, and closing the sweep does not shut it down
        self.owned = not (address is None and self.ray.is_initialized())
        if self.owned:
            try:
                if address:
                    self.ray.init(address=address, **quiet)
                else:
                    self.ray.init(num_cpus=os.cpu_count(), include_dashboard=False, **quiet)
            except Exception as exc:  # noqa: BLE001  Ray raises several kinds; one line for all
                where = f"the Ray cluster at {address}" if address else "a local Ray instance"
                text = str(exc).strip()
                first = text.splitlines()[0] if text else type(exc).__name__
                raise PneusealError(
                    f"--backend ray: cannot start or reach {where}: {first}"
                ) from None
        # A worker process or node that dies takes its task with it: Ray reruns such a task
        # elsewhere up to RAY_TASK_RETRIES times (a chunk is independent of where it runs, so
        # the rerun gives the same rows). An exception raised by the chunk itself is not
        # retried: the simulation is deterministic and would raise again.
        self.task = self.ray.remote(
            num_cpus=self.threads, max_retries=RAY_TASK_RETRIES, retry_exceptions=False
        )(_chunk_task)

    def run(self, p, chunk_list, keep_series):
        ray = self.ray
        model_refs = {path: ray.put(model_payload(path)) for path in p.models}
        cpus = int(ray.cluster_resources().get("CPU", 1))
        limit = max(2, 2 * cpus // self.threads)
        pending = {}
        chunk_iter = iter(chunk_list)
        try:
            while True:
                while len(pending) < limit:
                    chunk = next(chunk_iter, None)
                    if chunk is None:
                        break
                    path = chunk[0].point["model"]
                    ref = self.task.remote(
                        model_refs[path], [r.job() for r in chunk], self.threads, keep_series
                    )
                    pending[ref] = chunk
                if not pending:
                    return
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    chunk = pending.pop(ref)
                    try:
                        outcomes = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        text = str(exc).strip()
                        first = text.splitlines()[0] if text else type(exc).__name__
                        raise PneusealError(
                            f"--backend ray: the task of runs {chunk[0].run}-{chunk[-1].run} "
                            f"failed ({type(exc).__name__}: {first}); the finished rows are "
                            f"kept, --resume runs the rest"
                        ) from None
                    yield chunk, outcomes
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self):
        if self.owned:
            self.ray.shutdown()


# --- outputs ----------------------------------------------------------------------------

# What a sweep writes in DIR (--overwrite removes these and nothing else)
RESULT_FILES = ("runs.csv", "sweep.json")
WRITTEN_PATTERNS = (
    "runs.csv",
    "runs.csv.tmp",
    "sweep.json",
    "sweep.json.tmp",
    "series/run_*.npz",
    "metrics_vs_*.png",
    "rms_error_distribution.png",
    "failed_share.png",
)


def check_outdir(out):
    """Create DIR if needed and check runs.csv can be written there (before any simulation)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / "runs.csv"
        existed = probe.exists()
        with open(probe, "a"):
            pass
        if not existed:
            probe.unlink()
    except OSError as exc:
        raise SweepSpecError(f"--out {out}: not a writable directory ({exc.strerror})") from None
    return out


class DirectoryLock:
    """An exclusive lock on DIR while a sweep writes there (``flock`` on the directory itself,
    so nothing is created in it; the kernel drops it when the process dies, even by SIGKILL)."""

    def __init__(self, out):
        self.fd = None
        if fcntl is None:
            return
        self.fd = os.open(out, os.O_RDONLY)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
            raise SweepSpecError(
                f"--out {out}: another sweep is running there; wait for it or stop it first"
            ) from None

    def release(self):
        if self.fd is not None:
            os.close(self.fd)  # closing the descriptor releases the lock
            self.fd = None


def package_version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("pneuseal-mj")
    except PackageNotFoundError:
        return "unknown"


def describe(p, backend, chunk_size):
    """The resolved spec for sweep.json, with ``plan_hash``: the hash of what decides the rows."""
    defaults = vars(simulate_parser().parse_args([]))
    if defaults.get("controller") is None:  # no --controller: what the models recommend per unit
        recommended = list(
            dict.fromkeys(
                runner.recommended_controller(u) for m in p.models.values() for u in m.units
            )
        )
        defaults["controller"] = recommended[0] if len(recommended) == 1 else recommended
    # the metrics window each grid point ran with: one number, or one per point if it is an axis
    settle_times = [pt["kwargs"]["settings"].settle_time_s for pt in p.points]
    info = {
        "pneuseal_mj_version": package_version(),
        "spec_file": str(Path(p.spec_path).resolve()),
        "spec": p.spec,
        "resolved": {
            "base": {k: v for k, v in defaults.items() if k in simulate_options()} | p.base,
            "base_parameters": p.base_params,
            "grid": [{"axis": k, "values": v} for k, v in p.axes],
            "controller_options": p.controller_options,
            # which code each controller is: its spec, kind, and for a file or module its path
            # and sha256 (an edited controller file changes the plan hash: no resume across it)
            "controllers": {spec: registry.resolve(spec).record() for spec in _controllers_of(p)},
            "perturb": {
                "samples": p.samples,
                "seed": p.seed,
                "parameters": [vars(q) for q in p.perturb],
                "nominal_per_grid_point": [pt["nominal"] for pt in p.points],
            },
            "models": [m or str(PneumaticModel.load().source) for m in p.models],
            "unit_names": p.unit_names,
            "settle_time_s": settle_times[0] if len(set(settle_times)) == 1 else settle_times,
        },
        "grid_points": len(p.points),
        "runs": p.n_runs,
        "columns": p.columns(),
        "backend": backend,
        "chunk_size": chunk_size,
        "rerun": "pneuseal sweep-command DIR RUN prints the pneuseal simulate command of one row",
    }
    info["plan_hash"] = plan_hash(p, info)
    return info


def plan_hash(p, info):
    """sha256 of everything that decides the rows: the resolved settings, axes, options,
    perturbations and nominal values, the columns, every grid point's simulate tokens, the
    draws and the models' MJCF text. Not the backend or chunk size (a run's row does not
    depend on them), nor the spec file's path or layout."""
    h = hashlib.sha256()
    h.update(
        json.dumps(
            [info["resolved"], info["columns"], info["runs"], [pt["tokens"] for pt in p.points]],
            sort_keys=True,
            default=str,
        ).encode()
    )
    for name in sorted(p.draws):
        h.update(name.encode())
        h.update(p.draws[name].tobytes())
    for path, pmodel in p.models.items():
        source = Path(path) if path else Path(pmodel.source)
        h.update(source.read_bytes() if source.is_file() else str(source).encode())
    return h.hexdigest()


def _fsync_dir(path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _replace_atomically(path, write):
    """``write(fh)`` into PATH.tmp, flushed to disk, then renamed over PATH: a reader (or a
    crash) sees the old file or the new one, never half of one."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)
    _fsync_dir(path.parent)


def _write_json(path, data):
    _replace_atomically(path, lambda fh: fh.write(json.dumps(data, indent=2, default=str) + "\n"))


def _sort_rows(path):
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = list(reader)
    if any(int(a[0]) > int(b[0]) for a, b in zip(rows, rows[1:], strict=False)):
        rows.sort(key=lambda r: int(r[0]))

        def write(fh):
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows(rows)

        _replace_atomically(path, write)
    return len(rows)


def previous_sweep(out):
    """DIR's sweep.json as a dict, None when DIR holds no sweep results, or a SweepSpecError
    when it holds results this version cannot read as a sweep."""
    out = Path(out)
    if not any((out / name).exists() for name in RESULT_FILES):
        return None
    try:
        info = json.loads((out / "sweep.json").read_text())
        if not isinstance(info, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        reason = getattr(exc, "strerror", None) or exc
        raise SweepSpecError(
            f"--out {out}: holds a runs.csv but no readable sweep.json ({reason}); "
            f"use --overwrite to replace it"
        ) from None
    return info


def check_previous(out, info, resume, overwrite):
    """Refuse, before anything is written, to write over another sweep's results.

    Returns the previous sweep.json when ``resume`` continues it, else None.
    """
    out = Path(out)
    if not out.is_dir():
        return None
    try:
        previous = previous_sweep(out)
    except SweepSpecError:
        if overwrite:
            return None
        raise
    if previous is None or overwrite:
        return None
    if not resume:
        raise SweepSpecError(
            f"--out {out}: already holds a sweep's results (runs.csv, sweep.json); "
            f"--resume continues it (same spec), --overwrite replaces them"
        )
    theirs = previous.get("pneuseal_mj_version")
    if theirs != info["pneuseal_mj_version"]:
        raise SweepSpecError(
            f"--resume: {out} was written by pneuseal-mj {theirs}, this is "
            f"{info['pneuseal_mj_version']}; rows of two versions may differ, use --overwrite"
        )
    if previous.get("plan_hash") != info["plan_hash"]:
        raise SweepSpecError(
            f"--resume: {out} holds another sweep (its plan hash differs from this "
            f"spec's: other settings, axes, draws or model); use --overwrite to replace it"
        )
    return previous


def remove_results(out):
    """--overwrite: the files a sweep writes in DIR, and nothing else."""
    for pattern in WRITTEN_PATTERNS:
        for path in out.glob(pattern):
            path.unlink()


class ExistingRows:
    """What a resumed sweep keeps of runs.csv: the complete, intact rows of this plan."""

    def __init__(self, p, csv_path):
        self.done, self.failed, self.dropped = set(), 0, []
        self.header_ok = False
        self.rewrite = False
        if not csv_path.exists():
            return
        data = csv_path.read_bytes()
        # A row is complete only with its line terminator: a crash mid-write leaves the last
        # line without one (or half a line of zeros after a power cut).
        end = data.rfind(b"\n") + 1
        if end < len(data):
            self.dropped.append(("torn last line", data[end : end + 40]))
            self.rewrite = True
        try:
            lines = list(csv.reader(io.StringIO(data[:end].decode(), newline="")))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise SweepSpecError(
                f"--resume: {csv_path} is damaged ({exc}); use --overwrite"
            ) from None
        columns = p.columns()
        if not lines or lines[0] != columns:
            if lines:
                raise SweepSpecError(
                    f"--resume: {csv_path} has other columns than this sweep; use --overwrite"
                )
            self.rewrite = True
            return
        self.header_ok = True
        self.rows = {}
        fixed = len(columns) - len(p.unit_names) * 4  # run, status, axes, options, draws
        for line in lines[1:]:
            try:
                run = int(line[0])
                intact = (
                    len(line) == len(columns)
                    and 0 <= run < p.n_runs
                    and run not in self.rows
                    and line[1] != ""
                )
                if intact:  # the row's own cells are this plan's (the draws, to the last bit)
                    expected = row(p, run_of(p, run), batch.BatchOutcome(""))
                    intact = expected[2:fixed] == line[2:fixed]
            except (ValueError, IndexError):
                intact = False
            if not intact:
                self.dropped.append(("damaged row", ",".join(line)[:40]))
                self.rewrite = True
                continue
            self.rows[run] = line
            self.failed += line[1] != "completed"
        self.done = set(self.rows)

    def write_back(self, csv_path, columns):
        """runs.csv as the intact rows only (atomically), when anything was dropped."""

        def write(fh):
            w = csv.writer(fh)
            w.writerow(columns)
            w.writerows(self.rows[r] for r in sorted(self.done))

        if not self.header_ok:
            self.rows = {}
            self.done = set()
        _replace_atomically(csv_path, write)


def run_sweep(
    spec_path,
    out,
    backend="local",
    address=None,
    chunk_size=64,
    threads=None,
    keep_series=False,
    figures=True,
    rrd=None,
    rrd_runs=None,
    log=None,
    resume=False,
    overwrite=False,
    video=None,
):
    """Run a sweep and write DIR/runs.csv, DIR/sweep.json and the figures. Returns the number
    of rows in runs.csv.

    ``resume``: continue the sweep DIR holds (same plan hash and package version), running
    only its missing or torn rows; ``overwrite``: replace what DIR holds. Without either, a
    DIR holding a sweep's results is refused. ``rrd``: also a Rerun recording of the metrics
    and of ``rrd_runs`` chosen runs (``sweep.recording``), written once every run has finished.
    ``video``: a directory (needs ``rrd``) for an MP4 of each of those chosen runs,
    ``VIDEO/run_NNNNNN.mp4``, each rerun alone as ``sweep-command`` prints it (docs/VIDEO.md).
    Raises ``SweepSpecError`` (bad file or options, DIR refused) or ``PneusealError`` before
    any simulation, and before anything in DIR is touched; on Ctrl-C the rows of the finished
    chunks are in runs.csv and ``KeyboardInterrupt`` propagates.
    """
    log = log or sys.stderr
    if chunk_size < 1:
        raise SweepSpecError(f"--chunk-size {chunk_size}: must be >= 1")
    if threads is not None and threads < 1:
        raise SweepSpecError(f"--threads {threads}: must be >= 1")
    if address and backend != "ray":
        raise SweepSpecError("--address applies to --backend ray only")
    if resume and overwrite:
        raise SweepSpecError(
            "--resume and --overwrite: give one (continue DIR's sweep, or replace it)"
        )
    sweep_recording.check_options(rrd, rrd_runs, out)
    if video is not None:
        check_video_dir(video, rrd)
    if backend == "ray":
        import_ray()
        if address:
            check_reachable(address)  # before --out is made: an unreachable head leaves nothing
    p = plan(spec_path)
    info = describe(p, backend, chunk_size)
    out = Path(out)
    lock = DirectoryLock(out) if out.is_dir() else None
    ray_backend = None
    try:
        previous = check_previous(out, info, resume, overwrite)
        out = check_outdir(out)
        lock = lock or DirectoryLock(out)
        if rrd is not None:
            sweep_recording.check_options(rrd, rrd_runs, out)  # now that --out exists
        existing = ExistingRows(p, out / "runs.csv") if previous is not None else None
        ray_backend = RayBackend(address, threads) if backend == "ray" else None
        if overwrite:  # only once the backend is up: a Ray that fails to start loses nothing
            remove_results(out)

        def execute(chunk_list, keep):
            return (
                ray_backend.run(p, chunk_list, keep)
                if ray_backend
                else local_backend(p, chunk_list, threads, keep)
            )

        written = _run_chunks(p, out, execute, chunk_size, keep_series, info, log, existing)
        if figures:
            for path in sweep_figures.write_figures(out, p):
                print(f"  wrote {path}", file=log)
        if rrd is not None:
            chosen = sweep_recording.write(
                p, out / "runs.csv", rrd, rrd_runs or sweep_recording.DEFAULT_RUNS, execute, log=log
            )
            info["rrd"] = {
                "path": str(rrd),
                "runs": [{"run": run, "chosen": why} for run, why in chosen],
            }
            _write_json(out / "sweep.json", info)
            print(f"  wrote {rrd}", file=log)
            if video is not None:
                for run, _ in chosen:
                    path, frames = run_video(out, run, Path(video))
                    print(f"  wrote {path} ({frames} frames)", file=log)
    finally:
        if ray_backend is not None:
            ray_backend.close()
        if lock is not None:
            lock.release()
    return written


def _run_chunks(p, out, execute, chunk_size, keep_series, info, log, existing=None):
    """Every run runs.csv lacks through ``execute``, rows appended as chunks finish.

    Each chunk's rows are flushed to disk (fsync) before sweep.json counts them, so after a
    crash runs.csv holds at least the rows sweep.json says, and at most one torn line more.
    """
    csv_path = out / "runs.csv"
    columns = p.columns()
    done, failed = set(), 0
    if existing is not None:
        if existing.rewrite:
            existing.write_back(csv_path, columns)
        done, failed = existing.done, existing.failed
        for why, text in existing.dropped:
            print(f"sweep: runs.csv: {why} ({text!r}...) dropped; that run is redone", file=log)
        info["resumed"] = True
    todo = [r for r in range(p.n_runs) if r not in done]
    if existing is not None:
        print(
            f"sweep: resuming {out}: {len(done)} of {p.n_runs} runs already in runs.csv, "
            f"{len(todo)} to run",
            file=log,
            flush=True,
        )
    written = len(done)
    info.update(status="running", runs_written=written, runs_failed=failed)
    _write_json(out / "sweep.json", info)
    if keep_series:
        (out / "series").mkdir(exist_ok=True)
    t0 = time.perf_counter()
    status = "interrupted"
    # on a terminal a bar of runs (tqdm); on a pipe nothing until the summary
    shown = progress.bar(p.n_runs, log, initial=written, unit="run", desc="sweep")
    try:
        with open(csv_path, "a", newline="") as fh:
            writer = csv.writer(fh)
            if fh.tell() == 0:
                writer.writerow(columns)
                fh.flush()
                os.fsync(fh.fileno())
            for chunk, outcomes in execute(chunks(p, chunk_size, todo), keep_series):
                for r, o in zip(chunk, outcomes, strict=False):
                    writer.writerow(row(p, r, o))
                    failed += o.status != "completed"
                    if keep_series and o.result is not None:
                        save_npz(o.result, out / "series" / f"run_{r.run:06d}.npz")
                fh.flush()
                os.fsync(fh.fileno())
                written += len(chunk)
                info.update(runs_written=written, runs_failed=failed)
                _write_json(out / "sweep.json", info)
                shown.set_postfix_str(f"{failed} failed")
                shown.update(len(chunk))
        status = "completed"
    except Exception as exc:
        info["error"] = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise
    finally:  # on every exit path: rows in run order, and sweep.json saying how far it got
        shown.close()
        n = _sort_rows(csv_path)
        info.update(
            status=status, runs_written=n, runs_failed=failed, wall_time_s=time.perf_counter() - t0
        )
        if status == "completed":
            info.pop("error", None)
        _write_json(out / "sweep.json", info)
    return n


def _terminate(signum, frame):
    raise KeyboardInterrupt


def check_video_dir(video, rrd):
    """``--video DIR``: with ``--rrd`` (its chosen runs are the ones filmed), DIR writable, the
    video extra and OpenGL there; one ``PneusealError`` line otherwise, before anything runs."""
    from ..video import check_video_path, ffmpeg_writer

    if rrd is None:
        raise SweepSpecError(
            "--video DIR films the runs the --rrd recording shows in full: give --rrd too"
        )
    if not Path(video).is_dir():
        raise SweepSpecError(f"--video {video}: not a directory (make it first)")
    check_video_path(Path(video) / "run_000000.mp4")
    ffmpeg_writer()


def run_video(out, run, video_dir):
    """Rerun sweep row ``run`` alone (its ``sweep-command``) and write its MP4; (path, frames)."""
    from ..errors import SimulationError
    from ..run_options import run_arguments
    from ..video import Video

    args = simulate_parser().parse_args(simulate_command(out, run)[2:])
    pmodel = PneumaticModel.load(args.model)
    run_args = run_arguments(args, pmodel)
    path = video_dir / f"run_{run:06d}.mp4"
    film = Video(str(path), pmodel, run_args["settings"])
    try:
        result = runner.run(model=pmodel, **run_args, initial=args.initial, on_sample=film.sampler)
    except SimulationError as exc:  # a failed row is filmed up to its stop
        result = exc.result
    return path, film.write(result)


def cmd_sweep(args):
    # `kill PID` (SIGTERM) stops the sweep as Ctrl-C does: the rows kept, sweep.json "interrupted"
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if in_main else None
    try:
        run_sweep(
            args.spec,
            args.out,
            backend=args.backend,
            address=args.address,
            chunk_size=args.chunk_size,
            threads=args.threads,
            keep_series=args.keep_series,
            figures=not args.no_figures,
            rrd=args.rrd,
            rrd_runs=args.rrd_runs,
            resume=args.resume,
            overwrite=args.overwrite,
            video=args.video,
        )
    except KeyboardInterrupt:
        print(
            f"pneuseal: sweep interrupted; the finished runs are in {Path(args.out) / 'runs.csv'} "
            f"(--resume continues)",
            file=sys.stderr,
        )
        return 130
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, previous)
    also = f"; recording {args.rrd}" if args.rrd else ""
    print(f"wrote {Path(args.out) / 'runs.csv'} and {Path(args.out) / 'sweep.json'}{also}")
    return 0


def cmd_sweep_command(args):
    import shlex

    print(shlex.join(simulate_command(args.dir, args.run)))
    return 0


def add_arguments(sub):
    sw = sub.add_parser("sweep", help="many simulations from a TOML sweep file (docs/SWEEP.md)")
    sw.add_argument("spec", metavar="SPEC.toml", help="the sweep file (docs/SWEEP.md)")
    sw.add_argument(
        "--out", required=True, metavar="DIR", help="output directory (created if missing)"
    )
    sw.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted sweep in DIR (same spec): run only its missing rows",
    )
    sw.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the sweep results DIR holds (without it, or --resume, they are kept)",
    )
    sw.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: batches on this machine's threads (default); ray: chunks as Ray tasks",
    )
    sw.add_argument(
        "--address", default=None, help="Ray cluster address (default: start a local instance)"
    )
    sw.add_argument(
        "--chunk-size",
        type=int,
        default=64,
        metavar="N",
        help="simulations per batch / Ray task (default 64)",
    )
    sw.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="threads per batch (local default: all cores; ray default: 1 per task)",
    )
    sw.add_argument(
        "--keep-series",
        action="store_true",
        help="also save every run's time series as DIR/series/run_NNNNNN.npz (simulate's npz)",
    )
    sw.add_argument("--no-figures", action="store_true", help="skip the summary figures")
    sw.add_argument(
        "--rrd",
        default=None,
        metavar="FILE.rrd",
        help="also a Rerun recording: the metrics of every run and the time series of a few "
        "chosen ones (best, worst, median by RMS error, failed), rerun after the sweep",
    )
    sw.add_argument(
        "--rrd-runs",
        type=int,
        default=None,
        metavar="N",
        help="how many runs the recording shows in full (default 5)",
    )
    sw.add_argument(
        "--video",
        default=None,
        metavar="DIR",
        help="also an MP4 of each run the --rrd recording shows in full, DIR/run_NNNNNN.mp4 "
        "(the video extra)",
    )
    sw.set_defaults(func=cmd_sweep)
    sc = sub.add_parser(
        "sweep-command", help="print the pneuseal simulate command of one sweep row"
    )
    sc.add_argument("dir", metavar="DIR")
    sc.add_argument("run", type=int, metavar="RUN")
    sc.set_defaults(func=cmd_sweep_command)


def _controllers_of(p):
    """The controller specs a plan runs, in first-use order (the recommended ones if none given)."""
    specs = []
    for pt in p.points:
        c = pt["kwargs"]["controller"]
        names = (
            [c]
            if isinstance(c, str)
            else [runner.recommended_controller(u) for u in p.models[pt["model"]].units]
        )
        specs += names
    return list(dict.fromkeys(specs))
