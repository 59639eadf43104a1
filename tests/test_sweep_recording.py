"""pneuseal sweep --rrd: the chosen runs, their series, the metric bars, reruns, bad input."""

import json

import numpy as np
import pytest
from test_rerun import F32_EPS, Recording
from test_rerun_compare import _bar_values, blueprint_views
from test_sweep import run_cli, write

from pneuseal_mj import batch
from pneuseal_mj.batch import BatchOutcome
from pneuseal_mj.cli import main
from pneuseal_mj.errors import PneusealError
from pneuseal_mj.simulation import Settings
from pneuseal_mj.sweep import execute as sweep
from pneuseal_mj.sweep import recording as sr
from pneuseal_mj.sweep import spec as sweep_plan

SETTLE_S = 0.4
DURATION_S = 0.8  # past the settle time, so completed runs have metrics
N_SAMPLES = 800  # DURATION_S / the 1 ms control period
# The printed ESO (tau_o 1/30) and tau_o = 0.01 collapse chamber 1 within 0.6 s; 0.0025 and
# 0.005 complete with different RMS errors: 4 completed and 4 failed runs, all distinct.
SPEC = f"""
[base]
duration = {DURATION_S}
settle_time = {SETTLE_S}
controller = "eso"
[grid]
tau_o = [0.0333, 0.0025, 0.005, 0.01]
[perturb]
samples = 2
seed = 3
"sea.air_mass_front_kg" = {{ relative = 0.1 }}
"""
# one axis, no perturbation: the bars are drawn against tau_o
AXIS_SPEC = f"""
[base]
duration = {DURATION_S}
settle_time = {SETTLE_S}
controller = "eso"
[grid]
tau_o = [0.0333, 0.0025, 0.005]
"""
METRICS = [f"sea.{m}" for m in sweep_plan.METRICS]
REL_F32 = float(F32_EPS)  # float32 storage: each value within half an ulp, so any RMS or max too
L_S = Settings().control_period_s


def settled(e):
    """The samples the engine's metrics use: t_k = k L >= settle time."""
    return e[np.arange(len(e)) * L_S >= SETTLE_S]


