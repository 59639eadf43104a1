"""A single plant's per-sample calls into MuJoCo as two native functions: hold and observe.

A single run's sample makes seven calls into MuJoCo (the observation's ``mj_forward``, then the
hold's ``mj_checkPos``, ``mj_checkVel``, ``mj_forwardSkip``, ``mj_checkAcc``, ``mj_RungeKutta``
and ``mj_step`` for the rest of the period) and reads ``data.time`` twice. Through the Python
bindings each call costs about 0.4 us besides its work (argument conversion, the error
interception, the GIL): 2.7 us of a 1 ms sample whose physics is 70 us (measured: the seven
calls 72.2 us per sample, the same calls from machine code 69.4 us).
Here the same calls, in the same order on the same ``mjData``, are made from machine code
built once per process (LLVM IR through llvmlite, about 20 ms) and reached as two
Python builtins without arguments:

    ``hold()``     the period's integration steps (``plants.MuJoCoPlant.hold`` says which);
                   returns the time after them [s], NaN if MuJoCo raised an error
    ``observe()``  ``mj_forward`` and the state values the loop reads, copied into ``values``
                   (float64, one per picked address); returns 0.0, NaN on an error

The numbers are those of the Python calls bit for bit (the same C functions in the same order).

MuJoCo's errors (``mju_error``: an exhausted arena, an invalid option) must not end the
process: without the bindings, MuJoCo's default handler prints and exits. So, as the bindings
do, each call installs a thread-local log handler (``_mjPRIVATE_setTlsLogHandler``, what the
bindings use) and ``setjmp``s; the handler ``longjmp``s back on an error and passes warnings
on to the handler that was active. The caller turns a NaN into an error carrying the message
the bindings' ``mujoco.FatalError`` would (``error_message``): ``plants.MuJoCoPlant`` raises
``errors.MuJoCoError``, a ``SimulationError``, so the run keeps its samples as for any stop.
The jump buffer and the message are globals of this code: the functions keep the GIL (they
are called with it, like any builtin), so one thread at a time is inside them. A run's physics
then holds the GIL as MuJoCo's ``mj_step`` does not; nothing of this package runs Python
threads alongside a single run.

Each ``Stepper`` has its own parameter block (model, data, steps, picks) and its own two
builtins bound to it, so two plants in one process never share one.
"""

import ctypes
import math
from pathlib import Path

import mujoco
import numpy as np

from .errors import CallbackSlotError

_SKIP_TO_ACTUATION = int(mujoco.mjtStage.mjSTAGE_VEL)
_LOG_ERROR = int(mujoco.mjtLogLevel.mjLOG_ERROR)
_SUBJECT_AT, _SUBJECT_SIZE, _FUNC_AT = (
    8,
    1024,
    1040,
)  # mjLogMessage: level, topic, subject[1024], body, func
_METH_NOARGS = 0x0004

# The parameter block: int64 words
P_MODEL, P_DATA, P_NSTEPS, P_FIRST, P_NPICK, P_VALUES, P_PICKS = range(7)
NPARAM = 7

_MUJOCO_SYMBOLS = (
    "mj_step",
    "mj_forward",
    "mj_forwardSkip",
    "mj_checkPos",
    "mj_checkVel",
    "mj_checkAcc",
    "mj_RungeKutta",
    "_mjPRIVATE_setTlsLogHandler",
    "_mjPRIVATE_getGlobalLogHandler",
)


class _MethodDef(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_char_p),
        ("meth", ctypes.c_void_p),
        ("flags", ctypes.c_int),
        ("doc", ctypes.c_char_p),
    ]


def _library():
    """The libmujoco the bindings loaded (the same instance: its callback slot is ours)."""
    folder = Path(mujoco.__file__).resolve().parent
    found = sorted(folder.glob("libmujoco.so*")) + sorted(folder.glob("libmujoco*.dylib"))
    if not found:
        raise CallbackSlotError(f"no libmujoco shared library beside {folder}")
    return ctypes.CDLL(str(found[0]))


