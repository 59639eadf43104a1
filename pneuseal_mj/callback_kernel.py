"""The machine code of the passive callback: compiled by numba, once per machine.

``compile_object(constants)`` compiles the callback for the given constants (struct offsets,
schema slots, userdata indexes: ``callback.kernel_constants``) and returns it as an object file:
one exported function ``void pneuseal_passive(mjModel *, mjData *)`` (C ABI, what
``mjcb_passive`` calls) plus the zero-initialised stray-call counter. ``callback_cache.py``
stores it and loads it in every later process without importing numba. Why that is safe is
said there; what matters here:

* every constant the code bakes in is one of ``constants`` (the callback is a closure over
  them), so the cache key, which hashes ``constants`` and this file, covers all of it;
* everything else it uses at run time arrives through its two arguments (``mjModel``,
  ``mjData``), except the stray-call counter: a global variable of the object file, so each
  process that loads the code has its own, and Python learns its address by calling the
  function with a null model;
* the object needs nothing from numba at run time: the physics is compiled with numpy's error
  model (a division by zero gives inf, as in C, and the volume check catches it), so no
  exception can be raised and the C wrapper below calls the function and returns (numba's own
  cfunc wrapper would reference numba's helper library to report exceptions). Its only
  external symbols are libm's ``pow`` and ``sin``.
"""

import numba
from llvmlite import ir
from numba import types
from numba.core.compiler_lock import global_compiler_lock
from numba.extending import intrinsic

from . import disturbance, friction, gas

SIGNATURE = types.void(types.voidptr, types.voidptr)
SYMBOL = "pneuseal_passive"


def _pointer_cast(element):
    """An intrinsic turning an int64 address into a typed pointer (numba has no such cast)."""
    ptr = types.CPointer(element)

    @intrinsic
    def cast(typingctx, address):
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr))

        return ptr(types.int64), codegen

    return cast


f64ptr = _pointer_cast(types.float64)
i64ptr = _pointer_cast(types.int64)
i32ptr = _pointer_cast(types.int32)
u8ptr = _pointer_cast(types.uint8)


@intrinsic
def address_of(typingctx, pointer):
    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], context.get_value_type(types.int64))

    return types.int64(pointer), codegen


_COUNTER = "pneuseal_stray_calls"


@intrinsic
def counter_address(typingctx):
    """Address of the stray-call counter: a global of the compiled code, 0 when loaded."""

    def codegen(context, builder, signature, args):
        module = builder.module
        gv = module.globals.get(_COUNTER)
        if gv is None:
            gv = ir.GlobalVariable(module, ir.IntType(64), _COUNTER)
            gv.linkage = "internal"
            gv.initializer = ir.Constant(ir.IntType(64), 0)
        return builder.ptrtoint(gv, context.get_value_type(types.int64))

    return types.int64(), codegen


@intrinsic
def atomic_increment(typingctx, address):
    """``*(int64 *) address += 1`` atomically (calls from several threads of a batch)."""

    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        builder.atomic_rmw("add", ptr, ir.Constant(ir.IntType(64), 1), "monotonic")
        return context.get_dummy_value()

    return types.void(types.int64), codegen


coupling = numba.njit(inline="always", error_model="numpy")(gas.coupling)
swept = numba.njit(inline="always", error_model="numpy")(gas.swept_volume_per_radian)
friction_force = numba.njit(inline="always", error_model="numpy")(friction.viscous_coulomb)
disturbance_force = numba.njit(inline="always", error_model="numpy")(disturbance.sinusoidal)


@numba.njit(error_model="numpy")
def carries_pneumatic_parameters(names, name_adr, nnumeric, prefix):
    """Whether a model has a numeric whose name starts with ``prefix`` (byte codes)."""
    for i in range(nnumeric):
        a = name_adr[i]
        k = 0
        while k < len(prefix) and names[a + k] == prefix[k]:
            k += 1
        if k == len(prefix):
            return True
    return False


