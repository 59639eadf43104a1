"""The parameter table (schema.py) and the file format (mjcf.py): what each reader takes of them."""

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from pneuseal_mj import build, mjcf, perturb, schema
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.disturbance import sinusoidal
from pneuseal_mj.errors import ModelError
from pneuseal_mj.friction import viscous_coulomb
from pneuseal_mj.gas import coupling
from pneuseal_mj.model import PneumaticModel, model_path
from pneuseal_mj.params import UnitParams

# Every value distinct (Table 1 repeats values, so a swap of two slots would not show there),
# each within 20 % of Table 1 so the gas law stays in its physical range.
DISTINCT = {
    p.name: (p.default or 0.1) * (1.0 + 0.01 * (k + 1)) for k, p in enumerate(schema.PARAMETERS)
}
DISTINCT["polytropic_exponent"] = 1.3


def test_unitparams_has_one_float_field_per_row_with_its_default():
    fields = dataclasses.fields(UnitParams)
    assert [f.name for f in fields] == ["slide_joint", "hinge_joint", *schema.NAMES]
    for f, p in zip(fields[2:], schema.PARAMETERS, strict=False):
        assert f.type is float and f.default == p.default, p.name


def test_each_group_is_slots_0_to_n_with_the_optional_values_last(monkeypatch):
    assert {g: [p.slot for p in rows] for g, rows in schema.GROUP_ROWS.items()} == {
        "gas": list(range(13)),
        "friction": list(range(4)),
        "disturbance": list(range(6)),
    }
    assert schema.OPTIONAL == {"gas": ("polytropic_exponent",), "friction": (), "disturbance": ()}
    gap = [
        dataclasses.replace(p, slot=7) if p.name == "piston_coulomb_n" else p
        for p in schema.PARAMETERS
    ]
    monkeypatch.setattr(schema, "PARAMETERS", tuple(gap))
    with pytest.raises(AssertionError, match="friction"):
        schema._groups()
    required_last = [
        dataclasses.replace(p, optional=True) if p.name == "area_front_m2" else p
        for p in schema.PARAMETERS
    ]
    monkeypatch.setattr(schema, "PARAMETERS", tuple(required_last))
    with pytest.raises(AssertionError, match="gas"):
        schema._groups()


@pytest.mark.parametrize("p", schema.PARAMETERS, ids=lambda p: p.name)
def test_validate_refuses_what_the_range_refuses_with_the_range_in_its_message(p):
    below = {schema.POSITIVE_RANGE: 0.0, schema.NONNEGATIVE_RANGE: -1e-9}.get(p.range)
    if below is None:  # any finite value
        UnitParams(**{p.name: -1e3}).validate()
        with pytest.raises(ModelError, match=f"{p.name} = inf is not finite"):
            UnitParams(**{p.name: math.inf}).validate()
        return
    with pytest.raises(ModelError, match=f"u: {p.name} = {below} must be {p.range}$"):
        UnitParams(**{p.name: below}).validate("u")


def test_perturb_keeps_positive_and_nonnegative_what_the_table_says():
    table = {p.name: p.range for p in schema.PARAMETERS}
    assert {n for n in perturb.POSITIVE if n in table} == {
        n for n, r in table.items() if r == "> 0"
    }
    assert set(perturb.NONNEGATIVE) == {n for n, r in table.items() if r == ">= 0"}
    assert set(perturb.POSITIVE) - set(table) == set(perturb.DYNAMICS)


def distinct_model(polytropic=True):
    spec = mujoco.MjSpec.from_file(str(model_path()))
    build.remove_pneumatic_unit(spec, "sea")
    values = (
        dict(DISTINCT)
        if polytropic
        else {k: v for k, v in DISTINCT.items() if k != "polytropic_exponent"}
    )
    params = build.add_pneumatic_unit(spec, "link_hinge", "sea", UnitParams(**values))
    return spec, params


