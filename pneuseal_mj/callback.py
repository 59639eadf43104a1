"""The MuJoCo passive-force callback that applies the gas coupling, friction and disturbances.

MuJoCo has one process-global ``mjcb_passive`` slot. This module is the only place that
touches it. ``PneumaticForces(pmodel)`` is a context manager: entering installs the callback if
the slot is empty, leaving restores the empty slot on every exit path.

What the callback reads, and from where (nothing else: it is compiled once per machine and
cached, ``callback_cache.py`` says why that is safe):

* **Parameters** (Table 1, friction, disturbances) are read live from the ``mjModel`` it is
  called with: the unit's ``<custom>`` numerics, ``m->numeric_data``. A per-simulation model copy
  (``mujoco.batch.Batch.expand('numeric_data')``) therefore runs with its own values, and a
  write to ``model.numeric_data`` takes effect at the next step. Offsets inside each numeric
  are the fields' slots in ``schema.PARAMETERS``, compiled in as constants.
* **Switches, layout and status** live at the end of ``mjData.userdata``: the last
  ``NUSERDATA`` entries are a header (``USERDATA`` names them: a "prepared" mark, friction mode,
  disturbance switch, the first collapsed chamber, the ``mjModel.signature`` the data was
  prepared for, the number of units), and before it one row of ``LAYOUT`` per unit (qpos/dof
  addresses of its joints; id, address and size of each of its numerics).
  ``userdata_size(nunits)`` entries in all. ``userdata`` is part of the simulation state, so
  ``Batch`` keeps one copy per simulation and threads never share it. ``prepare(data)`` writes
  it; ``mj_resetData`` zeroes it. The callback serves a data only if its header is marked
  prepared for the structure of the model being stepped (same signature) and each numeric of
  the layout still has that id, address and size in the model; otherwise it never guesses.
* **Struct fields** (``m->numeric_data``, ``d->qpos``, ...) are at byte offsets taken from MuJoCo's
  description of its structs (``struct_layout.py``, ``mujoco.introspect``).

The callback writes only into the ``mjData`` it is given, with one exception on an error path:
a call that leaves a pneumatic model without its forces increments a process-wide counter that
``check()`` reports (a *stray* call). That is a model that carries pneumatic parameters (a
``<numeric>`` named ``pneuseal:...``) stepped with a data that was not prepared for it (never
prepared, reset, prepared for another structure, or a model without room for the block).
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

from . import callback_cache, mjcf, struct_layout
from .errors import CallbackSlotError, ChamberCollapseError
from .schema import BY_NAME, GROUPS, OPTIONAL, slot

# Per-unit layout columns, written into the userdata block as float64 (exact small integers):
# joint addresses, then each parameter group's numeric id, address and size (a group's optional
# values are read only where its numeric has their slots). Then the callback's own memo of the
# unit's disturbance: the time and the six parameters it was evaluated at, and its two values.
# RK4's second and third stages share their time, and so do a step's last stage and the next
# step's first, so half of the calls find it and skip the two sines (the same numbers: the
# values are reused, not approximated). ``prepare`` writes a NaN time: no call matches it.
_GROUP_NAMES = tuple(GROUPS)
MEMO = (
    "memo_time_s",
    "memo_hinge_amplitude_nm",
    "memo_hinge_omega_rad_s",
    "memo_hinge_phase_rad",
    "memo_piston_amplitude_n",
    "memo_piston_omega_rad_s",
    "memo_piston_phase_rad",
    "memo_hinge_disturbance_nm",
    "memo_piston_disturbance_n",
)
LAYOUT = (
    "slide_qpos",
    "slide_dof",
    "hinge_qpos",
    "hinge_dof",
    *(f"{g}_id" for g in _GROUP_NAMES),
    *(f"{g}_adr" for g in _GROUP_NAMES),
    *(f"{g}_size" for g in _GROUP_NAMES),
    *MEMO,
)
NLAYOUT = len(LAYOUT)

# The header of the pneumatic block: the last NUSERDATA entries of mjData.userdata (float64).
# The unit layout (NLAYOUT values per unit) comes right before it.
USERDATA = (
    "prepared",
    "friction_mode",
    "disturbance_off",
    "collapsed",
    "collapsed_unit",
    "collapsed_chamber",
    "collapsed_time_s",
    "collapsed_piston_x_m",
    "collapsed_volume_m3",
    "signature_high",
    "signature_low",
    "nunits",
)
NUSERDATA = len(USERDATA)
UD = {name: i for i, name in enumerate(USERDATA)}
# friction_mode values
FRICTION_MODES = {True: 0.0, False: 1.0, "viscous": 2.0}

_lock = threading.Lock()
_compiled = None  # the numba cfunc, compiled (or loaded from the cache) on first use
_stray = None  # its stray-call counter, an int64 array of one element
_stray_count = None  # the same counter as a memoryview (a Python int per read)
_active = {}  # id(mjModel) -> PneumaticForces, to refuse the same model twice


def userdata_size(nunits):
    """Entries of ``mjData.userdata`` the pneumatic block of ``nunits`` units takes (at its end)."""
    return NUSERDATA + NLAYOUT * int(nunits)


def layout_table(pmodel):
    """The layout rows the callback reads, one per unit (columns: ``LAYOUT``)."""
    m = pmodel.model
    rows = []
    for u in pmodel.units:
        ids = [mjcf.numeric_id(m, u.name, g) for g in _GROUP_NAMES]
        rows.append(
            (
                u.slide_qpos,
                u.slide_dof,
                u.hinge_qpos,
                u.hinge_dof,
                *ids,
                *(int(m.numeric_adr[i]) for i in ids),
                *(int(m.numeric_size[i]) for i in ids),
                *(np.nan if name == "memo_time_s" else 0.0 for name in MEMO),
            )
        )
    return np.array(rows, dtype=np.float64).reshape(len(rows), NLAYOUT)


def userdata_block(m):
    """Slice of ``data.userdata`` holding the header of the pneumatic block of model ``m``."""
    base = int(m.nuserdata) - NUSERDATA
    return slice(base, base + NUSERDATA)


def signature_halves(m):
    """``m.signature`` as two exact float64 values (its high and low 32 bits), as in the header."""
    sig = int(m.signature)
    return float(sig >> 32), float(sig & 0xFFFFFFFF)


def kernel_constants():
    """Everything the compiled callback bakes in: the struct fields' byte offsets (from
    ``mujoco.introspect``, checked against this build), the parameters' slots, the userdata
    indexes. All of it is in the compiled code's cache key (``callback_kernel``)."""
    c = dict(struct_layout.offsets())
    c["prefix"] = tuple(mjcf.PREFIX.encode())
    c.update(
        NHEAD=NUSERDATA,
        NLAYOUT=NLAYOUT,
        NGROUPS=len(_GROUP_NAMES),
        G_GAS=_GROUP_NAMES.index("gas"),
        G_FRIC=_GROUP_NAMES.index("friction"),
        G_DIST=_GROUP_NAMES.index("disturbance"),
        L_SQ=LAYOUT.index("slide_qpos"),
        L_SD=LAYOUT.index("slide_dof"),
        L_HQ=LAYOUT.index("hinge_qpos"),
        L_HD=LAYOUT.index("hinge_dof"),
        L_ID=LAYOUT.index(f"{_GROUP_NAMES[0]}_id"),
        L_ADR=LAYOUT.index(f"{_GROUP_NAMES[0]}_adr"),
        L_SIZE=LAYOUT.index(f"{_GROUP_NAMES[0]}_size"),
        L_MEMO=LAYOUT.index(MEMO[0]),
    )
    for key, name in (
        ("U_PREP", "prepared"),
        ("U_FRIC", "friction_mode"),
        ("U_DIST", "disturbance_off"),
        ("U_COL", "collapsed"),
        ("U_UNIT", "collapsed_unit"),
        ("U_CH", "collapsed_chamber"),
        ("U_T", "collapsed_time_s"),
        ("U_X", "collapsed_piston_x_m"),
        ("U_V", "collapsed_volume_m3"),
        ("U_SIGH", "signature_high"),
        ("U_SIGL", "signature_low"),
        ("U_NUNITS", "nunits"),
    ):
        c[key] = UD[name]
    for key, name in (
        ("A1", "area_front_m2"),
        ("A2", "area_back_m2"),
        ("V10", "volume_front_m3"),
        ("V20", "volume_back_m3"),
        ("M1", "air_mass_front_kg"),
        ("M2", "air_mass_back_kg"),
        ("R", "gas_constant_j_per_kg_k"),
        ("T", "temperature_k"),
        ("DELTA", "vane_thickness_m"),
        ("RO", "vane_outer_radius_m"),
        ("RI", "vane_inner_radius_m"),
        ("PATM", "ambient_pressure_pa"),
        ("HV", "hinge_viscous_nms_per_rad"),
        ("HC", "hinge_coulomb_nm"),
        ("PV", "piston_viscous_ns_per_m"),
        ("PC", "piston_coulomb_n"),
        ("HA", "hinge_disturbance_nm"),
        ("HW", "hinge_disturbance_omega_rad_s"),
        ("HP", "hinge_disturbance_phase_rad"),
        ("PA", "piston_disturbance_n"),
        ("PW", "piston_disturbance_omega_rad_s"),
        ("PP", "piston_disturbance_phase_rad"),
        ("NPOLY", "polytropic_exponent"),
    ):
        c[key] = slot(name)
    # the optional polytropic exponent: read where the gas numeric has its slot, else its default
    assert OPTIONAL["gas"] == ("polytropic_exponent",), "the callback reads one optional gas value"
    c["N_DEFAULT"] = BY_NAME["polytropic_exponent"].default
    c["F_NONE"], c["F_VISCOUS"] = FRICTION_MODES[False], FRICTION_MODES["viscous"]
    return c


