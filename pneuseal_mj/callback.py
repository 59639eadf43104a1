"""The MuJoCo passive-force callback that applies the gas coupling, friction and disturbances.

MuJoCo has one process-global ``mjcb_passive`` slot. This module is the only place that
touches it. ``PneumaticForces(pmodel)`` is a context manager: entering registers the model's
*layout* and installs the callback if the slot is empty, leaving unregisters and restores the
empty slot on every exit path.

What the callback reads, and from where:

* **Parameters** (Table 1, friction, disturbances) are read live from the ``mjModel`` it is
  called with: the unit's ``<custom>`` numerics, ``m->numeric_data``. A per-simulation model copy
  (``mujoco.batch.Batch.expand('numeric_data')``) therefore runs with its own values, and a
  write to ``model.numeric_data`` takes effect at the next step. Offsets inside each numeric
  are the fields' slots in ``schema.PARAMETERS``, frozen into the compiled code as constants.
* **Layout** (qpos/dof addresses of each unit's joints, numeric addresses) is looked up in a
  registry keyed on ``mjModel.signature``, a hash of the model's structure that MuJoCo's copies
  (``copy.copy``, ``Batch`` copies) keep and that differs between structurally different models.
  The model's ``nuserdata`` must match too. Two registered models with one signature but a
  different unit layout are refused.
* **Switches and status** live in the last ``NUSERDATA`` entries of ``mjData.userdata``
  (``USERDATA`` names them): a "prepared" mark, friction mode, disturbance switch, and the first
  collapsed chamber. ``userdata`` is part of the simulation state, so ``Batch`` keeps one copy
  per simulation and threads never share it. ``prepare(data)`` writes it; ``mj_resetData``
  zeroes it, and the callback refuses (counts as stray) a data without the mark rather than
  guess its switches.

The callback writes only into the ``mjData`` it is given, with one exception on an error path:
a call that leaves a pneumatic model without its forces increments a process-wide counter that
``check()`` reports (a *stray* call). That is a model that carries pneumatic parameters (a
``<numeric>`` named ``pneuseal:...``) but is not registered (another signature, or a model
without the userdata block), or an unprepared data of a registered model. Concurrent increments
may lose counts, but never turn a non-zero count into zero, which is all ``check()`` needs.
Calls the callback rightly leaves alone are not strays: a model without pneumatic numerics
(another environment's, say: it needs no pneumatic forces), and a model whose signature is
still 0, which comes from the compiler (``mj_setConst`` while another thread compiles a model;
counting those broke every active run whenever any model was loaded meanwhile).

The callback is a numba ``cfunc`` compiled from the same pure functions as ``gas.py``,
``friction.py`` and ``disturbance.py``; a
Python callback costs about 6 us per step under RK4 (four calls per step), the compiled one
about 0.2 us. It cannot raise: ``check(data)`` turns the status into ``ChamberCollapseError``.
"""

import ctypes
import threading

import mujoco
import numpy as np

from . import gas, mjcf
from .disturbance import sinusoidal
from .errors import CallbackSlotError, ChamberCollapseError
from .friction import viscous_coulomb
from .schema import BY_NAME, GROUPS, OPTIONAL, slot

MAX_MODELS = 64
# One registry row per registered model structure (int64).
REGISTRY = ("signature", "layout_address", "nunits", "userdata_base", "nuserdata", "in_use")
REG = {name: i for i, name in enumerate(REGISTRY)}
_REGISTRY = np.zeros((MAX_MODELS, len(REGISTRY)), dtype=np.int64)
# [0]: stray calls, a pneumatic model left without its forces (PneumaticForces.check).
_COUNTERS = np.zeros(1, dtype=np.int64)

# Per-unit layout columns (int64): joint addresses, then each parameter group's numeric address
# and size (a group's optional values are read only where its numeric has their slots).
_GROUP_NAMES = tuple(GROUPS)
LAYOUT = ("slide_qpos", "slide_dof", "hinge_qpos", "hinge_dof",
          *(f"{g}_adr" for g in _GROUP_NAMES), *(f"{g}_size" for g in _GROUP_NAMES))
