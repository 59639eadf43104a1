"""The studies package: every package folder installed, and the robustness comparison of two
sweeps (pneuseal_mj.studies.robustness) on hand-made sweep tables."""

import csv
import importlib.util
from pathlib import Path

import pytest

from pneuseal_mj.errors import ParameterError
from pneuseal_mj.params import UnitParams
from pneuseal_mj.studies import robustness

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_installed():
    # setup.py finds the packages; a folder with an __init__.py that it missed would import from
    # the checkout and be absent from a wheel
    listed, dirs = setup_py().packages()
    found = {
        ".".join([package, *p.parent.relative_to(ROOT / folder).parts])
        for folder, package in (("pneuseal_mj", "pneuseal_mj"), *dirs_items(dirs))
        for p in (ROOT / folder).rglob("__init__.py")
    }
    assert {"pneuseal_mj.studies", "pneuseal_mj.sweep", "pneuseal_mj.controllers"} <= found
    assert found <= set(listed)
    assert "controllers" not in listed  # installed inside the namespace only


def setup_py():
    spec = importlib.util.spec_from_file_location("pneuseal_setup", ROOT / "setup.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # not __main__: defines packages(), builds nothing
    return module


def dirs_items(dirs):
    return [(folder, package) for package, folder in dirs.items()]


# (area_front, air_mass_front, volume_front) relative to Table 1, and each controller's status
PLANTS = [
    ((1.0, 1.0, 1.0), "completed", "completed"),
    ((1.1, 0.9, 1.0), "completed", "chamber 1 collapsed"),
    ((1.2, 0.8, 0.9), "diverged", "chamber 1 collapsed"),
    ((0.9, 1.1, 1.1), "completed", "completed"),
    ((0.95, 1.05, 1.0), "completed", "completed"),
]
FIELDS = ("area_front_m2", "air_mass_front_kg", "volume_front_m3")


def _sweeps(workdir, eso_plants=PLANTS):
    table1 = UnitParams()
    for c, plants in (("tde", PLANTS), ("eso", eso_plants)):
        (workdir / c).mkdir(parents=True)
        with open(workdir / c / "runs.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                [
                    "run",
                    "status",
                    *(f"sea.{k}" for k in FIELDS),
                    "sea.rms_error_rad",
                    "sea.rms_force_n",
                ]
            )
            for i, (scale, tde, eso) in enumerate(plants):
                status = tde if c == "tde" else eso
                ok = status == "completed"
                w.writerow(
                    [
                        i,
                        status,
                        *(
                            repr(getattr(table1, k) * s)
                            for k, s in zip(FIELDS, scale, strict=False)
                        ),
                        (1e-3 if c == "tde" else 9e-3) * (1 + i / 10) if ok else "",
                        400.0 if ok else "",
                    ]
                )


def test_robustness_compares_the_same_plants_under_both_controllers(tmp_path):
    _sweeps(tmp_path / "work")
    lines = robustness.analyse(tmp_path / "work", tmp_path / "figures")
    assert (tmp_path / "figures" / "sweep_robustness.png").stat().st_size > 10_000
    assert (tmp_path / "figures" / "sweep_robustness.md").read_text() == "\n".join(lines) + "\n"
    # median of the stable runs 0, 1, 3, 4: (1.1e-3 + 1.3e-3) / 2
    assert lines[2].startswith("| TDE (beta_bar 250, tau_c 1/15) | 4/5 (80.0 %) | 1.200e-03 |")
    assert lines[3].startswith("| ESO (tau_o 1/400, b0 150) | 3/5 (60.0 %) |")
    assert "under TDE only: 1; under ESO only: 0; under both: 3; under neither: 1." in lines[5]
    # the ESO's error is 9x TDE's on every plant both hold (the tables above)
    assert "median 9.0x (range 9.0-9.0x)" in lines[6]
    # the Table 1 plant's front chamber at rest at 1 rad: 0.513 of V10 (docs/SWEEP.md)
    assert "(Table 1 plant: 0.513;" in lines[8]
    # plant 2 alone fails under TDE: its volume 0.9 V10 against 1, 1, 1.1, 1 of the stable ones,
    # d = (0.9 - 1.025) / std(0.9, 1, 1, 1.1, 1) = -0.125 / 0.0632
    assert any(
        line.startswith(
            "- tde: 1 failed (0 chamber collapses, 1 divergences); strongest: volume_front_m3 "
            "-10 % (d = -1.98)"
        )
        for line in lines
    )
    assert any(
        line.startswith("- eso: 2 failed (2 chamber collapses, 0 divergences)") for line in lines
    )


def test_robustness_refuses_sweeps_of_different_plants(tmp_path):
    other = [((1.0, 1.0, 1.0), "completed", "completed")] + PLANTS[:1] + PLANTS[2:]
    _sweeps(tmp_path / "work", eso_plants=other)
    with pytest.raises(ParameterError, match="did not draw the same plants.*run 1"):
        robustness.analyse(tmp_path / "work", tmp_path / "figures")


def test_the_studies_paper_settings_are_the_controllers_defaults_and_the_default_period():
    # The studies pin the paper's Section 4 settings (studies/paper.py); the library's defaults
    # are meant to be the same values, so a default moved without the paper moving shows here.
    from pneuseal_mj import runner
    from pneuseal_mj.simulation import Settings
    from pneuseal_mj.studies import paper

    assert paper.PERIOD_S == Settings().control_period_s
    for name, settings in (
        ("tde", paper.TDE),
        ("tde-learning", paper.TDE_LEARNING),
        ("tde-lpf", paper.TDE_LPF),
        ("eso", paper.ESO),
    ):
        for option, value in settings.items():
            assert runner.default(name, option) == value, (name, option)