def compiled_callback():
    """The compiled callback (``callback_cache.LoadedCallback``): loaded from the machine's cache,
    or compiled on first use (seconds) and stored."""
    global _compiled, _stray, _stray_count
    with _lock:
        if _compiled is None:
            cb = callback_cache.compiled(kernel_constants())
            counter = (ctypes.c_int64 * 1).from_address(cb.counter_address)
            _stray = np.ctypeslib.as_array(counter)
            # the same counter read as a Python int: ``check``'s per-sample read, in less than
            # half the time of a numpy element read
            _stray_count = memoryview(counter).cast("B").cast("q")
            _compiled = cb
        return _compiled


def switches(friction=True, disturbance=True):
    """(friction_mode, disturbance_off) userdata values for the given switches."""
    if (
        friction not in FRICTION_MODES
        or isinstance(friction, (int, float))
        and not isinstance(friction, bool)
    ):
        raise ValueError(f"friction must be True, False or 'viscous', got {friction!r}")
    return FRICTION_MODES[friction], 0.0 if disturbance else 1.0


def collapse_error(pmodel, block):
    """ChamberCollapseError from one simulation's userdata block, or None."""
    if block[UD["collapsed"]] == 0.0:
        return None
    u = pmodel.units[int(block[UD["collapsed_unit"]])]
    return ChamberCollapseError(
        u.name,
        int(block[UD["collapsed_chamber"]]),
        float(block[UD["collapsed_time_s"]]),
        float(block[UD["collapsed_piston_x_m"]]),
        float(block[UD["collapsed_volume_m3"]]),
    )


