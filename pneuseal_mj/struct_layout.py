"""Byte offsets of the ``mjModel``/``mjData`` fields the compiled callback reads.

They come from MuJoCo's own description of its structs, ``mujoco.introspect`` (generated from
the headers of the very build in the wheel): every field in declaration order with its C type.
The structs are rebuilt as ``ctypes`` structures from that description, so the platform's C
layout rules (sizes, alignment, padding) place each field as the compiler that built MuJoCo did.

``offsets()`` also checks each offset against the live structs of a small model before anything
is compiled from it: the pointer fields must hold the addresses of the arrays the bindings
expose, the size fields the sizes, ``time`` a value just written. A MuJoCo whose description
disagrees with its memory (a mismatched wheel, ``mjUSESINGLE``) is refused with
``CallbackSlotError`` rather than read wrongly. Every check reads inside the structs (each offset
plus its field's size is below ``struct_size``).
"""

import ctypes
import functools

import mujoco
import numpy as np
from mujoco.introspect import ast_nodes, enums, structs

from .errors import CallbackSlotError

# The fields the callback reads: name -> the C type it is compiled to read them as.
MODEL_FIELDS = {
    "nuserdata": "mjtSize",
    "nnumeric": "mjtSize",
    "signature": "uint64_t",
    "numeric_adr": "int *",
    "numeric_size": "int *",
    "numeric_data": "mjtNum *",
    "name_numericadr": "int *",
    "names": "char *",
}
DATA_FIELDS = {
    "time": "mjtNum",
    "qpos": "mjtNum *",
    "qvel": "mjtNum *",
    "qfrc_passive": "mjtNum *",
    "userdata": "mjtNum *",
}

# C scalar types of mjmodel.h/mjdata.h (mjtype.h: mjtNum double unless mjUSESINGLE, which the
# bindings' float64 arrays rule out; mjtSize int64_t; mjtBool _Bool).
_SCALARS = {
    "mjtNum": ctypes.c_double,
    "mjtSize": ctypes.c_int64,
    "mjtByte": ctypes.c_ubyte,
    "mjtBool": ctypes.c_bool,
    "int": ctypes.c_int,
    "unsigned int": ctypes.c_uint,
    "float": ctypes.c_float,
    "double": ctypes.c_double,
    "char": ctypes.c_char,
    "unsigned char": ctypes.c_ubyte,
    "uint64_t": ctypes.c_uint64,
    "int64_t": ctypes.c_int64,
    "uintptr_t": ctypes.c_size_t,
    "size_t": ctypes.c_size_t,
}


def _ctype(t):
    """The ctypes type of an introspect type."""
    if isinstance(t, ast_nodes.PointerType):
        return ctypes.c_void_p
    if isinstance(t, ast_nodes.ArrayType):
        inner = _ctype(t.inner_type)
        for n in reversed(t.extents):
            inner = inner * n
        return inner
    if isinstance(t, (ast_nodes.AnonymousStructDecl, ast_nodes.AnonymousUnionDecl)):
        return _aggregate("anonymous", t.fields, union=isinstance(t, ast_nodes.AnonymousUnionDecl))
    name = t.name
    if name in _SCALARS:
        return _SCALARS[name]
    if name in structs.STRUCTS:
        return _struct(name)
    if name in enums.ENUMS:
        return ctypes.c_int
    raise CallbackSlotError(f"mujoco.introspect: unknown C type {name!r}; unsupported mujoco build")


def _aggregate(name, fields, union=False):
    members, anonymous = [], []
    for i, f in enumerate(fields):
        if isinstance(f, ast_nodes.AnonymousUnionDecl):  # an unnamed union member
            members.append((f"_union{i}", _aggregate("union", f.fields, union=True)))
            anonymous.append(f"_union{i}")
        else:
            members.append((f.name, _ctype(f.type)))
    base = ctypes.Union if union else ctypes.Structure
    return type(name, (base,), {"_fields_": members, "_anonymous_": anonymous})


@functools.cache
def _struct(name):
    return _aggregate(name, structs.STRUCTS[name].fields)