NLAYOUT = len(LAYOUT)

# The pneumatic block at the end of mjData.userdata (float64 values).
USERDATA = ("prepared", "friction_mode", "disturbance_off",
            "collapsed", "collapsed_unit", "collapsed_chamber", "collapsed_time_s",
            "collapsed_piston_x_m", "collapsed_volume_m3")
NUSERDATA = len(USERDATA)
UD = {name: i for i, name in enumerate(USERDATA)}
# friction_mode values
FRICTION_MODES = {True: 0.0, False: 1.0, "viscous": 2.0}

_lock = threading.Lock()
_compiled = None   # the numba cfunc, compiled on first use
_active = {}       # id(mjModel) -> PneumaticForces, to refuse the same model twice
_rows = {}         # signature -> [registry row, reference count, layout array]


def layout_table(pmodel):
    """The int64 table the callback reads, one row per unit (columns: ``LAYOUT``)."""
    m = pmodel.model
    rows = []
    for u in pmodel.units:
        ids = [mjcf.numeric_id(m, u.name, g) for g in _GROUP_NAMES]
        rows.append((u.slide_qpos, u.slide_dof, u.hinge_qpos, u.hinge_dof,
                     *(int(m.numeric_adr[i]) for i in ids), *(int(m.numeric_size[i]) for i in ids)))
    return np.array(rows, dtype=np.int64).reshape(len(rows), NLAYOUT)


def userdata_block(m):
    """Slice of ``data.userdata`` holding the pneumatic block of model ``m``."""
    base = int(m.nuserdata) - NUSERDATA
    return slice(base, base + NUSERDATA)


# --- locating struct fields from compiled code ---------------------------------------------

def _word_where(struct_address, predicate, limit_words=1 << 20):
    """Index of the first 8-byte word of a struct for which ``predicate(words)`` is true."""
    window = 4096
    for start in range(0, limit_words, window):
        words = np.ctypeslib.as_array((ctypes.c_uint64 * window).from_address(struct_address + 8 * start))
        hits = np.flatnonzero(predicate(words))
        if hits.size:
            return start + int(hits[0])
    raise CallbackSlotError("could not locate an mjModel/mjData field; unsupported mujoco build")


def _struct_layout():
    """Word offsets of the fields the callback reads, found in two models and cross-checked.

    mjData: time, qpos, qvel, qfrc_passive, userdata. mjModel: nuserdata, numeric_data, signature,
    and for telling pneumatic models from others: nnumeric, name_numericadr, names.
    """
    xml = ("<mujoco><size nuserdata='{}'/><custom><numeric name='n' data='{}'/>{}</custom><worldbody>"
           "<body><joint type='slide'/><geom size='.1'/></body></worldbody></mujoco>")
    offsets = []
    for sentinel, nud, extra in ((8765.4321, 12345, 36), (1234.5678, 23456, 42)):
        numerics = "".join(f"<numeric name='e{i}' data='0 0'/>" for i in range(extra))
        m = mujoco.MjModel.from_xml_string(xml.format(nud, sentinel, numerics))
        d = mujoco.MjData(m)
        d.time = sentinel
        bits = np.float64(sentinel).view(np.uint64)
        words = {"time": _word_where(d._address, lambda w: w == bits)}
        for field in ("qpos", "qvel", "qfrc_passive", "userdata"):
            addr = np.uint64(getattr(d, field).ctypes.data)
            words[field] = _word_where(d._address, lambda w: w == addr)
        words["m.nuserdata"] = _word_where(m._address, lambda w: w == np.uint64(nud))
        words["m.numeric_data"] = _word_where(m._address, lambda w: w == np.uint64(m.numeric_data.ctypes.data))
        words["m.signature"] = _word_where(m._address, lambda w: w == np.uint64(m.signature))
        words["m.nnumeric"] = _word_where(m._address, lambda w: w == np.uint64(m.nnumeric))
        words["m.name_numericadr"] = _array_word(m, m.name_numericadr)
        words["m.names"] = _names_word(m)
        offsets.append(words)
    if offsets[0] != offsets[1]:
        raise CallbackSlotError(f"inconsistent mjModel/mjData layout: {offsets}")
    return offsets[0]


