"""The MuJoCo passive-force callback that applies the gas coupling, friction and disturbances.

MuJoCo has one process-global ``mjcb_passive`` slot. This module is the only place that
touches it. ``PneumaticForces(pmodel)`` is a context manager: entering registers the model and
installs the callback if the slot is empty, leaving unregisters and restores the empty slot on
every exit path. The callback serves only registered models: it looks the ``mjModel`` pointer
up in a registry, uses that model's own parameter table, and counts any call for an
unregistered model so the caller fails loudly instead of stepping the wrong physics.

The callback is a numba ``cfunc`` compiled from the same pure functions as ``gas.py``; a
Python callback costs about 6 us per step under RK4 (four calls per step), the compiled one
about 0.2 us. It cannot raise, so it records the first collapsed chamber of each model in a
status array that ``check()`` turns into ``ChamberCollapseError``.
"""

import ctypes
import threading

import mujoco
import numpy as np

from . import gas
from .errors import CallbackSlotError, ChamberCollapseError

MAX_MODELS = 64
# Registry row: [mjModel address, table address, number of units, status address].
_REGISTRY = np.zeros((MAX_MODELS, 4), dtype=np.int64)
# [0]: calls for unregistered models (checked by PneumaticForces.check).
_COUNTERS = np.zeros(1, dtype=np.int64)

# Unit table columns.
COLUMNS = (
    "slide_qpos", "slide_dof", "hinge_qpos", "hinge_dof",
    "A1", "A2", "V10", "V20", "m1RT", "m2RT", "C", "P_atm",
    "hinge_viscous", "hinge_coulomb", "piston_viscous", "piston_coulomb",
    "d1_amp", "d1_omega", "d1_phase", "d2_amp", "d2_omega", "d2_phase",
)
NCOL = len(COLUMNS)
# Status: [collapsed (0/1), unit index, chamber (1/2), time s, piston x m, volume m^3].
NSTATUS = 6

_lock = threading.Lock()
_compiled = None   # the numba cfunc, compiled on first use
_active = {}       # model address -> PneumaticForces


def unit_table(units, friction=True, disturbance=True):
    """The float64 table the callback reads, one row per unit (columns: ``COLUMNS``).

    ``friction``: True, False or "viscous" (no Coulomb term, e.g. for linearisation).
    """
    table = np.zeros((len(units), NCOL))
    for i, u in enumerate(units):
        p = u.params.with_friction(friction)
        if not disturbance:
            p = p.without_disturbance()
        table[i] = (u.slide_qpos, u.slide_dof, u.hinge_qpos, u.hinge_dof,
                    *p.geometry()[:6], p.swept_volume_m3_per_rad, p.ambient_pressure_pa,
                    p.hinge_viscous_nms_per_rad, p.hinge_coulomb_nm,
                    p.piston_viscous_ns_per_m, p.piston_coulomb_n,
                    p.hinge_disturbance_nm, p.hinge_disturbance_omega_rad_s, p.hinge_disturbance_phase_rad,
                    p.piston_disturbance_n, p.piston_disturbance_omega_rad_s, p.piston_disturbance_phase_rad)
    return table


# --- locating mjData fields from compiled code ------------------------------------------

def _word_where(struct_address, predicate, limit_words=1 << 20):
    """Index of the first 8-byte word of a struct for which ``predicate(words)`` is true."""
    window = 4096
    for start in range(0, limit_words, window):
        words = np.ctypeslib.as_array((ctypes.c_uint64 * window).from_address(struct_address + 8 * start))
        hits = np.flatnonzero(predicate(words))
        if hits.size:
            return start + int(hits[0])
    raise CallbackSlotError("could not locate an mjData field; unsupported mujoco build")


def _data_layout():
    """Word offsets of time, qpos, qvel and qfrc_passive inside mjData, found and cross-checked."""
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='slide'/><geom size='.1'/></body></worldbody></mujoco>")
    offsets = []
    for sentinel in (8765.4321, 1234.5678):
        d = mujoco.MjData(m)
        d.time = sentinel
        bits = np.float64(sentinel).view(np.uint64)
        words = {"time": _word_where(d._address, lambda w: w == bits)}
        for field in ("qpos", "qvel", "qfrc_passive"):
            addr = np.uint64(getattr(d, field).ctypes.data)
            words[field] = _word_where(d._address, lambda w: w == addr)
        offsets.append(words)
    if offsets[0] != offsets[1]:
        raise CallbackSlotError(f"inconsistent mjData layout: {offsets}")
    return offsets[0]


