"""The struct offsets the compiled callback reads, from mujoco.introspect, against an independent
sentinel scan of the live structs (which reads only within each struct's size)."""

import ctypes

import mujoco
import numpy as np
import pytest

from pneuseal_mj import gas, struct_layout
from pneuseal_mj.callback import PneumaticForces
from pneuseal_mj.errors import CallbackSlotError
from pneuseal_mj.model import PneumaticModel, model_path


def words(address, struct):
    """The struct's memory as uint64 words: exactly sizeof(struct) bytes, no further."""
    n = struct_layout.struct_size(struct) // 8
    return np.ctypeslib.as_array((ctypes.c_uint64 * n).from_address(address)).copy()


def hits(w, value):
    return set(np.flatnonzero(w == np.uint64(value)).tolist())


# A model whose arrays before userdata are not empty (an actuator with an activation makes
# act and act_dot non-empty): with empty ones, several pointer words hold the same address.
SENTINEL_XML = """<mujoco><size nuserdata="{nud}"/>
  <custom>{numerics}</custom>
  <worldbody><body><joint name="j" type="slide"/><geom size=".1"/></body></worldbody>
  <actuator><general joint="j" dyntype="filter" dynprm="0.1"/></actuator></mujoco>"""


@pytest.mark.parametrize(
    "nud, nnumeric, sentinel", [(12345, 37, 8765.4321), (23456, 43, 1234.5678)]
)
def test_introspect_offsets_are_where_the_sentinel_scan_finds_the_fields(nud, nnumeric, sentinel):
    numerics = "".join(f"<numeric name='e{i}' data='{i} 0'/>" for i in range(nnumeric))
    m = mujoco.MjModel.from_xml_string(SENTINEL_XML.format(nud=nud, numerics=numerics))
    d = mujoco.MjData(m)
    d.time = sentinel
    assert m.na == 1 and d.act_dot.ctypes.data != d.userdata.ctypes.data
    off = {k: v // 8 for k, v in struct_layout.offsets().items()}
    assert all(v % 8 == 0 for v in struct_layout.offsets().values())
    wm, wd = words(m._address, "mjModel"), words(d._address, "mjData")
    # scalar sentinels: values that occur once in the struct
    assert hits(wm, nud) == {off["mjModel.nuserdata"]}
    assert hits(wm, m.signature) == {off["mjModel.signature"]}
    assert off["mjModel.nnumeric"] in hits(wm, nnumeric)
    assert hits(wd, np.float64(sentinel).view(np.uint64)) == {off["mjData.time"]}
    # pointers: the word holding each array's address (qpos also starts d->buffer)
    for field in ("numeric_adr", "numeric_size", "numeric_data", "name_numericadr"):
        assert off[f"mjModel.{field}"] in hits(wm, getattr(m, field).ctypes.data), field
    for field in ("qvel", "qfrc_passive", "userdata"):
        assert hits(wd, getattr(d, field).ctypes.data) == {off[f"mjData.{field}"]}, field
    assert off["mjData.qpos"] in hits(wd, d.qpos.ctypes.data)
    # names: the bindings copy it out; the pointer at the offset points at the same bytes
    assert ctypes.string_at(int(wm[off["mjModel.names"]]), m.nnames) == bytes(m.names)[: m.nnames]


def test_the_offsets_hold_for_the_bundled_models():
    off = struct_layout.offsets()
    for path in (model_path(), model_path("arm2/arm2.xml")):
        m = PneumaticModel.load(path).model
        w = words(m._address, "mjModel")
        assert w[off["mjModel.nnumeric"] // 8] == m.nnumeric
        assert w[off["mjModel.numeric_data"] // 8] == m.numeric_data.ctypes.data
        assert (
            ctypes.string_at(int(w[off["mjModel.names"] // 8]), m.nnames)
            == bytes(m.names)[: m.nnames]
        )


def test_a_description_that_disagrees_with_memory_is_refused(monkeypatch):
    # negative control of the run-time check: one offset a word off is caught before any compiling
    right = struct_layout.described_offsets()
    for field in ("mjData.userdata", "mjModel.nuserdata", "mjData.time", "mjModel.names"):
        wrong = dict(right, **{field: right[field] + 8})
        monkeypatch.setattr(struct_layout, "described_offsets", lambda w=wrong: w)
        struct_layout.offsets.cache_clear()
        with pytest.raises(CallbackSlotError, match="disagrees"):
            struct_layout.offsets()
    monkeypatch.undo()
    struct_layout.offsets.cache_clear()
    assert struct_layout.offsets() == right


def test_a_model_with_activations_gets_its_forces():
    """A filter actuator makes act_dot non-empty: the userdata pointer is not its neighbour's
    (a scan for the first word holding userdata's address finds act_dot when na = 0)."""
    xml = (
        model_path()
        .read_text()
        .replace(
            "</actuator>",
            '<general name="extra" joint="link_hinge" dyntype="filter" dynprm="0.05" gainprm="0"/>'
            "</actuator>",
        )
    )
    pm = PneumaticModel.from_xml_string(xml)
    assert pm.model.na == 1
    p = pm.units[0].params
    d = pm.make_data()
    with PneumaticForces(pm, friction=False, disturbance=False) as forces:
        forces.prepare(d)
        d.qpos[:2] = (0.01, 0.2)
        d.act[:] = 3.0
        mujoco.mj_forward(pm.model, d)
        forces.check(d)
    F, tau, _, _ = gas.coupling(0.01, 0.2, *p.geometry(), p.ambient_pressure_pa)
    assert d.qfrc_passive[0] == pytest.approx(F, rel=1e-13)
    assert d.qfrc_passive[1] == pytest.approx(tau, rel=1e-13)
