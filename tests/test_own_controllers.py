"""A user's own controller, named by a spec, everywhere the built-ins go: single runs, batches
(one instance per simulation unless the class is vectorized), sweeps, the environments' policy;
and a bad controller stops only its own simulation, keeping what was computed."""

import hashlib
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pneuseal_mj import batch, registry, runner
from pneuseal_mj.cli import main
from pneuseal_mj.errors import ControllerError
from pneuseal_mj.registry import ControllerSpecError
from pneuseal_mj.results import load_npz
from pneuseal_mj.simulation import Settings
from pneuseal_mj.sweep import execute as sweep

ROOT = Path(__file__).resolve().parents[1]

# What a user writes first: plain floats, max/min, math and an if, no base class, no kinds.
PD = '''
import math

class PD:
    """A clamped PD on the hinge angle with gravity-free feed-forward, in plain floats."""

    def __init__(self, dt, kp: float = 300.0, kd=5.0, limit: float = 800.0, wobble: bool = False):
        self.dt, self.kp, self.kd, self.limit, self.wobble = dt, kp, kd, limit, wobble
        self.reset()

    def reset(self):
        self.n = 0

    def update(self, t, y, ref):
        self.n += 1
        f = self.kp * (ref[0] - y.position) + self.kd * (ref[1] - y.velocity)
        if self.wobble:
            f += 5.0 * math.sin(40.0 * t)
        return max(-self.limit, min(self.limit, f))
'''

BAD = """
import math

class Raises:
    def __init__(self, dt, at: float = 0.05):
        self.dt, self.at = dt, at
    def reset(self):
        pass
    def update(self, t, y, ref):
        if t >= self.at:
            raise ZeroDivisionError("gain schedule ran out")
        return 1.0

class ReturnsNaN(Raises):
    def update(self, t, y, ref):
        return math.nan if t >= self.at else 1.0

class ReturnsInf(Raises):
    def update(self, t, y, ref):
        return math.inf if t >= self.at else 1.0

class ReturnsText(Raises):
    def update(self, t, y, ref):
        return "1.0" if t >= self.at else 1.0

class ReturnsPair(Raises):
    def update(self, t, y, ref):
        return [1.0, 2.0] if t >= self.at else 1.0

class NoUpdate:
    def __init__(self, dt):
        pass
    def reset(self):
        pass

class NoDt:
    def __init__(self, kp: float = 1.0):
        pass
    def reset(self):
        pass
    def update(self, t, y, ref):
        return 0.0
"""


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("ctl")
    (d / "pd.py").write_text(textwrap.dedent(PD))
    (d / "bad.py").write_text(textwrap.dedent(BAD))
    (d / "broken.py").write_text("class A:\n    def update(self\n")
    (d / "fails_on_import.py").write_text("import math\nraise RuntimeError('no hardware found')\n")
    return d


def test_spec_forms_resolve_to_classes_with_their_provenance(files, monkeypatch):
    monkeypatch.syspath_prepend(str(files))
    r = registry.resolve(f"{files / 'pd.py'}:PD")
    assert r.cls.__name__ == "PD" and r.source["kind"] == "file"
    assert r.source["sha256"] == hashlib.sha256((files / "pd.py").read_bytes()).hexdigest()
    assert registry.resolve(f"{files / 'pd.py'}:PD").cls is r.cls  # cached: one class object
    m = registry.resolve("pd:PD")
    assert m.source["kind"] == "module" and m.source["module"] == "pd"
    assert registry.resolve("tde").cls.__name__ == "TDE"
    # a relative path is relative to the folder given (a sweep file's), else the working directory
    assert registry.resolve("pd.py:PD", base_dir=files).source["path"] == str(
        (files / "pd.py").resolve()
    )
    monkeypatch.chdir(files)
    assert registry.resolve("pd.py:PD").cls.__name__ == "PD"