def test_written_units_read_back_value_for_value_in_memory_and_through_the_xml():
    for polytropic in (True, False):
        spec, params = distinct_model(polytropic)
        # n = 1 is not written: a file without the optional value keeps the 12-value layout
        assert len(spec.numeric("pneuseal:sea:gas").data) == (13 if polytropic else 12)
        assert mjcf.existing_units(spec) == {"sea": "link_hinge"}
        for pm in (
            PneumaticModel(spec.compile()),
            PneumaticModel.from_xml_string(build.to_xml(spec)),
        ):
            assert pm.units[0].params == params
            m = pm.model
            for name in schema.NAMES:
                if name in mjcf.stored_fields(m, "sea"):
                    assert m.numeric_data[mjcf.value_index(m, "sea", name)] == getattr(
                        params, name
                    ), name
        # loading gives every gas numeric the optional slot, at its default
        assert "polytropic_exponent" in mjcf.stored_fields(
            PneumaticModel.from_xml_string(build.to_xml(spec)).model, "sea"
        )


def test_a_group_of_the_wrong_length_names_what_it_expects():
    spec, _ = distinct_model(polytropic=False)
    gas = spec.numeric("pneuseal:sea:gas")
    gas.data, gas.size = list(gas.data)[:11], 11
    with pytest.raises(
        ModelError,
        match=r"pneuseal:sea:gas has 11 values, expected 12 \(area_front_m2 .* "
        r"ambient_pressure_pa\) or 13 \(\.\.\. polytropic_exponent\)",
    ):
        PneumaticModel(spec.compile())


def test_the_callback_reads_each_value_from_the_slot_the_schema_names():
    """Forces with every value distinct equal the pure functions at the parsed values: a callback
    offset naming the wrong field (say hinge viscous for hinge Coulomb) changes them."""
    spec, p = distinct_model()
    pm = PneumaticModel(spec.compile())
    m, d = pm.model, pm.make_data()
    u = pm.units[0]
    t, x, th, xd, thd = 0.37, 0.004, 0.11, -0.2, 0.7
    with PneumaticForces(pm) as forces:
        forces.prepare(d)
        d.time = t
        d.qpos[[u.slide_qpos, u.hinge_qpos]] = x, th
        d.qvel[[u.slide_dof, u.hinge_dof]] = xd, thd
        mujoco.mj_forward(m, d)
        forces.check(d)
    F, tau, _, _ = coupling(x, th, *p.geometry(), p.ambient_pressure_pa, p.polytropic_exponent)
    F += viscous_coulomb(xd, p.piston_viscous_ns_per_m, p.piston_coulomb_n) + sinusoidal(
        t, p.piston_disturbance_n, p.piston_disturbance_omega_rad_s, p.piston_disturbance_phase_rad
    )
    tau += viscous_coulomb(thd, p.hinge_viscous_nms_per_rad, p.hinge_coulomb_nm) + sinusoidal(
        t, p.hinge_disturbance_nm, p.hinge_disturbance_omega_rad_s, p.hinge_disturbance_phase_rad
    )
    # bias forces of the bodies are not in qfrc_passive: only the callback's sums are
    assert d.qfrc_passive[u.slide_dof] == pytest.approx(F, rel=1e-13)
    assert d.qfrc_passive[u.hinge_dof] == pytest.approx(tau, rel=1e-13)


def test_the_schema_prints_as_a_table():
    lines = schema.table()
    assert len(lines) == 2 + len(schema.PARAMETERS)
    assert (
        "| polytropic_exponent | n | 1 | pneuseal:UNIT:gas [12] (optional) | > 0 | 1.0 |" in lines
    )


def test_overrides_write_the_slot_the_schema_names():
    from pneuseal_mj import batch

    pm = PneumaticModel.load()
    over = {f"sea.{k}": v for k, v in DISTINCT.items()}
    out = batch.apply_overrides(pm, over)
    assert dataclasses.replace(out.units[0].params, slide_joint="s", hinge_joint="h") == UnitParams(
        slide_joint="s", hinge_joint="h", **DISTINCT
    )
    assert np.array_equal(
        pm.model.numeric_data, PneumaticModel.load().model.numeric_data
    )  # original untouched