def _array_word(m, array):
    """Word of ``mjModel`` holding the pointer to the non-empty ``array``.

    MuJoCo lays the arrays out in the order of their pointers, and an empty array points where
    the next one starts: the pointer is the last of the run of words holding its address.
    """
    addr = np.uint64(array.ctypes.data)
    i = _word_where(m._address, lambda w: w == addr)
    words = np.ctypeslib.as_array((ctypes.c_uint64 * 256).from_address(m._address + 8 * i))
    return i + int(np.argmax(words != addr)) - 1


def _names_word(m):
    """Word of ``mjModel`` holding the ``names`` pointer (the bindings copy ``names`` out, so its
    address is unknown): the word before ``names_map``'s (mjmodel.h), checked to point at the
    bytes of ``m.names`` after checking it points inside the model's arrays (readable memory)."""
    i = _array_word(m, m.names_map) - 1
    ptr = int(np.ctypeslib.as_array((ctypes.c_uint64 * 1).from_address(m._address + 8 * i))[0])
    names = bytes(m.names)[:m.nnames]
    if not (m.name_numericadr.ctypes.data <= ptr <= m.names_map.ctypes.data - len(names)
            and ctypes.string_at(ptr, len(names)) == names):
        raise CallbackSlotError("could not locate mjModel.names; unsupported mujoco build")
    return i


