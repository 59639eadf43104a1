"""What a controller's tunables are: their kinds, defaults and descriptions, read from the class.

A constructor's signature is the one place for each tunable: its annotation is the kind (how a
value is checked, and parsed from text on the command line), its default the default, and the
class docstring's ``Args:`` section says what it is. ``tunables(cls)`` collects the three, so the
CLI, the runner and ``Controller.settings`` read them instead of repeating them. The sample
period ``dt`` is not a tunable: it has no default and the loop that runs the controller gives it.

A kind (``Kind``) has ``check(name, value)`` (the value as stored, or ValueError naming ``name``),
``parse(text)`` (the value from command-line text, or ValueError with a one-line reason),
``choices`` (a tuple or None) and ``metavar`` (None: the CLI's own).
"""

import functools
import inspect
import math
import re
from typing import Any, NamedTuple


class Kind:
    """Base of the kinds: equal when of one type with equal settings (one CLI option per name)."""

    choices = None
    metavar = None

    def __eq__(self, other):
        return type(self) is type(other) and vars(self) == vars(other)

    def __hash__(self):
        return hash((type(self), tuple(sorted(vars(self).items()))))

    def parse(self, text):
        """``convert(text)``, refused with a one-line reason unless ``valid``."""
        try:
            v = self.convert(text)
        except ValueError:
            raise ValueError(f"{text!r} is not {self.noun}") from None
        if not self.valid(v):
            raise ValueError(f"{text!r} must be {self.requirement}")
        return v


class Real(Kind):
    """A finite number, > ``minimum`` (>= if not ``strict``)."""

    convert, noun = float, "a number"

    def __init__(self, minimum=-math.inf, strict=True):
        self.minimum, self.strict = minimum, strict
        self.requirement = (
            "a finite number"
            if minimum == -math.inf
            else f"a finite number {'>' if strict else '>='} {minimum:g}"
        )

    def valid(self, v):
        return math.isfinite(v) and (v > self.minimum if self.strict else v >= self.minimum)

    def check(self, name, value):
        v = float(value)
        if not self.valid(v):
            raise ValueError(f"{name} must be {self.requirement}, got {value}")
        return v


class Count(Kind):
    """An integer >= ``minimum``."""

    convert, noun = int, "an integer"

    def __init__(self, minimum):
        self.minimum = minimum
        self.requirement = f">= {minimum}"

    def valid(self, v):
        return v >= self.minimum

    def check(self, name, value):
        if not (isinstance(value, int) and self.valid(value)):
            raise ValueError(f"{name} must be an integer >= {self.minimum}, got {value!r}")
        return value


class Choice(Kind):
    """One of a fixed set of names."""

    def __init__(self, choices):
        self.choices = tuple(choices)

    def check(self, name, value):
        if value not in self.choices:
            raise ValueError(f"{name} must be one of {self.choices}, got {value!r}")
        return value

    def parse(self, text):
        if text not in self.choices:
            raise ValueError(f"{text!r} must be one of {', '.join(self.choices)}")
        return text


class Integer(Kind):
    """Any integer (``bool`` excluded): the kind of a plain ``int`` annotation."""

    convert, noun, requirement = int, "an integer", "an integer"

    def valid(self, v):
        return True

    def check(self, name, value):
        if not (isinstance(value, int) and not isinstance(value, bool)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        return value


class Flag(Kind):
    """True or False: the kind of a plain ``bool`` annotation (text: true/false, yes/no, 1/0)."""

    choices = None
    metavar = "true|false"
    _TEXT = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}

    def check(self, name, value):
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value

    def parse(self, text):
        try:
            return self._TEXT[str(text).strip().lower()]
        except KeyError:
            raise ValueError(f"{text!r} must be true or false") from None


class Text(Kind):
    """Any string: the kind of a plain ``str`` annotation."""

    def check(self, name, value):
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
        return value

    def parse(self, text):
        return str(text)