def _compile():
    import numba
    from numba import types
    from numba.extending import intrinsic

    layout = _data_layout()
    W_TIME, W_QPOS, W_QVEL, W_QFRC = (layout[k] for k in ("time", "qpos", "qvel", "qfrc_passive"))
    REG_ADDR = _REGISTRY.ctypes.data
    CNT_ADDR = _COUNTERS.ctypes.data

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

    @intrinsic
    def address_of(typingctx, pointer):
        sig = types.int64(pointer)

        def codegen(context, builder, signature, args):
            return builder.ptrtoint(args[0], context.get_value_type(types.int64))
        return sig, codegen

    coupling = numba.njit(inline="always")(gas.coupling)
    friction = numba.njit(inline="always")(gas.friction)
    disturbance = numba.njit(inline="always")(gas.disturbance)

    @numba.cfunc(types.void(types.CPointer(types.int64), types.CPointer(types.int64)))
    def passive(mp, dp):
        reg = i64ptr(REG_ADDR)
        counters = i64ptr(CNT_ADDR)
        maddr = address_of(mp)
        row = -1
        for r in range(MAX_MODELS):
            if reg[4 * r] == maddr:
                row = r
                break
        if row < 0:
            counters[0] += 1
            return
        table = f64ptr(reg[4 * row + 1])
        nunits = reg[4 * row + 2]
        status = f64ptr(reg[4 * row + 3])
        t = f64ptr(address_of(dp) + 8 * W_TIME)[0]
        qpos = f64ptr(dp[W_QPOS])
        qvel = f64ptr(dp[W_QVEL])
        qfrc = f64ptr(dp[W_QFRC])
        for u in range(nunits):
            o = u * NCOL
            sq, sd = int(table[o]), int(table[o + 1])
            hq, hd = int(table[o + 2]), int(table[o + 3])
            x = qpos[sq]
            th = qpos[hq]
            fx, tau, v1, v2 = coupling(x, th, table[o + 4], table[o + 5], table[o + 6], table[o + 7],
                                       table[o + 8], table[o + 9], table[o + 10], table[o + 11])
            if v1 <= 0.0 or v2 <= 0.0:
                if status[0] == 0.0:
                    status[0] = 1.0
                    status[1] = u
                    status[2] = 1.0 if v1 <= 0.0 else 2.0
                    status[3] = t
                    status[4] = x
                    status[5] = v1 if v1 <= 0.0 else v2
                continue
            qfrc[hd] += (tau + friction(qvel[hd], table[o + 12], table[o + 13])
                         + disturbance(t, table[o + 16], table[o + 17], table[o + 18]))
            qfrc[sd] += (fx + friction(qvel[sd], table[o + 14], table[o + 15])
                         + disturbance(t, table[o + 19], table[o + 20], table[o + 21]))

    return passive


def compiled_callback():
    """The compiled callback (compiles on first call, about a second)."""
    global _compiled
    with _lock:
        if _compiled is None:
            _compiled = _compile()
        return _compiled


class PneumaticForces:
    """Context manager that applies a model's pneumatic units while it is active.

    >>> with PneumaticForces(pmodel) as forces:
    ...     mujoco.mj_step(pmodel.model, data, 10)
    ...     forces.check(data)          # raises ChamberCollapseError if a chamber collapsed

    Several models may be active at once (each served with its own parameters); the same model
    twice, or a slot held by someone else's callback, raises ``CallbackSlotError``.
    """

    def __init__(self, pmodel, friction=True, disturbance=True):
        self.pmodel = pmodel
        self.table = unit_table(pmodel.units, friction, disturbance)
        self.status = np.zeros(NSTATUS)
        self._row = None
        self._stray_at_enter = 0

    @property
    def active(self):
        return self._row is not None

    def __enter__(self):
        cb = compiled_callback()
        m = self.pmodel.model
        with _lock:
            if m._address in _active:
                raise CallbackSlotError(f"{self.pmodel.source}: pneumatic forces already active for this model")
            current = mujoco.get_mjcb_passive()
            if current is not None and not _active:
                raise CallbackSlotError(
                    f"the MuJoCo passive callback slot is taken by {current!r}; remove it first")
            free = np.flatnonzero(_REGISTRY[:, 0] == 0)
            if not free.size:
                raise CallbackSlotError(f"more than {MAX_MODELS} models with active pneumatic forces")
            row = int(free[0])
            self.status[:] = 0.0
            # Write the addresses before the model address: the callback matches on column 0.
            _REGISTRY[row, 1:] = (self.table.ctypes.data, len(self.table), self.status.ctypes.data)
            _REGISTRY[row, 0] = m._address
            self._row = row
            _active[m._address] = self
            if not current:
                mujoco.set_mjcb_passive(cb.ctypes)
            self._stray_at_enter = int(_COUNTERS[0])
        return self

    def __exit__(self, *exc):
        with _lock:
            if self._row is not None:
                _REGISTRY[self._row] = 0
                _active.pop(self.pmodel.model._address, None)
                self._row = None
            # Empty the slot only if it still holds ours: leave alone a callback someone
            # else installed meanwhile.
            if not _active and mujoco.get_mjcb_passive() is _compiled.ctypes:
                mujoco.set_mjcb_passive(None)
        return False

    def forgive_stray_calls(self):
        """Forget the calls for unregistered models made so far, e.g. by loading another model
        (compiling runs MuJoCo's passive stage) between two steps of a long-lived holder."""
        self._stray_at_enter = int(_COUNTERS[0])

    def check(self, data):
        """Raise if a chamber collapsed or the callback served a model it does not know."""
        if self.status[0] != 0.0:
            u = self.pmodel.units[int(self.status[1])]
            raise ChamberCollapseError(u.name, int(self.status[2]), float(self.status[3]),
                                       float(self.status[4]), float(self.status[5]))
        if _COUNTERS[0] != self._stray_at_enter:
            raise CallbackSlotError(
                "the pneumatic callback was called for a model without active PneumaticForces; "
                "enter PneumaticForces(model) for every model you step")