def _compile():
    import numba
    from numba import types
    from numba.extending import intrinsic

    w = _struct_layout()
    W_TIME, W_QPOS, W_QVEL, W_QFRC, W_UD = (w[k] for k in ("time", "qpos", "qvel", "qfrc_passive", "userdata"))
    W_NUD, W_NUM, W_SIG = (w[k] for k in ("m.nuserdata", "m.numeric_data", "m.signature"))
    W_NNUM, W_NAMEADR, W_NAMES = (w[k] for k in ("m.nnumeric", "m.name_numericadr", "m.names"))
    PREFIX_CODES = tuple(mjcf.PREFIX.encode())
    NPREFIX = len(PREFIX_CODES)
    REG_ADDR = _REGISTRY.ctypes.data
    CNT_ADDR = _COUNTERS.ctypes.data
    NCOLS = len(REGISTRY)
    R_SIG, R_LAYOUT, R_NUNITS, R_UD, R_NUD, R_USED = (REG[k] for k in REGISTRY)
    # named offsets, frozen into the compiled code as constants
    A1, A2, V10, V20 = map(slot, ("area_front_m2", "area_back_m2", "volume_front_m3", "volume_back_m3"))
    M1, M2, R, T = map(slot, ("air_mass_front_kg", "air_mass_back_kg", "gas_constant_j_per_kg_k", "temperature_k"))
    DELTA, RO, RI, PATM = map(slot, ("vane_thickness_m", "vane_outer_radius_m", "vane_inner_radius_m",
                                     "ambient_pressure_pa"))
    HV, HC, PV, PC = map(slot, ("hinge_viscous_nms_per_rad", "hinge_coulomb_nm", "piston_viscous_ns_per_m",
                                "piston_coulomb_n"))
    HA, HW, HP = map(slot, ("hinge_disturbance_nm", "hinge_disturbance_omega_rad_s", "hinge_disturbance_phase_rad"))
    PA, PW, PP = map(slot, ("piston_disturbance_n", "piston_disturbance_omega_rad_s", "piston_disturbance_phase_rad"))
    # the optional polytropic exponent: read where the gas numeric has its slot, else its default
    NPOLY, N_DEFAULT = slot("polytropic_exponent"), BY_NAME["polytropic_exponent"].default
    assert OPTIONAL["gas"] == ("polytropic_exponent",), "the callback reads one optional gas value"
    SQ, SD, HQ, HD = map(LAYOUT.index, ("slide_qpos", "slide_dof", "hinge_qpos", "hinge_dof"))
    GA, FA, DA = map(LAYOUT.index, ("gas_adr", "friction_adr", "disturbance_adr"))
    GS = LAYOUT.index("gas_size")
    U_PREP, U_FRIC, U_DIST, U_COL, U_UNIT, U_CH, U_T, U_X, U_V = (UD[k] for k in USERDATA)
    F_NONE, F_VISCOUS = FRICTION_MODES[False], FRICTION_MODES["viscous"]

    def pointer_cast(element):
        """An intrinsic turning an int64 address into a typed pointer (numba has no such cast)."""
        ptr = types.CPointer(element)

        @intrinsic
        def cast(typingctx, address):
            def codegen(context, builder, signature, args):
                return builder.inttoptr(args[0], context.get_value_type(ptr))
            return ptr(types.int64), codegen
        return cast

    f64ptr = pointer_cast(types.float64)
    i64ptr = pointer_cast(types.int64)
    i32ptr = pointer_cast(types.int32)
    u8ptr = pointer_cast(types.uint8)

    @intrinsic
    def address_of(typingctx, pointer):
        sig = types.int64(pointer)

        def codegen(context, builder, signature, args):
            return builder.ptrtoint(args[0], context.get_value_type(types.int64))
        return sig, codegen

    coupling = numba.njit(inline="always")(gas.coupling)
    swept = numba.njit(inline="always")(gas.swept_volume_per_radian)
    friction = numba.njit(inline="always")(viscous_coulomb)
    disturbance = numba.njit(inline="always")(sinusoidal)

    @numba.njit
    def carries_pneumatic_parameters(mp):
        """Whether the model has a numeric named PREFIX...: one the callback should serve."""
        names = u8ptr(mp[W_NAMES])
        adr = i32ptr(mp[W_NAMEADR])
        for i in range(mp[W_NNUM]):
            a = adr[i]
            k = 0
            while k < NPREFIX and names[a + k] == PREFIX_CODES[k]:
                k += 1
            if k == NPREFIX:
                return True
        return False

    @numba.cfunc(types.void(types.CPointer(types.int64), types.CPointer(types.int64)))
    def passive(mp, dp):
        reg = i64ptr(REG_ADDR)
        counters = i64ptr(CNT_ADDR)
        signature = mp[W_SIG]
        if signature == 0:
            # A model being compiled (mj_setConst runs the passive stage before the compiler
            # has hashed the structure): nobody steps it, so it is neither served nor a stray.
            return
        nuserdata = mp[W_NUD]
        row = -1
        for r in range(MAX_MODELS):
            o = NCOLS * r
            if reg[o + R_USED] == 1 and reg[o + R_SIG] == signature and reg[o + R_NUD] == nuserdata:
                row = r
                break
        if row < 0:
            # a model without pneumatic parameters needs no forces; one with them was left out
            if carries_pneumatic_parameters(mp):
                counters[0] += 1
            return
        layout = i64ptr(reg[NCOLS * row + R_LAYOUT])
        nunits = reg[NCOLS * row + R_NUNITS]
        ud = f64ptr(dp[W_UD] + 8 * reg[NCOLS * row + R_UD])
        if ud[U_PREP] != 1.0:   # switches unknown: never guess them
            counters[0] += 1
            return
        num = f64ptr(mp[W_NUM])
        t = f64ptr(address_of(dp) + 8 * W_TIME)[0]
        qpos = f64ptr(dp[W_QPOS])
        qvel = f64ptr(dp[W_QVEL])
        qfrc = f64ptr(dp[W_QFRC])
        fmode = ud[U_FRIC]
        dist_on = ud[U_DIST] == 0.0
        for u in range(nunits):
            lo = u * NLAYOUT
            g = layout[lo + GA]
            x = qpos[layout[lo + SQ]]
            th = qpos[layout[lo + HQ]]
            # m_i R T in the order of UnitParams.m1RT_j, so the product rounds identically
            m1RT = num[g + M1] * num[g + R] * num[g + T]
            m2RT = num[g + M2] * num[g + R] * num[g + T]
            C = swept(num[g + DELTA], num[g + RO], num[g + RI])
            n = num[g + NPOLY] if layout[lo + GS] > NPOLY else N_DEFAULT
            fx, tau, v1, v2 = coupling(x, th, num[g + A1], num[g + A2], num[g + V10], num[g + V20],
                                       m1RT, m2RT, C, num[g + PATM], n)
            if v1 <= 0.0 or v2 <= 0.0:
                if ud[U_COL] == 0.0:
                    ud[U_COL] = 1.0
                    ud[U_UNIT] = u
                    ud[U_CH] = 1.0 if v1 <= 0.0 else 2.0
                    ud[U_T] = t
                    ud[U_X] = x
                    ud[U_V] = v1 if v1 <= 0.0 else v2
                continue
            hd = layout[lo + HD]
            sd = layout[lo + SD]
            if fmode != F_NONE:
                f = layout[lo + FA]
                coulomb = 0.0 if fmode == F_VISCOUS else 1.0
                tau += friction(qvel[hd], num[f + HV], coulomb * num[f + HC])
                fx += friction(qvel[sd], num[f + PV], coulomb * num[f + PC])
            if dist_on:
                dd = layout[lo + DA]
                tau += disturbance(t, num[dd + HA], num[dd + HW], num[dd + HP])
                fx += disturbance(t, num[dd + PA], num[dd + PW], num[dd + PP])
            qfrc[hd] += tau
            qfrc[sd] += fx

    return passive