@pytest.mark.parametrize(
    "spec,needle",
    [
        ("pid", "unknown controller 'pid'; choose from eso, open-loop, tde, tde-learning, tde-lpf"),
        ("{d}/missing.py:PD", "controller file {d}/missing.py not found"),
        ("{d}/broken.py:A", "{d}/broken.py:2: syntax error"),
        (
            "{d}/fails_on_import.py:A",
            "{d}/fails_on_import.py:2: importing it raised RuntimeError: no hardware found",
        ),
        ("{d}/pd.py:PID", "{d}/pd.py: no class 'PID' (classes: PD)"),
        ("{d}/bad.py:NoUpdate", "class NoUpdate has no update method"),
        ("{d}/bad.py:NoDt", "NoDt's constructor needs a dt argument"),
        (
            "no_such_module_xyz:C",
            "controller module 'no_such_module_xyz' does not import (ModuleNotFoundError",
        ),
    ],
)
def test_a_bad_spec_is_one_line_exit_2_before_anything_runs(files, tmp_path, capsys, spec, needle):
    spec, needle = spec.format(d=files), needle.format(d=files)
    with pytest.raises(ControllerSpecError, match=None) as info:
        registry.resolve(spec)
    assert needle in str(info.value)
    out = tmp_path / "run.npz"
    code = main(["simulate", "--controller", spec, "--out", str(out), "--duration", "0.01"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert not out.exists()


def test_a_plain_float_controller_in_a_batch_equals_its_single_runs(files):
    """One instance per simulation (not vectorized), mixed with stacked built-ins, each
    simulation equal to its own runner.run to 1e-10 rad (bit for bit, in fact)."""
    pd = f"{files / 'pd.py'}:PD"
    assert not registry.is_vectorized(registry.resolve(pd).cls)
    s = Settings(duration_s=0.4, noise=True, seed=5)
    jobs = [
        batch.BatchJob(controller=pd, settings=s),
        batch.BatchJob(
            controller=pd, controller_options={"kp": 1000.0, "wobble": True}, settings=s
        ),
        batch.BatchJob(controller="tde", settings=s),
        batch.BatchJob(
            controller=pd,
            controller_options={"limit": 20.0},
            settings=Settings(duration_s=0.3, seed=2, noise=True),
            overrides={"sea.air_mass_front_kg": 4e-4},
        ),
    ]
    outs = batch.run_batch(None, jobs, nthread=1, keep_series=True)
    for job, o in zip(jobs, outs, strict=False):
        r = runner.run(
            controller=job.controller,
            controller_options=job.controller_options,
            settings=job.settings,
            overrides=job.overrides,
        )
        assert o.status == r.status == "completed"
        assert o.result.theta.shape == r.theta.shape
        assert np.max(np.abs(o.result.theta - r.theta)) <= 1e-10
        assert np.max(np.abs(o.result.force - r.force)) <= 1e-6
        assert o.result.settings["controllers"][0]["spec"] == job.controller
    # the plain controller did act: its clamp bounds the force it asked for
    assert np.abs(outs[3].result.command).max() == 20.0


@pytest.mark.parametrize(
    "cls,needle",
    [
        (
            "Raises",
            "controller Raises (unit 'sea') raised ZeroDivisionError: "
            "gain schedule ran out at t = 0.0500 s",
        ),
        (
            "ReturnsNaN",
            "controller ReturnsNaN (unit 'sea') returned nan at t = 0.0500 s, not a finite force",
        ),
        (
            "ReturnsInf",
            "controller ReturnsInf (unit 'sea') returned inf at t = 0.0500 s, not a finite force",
        ),
        ("ReturnsText", "controller ReturnsText (unit 'sea') returned str '1.0' at t = 0.0500 s"),
        (
            "ReturnsPair",
            "controller ReturnsPair (unit 'sea') returned list [1.0, 2.0] at t = 0.0500 s",
        ),
    ],
)
def test_a_bad_controller_stops_only_its_own_simulation(files, cls, needle):
    spec = f"{files / 'bad.py'}:{cls}"
    s = Settings(duration_s=0.2)
    outs = batch.run_batch(
        None,
        [
            batch.BatchJob(controller="tde", settings=s),
            batch.BatchJob(controller=spec, settings=s),
            batch.BatchJob(controller=spec, controller_options={"at": 0.1}, settings=s),
        ],
        nthread=1,
        keep_series=True,
    )
    assert outs[0].status == "completed" and outs[0].n_samples == 200
    assert outs[1].status.startswith(needle) and outs[1].error_type == "ControllerError"
    assert outs[1].n_samples == 50 and len(outs[1].result.t) == 50  # the rows before t = 0.05 s
    assert outs[2].n_samples == 100 and "t = 0.1000 s" in outs[2].status
    # a single run stops the same way, keeping its partial result
    with pytest.raises(ControllerError) as info:
        runner.run(controller=spec, settings=s)
    assert str(info.value).startswith(needle) and info.value.result.n_samples == 50


def test_a_failing_single_run_keeps_its_npz_prints_one_line_and_exits_1(files, tmp_path, capsys):
    out = tmp_path / "r.npz"
    code = main(
        [
            "simulate",
            "--controller",
            f"{files / 'bad.py'}:Raises",
            "--duration",
            "0.2",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert (
        code == 1
        and err.count("\n") == 1
        and "raised ZeroDivisionError" in err
        and "50 samples saved" in err
    )
    z = load_npz(out)
    assert len(z["t"]) == 50 and "raised ZeroDivisionError" in str(z["status"])


def test_options_are_typed_from_the_signature_and_recorded_with_the_source(files, tmp_path, capsys):
    spec = f"{files / 'pd.py'}:PD"
    out = tmp_path / "pd.npz"
    code = main(
        [
            "simulate",
            "--controller",
            spec,
            "--controller-option",
            "kp=1000",
            "--controller-option",
            "wobble=yes",
            "--duration",
            "0.05",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0, capsys.readouterr().err
    c = load_npz(out)["settings"]["controllers"][0]
    assert c["type"] == "PD" and c["spec"] == spec and c["kind"] == "file"
    assert c["sha256"] == hashlib.sha256((files / "pd.py").read_bytes()).hexdigest()
    assert c["kp"] == 1000.0 and c["wobble"] is True and c["kd"] == 5.0
    for item, needle in [
        ("kp=fast", "'fast' is not a number"),
        ("wobble=2", "must be true or false"),
        ("ki=1", "has no tunable 'ki'; its tunables: kp, kd, limit, wobble"),
        ("kp", "expected KEY=VALUE"),
    ]:
        code = main(
            ["simulate", "--controller", spec, "--controller-option", item, "--duration", "0.05"]
        )
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and needle in err, (item, err)


def test_the_listing_names_every_controller_with_its_tunables(files, capsys):
    assert main(["controllers"]) == 0
    out = capsys.readouterr().out
    for name in runner.CONTROLLERS:
        assert f"\n{name}  (built in; vectorized)" in "\n" + out
    assert (
        "--controller-option beta_bar=...  number (a finite number > 0), default 250: TDE gain"
        in out
    )
    assert main(["controllers", f"{files / 'pd.py'}:PD"]) == 0
    out = capsys.readouterr().out
    assert "; one instance per simulation)" in out and "A clamped PD on the hinge angle" in out
    assert "--controller-option wobble=...  true|false, default False" in out


def test_an_installed_package_offers_controllers_through_the_entry_point_group(
    files, tmp_path, monkeypatch, capsys
):
    site = tmp_path / "site"
    (site / "mypkg").mkdir(parents=True)
    (site / "mypkg" / "__init__.py").write_text(textwrap.dedent(PD))
    info = site / "mypkg-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mypkg\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(
        f"[{registry.ENTRY_POINT_GROUP}]\nmy-pd = mypkg:PD\nbroken = mypkg:Nope\n"
    )
    monkeypatch.syspath_prepend(str(site))
    assert registry.resolve("my-pd").source["kind"] == "entry-point"
    r = runner.run(controller="my-pd", settings=Settings(duration_s=0.05))
    assert r.status == "completed" and r.settings["controllers"][0]["type"] == "PD"
    assert main(["controllers"]) == 0
    out = capsys.readouterr().out
    assert "my-pd  (entry point mypkg:PD; one instance per simulation)" in out
    assert "broken  (does not load: entry point broken = mypkg:Nope" in out


def test_a_sweep_runs_a_user_controller_and_reruns_a_row_exactly(files, tmp_path, capsys):
    spec_file = files / "pd_sweep.toml"
    spec_file.write_text(
        textwrap.dedent("""
        [base]
        duration = 0.4
        settle_time = 0.2
        [grid]
        controller = ["tde", "pd.py:PD"]
        [options."pd.py:PD"]
        kp = 1000.0
        wobble = true
        [perturb]
        samples = 2
        seed = 3
        "sea.air_mass_front_kg" = { relative = 0.1, distribution = "uniform" }
    """)
    )
    out = tmp_path / "out"
    assert (
        main(["sweep", str(spec_file), "--out", str(out), "--no-figures", "--threads", "1"]) == 0
    ), capsys.readouterr().err
    rows = sweep_rows(out)
    assert [r["status"] for r in rows] == ["completed"] * 4
    assert rows[2]["controller"] == f"{(files / 'pd.py').resolve()}:PD"
    argv = sweep.simulate_command(out, 3)
    assert "--controller-option" in argv and "kp=1000.0" in argv and "wobble=true" in argv
    npz = tmp_path / "row3.npz"
    assert main([*argv[1:], "--out", str(npz), "--quiet"]) == 0
    m = load_npz(npz)["metrics"][0]
    assert m["rms_error_rad"] == pytest.approx(
        float(rows[3]["sea.rms_error_rad"]), rel=1e-9, abs=1e-12
    )


def sweep_rows(out):
    import csv

    with open(out / "runs.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_the_policy_takes_a_spec(files):
    from pneuseal_mj.envs import ControllerPolicy, PneumaticSEAEnv

    env = PneumaticSEAEnv(duration_s=0.2)
    policy = ControllerPolicy(env, f"{files / 'pd.py'}:PD", {"kp": 1000.0})
    obs, info = env.reset(seed=0)
    policy.reset()
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(policy(obs, info))
        done = term or trunc
    r = runner.run(
        controller=f"{files / 'pd.py'}:PD",
        controller_options={"kp": 1000.0},
        settings=Settings(duration_s=0.2),
    )
    assert info["status"] == "completed"
    assert info["theta_rad"][0] == pytest.approx(
        r.theta[-1], abs=5e-3
    )  # one sample later than row 199
    env.close()


def test_the_worked_example_runs_at_a_reduced_size(tmp_path, capsys):
    """examples/sliding_mode_vs_tde.toml with 2 perturbed plants of 0.6 s instead of 200 of
    4 s: both controllers complete on every plant, and the rows name the example's file."""
    text = (ROOT / "examples" / "sliding_mode_vs_tde.toml").read_text()
    assert "duration = 4.0" in text and "samples = 200" in text
    text = text.replace("duration = 4.0", "duration = 0.6\nsettle_time = 0.3").replace(
        "samples = 200", "samples = 2"
    )
    reduced = tmp_path / "reduced.toml"
    reduced.write_text(text.replace('"sliding_mode.py:', f'"{ROOT / "examples"}/sliding_mode.py:'))
    out = tmp_path / "out"
    assert (
        main(["sweep", str(reduced), "--out", str(out), "--no-figures", "--threads", "1"]) == 0
    ), capsys.readouterr().err
    rows = sweep_rows(out)
    assert len(rows) == 4 and all(r["status"] == "completed" for r in rows)
    assert [r["controller"] for r in rows[2:]] == [
        f"{ROOT / 'examples' / 'sliding_mode.py'}:SlidingModeTDE"
    ] * 2
    # 0.3-0.6 s is still the start-up transient, whose error is ~2e-2 rad at most (README,
    # Rerun); measured 5.2e-3 and 7.6e-3 (TDE), 2.2e-3 and 7.4e-4 (sliding mode). Without its
    # switching action (gain = 0) the sliding-mode loop never reaches its surface: 7e-2 rad.
    assert all(float(r["sea.rms_error_rad"]) < 2e-2 for r in rows)


def test_a_rerun_comparison_overlays_a_user_controller_and_tde(files, tmp_path):
    """The studies' comparison recording takes the same spec strings: both runs' angles are
    recorded under their labels, each equal to its own single run."""
    from test_rerun import Recording, _assert_f32_close

    from pneuseal_mj.studies.runs import Run, simulate_runs

    spec = f"{files / 'pd.py'}:PD"
    rrd = tmp_path / "cmp.rrd"
    out = simulate_runs(
        [Run("pd", spec), Run("tde", "tde")], duration_s=0.3, workers=1, log=None, rrd=rrd
    )
    assert [o["status"] for o in out] == ["completed", "completed"]
    rec = Recording(rrd)
    for label, controller in (("pd", spec), ("tde", "tde")):
        path = next(
            p
            for p in rec.temporal
            if p.startswith(f"/runs/{label}") and p.endswith("state/hinge_angle_rad")
        )
        angle = rec.scalars(path)
        r = runner.run(
            controller=controller,
            references="cosine:0.5:3.141592653589793",
            settings=Settings(duration_s=0.3),
        )
        assert len(angle) == 300
        _assert_f32_close(angle, r.theta[:, 0])  # the run's curve, sample for sample


def test_every_loop_gives_the_controller_the_reference_at_its_own_sample_time():
    """Sample k: update(t_k, y, ref) with t_k = k L and ref = reference.derivatives(t_k), and row
    k's theta_ref is its first entry, in a single run and in a batch (one instance per
    simulation) alike. A reference one sample early or late fails this."""
    from pneuseal_mj.trajectories import Cosine

    seen = []

    class Spy:
        def __init__(self, dt):
            self.dt = dt

        def reset(self):
            pass

        def update(self, t, y, ref):
            seen.append((t, tuple(ref)))
            return 0.0

    runner.register("spy-for-test", Spy)
    try:
        ref = Cosine(0.3, 2.0)
        s = Settings(duration_s=0.02)
        single = runner.run(controller="spy-for-test", references=ref, settings=s)
        alone, seen[:] = list(seen), []
        outs = batch.run_batch(
            None,
            [batch.BatchJob(controller="spy-for-test", references=ref, settings=s)] * 2,
            keep_series=True,
            nthread=1,
        )
        batched, seen[:] = list(seen), []
    finally:
        del runner.CONTROLLERS["spy-for-test"]
    L = s.control_period_s
    expected = [(k * L, tuple(ref.derivatives(k * L))) for k in range(20)]
    assert alone == expected
    assert batched == [e for e in expected for _ in range(2)]  # two simulations, sample by sample
    want = [e[1][0] for e in expected]
    assert single.theta_ref[:, 0].tolist() == want
    assert all(o.result.theta_ref[:, 0].tolist() == want for o in outs)