class PneumaticForces:
    """Context manager that applies a model's pneumatic units while it is active.

    >>> with PneumaticForces(pmodel) as forces:
    ...     data = pmodel.make_data(); forces.prepare(data)   # switches into data.userdata
    ...     mujoco.mj_step(pmodel.model, data, 10)
    ...     forces.check(data)          # raises ChamberCollapseError if a chamber collapsed

    Several models may be active at once (each served with its own parameters, read from the
    model being stepped, and its own layout, read from the data); the same model object twice,
    or a slot held by someone else's callback, raises ``CallbackSlotError``.
    ``friction``/``disturbance`` are what ``prepare`` writes into a data's userdata; a data never
    prepared gets no pneumatic forces, and ``check`` says so.
    """

    def __init__(self, pmodel, friction=True, disturbance=True):
        self.pmodel = pmodel
        self.switches = switches(friction, disturbance)
        self.layout = layout_table(pmodel)
        m = pmodel.model
        if m.nuserdata < userdata_size(len(self.layout)):
            raise CallbackSlotError(
                f"{pmodel.source}: the model needs "
                f"nuserdata >= {userdata_size(len(self.layout))} for the "
                f"pneumatic block of {len(self.layout)} unit(s), has {m.nuserdata}"
            )
        self.block = userdata_block(m)
        self.region = slice(self.block.start - self.layout.size, self.block.stop)
        head = np.zeros(NUSERDATA)
        head[UD["prepared"]] = 1.0
        head[UD["friction_mode"]], head[UD["disturbance_off"]] = self.switches
        head[UD["signature_high"]], head[UD["signature_low"]] = signature_halves(m)
        head[UD["nunits"]] = len(self.layout)
        self._prepared = np.concatenate([self.layout.ravel(), head])
        # the two header entries ``check`` reads every sample, as indexes into userdata
        self._collapsed_at = self.block.start + UD["collapsed"]
        self._prepared_at = self.block.start + UD["prepared"]
        self._entered = False
        self._stray_at_enter = 0

    @property
    def active(self):
        return self._entered

    def prepared_block(self, switches_rows=None):
        """The values ``prepare`` writes into ``userdata[self.region]`` (layout, then header); with
        ``switches_rows`` ((n, 2): friction_mode, disturbance_off), one row per simulation."""
        if switches_rows is None:
            return self._prepared.copy()
        rows = np.repeat(self._prepared[None, :], len(switches_rows), axis=0)
        base = self.layout.size
        rows[:, base + UD["friction_mode"]] = switches_rows[:, 0]
        rows[:, base + UD["disturbance_off"]] = switches_rows[:, 1]
        return rows

    def prepare(self, data):
        """Write the switches and the unit layout into ``data``'s userdata and clear its collapse
        status."""
        data.userdata[self.region] = self._prepared

    def __enter__(self):
        cb = compiled_callback()
        m = self.pmodel.model
        with _lock:
            if id(m) in _active:
                raise CallbackSlotError(
                    f"{self.pmodel.source}: pneumatic forces already active for this model"
                )
            current = mujoco.get_mjcb_passive()
            if current is not None and not _active:
                raise CallbackSlotError(
                    f"the MuJoCo passive callback slot is taken by {current!r}; remove it first"
                )
            _active[id(m)] = self
            self._entered = True
            if not current:
                mujoco.set_mjcb_passive(cb.ctypes)
            self._stray_at_enter = int(_stray[0])
        return self

    def __exit__(self, *exc):
        with _lock:
            if self._entered:
                _active.pop(id(self.pmodel.model), None)
                self._entered = False
            # Empty the slot only if it still holds ours: leave alone a callback someone
            # else installed meanwhile.
            if not _active and mujoco.get_mjcb_passive() is _compiled.ctypes:
                mujoco.set_mjcb_passive(None)
        return False

    def stray_calls(self):
        """Calls that left a pneumatic model without its forces since this context was entered
        (any thread): a model with pneumatic parameters stepped with a data no ``prepare``
        wrote for its structure."""
        return int(_stray[0]) - self._stray_at_enter

    def check(self, data, userdata=None):
        """After stepping ``data``: raise ``ChamberCollapseError`` if one of its chambers collapsed,
        ``CallbackSlotError`` if it was never prepared (it got no pneumatic forces), or if since
        entering some call left a pneumatic model without its forces (``stray_calls``).
        ``userdata``: ``data.userdata`` (or a memoryview of it), if the caller holds it (reading
        it from ``data`` makes a new array each time, a noticeable part of a sample)."""
        ud = data.userdata if userdata is None else userdata
        # the common case in three reads: nothing collapsed, prepared, no stray call
        if (
            ud[self._collapsed_at] == 0.0
            and ud[self._prepared_at] == 1.0
            and _stray_count[0] == self._stray_at_enter
        ):
            return
        block = np.asarray(ud)[self.block]
        err = collapse_error(self.pmodel, block)
        if err is not None:
            raise err
        if block[UD["prepared"]] != 1.0:
            raise CallbackSlotError(
                "this data was not prepared: call PneumaticForces.prepare(data) after "
                "creating or resetting it (mj_resetData clears the switches)"
            )
        if self.stray_calls():
            raise CallbackSlotError(
                "the pneumatic callback was called for a model without active PneumaticForces; "
                "enter PneumaticForces(model) for every model you step"
            )