def compiled_callback():
    """The compiled callback (compiles on first call, about a second)."""
    global _compiled
    with _lock:
        if _compiled is None:
            _compiled = _compile()
        return _compiled


def switches(friction=True, disturbance=True):
    """(friction_mode, disturbance_off) userdata values for the given switches."""
    if friction not in FRICTION_MODES or isinstance(friction, (int, float)) and not isinstance(friction, bool):
        raise ValueError(f"friction must be True, False or 'viscous', got {friction!r}")
    return FRICTION_MODES[friction], 0.0 if disturbance else 1.0


def collapse_error(pmodel, block):
    """ChamberCollapseError from one simulation's userdata block, or None."""
    if block[UD["collapsed"]] == 0.0:
        return None
    u = pmodel.units[int(block[UD["collapsed_unit"]])]
    return ChamberCollapseError(u.name, int(block[UD["collapsed_chamber"]]),
                                float(block[UD["collapsed_time_s"]]),
                                float(block[UD["collapsed_piston_x_m"]]),
                                float(block[UD["collapsed_volume_m3"]]))


class PneumaticForces:
    """Context manager that applies a model's pneumatic units while it is active.

    >>> with PneumaticForces(pmodel) as forces:
    ...     data = pmodel.make_data(); forces.prepare(data)   # switches into data.userdata
    ...     mujoco.mj_step(pmodel.model, data, 10)
    ...     forces.check(data)          # raises ChamberCollapseError if a chamber collapsed

    Several models may be active at once (each served with its own parameters, read from the
    model being stepped); the same model object twice, or a slot held by someone else's
    callback, raises ``CallbackSlotError``. ``friction``/``disturbance`` are what ``prepare``
    writes into a data's userdata; a data never prepared gets no pneumatic forces, and
    ``check`` says so.
    """

    def __init__(self, pmodel, friction=True, disturbance=True):
        self.pmodel = pmodel
        self.switches = switches(friction, disturbance)
        self.layout = layout_table(pmodel)
        self.block = userdata_block(pmodel.model)
        self._entered = False
        self._stray_at_enter = 0

    @property
    def active(self):
        return self._entered

    def prepare(self, data):
        """Write the switches into ``data``'s userdata and clear its collapse status."""
        ud = data.userdata[self.block]
        ud[:] = 0.0
        ud[UD["prepared"]] = 1.0
        ud[UD["friction_mode"]], ud[UD["disturbance_off"]] = self.switches

    def __enter__(self):
        cb = compiled_callback()
        m = self.pmodel.model
        sig = np.uint64(m.signature).view(np.int64)
        with _lock:
            if id(m) in _active:
                raise CallbackSlotError(f"{self.pmodel.source}: pneumatic forces already active for this model")
            current = mujoco.get_mjcb_passive()
            if current is not None and not _active:
                raise CallbackSlotError(
                    f"the MuJoCo passive callback slot is taken by {current!r}; remove it first")
            entry = _rows.get(int(sig))
            if entry is not None:
                row, _, layout = entry
                if (not np.array_equal(layout, self.layout)
                        or _REGISTRY[row, REG["nuserdata"]] != m.nuserdata):
                    raise CallbackSlotError(
                        f"{self.pmodel.source}: another active model has the same structure "
                        "(mjModel.signature) but a different pneumatic layout; run them one at a time")
                entry[1] += 1
            else:
                free = np.flatnonzero(_REGISTRY[:, REG["in_use"]] == 0)
                if not free.size:
                    raise CallbackSlotError(f"more than {MAX_MODELS} model structures with active pneumatic forces")
                row = int(free[0])
                # Everything before the in-use flag: a concurrent callback matches on it.
                _REGISTRY[row, [REG[k] for k in REGISTRY[:-1]]] = (
                    sig, self.layout.ctypes.data, len(self.layout), self.block.start, m.nuserdata)
                _REGISTRY[row, REG["in_use"]] = 1
                _rows[int(sig)] = [row, 1, self.layout]
            _active[id(m)] = self
            self._entered = True
            if not current:
                mujoco.set_mjcb_passive(cb.ctypes)
            self._stray_at_enter = int(_COUNTERS[0])
        return self

    def __exit__(self, *exc):
        with _lock:
            if self._entered:
                m = self.pmodel.model
                sig = int(np.uint64(m.signature).view(np.int64))
                entry = _rows[sig]
                entry[1] -= 1
                if entry[1] == 0:
                    _REGISTRY[entry[0], REG["in_use"]] = 0
                    _REGISTRY[entry[0], :] = 0
                    del _rows[sig]
                _active.pop(id(m), None)
                self._entered = False
            # Empty the slot only if it still holds ours: leave alone a callback someone
            # else installed meanwhile.
            if not _active and mujoco.get_mjcb_passive() is _compiled.ctypes:
                mujoco.set_mjcb_passive(None)
        return False

    def stray_calls(self):
        """Calls that left a pneumatic model without its forces since this context was entered
        (any thread): an unregistered model with pneumatic parameters, or an unprepared data."""
        return int(_COUNTERS[0]) - self._stray_at_enter

    def check(self, data):
        """After stepping ``data``: raise ``ChamberCollapseError`` if one of its chambers collapsed,
        ``CallbackSlotError`` if it was never prepared (it got no pneumatic forces), or if since
        entering some call left a pneumatic model without its forces (``stray_calls``)."""
        block = data.userdata[self.block]
        err = collapse_error(self.pmodel, block)
        if err is not None:
            raise err
        if block[UD["prepared"]] != 1.0:
            raise CallbackSlotError("this data was not prepared: call PneumaticForces.prepare(data) after "
                                    "creating or resetting it (mj_resetData clears the switches)")
        if self.stray_calls():
            raise CallbackSlotError(
                "the pneumatic callback was called for a model without active PneumaticForces; "
                "enter PneumaticForces(model) for every model you step")
