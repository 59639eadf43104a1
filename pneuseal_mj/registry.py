"""Which controller a name means: the built-ins, installed packages' and a user's own classes.

A controller *spec* is a string, accepted everywhere a controller is named (``pneuseal simulate
--controller``, a sweep file's ``controller``, ``envs.ControllerPolicy``, the Rerun comparison
helpers, ``pneuseal fit --controller``):

    tde                         a registered name (``register``; the built-ins are registered)
    NAME                        a name an installed package offers through the entry-point
                                group ``pneuseal.controllers`` (name -> class)
    path/to/file.py:CLASS       a class in a Python file (relative paths: to the current
                                directory, or to a sweep file's folder)
    package.module:CLASS        a class in an importable module

``resolve(spec)`` gives a ``Resolved``: the class, its tunables (read from the constructor's
signature: ``controllers.tunables``) and where it came from (for a file the resolved path and
the sha256 of its contents), which every saved result records. A class qualifies if it has
``reset`` and ``update`` and takes the sample period ``dt`` [s] as a constructor argument; every
other constructor argument is a tunable with a default. Anything else is a
``ControllerSpecError`` naming the file (and line, for a syntax error) or the name, raised
before anything runs.

Resolution is cached per spec and process: the same spec gives the same class object, so a
batch groups its simulations by class, and a file is read and hashed once.
"""

import hashlib
import importlib
import importlib.util
import inspect
import sys
from importlib import metadata
from pathlib import Path
from typing import NamedTuple

from . import controllers as builtin
from .controllers.tunables import tunables
from .errors import ParameterError

ENTRY_POINT_GROUP = "pneuseal.controllers"
CONTROLLERS = {}  # registered name -> class


class ControllerSpecError(ParameterError):
    """A controller spec names nothing usable: unknown name, missing file or class, an import
    that fails, or a class that is no controller. The message says what and where."""


class Resolved(NamedTuple):
    spec: str  # as given
    cls: type
    source: dict  # {"kind": "registered"|"entry-point"|"file"|"module", ...}

    @property
    def name(self):
        """How results and tables name it: the registered name, else the spec."""
        return self.spec

    def record(self):
        """What a saved result keeps of where the controller came from."""
        return {"spec": self.spec, **self.source}


def register(name, cls):
    """Add a controller under ``name``: every constructor argument but ``dt`` needs a default
    and a kind (a ``controllers.tunables`` kind, or a plain float/int/bool/str annotation)."""
    _check_class(cls, f"controller {name!r}")
    CONTROLLERS[name] = cls
    _cache.pop(name, None)


_cache = {}


def resolve(spec, base_dir=None):
    """The controller ``spec`` names (see the module); ``base_dir`` anchors relative file paths."""
    if not isinstance(spec, str) or not spec.strip():
        raise ControllerSpecError(
            f"controller must be a name, PATH.py:CLASS or MODULE:CLASS, got {spec!r}"
        )
    key = (spec, None if base_dir is None else str(base_dir))
    hit = _cache.get(key) or (_cache.get(spec) if spec in CONTROLLERS else None)
    if hit is not None:
        return hit
    if spec in CONTROLLERS:
        out = Resolved(
            spec, CONTROLLERS[spec], {"kind": "registered", "class": _qualname(CONTROLLERS[spec])}
        )
        _cache[spec] = out
        return out
    where, sep, attr = spec.rpartition(":")
    if not sep:
        cls = _entry_points().get(spec)
        if cls is None:
            raise ControllerSpecError(
                f"unknown controller {spec!r}; choose from {', '.join(sorted(available()))}, "
                "or give PATH.py:CLASS or MODULE:CLASS"
            )
        out = Resolved(
            spec,
            _check_class(_load_entry_point(cls), f"controller {spec!r}"),
            {
                "kind": "entry-point",
                "class": _qualname(cls) if isinstance(cls, type) else cls.value,
            },
        )
    elif where.endswith(".py") or "/" in where or "\\" in where:
        out = _from_file(spec, where, attr, base_dir)
    else:
        out = _from_module(spec, where, attr)
    _cache[key] = out
    return out