class ScheduleKind(Kind):
    """A table of (angle [rad], gain) points, or None (no table).

    Text: ``ANGLE:GAIN,ANGLE:GAIN,...`` (no spaces, so it fits a model's controller text).
    Stored as a tuple of (angle, gain) float pairs: at least two
    points, angles finite and strictly increasing, gains finite and > 0.
    """

    metavar = "ANGLE:GAIN,..."

    def check(self, name, value):
        if value is None:
            return None
        if isinstance(value, str):
            return self._pairs(name, value)
        try:
            pairs = tuple((float(a), float(g)) for a, g in value)
        except (TypeError, ValueError):
            raise ValueError(
                f"{name} must be (angle, gain) pairs or text ANGLE:GAIN,..., got {value!r}"
            ) from None
        return self._valid(name, pairs)

    def parse(self, text):
        return self.check("table", text)

    @staticmethod
    def text(pairs):
        """The table as ``ANGLE:GAIN,...`` (``schedule_text``)."""
        return schedule_text(pairs)

    def _pairs(self, name, text):
        if not text.strip():
            raise ValueError(f"{name} is empty: give ANGLE:GAIN points, e.g. 0:300,0.5:420")
        pairs = []
        for item in text.split(","):
            a, sep, g = item.partition(":")
            try:
                if not sep:
                    raise ValueError
                pairs.append((float(a), float(g)))
            except ValueError:
                raise ValueError(
                    f"{name} {text!r}: {item!r} is not ANGLE:GAIN (e.g. 0:300,0.5:420)"
                ) from None
        return self._valid(name, tuple(pairs))

    @staticmethod
    def _valid(name, pairs):
        if len(pairs) < 2:
            raise ValueError(f"{name} needs at least two ANGLE:GAIN points, got {len(pairs)}")
        for a, g in pairs:
            if not (math.isfinite(a) and math.isfinite(g)):
                raise ValueError(f"{name}: point {a:g}:{g:g} is not finite")
            if g <= 0:
                raise ValueError(f"{name}: gain {g:g} at {a:g} rad must be > 0")
        for (a0, _), (a1, _) in zip(pairs, pairs[1:], strict=False):
            if not a1 > a0:
                raise ValueError(
                    f"{name}: angles must increase strictly, got {a0:g} then {a1:g} rad"
                )
        return pairs


def schedule_text(pairs):
    """Inverse of ``ScheduleKind.parse``: ``ANGLE:GAIN,...`` with every float exact (repr)."""
    return ",".join(f"{float(a)!r}:{float(g)!r}" for a, g in pairs)


POSITIVE = Real(0.0)
NONNEGATIVE = Real(0.0, strict=False)
SCHEDULE = ScheduleKind()
FINITE = Real()
# A user's plain annotation (or, with none, the default's type) stands for these kinds, so a
# controller written as ``kp: float = 300.0`` is checked and parsed like the built-ins.
PLAIN_KINDS = {float: FINITE, int: Integer(), bool: Flag(), str: Text()}


def as_kind(annotation, default):
    """The kind of a tunable from its annotation: a kind object as it is, ``float``/``int``/
    ``bool``/``str`` as ``PLAIN_KINDS``; with no annotation, the kind of the default's type
    (an int default of a float-looking name is still an int). None when neither says."""
    if annotation is not None and not isinstance(annotation, type):
        return annotation if hasattr(annotation, "check") else None
    plain = annotation if annotation is not None else type(default) if default is not None else None
    if plain is None:
        return None
    for t, kind in PLAIN_KINDS.items():  # bool before int would matter: bool is an int subclass
        if plain is t:
            return kind
    return None


class Tunable(NamedTuple):
    name: str
    kind: Any  # Real, Count, Choice, ... or any object with the same four members;
    # None if neither the annotation nor the default says
    default: Any
    description: str  # from the class docstring's ``Args:`` section ("" if missing)


@functools.cache
def tunables(cls):
    """{name: Tunable} of ``cls``'s constructor arguments, in signature order, without ``dt``."""
    docs = descriptions(cls)
    out = {}
    try:  # string annotations (``from __future__ import annotations``) evaluated where possible
        parameters = inspect.signature(cls, eval_str=True).parameters
    except Exception:  # noqa: BLE001  a name the module cannot resolve: keep the strings
        parameters = inspect.signature(cls).parameters
    for p in parameters.values():
        if p.name == "dt" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        default = None if p.default is p.empty else p.default
        kind = as_kind(None if p.annotation is p.empty else p.annotation, default)
        out[p.name] = Tunable(p.name, kind, default, docs.get(p.name, ""))
    return out


def check(obj, name, value):
    """``value`` checked by the kind ``type(obj)``'s signature gives ``name``."""
    return tunables(type(obj))[name].kind.check(name, value)


_ARG = re.compile(r"^(\s+)(\w+): (.*)$")


def descriptions(cls):
    """{argument: text} from the ``Args:`` sections of the docstrings of ``cls`` and its bases.

    The class's own text comes first.
    """
    out = {}
    for klass in cls.__mro__:
        for name, text in _args_section(inspect.cleandoc(klass.__doc__ or "")).items():
            out.setdefault(name, text)
    return out


def _args_section(doc):
    out, name, indent, inside = {}, None, None, False
    for line in doc.splitlines():
        if line.strip() == "Args:":
            inside, name = True, None
            continue
        if not inside:
            continue
        if not line.strip() or not line.startswith(" "):
            inside = False
            continue
        m = _ARG.match(line)
        if m and (indent is None or len(m.group(1)) == indent):
            indent, name = len(m.group(1)), m.group(2)
            out[name] = m.group(3).strip()
        elif name:
            out[name] += " " + line.strip()
    return out


def format_value(v):
    """A default as the docs write it: 1/15 rather than 0.0666..., 250 rather than 250.0.

    A reciprocal of a whole number N is written 1/N unless N is a power of ten (0.1 stays 0.1).
    """
    if isinstance(v, float) and 0 < v < 1:
        n = round(1 / v)
        if n >= 2 and 1.0 / n == v and str(n).rstrip("0") != "1":
            return f"1/{n}"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)
