"""The MJCF models: structure, parameters, and a menagerie-style load-and-step of every model."""

import mujoco
import numpy as np
import pytest

from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import ModelError
from pneuseal_mj.model import PneumaticModel, bundled_models, model_path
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
    pm = PneumaticModel.load(path)
    m, d = pm.model, pm.make_data()
    with PneumaticForces(pm) as forces:
        forces.prepare(d)
        d.ctrl[:] = 1.0
        mujoco.mj_step(m, d, 5000)
        forces.check(d)
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    warnings = {mujoco.mjtWarning(i).name: d.warning[i].number
                for i in range(int(mujoco.mjtWarning.mjNWARNING))}
    assert not any(warnings.values()), warnings
    # the gas coupling acted: the hinge moved under the piston's push
    assert np.abs(d.qpos[[u.hinge_qpos for u in pm.units]]).max() > 1e-4


@pytest.mark.parametrize("edit,message", [
    (lambda s: s.replace('data="0.0011 0.0009', 'data="-0.0011 0.0009'), "area_front_m2"),
    (lambda s: s.replace('0.03 0.02 0.01 101325"', '0.03 0.02 0.01"'), "11 values, expected 12"),
    (lambda s: s.replace('data="slide=piston_slide hinge=link_hinge"', 'data="slide=nope hinge=link_hinge"'),
     "no joint named 'nope'"),
    (lambda s: s.replace('data="slide=piston_slide hinge=link_hinge"', 'data="hinge=link_hinge"'),
     "slide=<joint>"),
    (lambda s: s.replace('<numeric name="pneuseal:sea:friction" data="0.02 0.02 2 2"/>', ''),
     "pneuseal:sea:friction"),
    (lambda s: s.replace("3.6123e-4 3.6123e-4", "0 3.6123e-4"), "air_mass_front_kg"),
    (lambda s: s.replace("<actuator>", "<actuator><motor joint='piston_slide'/>"), "exactly one actuator"),
])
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
    no_units.write_text("<mujoco><worldbody><body><joint type='hinge'/><geom size='.1'/></body></worldbody></mujoco>")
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
    lumped = gas.stiffness_theta(0, 0, *g) / (gas.transmission_ratio(p.area_front_m2, g[-1]) * 0.04 * 1.5)
    assert lumped == pytest.approx(167.0, rel=0.01)


def test_every_model_file_is_packaged():
    # An installed (non-editable) package only ships what package-data names; a model folder
    # file outside those globs would be found in a checkout and missing after `pip install .`.
    import fnmatch
    import tomllib
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert cfg["package-dir"]["pneuseal_mj.models"] == "models"
    globs = cfg["package-data"]["pneuseal_mj.models"]
    files = [p.relative_to(root / "models").as_posix() for p in (root / "models").rglob("*")
             if p.is_file() and "__pycache__" not in p.parts and p.name != "__init__.py"]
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