def spec_base_dir(spec, base_dir):
    """``spec`` with a relative file path made absolute against ``base_dir`` (others unchanged):
    how a sweep file's ``controller = "my.py:C"`` keeps meaning that file from anywhere."""
    where, sep, attr = spec.rpartition(":")
    if (
        sep
        and (where.endswith(".py") or "/" in where)
        and not Path(where).is_absolute()
        and base_dir
    ):
        return f"{(Path(base_dir) / where).resolve()}:{attr}"
    return spec


def available():
    """{name: class} of every registered and entry-point controller (registered first)."""
    out = dict(CONTROLLERS)
    for name, ep in _entry_points().items():
        if name not in out:
            try:
                out[name] = _load_entry_point(ep)
            except ControllerSpecError:
                continue  # listed by ``pneuseal controllers`` with its error, not here
    return out


def entry_point_errors():
    """{name: message} of entry points that do not load, for ``pneuseal controllers``."""
    out = {}
    for name, ep in _entry_points().items():
        if name in CONTROLLERS:
            continue
        try:
            _check_class(_load_entry_point(ep), f"controller {name!r}")
        except ControllerSpecError as exc:
            out[name] = str(exc)
    return out


def controller_parameters(spec):
    """The keyword options (tunables) the controller ``spec`` names accepts."""
    return set(tunables(resolve(spec).cls))


def default(spec, option):
    """The default of a controller's option, from its constructor's signature."""
    return tunables(resolve(spec).cls)[option].default


def make_controller(spec, dt, options=None):
    """``cls(dt=dt, **options)`` of the controller ``spec`` names; unknown options and values
    the constructor refuses (ValueError, TypeError) are ``ParameterError``s naming the class."""
    cls = resolve(spec).cls
    options = dict(options or {})
    table = tunables(cls)
    unknown = set(options) - set(table)
    if unknown:
        raise ParameterError(
            f"{cls.__name__} takes no option(s) {sorted(unknown)}; it takes {sorted(table)}"
        )
    for key, value in options.items():  # plain kinds checked here: a user class need not check
        kind = table[key].kind
        try:
            options[key] = kind.check(key, value) if kind is not None else value
        except ValueError as exc:
            raise ParameterError(f"{cls.__name__}: {exc}") from None
    try:
        controller = cls(dt=dt, **options)
    except (ValueError, TypeError) as exc:
        raise ParameterError(f"{cls.__name__}: {exc}") from None
    try:
        controller._pneuseal_source = resolve(spec).record()
    except AttributeError:  # __slots__: the record then names the class only
        pass
    return controller


def controller_record(controller):
    """What a saved result says of a controller: its class, the spec it was built from and where
    that came from (for a file its path and sha256), and its tunables' values."""
    source = getattr(controller, "_pneuseal_source", None) or {"class": _qualname(type(controller))}
    return {"type": type(controller).__name__, **source, **settings_of(controller)}


def settings_of(controller):
    """A controller's tunables as saved with results: ``settings()`` if it has one (the built-ins
    add derived settings), else the constructor arguments it keeps as attributes."""
    own = getattr(controller, "settings", None)
    if callable(own):
        return dict(own())
    return {n: getattr(controller, n) for n in tunables(type(controller)) if hasattr(controller, n)}


def is_vectorized(cls):
    """Whether one instance of ``cls`` can serve a stack of simulations: the class says so with
    ``vectorized = True`` and a ``stack(instances)`` classmethod (``controllers.base``)."""
    return bool(getattr(cls, "vectorized", False)) and callable(getattr(cls, "stack", None))


# --- internals ---------------------------------------------------------------------------


def _qualname(cls):
    return f"{cls.__module__}:{cls.__qualname__}"


