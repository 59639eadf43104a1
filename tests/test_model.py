"""The MJCF models: structure, parameters, and a menagerie-style load-and-step of every model."""

import mujoco
import numpy as np
import pytest

from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import ModelError
from pneuseal_mj.model import SCENE, PneumaticModel, bundled_models, model_path, models_dir
from pneuseal_mj.params import UnitParams

SEA_XML = model_path().read_text()


def full_mass_matrix(m, d):
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def test_mass_matrix_and_gravity(sea):
    m, d = sea.model, sea.make_data()
    mujoco.mj_forward(m, d)
    u = sea.units[0]
    M = full_mass_matrix(m, d)
    assert M[u.slide_dof, u.slide_dof] == pytest.approx(1.5, abs=1e-12)
    assert M[u.hinge_dof, u.hinge_dof] == pytest.approx(0.04, abs=1e-12)
    assert M[u.slide_dof, u.hinge_dof] == 0.0
    d.qpos[u.hinge_qpos] = np.pi / 2
    mujoco.mj_forward(m, d)
    # qfrc_bias is on the left-hand side: gravity torque -mgh sin(theta) = -2 N m at pi/2
    assert -d.qfrc_bias[u.hinge_dof] == pytest.approx(-2.0, abs=1e-12)
    d.qpos[u.hinge_qpos] = 0.0
    mujoco.mj_forward(m, d)
    assert abs(d.qfrc_bias[u.hinge_dof]) < 1e-15


def test_bundled_model_carries_table1(sea):
    assert sea.name == "pneumatic_sea"
    assert len(sea.units) == 1
    p = sea.units[0].params
    assert p == UnitParams()  # every Table 1 value, radii = half the table's diameters
    assert sea.model.opt.timestep == 1e-4
    assert sea.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    act = sea.units[0].actuator
    assert sea.model.actuator_forcelimited[act] == 0 and sea.model.actuator_ctrllimited[act] == 0


@pytest.mark.parametrize("path", bundled_models(), ids=lambda p: p.parent.name)
def test_every_model_loads_and_steps_without_warnings(path):
    load_and_step(path)


@pytest.mark.parametrize(
    "folder",
    sorted(p for p in models_dir().iterdir() if p.is_dir() and p.name != "__pycache__"),
    ids=lambda p: p.name,
)
def test_every_model_folder_has_model_scene_and_readme_and_its_scene_steps(folder):
    assert folder / f"{folder.name}.xml" in bundled_models()
    assert (folder / "README.md").is_file()
    scene = folder / SCENE
    assert f'<include file="{folder.name}.xml"/>' in scene.read_text()
    d_model = load_and_step(folder / f"{folder.name}.xml")
    d_scene = load_and_step(scene)
    # the scene adds only what is seen (floor, light, camera): the same physics, step for step
    pm, ps = (
        PneumaticModel.load(folder / f"{folder.name}.xml").model,
        PneumaticModel.load(scene).model,
    )
    assert ps.nlight >= 1 and ps.ncam >= 1 and pm.nlight == 0 and pm.ncam == 0
    assert ps.nbody == pm.nbody and np.array_equal(ps.body_mass, pm.body_mass)
    assert np.array_equal(d_scene.qpos, d_model.qpos) and np.array_equal(d_scene.qvel, d_model.qvel)


def test_bundled_models_are_the_models_not_the_scenes():
    folders = sorted(p for p in models_dir().iterdir() if p.is_dir() and p.name != "__pycache__")
    assert bundled_models() == [f / f"{f.name}.xml" for f in folders]


def load_and_step(path):
    pm = PneumaticModel.load(path)
    m, d = pm.model, pm.make_data()
    with PneumaticForces(pm) as forces:
        forces.prepare(d)
        d.ctrl[:] = 1.0
        mujoco.mj_step(m, d, 5000)
        forces.check(d)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    warnings = {
        mujoco.mjtWarning(i).name: d.warning[i].number
        for i in range(int(mujoco.mjtWarning.mjNWARNING))
    }
    assert not any(warnings.values()), warnings
    # the gas coupling acted: the hinge moved under the piston's push
    assert np.abs(d.qpos[[u.hinge_qpos for u in pm.units]]).max() > 1e-4
    return d


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda s: s.replace('data="0.0011 0.0009', 'data="-0.0011 0.0009'), "area_front_m2"),
        (
            lambda s: s.replace('0.03 0.02 0.01 101325"', '0.03 0.02 0.01"'),
            "11 values, expected 12",
        ),
        (
            lambda s: s.replace(
                'data="slide=piston_slide hinge=link_hinge"', 'data="slide=nope hinge=link_hinge"'
            ),
            "no joint named 'nope'",
        ),
        (
            lambda s: s.replace(
                'data="slide=piston_slide hinge=link_hinge"', 'data="hinge=link_hinge"'
            ),
            "slide=<joint>",
        ),
        (
            lambda s: s.replace('<numeric name="pneuseal:sea:friction" data="0.02 0.02 2 2"/>', ""),
            "pneuseal:sea:friction",
        ),
        (lambda s: s.replace("3.6123e-4 3.6123e-4", "0 3.6123e-4"), "air_mass_front_kg"),
        (
            lambda s: s.replace("<actuator>", "<actuator><motor joint='piston_slide'/>"),
            "exactly one actuator",
        ),
    ],
)
def test_bad_parameters_are_named(tmp_path, edit, message):
    bad = tmp_path / "bad.xml"
    bad.write_text(edit(SEA_XML))
    with pytest.raises(ModelError, match=message):
        PneumaticModel.load(bad)


