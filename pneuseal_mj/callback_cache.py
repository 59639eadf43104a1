"""The compiled passive callback, stored once per machine and loaded without numba.

Compiling the callback with numba costs seconds, and even loading a function from numba's own
cache costs about a second (``import numba`` and its typing registries): every CLI call, Ray
worker and environment process would pay it. So the machine code is kept here: the first
process compiles it (``callback_kernel.compile_object``) and stores the object file; every
later one maps it with LLVM's JIT linker (``llvmlite.binding``, a tenth of a second) and never
imports numba.

Why this is safe:

* **Nothing process-specific is in the code.** Everything the callback uses at run time comes
  through its arguments, the ``mjModel`` and ``mjData`` MuJoCo passes it (``callback.py`` lists
  what and where). Its only process-wide state, the stray-call counter, is a zero-initialised
  global of the object file, so each process that loads the code gets its own.
* **The key covers everything the code depends on**: every constant compiled in (the struct
  fields' byte offsets, the parameters' slots, the userdata indexes: ``callback.kernel_constants``),
  the sources it is compiled from (``callback_kernel.py`` and the physics it inlines: ``gas.py``,
  ``friction.py``, ``disturbance.py``), the numba, llvmlite and MuJoCo versions, the Python
  version, the CPU (target triple, CPU name and features, as numba compiles for them) and
  numba's environment settings (``NUMBA_*``). The file name is the key's hash and the file
  repeats the whole key, which is compared before use: a changed offset, slot or source line
  is another file, compiled afresh, never a stale load.
* **A damaged file is recompiled, not run**: the file holds the sha256 of its machine code,
  checked before loading; a truncated, overwritten or unparsable file counts as absent, and the
  new compilation replaces it (written to a temporary file, then renamed: readers never see a
  partial file). Before the JIT linker maps the code, every external symbol it needs is looked
  up in the process (``pow``, ``sin``); a missing one raises ``CallbackSlotError``.
* **Where**: ``$PNEUSEAL_CACHE_DIR`` if set; otherwise ``__pycache__`` beside this file, or, where
  that is not writable (a read-only installation), the per-user cache directory
  ``$XDG_CACHE_HOME/pneuseal-mj`` (default ``~/.cache/pneuseal-mj``). A file found in either
  is used. With no writable place the callback is compiled in every process.
"""

import ctypes
import hashlib
import importlib.util
import json
import os
import struct
import sys
import tempfile
from pathlib import Path

import mujoco

from .errors import CallbackSlotError

SYMBOL = "pneuseal_passive"  # callback_kernel.SYMBOL (that module imports numba)
_SOURCES = ("callback_kernel.py", "gas.py", "friction.py", "disturbance.py")
_MAGIC = b"pneuseal-mj compiled passive callback\n"

# What this process did (for tests and benchmarks): loads from a file, compilations, files
# rejected as damaged or stale.
STATS = {"loaded": 0, "compiled": 0, "rejected": 0}


def _llvm():
    import llvmlite.binding as ll

    ll.initialize_native_target()
    ll.initialize_native_asmprinter()
    return ll


def cache_dirs():
    """Where the compiled callback is looked for, in order (the first writable one gets it)."""
    override = os.environ.get("PNEUSEAL_CACHE_DIR")
    if override:
        return [Path(override)]
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pneuseal-mj"
    return [Path(__file__).resolve().parent / "__pycache__", user]


def key(constants):
    """The cache key (a JSON text) of the callback compiled with ``constants``."""
    ll = _llvm()
    here = Path(__file__).resolve().parent
    parts = {
        "constants": sorted(
            (k, list(v) if isinstance(v, tuple) else v) for k, v in constants.items()
        ),
        "sources": {
            name: hashlib.sha256((here / name).read_bytes()).hexdigest() for name in _SOURCES
        },
        # the packages' version files (importlib.metadata costs a tenth of a second; numba itself,
        # which compiles the code, is not imported for this)
        "versions": {
            name: hashlib.sha256(_version_file(name).read_bytes()).hexdigest()
            for name in ("numba", "llvmlite")
        },
        "mujoco": mujoco.__version__,
        "python": sys.version,
        "cpu": [
            ll.get_process_triple(),
            ll.get_host_cpu_name(),
            ll.get_host_cpu_features().flatten(),
        ],
        "numba_env": sorted(
            (k, v)
            for k, v in os.environ.items()
            if k.startswith("NUMBA_") and k != "NUMBA_CACHE_DIR"
        ),
    }
    return json.dumps(parts, sort_keys=True)


def _version_file(package):
    return Path(importlib.util.find_spec(package).origin).parent / "_version.py"


def file_name(key_text):
    return f"passive-{hashlib.sha256(key_text.encode()).hexdigest()[:32]}.bin"