def _check_class(cls, what):
    if not isinstance(cls, type):
        raise ControllerSpecError(f"{what} is {type(cls).__name__} {cls!r}, not a class")
    missing = [m for m in ("reset", "update") if not callable(getattr(cls, m, None))]
    if missing:
        raise ControllerSpecError(
            f"{what}: class {cls.__name__} has no {' or '.join(missing)} method "
            "(a controller has reset() and update(t, y, ref))"
        )
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError) as exc:
        raise ControllerSpecError(
            f"{what}: cannot read the constructor of {cls.__name__} ({exc})"
        ) from None
    if "dt" not in params:
        raise ControllerSpecError(
            f"{what}: {cls.__name__}'s constructor needs a dt argument, the sample "
            "period [s] the loop gives it"
        )
    bad = [t.name for t in tunables(cls).values() if t.kind is None]
    if bad:
        raise ControllerSpecError(
            f"{what}: {cls.__name__}: give {', '.join(bad)} a default and/or a "
            "plain annotation (float, int, bool, str) or a controllers.tunables kind"
        )
    return cls


def _from_file(spec, where, attr, base_dir):
    path = Path(where)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    path = path.resolve()
    if not path.is_file():
        raise ControllerSpecError(f"controller file {where} not found (from --controller {spec})")
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    # one module per file contents: two files of one name, or an edited file, never mix
    name = f"pneuseal_user_controllers.{path.stem}_{digest[:12]}"
    module = sys.modules.get(name)
    if module is None:
        try:
            code = compile(data, str(path), "exec")
        except SyntaxError as exc:
            raise ControllerSpecError(f"{path}:{exc.lineno}: syntax error: {exc.msg}") from None
        loader_spec = importlib.util.spec_from_loader(name, loader=None, origin=str(path))
        module = importlib.util.module_from_spec(loader_spec)
        module.__file__ = str(path)
        sys.modules[name] = module
        try:
            exec(code, module.__dict__)  # noqa: S102  the user's own controller file
        except Exception as exc:  # noqa: BLE001  any error of the user's module is one line
            del sys.modules[name]
            line = _line_in(exc, str(path))
            raise ControllerSpecError(
                f"{path}{line}: importing it raised {type(exc).__name__}: {exc}"
            ) from None
    cls = getattr(module, attr, None)
    if cls is None:
        classes = sorted(
            n for n, v in vars(module).items() if isinstance(v, type) and v.__module__ == name
        )
        raise ControllerSpecError(
            f"{path}: no class {attr!r}" + (f" (classes: {', '.join(classes)})" if classes else "")
        )
    _check_class(cls, f"{path}:{attr}")
    return Resolved(spec, cls, {"kind": "file", "path": str(path), "sha256": digest, "class": attr})


def _from_module(spec, module_name, attr):
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001  ImportError or the module's own error: one line
        raise ControllerSpecError(
            f"controller module {module_name!r} does not import ({type(exc).__name__}: {exc})"
        ) from None
    cls = getattr(module, attr, None)
    if cls is None:
        raise ControllerSpecError(f"module {module_name} has no class {attr!r}")
    _check_class(cls, spec)
    source = {"kind": "module", "module": module_name, "class": attr}
    path = getattr(module, "__file__", None)
    if path:
        source["path"] = str(Path(path).resolve())
        source["sha256"] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return Resolved(spec, cls, source)


def _line_in(exc, filename):
    tb, line = exc.__traceback__, None
    while tb is not None:
        if tb.tb_frame.f_code.co_filename == filename:
            line = tb.tb_lineno
        tb = tb.tb_next
    return f":{line}" if line else ""


def _entry_points():
    try:
        return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    except Exception:  # noqa: BLE001  broken distribution metadata must not break the built-ins
        return {}


def _load_entry_point(ep):
    if isinstance(ep, type):
        return ep
    try:
        return ep.load()
    except Exception as exc:  # noqa: BLE001  the package's own error, as one line
        raise ControllerSpecError(
            f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) does not load "
            f"({type(exc).__name__}: {exc})"
        ) from None


for _name, _cls in (
    ("tde", builtin.TDE),
    ("open-loop", builtin.OpenLoop),
    ("tde-learning", builtin.TDELearning),
    ("tde-lpf", builtin.TDELowPass),
    ("eso", builtin.ESO),
):
    register(_name, _cls)