def kernel(c):
    """The callback's Python source for constants ``c`` (a dict of numbers, plus ``prefix``, a
    tuple of byte codes), as a closure over them: numba compiles them in as constants."""
    PREFIX = c["prefix"]
    O_NUD, O_NNUM, O_SIG = c["mjModel.nuserdata"], c["mjModel.nnumeric"], c["mjModel.signature"]
    O_NADR, O_NSIZE, O_NDATA = (
        c["mjModel.numeric_adr"],
        c["mjModel.numeric_size"],
        c["mjModel.numeric_data"],
    )
    O_NAMEADR, O_NAMES = c["mjModel.name_numericadr"], c["mjModel.names"]
    O_TIME, O_QPOS, O_QVEL = c["mjData.time"], c["mjData.qpos"], c["mjData.qvel"]
    O_QFRC, O_UD = c["mjData.qfrc_passive"], c["mjData.userdata"]
    NHEAD, NLAYOUT = c["NHEAD"], c["NLAYOUT"]
    U_PREP, U_FRIC, U_DIST, U_COL, U_UNIT, U_CH = (
        c[k] for k in ("U_PREP", "U_FRIC", "U_DIST", "U_COL", "U_UNIT", "U_CH")
    )
    U_T, U_X, U_V, U_SIGH, U_SIGL, U_NUNITS = (
        c[k] for k in ("U_T", "U_X", "U_V", "U_SIGH", "U_SIGL", "U_NUNITS")
    )
    SQ, SD, HQ, HD = c["L_SQ"], c["L_SD"], c["L_HQ"], c["L_HD"]
    L_ID, L_ADR, L_SIZE = c["L_ID"], c["L_ADR"], c["L_SIZE"]  # first column of each triple
    L_MEMO = c["L_MEMO"]  # the disturbance memo: time, six parameters, two values
    NGROUPS, G_GAS, G_FRIC, G_DIST = c["NGROUPS"], c["G_GAS"], c["G_FRIC"], c["G_DIST"]
    A1, A2, V10, V20 = c["A1"], c["A2"], c["V10"], c["V20"]
    M1, M2, R, T = c["M1"], c["M2"], c["R"], c["T"]
    DELTA, RO, RI, PATM = c["DELTA"], c["RO"], c["RI"], c["PATM"]
    HV, HC, PV, PC = c["HV"], c["HC"], c["PV"], c["PC"]
    HA, HW, HP, PA, PW, PP = c["HA"], c["HW"], c["HP"], c["PA"], c["PW"], c["PP"]
    NPOLY, N_DEFAULT = c["NPOLY"], c["N_DEFAULT"]
    F_NONE, F_VISCOUS = c["F_NONE"], c["F_VISCOUS"]

    def passive(model, data):
        m = address_of(model)
        d = address_of(data)
        if m == 0:
            # Not MuJoCo (it never passes a null model): Python asking where the counter is.
            i64ptr(d)[0] = counter_address()
            return
        signature = i64ptr(m + O_SIG)[0]
        if signature == 0:
            # A model being compiled (mj_setConst runs the passive stage before the compiler
            # has hashed the structure): nobody steps it, so it is neither served nor a stray.
            return
        nud = i64ptr(m + O_NUD)[0]
        nnum = i64ptr(m + O_NNUM)[0]
        num_adr = i32ptr(i64ptr(m + O_NADR)[0])
        num_size = i32ptr(i64ptr(m + O_NSIZE)[0])
        ud = f64ptr(i64ptr(d + O_UD)[0] + 8 * (nud - NHEAD))  # dereferenced only if nud >= NHEAD
        nunits = 0
        if (
            nud >= NHEAD
            and ud[U_PREP] == 1.0
            and ud[U_SIGH] == float((signature >> 32) & 0xFFFFFFFF)
            and ud[U_SIGL] == float(signature & 0xFFFFFFFF)
        ):
            nunits = int(ud[U_NUNITS])
            if NHEAD + nunits * NLAYOUT > nud:
                nunits = 0
        if nunits < 1:
            # switches unknown: never guess them; a model with pneumatic parameters was left out
            if carries_pneumatic_parameters(
                u8ptr(i64ptr(m + O_NAMES)[0]), i32ptr(i64ptr(m + O_NAMEADR)[0]), nnum, PREFIX
            ):
                atomic_increment(counter_address())
            return
        layout = f64ptr(i64ptr(d + O_UD)[0] + 8 * (nud - NHEAD - nunits * NLAYOUT))
        # The layout must still describe this model's numerics (same ids, addresses, sizes).
        for u in range(nunits):
            lo = u * NLAYOUT
            for g in range(NGROUPS):
                i = int(layout[lo + L_ID + g])
                if (
                    i < 0
                    or i >= nnum
                    or num_adr[i] != int(layout[lo + L_ADR + g])
                    or num_size[i] != int(layout[lo + L_SIZE + g])
                ):
                    atomic_increment(counter_address())
                    return
        num = f64ptr(i64ptr(m + O_NDATA)[0])
        t = f64ptr(d + O_TIME)[0]
        qpos = f64ptr(i64ptr(d + O_QPOS)[0])
        qvel = f64ptr(i64ptr(d + O_QVEL)[0])
        qfrc = f64ptr(i64ptr(d + O_QFRC)[0])
        fmode = ud[U_FRIC]
        dist_on = ud[U_DIST] == 0.0
        for u in range(nunits):
            lo = u * NLAYOUT
            g = int(layout[lo + L_ADR + G_GAS])
            x = qpos[int(layout[lo + SQ])]
            th = qpos[int(layout[lo + HQ])]
            # m_i R T in the order of UnitParams.m1RT_j, so the product rounds identically
            m1RT = num[g + M1] * num[g + R] * num[g + T]
            m2RT = num[g + M2] * num[g + R] * num[g + T]
            C = swept(num[g + DELTA], num[g + RO], num[g + RI])
            n = num[g + NPOLY] if int(layout[lo + L_SIZE + G_GAS]) > NPOLY else N_DEFAULT
            fx, tau, v1, v2 = coupling(
                x,
                th,
                num[g + A1],
                num[g + A2],
                num[g + V10],
                num[g + V20],
                m1RT,
                m2RT,
                C,
                num[g + PATM],
                n,
            )
            if v1 <= 0.0 or v2 <= 0.0:
                if ud[U_COL] == 0.0:
                    ud[U_COL] = 1.0
                    ud[U_UNIT] = u
                    ud[U_CH] = 1.0 if v1 <= 0.0 else 2.0
                    ud[U_T] = t
                    ud[U_X] = x
                    ud[U_V] = v1 if v1 <= 0.0 else v2
                continue
            hd = int(layout[lo + HD])
            sd = int(layout[lo + SD])
            if fmode != F_NONE:
                f = int(layout[lo + L_ADR + G_FRIC])
                coulomb = 0.0 if fmode == F_VISCOUS else 1.0
                tau += friction_force(qvel[hd], num[f + HV], coulomb * num[f + HC])
                fx += friction_force(qvel[sd], num[f + PV], coulomb * num[f + PC])
            if dist_on:
                dd = int(layout[lo + L_ADR + G_DIST])
                ha, hw, hp = num[dd + HA], num[dd + HW], num[dd + HP]
                pa, pw, pp = num[dd + PA], num[dd + PW], num[dd + PP]
                k = lo + L_MEMO
                if not (
                    layout[k] == t
                    and layout[k + 1] == ha
                    and layout[k + 2] == hw
                    and layout[k + 3] == hp
                    and layout[k + 4] == pa
                    and layout[k + 5] == pw
                    and layout[k + 6] == pp
                ):
                    layout[k] = t
                    layout[k + 1], layout[k + 2], layout[k + 3] = ha, hw, hp
                    layout[k + 4], layout[k + 5], layout[k + 6] = pa, pw, pp
                    layout[k + 7] = disturbance_force(t, ha, hw, hp)
                    layout[k + 8] = disturbance_force(t, pa, pw, pp)
                tau += layout[k + 7]
                fx += layout[k + 8]
            qfrc[hd] += tau
            qfrc[sd] += fx

    return passive


def compile_object(constants):
    """The callback for ``constants`` compiled to an object file (bytes) exporting ``SYMBOL``."""
    inner = numba.njit(SIGNATURE, error_model="numpy")(kernel(constants))
    with global_compiler_lock:
        cres = inner.overloads[inner.signatures[0]]
        ctx = cres.target_context
        library = ctx.codegen().create_library(SYMBOL)
        library.enable_object_caching()
        library.add_linking_library(cres.library)
        module = library.create_ir_module(SYMBOL)
        voidptr = ir.IntType(8).as_pointer()
        fn = ir.Function(module, ir.FunctionType(ir.VoidType(), [voidptr, voidptr]), SYMBOL)
        builder = ir.IRBuilder(fn.append_basic_block())
        args = [types.voidptr, types.voidptr]
        callee = ir.Function(
            module, ctx.call_conv.get_function_type(types.void, args), cres.fndesc.llvm_func_name
        )
        # The status is always "ok": nothing in the kernel raises under numpy's error model.
        ctx.call_conv.call_function(builder, callee, types.void, args, list(fn.args))
        builder.ret_void()
        library.add_ir_module(module)
        library.finalize()
        library.get_pointer_to_function(SYMBOL)  # emits the object code
        return bytes(library._get_compiled_object())
