"""The MjSpec builders: add_pneumatic_unit on any hinge, and planar chains from parameter files."""

import json
import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest

from pneuseal_mj import build, mjcf
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import ModelError
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.params import FRICTION_FIELDS, GAS_FIELDS, UnitParams

ARM_TOML = model_path("arm2/arm2.toml")
ARM_XML = model_path("arm2/arm2.xml")


def link_only_sea():
    """The link of models/pneumatic_sea without its piston or <custom> section."""
    spec = mujoco.MjSpec()
    build.use_paper_options(spec)
    link = spec.worldbody.add_body(
        name="link",
        pos=[0.4, 0, 0.4],
        mass=2.038735983690112,
        ipos=[0, 0, -0.1],
        inertia=[0.019612640163098875] * 3,
        explicitinertial=True,
    )
    link.add_joint(name="link_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
    return spec


def open_loop(pmodel, seconds=0.3):
    """(x, theta) every ms under F = 20 sin(2 pi t) N, friction and disturbances on."""
    d = pmodel.make_data()
    u = pmodel.units[0]
    out = []
    with PneumaticForces(pmodel) as forces:
        forces.prepare(d)
        for _ in range(int(round(seconds / 1e-3))):
            d.ctrl[u.actuator] = 20.0 * math.sin(2 * math.pi * d.time)
            mujoco.mj_step(pmodel.model, d, 10)
            out.append((d.qpos[u.slide_qpos], d.qpos[u.hinge_qpos]))
        forces.check(d)
    return np.array(out)


def test_builder_reproduces_the_bundled_single_joint_model(sea):
    spec = link_only_sea()
    build.add_pneumatic_unit(spec, "link_hinge", "sea", piston_pos=[0, 0, 0.6])
    built = PneumaticModel(spec.compile(), "built")
    a, b = open_loop(built), open_loop(sea)
    assert np.abs(b).max(axis=0).min() > 1e-2  # the run actually moves both joints
    # Same physics and same floating-point operations (only the dof order differs, and the mass
    # matrix is diagonal): agreement to round-off. 1e-12 leaves room for summation order.
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def distinct_params():
    """Table 1 with every float changed, so a swapped or dropped field would show."""
    base = UnitParams()
    values = {
        f: getattr(base, f) * (1.0 + 0.013 * (i + 1)) + (0.1 if getattr(base, f) == 0 else 0.0)
        for i, f in enumerate(build._UNIT_FIELDS)
    }
    values["vane_inner_radius_m"] = 0.0097
    values["hinge_disturbance_phase_rad"] = math.pi / 3
    return replace(base, **values)


def test_round_trip_in_memory_and_through_xml():
    spec = link_only_sea()
    params = distinct_params()
    stored = build.add_pneumatic_unit(spec, "link_hinge", "u1", params)
    assert stored == replace(params, slide_joint="u1_slide", hinge_joint="link_hinge")
    compiled = PneumaticModel(spec.compile())
    reloaded = PneumaticModel.from_xml_string(build.to_xml(spec))
    for pm in (compiled, reloaded):
        (u,) = pm.units
        assert u.name == "u1" and u.params == stored  # exact: full precision survives the XML
        assert pm.model.actuator_ctrllimited[u.actuator] == 0
        assert pm.model.body_mass[pm.model.jnt_bodyid[pm.model.dof_jntid[u.slide_dof]]] == 1.5
    # MuJoCo's own writer rounds to 6 digits: the reason build.to_xml exists.
    rounded = PneumaticModel.from_xml_string(spec.to_xml()).units[0].params
    assert rounded.hinge_disturbance_phase_rad != stored.hinge_disturbance_phase_rad


def test_piston_geoms_are_visual_only():
    spec = link_only_sea()
    build.add_pneumatic_unit(spec, "link_hinge", "u1")
    m = spec.compile()
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "u1_piston")
    geoms = [
        g
        for g in range(m.ngeom)
        if m.geom_bodyid[g] in (0, body)
        and mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g).startswith("u1_")
    ]
    assert len(geoms) == 3
    assert all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in geoms)