def test_malformed_and_missing_files(tmp_path):
    bad = tmp_path / "broken.xml"
    bad.write_text(SEA_XML[: len(SEA_XML) // 2])
    with pytest.raises(ModelError, match="malformed MJCF"):
        PneumaticModel.load(bad)
    with pytest.raises(ModelError, match="not found"):
        PneumaticModel.load(tmp_path / "missing.xml")
    no_units = tmp_path / "plain.xml"
    no_units.write_text(
        "<mujoco><worldbody><body><joint type='hinge'/><geom size='.1'/></body></worldbody>"
        "</mujoco>"
    )
    with pytest.raises(ModelError, match="no pneumatic unit"):
        PneumaticModel.load(no_units)


def test_linearised_beta_at_origin_is_about_152(sea):
    from pneuseal_mj import gas
    from pneuseal_mj.linearize import linearize

    plant = linearize(sea, theta=0.0, viscous=False)  # sgn(v) has no derivative at v = 0
    A, b = plant.A, plant.B[:, 0]
    c = plant.output_matrices()[0][0]
    # relative degree four: theta'''' = c A^4 s + (c A^3 b) F_m, the lower ones vanish
    assert abs(c @ b) < 1e-12 and abs(c @ A @ b) < 1e-9 and abs(c @ A @ A @ b) < 1e-6
    beta = c @ np.linalg.matrix_power(A, 3) @ b
    assert beta == pytest.approx(151.9, rel=0.01)
    assert plant.beta()[0] == pytest.approx(beta, rel=1e-12)
    # and it is not the lumped k_theta / (r I B) of eq. (20), which assumes A2 = A1
    p = sea.units[0].params
    g = p.geometry()
    lumped = gas.stiffness_theta(0, 0, *g) / (
        gas.transmission_ratio(p.area_front_m2, g[-1]) * 0.04 * 1.5
    )
    assert lumped == pytest.approx(167.0, rel=0.01)


def test_every_model_file_is_packaged():
    # An installed (non-editable) package only ships what package-data names; a model folder
    # file outside those globs would be found in a checkout and missing after `pip install .`.
    import fnmatch
    from pathlib import Path

    import tomllib
    from test_studies import setup_py

    root = Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert setup_py().packages()[1]["pneuseal_mj.models"] == "models"
    globs = cfg["package-data"]["pneuseal_mj.models"]
    files = [
        p.relative_to(root / "models").as_posix()
        for p in (root / "models").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.name != "__init__.py"
    ]
    assert files
    missing = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not missing, f"add globs to [tool.setuptools.package-data]: {missing}"


def test_model_without_signature_is_refused(sea):
    """An unpickled MjModel has signature 0, which the callback reserves for the compiler's own
    calls: wrapping one must fail loudly instead of running with no pneumatic forces."""
    import pickle

    copy = pickle.loads(pickle.dumps(sea.model))
    assert copy.signature == 0 and sea.model.signature != 0
    with pytest.raises(ModelError, match="signature"):
        PneumaticModel(copy, source="pickled")


def test_a_checkout_that_is_not_installed_finds_its_models(tmp_path):
    # No site (-S): the editable install's finder (a .pth file) is not loaded, so pneuseal_mj
    # comes from the checkout on sys.path and pneuseal_mj.models does not exist as a package.
    import subprocess
    import sys
    import sysconfig
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = (
        "import sys; sys.path[:0] = sys.argv[1:]\n"
        "import importlib.util\n"
        "assert importlib.util.find_spec('pneuseal_mj.models') is None\n"
        "from pneuseal_mj.model import PneumaticModel, bundled_models, models_dir\n"
        "print(models_dir()); print(len(bundled_models())); "
        "print(PneumaticModel.load().unit_names)\n"
    )
    out = subprocess.run(
        [sys.executable, "-I", "-S", "-c", code, str(root), sysconfig.get_paths()["purelib"]],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split("\n")
    assert Path(out[0]) == root / "models"
    assert int(out[1]) == len(bundled_models())
    assert out[2] == "['sea']"