def _encode(key_text, code):
    header = json.dumps(
        {"key": key_text, "sha256": hashlib.sha256(code).hexdigest(), "size": len(code)}
    )
    return _MAGIC + header.encode() + b"\n" + code


def _decode(blob, key_text):
    """The machine code in ``blob`` if it is intact and compiled for ``key_text``, else None."""
    if not blob.startswith(_MAGIC):
        return None
    header, sep, code = blob[len(_MAGIC) :].partition(b"\n")
    try:
        meta = json.loads(header)
    except ValueError:
        return None
    if (
        not sep
        or not isinstance(meta, dict)
        or meta.get("key") != key_text
        or meta.get("size") != len(code)
        or meta.get("sha256") != hashlib.sha256(code).hexdigest()
    ):
        return None
    return code


def load_code(key_text):
    """The stored machine code for ``key_text`` from the first cache directory holding an intact
    file, or None."""
    for folder in cache_dirs():
        path = folder / file_name(key_text)
        try:
            blob = path.read_bytes()
        except OSError:
            continue
        code = _decode(blob, key_text)
        if code is not None:
            return code
        STATS["rejected"] += 1
    return None


def store_code(key_text, code):
    """Write the machine code into the first writable cache directory; its path, or None."""
    for folder in cache_dirs():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=".passive-", suffix=".tmp")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(_encode(key_text, code))
                os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide it from other users
                os.replace(tmp, folder / file_name(key_text))
            except BaseException:
                os.unlink(tmp)
                raise
            return folder / file_name(key_text)
        except OSError:
            continue
    return None


def undefined_symbols(code):
    """Names of the external symbols an ELF64 little-endian object file needs."""
    if code[:4] != b"\x7fELF" or code[4] != 2 or code[5] != 1:
        raise CallbackSlotError(
            "the compiled callback is not an ELF64 little-endian object; unsupported platform"
        )
    (shoff,) = struct.unpack_from("<Q", code, 0x28)
    shentsize, shnum = struct.unpack_from("<HH", code, 0x3A)
    sections = [
        struct.unpack_from("<IIQQQQIIQQ", code, shoff + i * shentsize) for i in range(shnum)
    ]
    out = []
    for sh in sections:
        if sh[1] != 2:  # SHT_SYMTAB
            continue
        offset, size, link, entsize = sh[4], sh[5], sh[6], sh[9]
        strtab = sections[link][4]
        for j in range(1, size // entsize):
            name, info, _, shndx, _, _ = struct.unpack_from("<IBBHQQ", code, offset + j * entsize)
            if shndx == 0 and name:  # SHN_UNDEF
                end = code.index(b"\0", strtab + name)
                out.append(code[strtab + name : end].decode())
    return out


def _resolve(ll, name):
    """Make symbol ``name`` known to the JIT linker (from the libraries this process has loaded:
    libm's functions come with Python); whether it now is."""
    if ll.address_of_symbol(name):
        return True
    try:
        address = ctypes.cast(getattr(ctypes.CDLL(None), name), ctypes.c_void_p).value
    except AttributeError:
        return False
    ll.add_symbol(name, address)
    return True


class LoadedCallback:
    """Machine code mapped into this process: ``address`` of the C function, ``ctypes`` (what
    ``mujoco.set_mjcb_passive`` takes) and ``counter_address`` (the int64 stray-call counter)."""

    def __init__(self, code):
        ll = _llvm()
        missing = [s for s in undefined_symbols(code) if not _resolve(ll, s)]
        if missing:
            raise CallbackSlotError(
                f"the compiled callback needs {missing}, which this process does not provide"
            )
        target = ll.Target.from_triple(ll.get_process_triple())
        machine = target.create_target_machine(codemodel="jitdefault", jit=True)
        self._engine = ll.create_mcjit_compiler(ll.parse_assembly(""), machine)
        self._engine.add_object_file(ll.ObjectFileRef.from_data(code))
        self._engine.finalize_object()
        self.address = self._engine.get_function_address(SYMBOL)
        if not self.address:
            raise CallbackSlotError(f"the compiled callback has no function {SYMBOL!r}")
        self.ctypes = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)(self.address)
        out = ctypes.c_int64(0)
        self.ctypes(None, ctypes.addressof(out))  # a null model: the callback reports its counter
        self.counter_address = out.value


def compiled(constants):
    """The callback for ``constants``: loaded from the cache, or compiled (and stored)."""
    key_text = key(constants)
    code = load_code(key_text)
    if code is not None:
        STATS["loaded"] += 1
    else:
        from . import callback_kernel

        code = callback_kernel.compile_object(constants)
        STATS["compiled"] += 1
        store_code(key_text, code)
    return LoadedCallback(code)