def _module_ir(time_offset):
    """The LLVM IR (text) of the functions; ``time_offset``: byte offset of ``mjData.time``."""
    from llvmlite import ir

    i8, i32, i64, f64, void = (
        ir.IntType(8),
        ir.IntType(32),
        ir.IntType(64),
        ir.DoubleType(),
        ir.VoidType(),
    )
    p8, p64 = i8.as_pointer(), i64.as_pointer()
    mod = ir.Module("pneuseal_native_step")

    def declare(name, ret, args):
        return ir.Function(mod, ir.FunctionType(ret, args), name)

    mm_dd = [p8, p8]
    step = declare("mj_step", void, mm_dd)
    forward = declare("mj_forward", void, mm_dd)
    skip = declare("mj_forwardSkip", void, [p8, p8, i32, i32])
    check_pos = declare("mj_checkPos", void, mm_dd)
    check_vel = declare("mj_checkVel", void, mm_dd)
    check_acc = declare("mj_checkAcc", void, mm_dd)
    runge_kutta = declare("mj_RungeKutta", void, [p8, p8, i32])
    set_tls = declare("_mjPRIVATE_setTlsLogHandler", p8, [p8])
    get_global = declare("_mjPRIVATE_getGlobalLogHandler", p8, [])
    setjmp = declare("_setjmp", i32, [p8])
    setjmp.attributes.add("returns_twice")
    longjmp = declare("longjmp", void, [p8, i32])
    longjmp.attributes.add("noreturn")
    memcpy = declare("memcpy", p8, [p8, p8, i64])
    as_pointer = declare("PyLong_AsVoidPtr", p8, [p8])
    new_float = declare("PyFloat_FromDouble", p8, [f64])

    def global_(name, typ, align=8):
        g = ir.GlobalVariable(mod, typ, name)
        g.linkage = "internal"
        g.initializer = ir.Constant(typ, None)
        g.align = align
        return g

    jmp = global_("pn_jmp", ir.ArrayType(i8, 512), 16)  # glibc's jmp_buf is 200 bytes
    subject = global_("pn_subject", ir.ArrayType(i8, _SUBJECT_SIZE))
    func = global_("pn_func", p8)
    failed = global_("pn_failed", i64)
    prev = global_("pn_prev", p8)
    onward = global_("pn_onward", p8)
    zero64 = ir.Constant(i64, 0)

    def first(b, g):
        return b.gep(g, [zero64, zero64])

    # the log handler: an error jumps back, anything else goes to the handler that was active
    log = ir.Function(mod, ir.FunctionType(void, [p8]), "pn_log")
    b = ir.IRBuilder(log.append_basic_block())
    (msg,) = log.args
    level = b.load(b.bitcast(msg, i32.as_pointer()))
    with b.if_then(b.icmp_signed("==", level, ir.Constant(i32, _LOG_ERROR))):
        b.call(
            memcpy,
            [
                first(b, subject),
                b.gep(msg, [ir.Constant(i64, _SUBJECT_AT)]),
                ir.Constant(i64, _SUBJECT_SIZE),
            ],
        )
        b.store(b.load(b.bitcast(b.gep(msg, [ir.Constant(i64, _FUNC_AT)]), p8.as_pointer())), func)
        b.store(ir.Constant(i64, 1), failed)
        b.call(longjmp, [first(b, jmp), ir.Constant(i32, 1)])
        b.unreachable()
    handler = b.load(onward)
    with b.if_then(b.icmp_unsigned("!=", handler, ir.Constant(p8, None))):
        b.call(b.bitcast(handler, ir.FunctionType(void, [p8]).as_pointer()), [msg])
    b.ret_void()

    def guarded(name, body):
        """``PyObject *name(PyObject *self, PyObject *)``: self is an int, the parameter
        block's address; ``body(builder, params)`` returns the double to hand back."""
        fn = ir.Function(mod, ir.FunctionType(p8, [p8, p8]), name)
        entry, work, error = (fn.append_basic_block(n) for n in ("entry", "work", "error"))
        b = ir.IRBuilder(entry)
        params = b.bitcast(b.call(as_pointer, [fn.args[0]]), p64)
        old = b.call(set_tls, [b.bitcast(log, p8)])
        b.store(old, prev)
        is_null = b.icmp_unsigned("==", old, ir.Constant(p8, None))
        b.store(b.select(is_null, b.call(get_global, []), old), onward)
        b.store(zero64, failed)
        jumped = b.call(setjmp, [first(b, jmp)])
        b.cbranch(b.icmp_signed("!=", jumped, ir.Constant(i32, 0)), error, work)
        b.position_at_end(work)
        value = body(b, params)
        b.call(set_tls, [b.load(prev)])
        b.ret(b.call(new_float, [value]))
        b.position_at_end(error)
        b.call(set_tls, [b.load(prev)])
        b.ret(b.call(new_float, [ir.Constant(f64, math.nan)]))
        return fn

    def word(b, params, index):
        return b.load(b.gep(params, [ir.Constant(i64, index)]))

    def model_data(b, params):
        return (b.inttoptr(word(b, params, P_MODEL), p8), b.inttoptr(word(b, params, P_DATA), p8))

    def time_of(b, d):
        return b.load(b.bitcast(b.gep(d, [ir.Constant(i64, time_offset)]), f64.as_pointer()))

    def repeat(b, count, body):
        """``body(builder, i)`` for i = 0 .. count - 1 (``count`` an i64, may be 0 or less)."""
        fn = b.function
        head, step_block, done = (fn.append_basic_block(n) for n in ("head", "body", "done"))
        before = b.block
        b.branch(head)
        b.position_at_end(head)
        i = b.phi(i64)
        i.add_incoming(zero64, before)
        b.cbranch(b.icmp_signed("<", i, count), step_block, done)
        b.position_at_end(step_block)
        body(b, i)
        i.add_incoming(b.add(i, ir.Constant(i64, 1)), b.block)
        b.branch(head)
        b.position_at_end(done)

    def steps(b, m, d, count):
        """``count`` calls of mj_step."""
        repeat(b, count, lambda b, _: b.call(step, [m, d]))

    def hold_body(b, params):
        m, d = model_data(b, params)
        n = word(b, params, P_NSTEPS)
        decomposed = b.icmp_signed("!=", word(b, params, P_FIRST), zero64)
        with b.if_else(decomposed) as (then, other):
            with then:  # mj_step's first step from the actuation stage on (plants.py says why)
                t0 = time_of(b, d)
                b.call(check_pos, [m, d])
                b.call(check_vel, [m, d])
                with b.if_else(b.fcmp_ordered("==", time_of(b, d), t0)) as (same, reset):
                    with same:
                        b.call(
                            skip, [m, d, ir.Constant(i32, _SKIP_TO_ACTUATION), ir.Constant(i32, 0)]
                        )
                    with reset:  # a check reset the data: nothing of the earlier forward holds
                        b.call(forward, [m, d])
                b.call(check_acc, [m, d])
                b.call(runge_kutta, [m, d, ir.Constant(i32, 4)])
                steps(b, m, d, b.sub(n, ir.Constant(i64, 1)))
            with other:
                steps(b, m, d, n)
        return time_of(b, d)

    def observe_body(b, params):
        m, d = model_data(b, params)
        b.call(forward, [m, d])
        npick = word(b, params, P_NPICK)
        values = b.inttoptr(word(b, params, P_VALUES), f64.as_pointer())
        picks = b.inttoptr(word(b, params, P_PICKS), p64)

        def copy(b, j):
            source = b.inttoptr(b.load(b.gep(picks, [j])), f64.as_pointer())
            b.store(b.load(source), b.gep(values, [j]))

        repeat(b, npick, copy)
        return ir.Constant(f64, 0.0)

    guarded("pn_hold", hold_body)
    guarded("pn_observe", observe_body)
    return str(mod)