def safe(label):
    # run 3 (best, median) -> run_3_best_median, as rerun_scene.path_part makes entity path parts
    return "_".join(
        label.replace("(", " ").replace(")", " ").replace(",", " ").replace("%", " ").split()
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """SPEC swept with the local backend and --rrd inside --out (created by the sweep)."""
    d = tmp_path_factory.mktemp("sweeprrd")
    spec = write(d, SPEC)
    out = d / "out"
    assert (
        main(
            ["sweep", str(spec), "--out", str(out), "--rrd", str(out / "sweep.rrd"), "--no-figures"]
        )
        == 0
    )
    rows = sweep_plan.read_rows(out / "runs.csv")
    return spec, out, Recording(out / "sweep.rrd"), rows


def expected_choice(rows, n):
    """Best, worst, median by RMS error, then failed ones, from the rows alone."""
    done = sorted(
        (float(r["sea.rms_error_rad"]), int(r["run"])) for r in rows if r["status"] == "completed"
    )
    failed = [int(r["run"]) for r in rows if r["status"] != "completed"]
    order = [
        (done[0][1], "best"),
        (done[-1][1], "worst"),
        (done[(len(done) - 1) // 2][1], "median"),
    ]
    return (order + [(f, "failed") for f in failed])[:n]


def test_chosen_runs_are_best_worst_median_and_failed(recorded):
    spec, out, rec, rows = recorded
    assert len(rows) == 8 and sum(r["status"] == "completed" for r in rows) == 4
    info = json.loads((out / "sweep.json").read_text())
    chosen = [(c["run"], c["chosen"]) for c in info["rrd"]["runs"]]
    # default 5: the three ranks and the first two of the four failed runs
    assert [(run, why[0]) for run, why in chosen] == expected_choice(rows, sr.DEFAULT_RUNS)
    assert all(len(why) == 1 for _, why in chosen) and info["status"] == "completed"
    text = rec.static["/comparison/runs"]["TextDocument:text"][0]
    for run, why in chosen:
        assert f"run {run} ({why[0]})" in text


def test_each_chosen_run_has_its_series_and_reproduces_its_row(recorded):
    _, out, rec, rows = recorded
    info = json.loads((out / "sweep.json").read_text())
    recorded_runs = set()
    for c in info["rrd"]["runs"]:
        label = sr.label(c["run"], c["chosen"])
        row = rows[c["run"]]
        unit = f"/runs/{safe(label)}/units/sea"
        path = f"{unit}/controller/tracking_error_rad"
        assert rec.static[path]["SeriesLines:names"] == [label]
        assert rec.static[f"{unit}/state/hinge_angle_rad"]["SeriesLines:names"] == [label]
        t, e = rec.times_ns(path) * 1e-9, rec.scalars(path)
        assert rec.static[f"/runs/{safe(label)}/run/status"]["TextDocument:text"][0].startswith(
            row["status"]
        )
        if row["status"] == "completed":
            assert len(t) == N_SAMPLES
            assert np.sqrt(np.mean(settled(e) ** 2)) == pytest.approx(
                float(row["sea.rms_error_rad"]), rel=REL_F32
            )
            assert np.abs(settled(e)).max() == pytest.approx(
                float(row["sea.max_abs_error_rad"]), rel=REL_F32
            )
        else:  # partial: every sample up to the collapse the status names
            t_stop = float(row["status"].split("at t = ")[1].split(" s")[0])
            assert 0 < len(t) < N_SAMPLES and t[-1] == pytest.approx(t_stop, abs=1e-3)
        recorded_runs.add(c["run"])
    # the other runs were not simulated again: no subtree
    subtrees = {p.split("/")[2] for p in rec.temporal if p.startswith("/runs/")}
    assert len(subtrees) == len(recorded_runs) == 5


def test_metric_bars_have_one_value_per_run(recorded):
    _, _, rec, rows = recorded
    for col in METRICS + ["sea.air_mass_front_kg", "tau_o"]:
        bars = rec.static[f"/metrics/columns/{col.replace('.', '_')}"]
        values = _bar_values(bars)
        expect = np.array([float(r[col]) if r[col] else np.nan for r in rows])
        assert values.shape == (8,)
        np.testing.assert_array_equal(np.isnan(values), np.isnan(expect))
        np.testing.assert_array_equal(values[~np.isnan(values)], expect[~np.isnan(expect)])
        assert "BarChart:abscissa" not in bars  # perturbed: against the run index
    assert not any(
        p.endswith(("/run", "/status", "/chosen"))
        for p in rec.static
        if p.startswith("/metrics/columns")
    )
    table = rec.static["/metrics/table"]["TextDocument:text"][0].splitlines()
    assert (
        table[0]
        == "| run | chosen | " + " | ".join(METRICS) + " | tau_o | sea.air_mass_front_kg | status |"
    )
    best = expected_choice(rows, 1)[0][0]
    assert table[2 + best].startswith(f"| {best} | best |")
    views, _ = blueprint_views(rec)
    assert views["sea.rms_error_rad"]["class"] == "BarChart"


def test_a_rerun_equals_its_row_to_the_last_bit(recorded):
    # The batch engine reproduces a run whatever the other runs of its batch: the chosen runs
    # (and one the default does not choose), rerun together, give their runs.csv rows exactly.
    spec, out, _, rows = recorded
    p = sweep_plan.plan(spec)
    runs = [sweep_plan.run_of(p, r) for r in (3, 4, 2, 0, 7)]
    outcomes = sr.rerun(p, runs, lambda chunks, keep: sweep.local_backend(p, chunks, None, keep))
    for r in runs:
        o = outcomes[r.run]
        assert sweep_plan.row(p, r, o) == list(rows[r.run].values())
        assert o.result is not None and o.result.n_samples == o.n_samples


def _outcomes_from_rows(p, rows, change):
    """A fake backend: each run's outcome read back from its row, then ``change``d."""

    def execute(chunk_list, keep):
        for chunk in chunk_list:
            outs = []
            for r in chunk:
                row = rows[r.run]
                metrics = [
                    {
                        m: float(row[f"sea.{m}"]) if row[f"sea.{m}"] else None
                        for m in sweep_plan.METRICS
                    }
                ]
                outs.append(change(r.run, BatchOutcome(row["status"], metrics=metrics)))
            yield chunk, outs

    return execute


def test_a_rerun_that_is_not_its_row_writes_no_recording(recorded, tmp_path):
    spec, out, _, rows = recorded
    p = sweep_plan.plan(spec)
    best = expected_choice(rows, 1)[0][0]

    def shifted(by, col="rms_error_rad"):
        def change(run, o):
            if run == best:
                o.metrics[0][col] += by
            return o

        return change

    path = tmp_path / "x.rrd"
    for change, needle in [
        (shifted(2e-10), "sea.rms_error_rad"),
        (shifted(1e-6 * float(rows[best]["sea.rms_force_n"]), "rms_force_n"), "sea.rms_force_n"),
        (lambda run, o: BatchOutcome("completed") if run == 0 else o, "ended 'completed'"),
    ]:
        with pytest.raises(PneusealError, match=needle) as info:
            sr.write(p, out / "runs.csv", path, 5, _outcomes_from_rows(p, rows, change))
        assert "no recording written" in str(info.value) and not path.exists()
    # within the batch contract (1e-10 rad, forces 1e-9 relative) a rerun passes the check
    for r in (sweep_plan.run_of(p, best),):
        o = _outcomes_from_rows(p, rows, shifted(5e-11))
        ((_, (outcome,)),) = o([[r]], True)
        sr.check_reproduced(p, r, outcome, rows[best])


@pytest.mark.slow
def test_ray_backend_records_against_the_grid_axis(tmp_path, capsys):
    spec = write(tmp_path, AXIS_SPEC)
    rrd = tmp_path / "axis.rrd"
    code, stdout, err = run_cli(
        capsys,
        "sweep",
        spec,
        "--out",
        tmp_path / "out",
        "--backend",
        "ray",
        "--rrd",
        rrd,
        "--rrd-runs",
        "3",
        "--no-figures",
    )
    assert code == 0, err
    assert str(rrd) in stdout
    rows = sweep_plan.read_rows(tmp_path / "out" / "runs.csv")
    assert [r["status"] == "completed" for r in rows] == [False, True, True]
    best, worst = sorted((1, 2), key=lambda i: float(rows[i]["sea.rms_error_rad"]))
    # two completed runs: the lower median is the best one, recorded once with both reasons
    chosen = json.loads((tmp_path / "out" / "sweep.json").read_text())["rrd"]["runs"]
    assert [(c["run"], c["chosen"]) for c in chosen] == [
        (best, ["best", "median"]),
        (worst, ["worst"]),
        (0, ["failed"]),
    ]
    rec = Recording(rrd)
    label = f"run {best} (best, median)"
    path = f"/runs/{safe(label)}/units/sea/controller/tracking_error_rad"
    assert rec.static[path]["SeriesLines:names"] == [label] and len(rec.times_ns(path)) == N_SAMPLES
    assert np.sqrt(np.mean(settled(rec.scalars(path)) ** 2)) == pytest.approx(
        float(rows[best]["sea.rms_error_rad"]), rel=REL_F32
    )
    bars = rec.static["/metrics/columns/sea_rms_error_rad"]
    (abscissa,) = bars["BarChart:abscissa"]
    assert abscissa["buffer"] == [0.0333, 0.0025, 0.005]  # one bar per run, at its tau_o
    assert "/metrics/columns/tau_o" not in rec.static


def _rows(*cells):
    """runs.csv rows from (status, rms) pairs: None rms = an empty cell."""
    return [
        {"run": str(i), "status": s, "sea.rms_error_rad": "" if v is None else repr(v)}
        for i, (s, v) in enumerate(cells)
    ]


def test_choose_fills_the_largest_rank_gaps_and_merges_reasons():
    ok = "completed"
    # 11 completed runs, RMS error 11 - run: run 10 is the best, run 0 the worst
    rows = _rows(*[(ok, 11.0 - i) for i in range(11)])
    # then the ranks farthest from those shown: 2 (of 0, 5, 10), then 7 (of 0, 2, 5, 10)
    assert sr.choose(rows, 5, ["sea"]) == [
        (10, ["best"]),
        (0, ["worst"]),
        (5, ["median"]),
        (8, ["rank 20 %"]),
        (3, ["rank 70 %"]),
    ]
    assert sr.choose(rows, 1, ["sea"]) == [(10, ["best"])]
    assert len(sr.choose(rows, 40, ["sea"])) == 11
    # failed runs after the ranks, in run order; a run without metrics is neither
    rows = _rows(
        ("collapsed", None), (ok, 2.0), ("diverged", None), (ok, None), ("collapsed", None)
    )
    assert sr.choose(rows, 3, ["sea"]) == [
        (1, ["best", "worst", "median"]),
        (0, ["failed"]),
        (2, ["failed"]),
    ]
    assert sr.choose(rows, 9, ["sea"])[-1] == (3, ["no metrics"])
    assert sr.choose(_rows(("collapsed", None)), 5, ["sea"]) == [(0, ["failed"])]
    # several units: the root mean square of their RMS errors
    two = [{"run": "0", "status": ok, "a.rms_error_rad": "3.0", "b.rms_error_rad": "4.0"}]
    assert sr.score(two[0], ["a", "b"]) == pytest.approx(np.sqrt(12.5))


@pytest.mark.parametrize(
    "case",
    [
        "existing-dir",
        "proc",
        "below-a-file",
        "no-such-dir",
        "runs-0",
        "runs-negative",
        "runs-without-rrd",
    ],
)
def test_bad_rrd_options_are_one_line_exit_2_before_any_simulation(
    tmp_path, capsys, monkeypatch, case
):
    monkeypatch.setattr(batch, "run_batch", lambda *a, **k: pytest.fail("simulated"))
    spec = write(tmp_path, SPEC)
    afile = tmp_path / "afile"
    afile.write_text("")
    (tmp_path / "adir.rrd").mkdir()
    good = ["--rrd", tmp_path / "s.rrd"]
    argv, needle = {
        "existing-dir": (["--rrd", tmp_path / "adir.rrd"], "is a directory"),
        "proc": (["--rrd", "/proc/pneuseal-sweep.rrd"], "/proc/pneuseal-sweep.rrd"),
        "below-a-file": (["--rrd", afile / "s.rrd"], "does not exist"),
        "no-such-dir": (["--rrd", tmp_path / "nowhere" / "s.rrd"], "does not exist"),
        "runs-0": (good + ["--rrd-runs", "0"], "--rrd-runs 0: must be >= 1"),
        "runs-negative": (good + ["--rrd-runs", "-2"], "--rrd-runs -2"),
        "runs-without-rrd": (["--rrd-runs", "3"], "--rrd-runs needs --rrd"),
    }[case]
    code, stdout, err = run_cli(capsys, "sweep", spec, "--out", tmp_path / "out", *argv)
    assert code == 2, err
    assert (
        len(err.strip().splitlines()) == 1 and err.startswith("pneuseal: error:") and needle in err
    )
    assert stdout == "" and not (tmp_path / "out").exists() and not (tmp_path / "s.rrd").exists()