def _field_type(struct, field):
    for f in structs.STRUCTS[struct].fields:
        if getattr(f, "name", None) == field:
            return str(f.type)
    raise CallbackSlotError(
        f"mujoco.introspect: {struct} has no field {field!r}; unsupported mujoco build"
    )


def struct_size(struct):
    """``sizeof(struct)`` [bytes] by the description ("mjModel" or "mjData")."""
    return ctypes.sizeof(_struct(struct))


def described_offsets():
    """{"mjModel.FIELD" / "mjData.FIELD": byte offset} by the description alone, unchecked.
    A field whose C type is not the one the callback reads it as is refused."""
    out = {}
    for struct, fields in (("mjModel", MODEL_FIELDS), ("mjData", DATA_FIELDS)):
        cls = _struct(struct)
        for field, ctype in fields.items():
            declared = _field_type(struct, field)
            if declared.replace(" ", "") != ctype.replace(" ", ""):
                raise CallbackSlotError(
                    f"{struct}.{field} is {declared!r}, the callback reads {ctype!r}; "
                    "unsupported mujoco build"
                )
            out[f"{struct}.{field}"] = getattr(cls, field).offset
    return out


def _word(address, offset, ctype=ctypes.c_uint64):
    return ctype.from_address(address + offset).value


@functools.cache
def offsets():
    """The checked byte offsets (``described_offsets``), the same in every process of one
    MuJoCo build."""
    off = described_offsets()
    sizes = {s: struct_size(s) for s in ("mjModel", "mjData")}
    for key, o in off.items():
        if not 0 <= o <= sizes[key.split(".")[0]] - 8:
            raise CallbackSlotError(
                f"{key} at byte {o} is outside the struct; unsupported mujoco build"
            )
    m = mujoco.MjModel.from_xml_string(
        "<mujoco><size nuserdata='7'/><custom>"
        "<numeric name='a' data='1 2'/><numeric name='b' data='3'/></custom>"
        "<worldbody><body><joint type='slide'/><geom size='.1'/></body></worldbody></mujoco>"
    )
    d = mujoco.MjData(m)
    d.time = 8765.4321
    found = {
        "mjModel.nuserdata": (_word(m._address, off["mjModel.nuserdata"]), m.nuserdata),
        "mjModel.nnumeric": (_word(m._address, off["mjModel.nnumeric"]), m.nnumeric),
        "mjModel.signature": (_word(m._address, off["mjModel.signature"]), m.signature),
        "mjData.time": (_word(d._address, off["mjData.time"], ctypes.c_double), d.time),
    }
    for field in ("numeric_adr", "numeric_size", "numeric_data", "name_numericadr"):
        found[f"mjModel.{field}"] = (
            _word(m._address, off[f"mjModel.{field}"]),
            getattr(m, field).ctypes.data,
        )
    for field in ("qpos", "qvel", "qfrc_passive", "userdata"):
        found[f"mjData.{field}"] = (
            _word(d._address, off[f"mjData.{field}"]),
            getattr(d, field).ctypes.data,
        )
    wrong = {k: v for k, v in found.items() if v[0] != v[1]}
    if wrong:
        raise CallbackSlotError(
            f"mujoco.introspect's struct layout disagrees with this mujoco build at {sorted(wrong)}"
        )
    # The bindings copy `names` out, so its address is unknown: check that the pointer lies among
    # the model's arrays (readable memory) before reading the bytes it points at.
    names = bytes(m.names)[: m.nnames]
    ptr = _word(m._address, off["mjModel.names"])
    lo, hi = (
        min(getattr(m, f).ctypes.data for f in ("name_numericadr", "numeric_data")),
        max(np.asarray(getattr(m, f)).ctypes.data for f in ("names_map", "numeric_data")),
    )
    if not (lo <= ptr <= hi and ctypes.string_at(ptr, len(names)) == names):
        raise CallbackSlotError(
            "mujoco.introspect's mjModel.names offset disagrees with this mujoco build"
        )
    return off