class _Code:
    """The functions compiled into this process (once: ``code()``)."""

    def __init__(self):
        import llvmlite.binding as ll

        from . import struct_layout

        ll.initialize_native_target()
        ll.initialize_native_asmprinter()
        lib, libc, py = _library(), ctypes.CDLL(None), ctypes.pythonapi
        for name in _MUJOCO_SYMBOLS:
            try:
                ll.add_symbol(name, ctypes.cast(getattr(lib, name), ctypes.c_void_p).value)
            except AttributeError:
                raise CallbackSlotError(
                    f"libmujoco ({mujoco.__version__}) has no {name}, which native stepping needs"
                ) from None
        for source, name in (
            (libc, "_setjmp"),
            (libc, "longjmp"),
            (libc, "memcpy"),
            (py, "PyLong_AsVoidPtr"),
            (py, "PyFloat_FromDouble"),
        ):
            ll.add_symbol(name, ctypes.cast(getattr(source, name), ctypes.c_void_p).value)
        time_offset = struct_layout.offsets()["mjData.time"]
        module = ll.parse_assembly(_module_ir(time_offset))
        module.verify()
        target = ll.Target.from_triple(ll.get_process_triple())
        machine = target.create_target_machine(codemodel="jitdefault", jit=True)
        self._engine = ll.create_mcjit_compiler(module, machine)
        self._engine.finalize_object()
        self.subject = self._engine.get_global_value_address("pn_subject")
        self.func = self._engine.get_global_value_address("pn_func")
        self._failed = ctypes.c_int64.from_address(
            self._engine.get_global_value_address("pn_failed")
        )
        # the methods' descriptions live as long as the process's builtins may
        self._defs = {
            name: _MethodDef(name.encode(), self._engine.get_function_address(name), _METH_NOARGS)
            for name in ("pn_hold", "pn_observe")
        }
        new = py.PyCFunction_NewEx
        new.restype = ctypes.py_object
        new.argtypes = [ctypes.c_void_p, ctypes.py_object, ctypes.py_object]
        self._new = new

    def builtin(self, name, params_address):
        return self._new(ctypes.addressof(self._defs[name]), params_address, None)

    def failed(self):
        """Whether the last call ended in a MuJoCo error."""
        return bool(self._failed.value)

    def error_message(self):
        """The last MuJoCo error, formatted as the bindings' ``FatalError`` is."""
        subject = ctypes.string_at(self.subject).decode(errors="replace")
        func = ctypes.c_void_p.from_address(self.func).value
        return f"{ctypes.string_at(func).decode(errors='replace')}: {subject}" if func else subject