USER_ARM = """
<mujoco model="user_arm">
  <worldbody>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" type="hinge" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.03" mass="2"/>
      <body name="lower" pos="0 0 -0.3">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <joint name="twist" type="slide" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.25" size="0.025" mass="1.2"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_user_model_gets_a_unit_on_an_inner_hinge():
    spec = mujoco.MjSpec.from_string(USER_ARM)
    build.use_paper_options(spec)
    build.add_pneumatic_unit(spec, "elbow", "elbow_unit", build.scaled(UnitParams(), 2.0))
    pm = PneumaticModel(spec.compile())
    (u,) = pm.units
    m = pm.model
    assert m.jnt_type[m.dof_jntid[u.hinge_dof]] == mujoco.mjtJoint.mjJNT_HINGE
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.dof_jntid[u.hinge_dof]) == "elbow"
    assert u.params.area_front_m2 == pytest.approx(2 * UnitParams().area_front_m2)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4


def test_scaled_unit_keeps_pressures_and_scales_torque():
    from pneuseal_mj import gas

    p, q = UnitParams(), build.scaled(UnitParams(), 9.0)
    x, th = 0.02, 0.3
    np.testing.assert_allclose(
        gas.pressures(x, th, *q.geometry()), gas.pressures(x, th, *p.geometry()), rtol=1e-12
    )
    fp, tp, _, _ = gas.coupling(x, th, *p.geometry(), p.ambient_pressure_pa)
    fq, tq, _, _ = gas.coupling(x, th, *q.geometry(), q.ambient_pressure_pa)
    assert tq == pytest.approx(9 * tp, rel=1e-12) and fq == pytest.approx(9 * fp, rel=1e-12)
    assert q.hinge_viscous_nms_per_rad == p.hinge_viscous_nms_per_rad


@pytest.mark.parametrize(
    "hinge, name, match",
    [
        ("nope", "u", "no joint named 'nope'"),
        ("twist", "u", "is a slide joint, not a hinge"),
        ("elbow", "a:b", "without ':'"),
    ],
)
def test_add_unit_rejects_bad_targets(hinge, name, match):
    spec = mujoco.MjSpec.from_string(USER_ARM)
    with pytest.raises(ModelError, match=match):
        build.add_pneumatic_unit(spec, hinge, name)


def test_add_unit_rejects_duplicates_and_bad_params():
    spec = mujoco.MjSpec.from_string(USER_ARM)
    build.add_pneumatic_unit(spec, "elbow", "e")
    with pytest.raises(ModelError, match="already has a pneumatic unit named 'e'"):
        build.add_pneumatic_unit(spec, "shoulder", "e")
    with pytest.raises(ModelError, match="hinge 'elbow' already has a pneumatic unit"):
        build.add_pneumatic_unit(spec, "elbow", "e2")
    with pytest.raises(ModelError, match="vane_inner_radius_m"):
        build.add_pneumatic_unit(
            spec, "shoulder", "s", replace(UnitParams(), vane_inner_radius_m=0.05)
        )


def test_arm2_xml_is_the_generated_chain():
    from_file = mujoco.MjModel.from_xml_path(str(ARM_XML))
    generated = build.planar_chain(ARM_TOML).compile()
    for field in (
        "body_mass",
        "body_inertia",
        "body_ipos",
        "body_pos",
        "body_parentid",
        "jnt_type",
        "jnt_axis",
        "dof_bodyid",
        "numeric_data",
        "numeric_adr",
        "actuator_trnid",
        "actuator_gainprm",
        "actuator_ctrllimited",
        "opt.timestep",
        "opt.gravity",
    ):
        obj_a, obj_b = from_file, generated
        for part in field.split("."):
            obj_a, obj_b = getattr(obj_a, part), getattr(obj_b, part)
        assert np.array_equal(np.asarray(obj_a), np.asarray(obj_b)), (
            f"{field} differs: regenerate arm2.xml"
        )
    assert PneumaticModel.load(ARM_XML).units == PneumaticModel(generated).units


def arm_dict():
    table, _ = build.read_parameters(ARM_TOML)
    return json.loads(json.dumps(table))  # deep copy


def test_chain_from_toml_json_and_dict_agree(tmp_path):
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(arm_dict()))
    a = PneumaticModel(build.planar_chain(ARM_TOML).compile())
    b = PneumaticModel(build.planar_chain(path).compile())
    c = PneumaticModel(build.planar_chain(arm_dict()).compile())
    assert a.units == b.units == c.units
    assert np.array_equal(a.model.body_inertia, b.model.body_inertia)
    # per-link values land where the file says: elbow unit is Table 1 scaled 2x
    elbow = a.unit("elbow").params
    assert elbow.volume_front_m3 == pytest.approx(2 * UnitParams().volume_front_m3)
    assert [mjcf.group_values(elbow, "friction")] == [
        [getattr(UnitParams(), f) for f in FRICTION_FIELDS]
    ]
    m = a.model
    assert m.body_mass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "forearm")] == 2.45


def test_chain_link_without_unit_and_overrides():
    t = arm_dict()
    t["link"][0]["unit"] = False
    t["link"][1]["unit"] = {"hinge_coulomb_nm": 0.05, "piston_mass_kg": 2.0}
    pm = PneumaticModel(build.planar_chain(t).compile())
    assert pm.unit_names == ["elbow"]
    (u,) = pm.units
    assert u.params.hinge_coulomb_nm == 0.05
    assert all(getattr(u.params, f) == getattr(UnitParams(), f) for f in GAS_FIELDS)
    assert pm.model.body_mass[pm.model.jnt_bodyid[pm.model.dof_jntid[u.slide_dof]]] == 2.0


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda t: t["link"][0].update(mass_kg=-1.0), r"link 1: mass_kg must be > 0, got -1.0"),
        (lambda t: t["link"][1].pop("com_m"), r"link 2: missing key\(s\) \['com_m'\]"),
        (
            lambda t: t["link"][1]["unit"].update(area_front=1.0),
            r"unknown key\(s\) \['area_front'\]",
        ),
        (lambda t: t.update(gravity=9.81), r"unknown key\(s\) \['gravity'\]"),
        (
            lambda t: t["link"][0]["unit"].update(size_factor=0),
            "size_factor must be a positive number",
        ),
        (lambda t: t["link"][0].update(length_m="long"), "length_m must be a finite number"),
        (lambda t: t.update(link=[]), r"at least one \[\[link\]\]"),
        (lambda t: t["link"][1].update(joint="shoulder"), "must be unique"),
    ],
)
def test_malformed_chain_parameters_name_the_problem(edit, match):
    t = arm_dict()
    edit(t)
    with pytest.raises(ModelError, match=match):
        build.planar_chain(t)


def test_malformed_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[link]\nname = 1\n')
    with pytest.raises(ModelError, match=r"bad\.toml: malformed TOML"):
        build.planar_chain(bad)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"link": [}')
    with pytest.raises(ModelError, match=r"bad\.json: malformed JSON"):
        build.planar_chain(bad_json)
    with pytest.raises(ModelError, match="not found"):
        build.planar_chain(tmp_path / "missing.toml")
    other = tmp_path / "arm.yaml"
    other.write_text("x: 1")
    with pytest.raises(ModelError, match=r"\.toml or \.json"):
        build.planar_chain(other)


def test_build_command_writes_loadable_xml(tmp_path, capsys):
    out = tmp_path / "arm.xml"
    assert build.main([str(ARM_TOML), "-o", str(out)]) == 0
    assert PneumaticModel.load(out).unit_names == ["shoulder", "elbow"]
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert build.main([str(bad), "-o", str(out)]) == 2
    assert "needs at least one [[link]]" in capsys.readouterr().err