_code = None


def code():
    global _code
    if _code is None:
        _code = _Code()
    return _code


class Stepper:
    """The two builtins for one ``mjModel``/``mjData`` pair (module docstring).

    ``picks``: flat indexes into qpos + qvel + qacc (one concatenated vector) of the values
    ``observe`` copies into ``values`` in that order. ``set_steps(nsteps, decomposed)`` sets
    what the next ``hold()`` does: ``nsteps`` calls of ``mj_step``, or with ``decomposed`` the
    first of them as check, forward from the actuation stage, check and ``mj_RungeKutta``.
    """

    def __init__(self, model, data, picks):
        c = code()
        self._model, self._data = model, data  # alive as long as the addresses are used
        # the address of every entry of qpos + qvel + qacc, in that order; then the picked ones
        addresses = np.concatenate(
            [
                a.ctypes.data + 8 * np.arange(a.size, dtype=np.int64)
                for a in (data.qpos, data.qvel, data.qacc)
            ]
        )
        self._picks = addresses[np.asarray(picks, dtype=np.intp)]
        self.values = np.zeros(len(picks))
        params = self._params = np.zeros(NPARAM, dtype=np.int64)
        params[P_MODEL], params[P_DATA] = model._address, data._address
        params[P_NPICK] = len(picks)
        params[P_VALUES], params[P_PICKS] = self.values.ctypes.data, self._picks.ctypes.data
        address = int(params.ctypes.data)
        self.hold = c.builtin("pn_hold", address)
        self.observe = c.builtin("pn_observe", address)

    def set_steps(self, nsteps, decomposed):
        self._params[P_NSTEPS] = int(nsteps)
        self._params[P_FIRST] = 1 if decomposed else 0

    def error_message(self):
        """MuJoCo's message (as ``mujoco.FatalError`` gives it) if the last call that returned
        NaN ended in a MuJoCo error; None if MuJoCo raised none (the clock itself was NaN)."""
        c = code()
        return c.error_message() if c.failed() else None
