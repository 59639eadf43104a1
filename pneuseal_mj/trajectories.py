"""Reference trajectories with analytic derivatives up to the fourth.

A trajectory is an object with ``derivatives(t) -> (q, q', q'', q''', q'''')`` [rad, rad/s, ...]
and ``settings()``. The paper's trajectory was in its lost figures; the default here is
``theta_d(t) = 0.5 (1 - cos(pi t))`` rad, which starts at rest.
"""

import inspect
import math

from .errors import ParameterError

_cos, _sin = math.cos, math.sin  # a module global each: one lookup per sample instead of two


def _finite(**values):
    for name, v in values.items():
        if not math.isfinite(float(v)):
            raise ParameterError(f"trajectory {name} must be finite, got {v}")
        yield float(v)


def _bounded(what, bounds):
    """Raise ParameterError unless every bound on q and its first four derivatives is finite:
    a reference whose derivatives overflow would otherwise fail mid-run."""
    try:
        ok = all(math.isfinite(b) for b in bounds())
    except (OverflowError, ZeroDivisionError):
        ok = False
    if not ok:
        raise ParameterError(f"{what}: its derivatives up to the fourth overflow a float")


class Cosine:
    """q(t) = offset + amplitude (1 - cos(omega t)) [rad]; starts at rest at q = offset."""

    _SETTINGS = ("amplitude_rad", "omega_rad_s", "offset_rad")

    def __init__(self, amplitude_rad=0.5, omega_rad_s=math.pi, offset_rad=0.0):
        self.amplitude_rad, self.omega_rad_s, self.offset_rad = _finite(
            amplitude_rad=amplitude_rad, omega_rad_s=omega_rad_s, offset_rad=offset_rad
        )
        a, w = abs(self.amplitude_rad), abs(self.omega_rad_s)
        _bounded(
            f"cosine amplitude {amplitude_rad} rad, omega {omega_rad_s} rad/s",
            lambda: [abs(self.offset_rad) + 2 * a] + [a * w**d for d in range(1, 5)],
        )
        self._set_factors()

    def _set_factors(self):
        # The factors of derivatives() that do not depend on t, formed as its products always
        # were (left to right, the t-dependent cos/sin last), so the values are bit for bit
        # the same.
        a, w = self.amplitude_rad, self.omega_rad_s
        vars(self)["_factors"] = (a * w, a * w * w, -a * w**3, -a * w**4)

    def __setattr__(self, name, value):
        super().__setattr__(name, value)
        if name in self._SETTINGS and "_factors" in vars(self):  # a setting changed later
            self._set_factors()

    def derivatives(self, t):
        a, w = self.amplitude_rad, self.omega_rad_s
        aw, aww, aw3, aw4 = self._factors
        c, s = _cos(w * t), _sin(w * t)
        return (self.offset_rad + a * (1.0 - c), aw * s, aww * c, aw3 * s, aw4 * c)

    def settings(self):
        return {"kind": "cosine", **{k: getattr(self, k) for k in self._SETTINGS}}


class Constant:
    """q(t) = value [rad]."""

    def __init__(self, value_rad=0.0):
        (self.value_rad,) = _finite(value_rad=value_rad)

    def derivatives(self, t):
        return (self.value_rad, 0.0, 0.0, 0.0, 0.0)

    def settings(self):
        return {"kind": "constant", **vars(self)}


class MinimumSnap:
    """Rest-to-rest move from ``start_rad`` to ``end_rad`` over ``duration_s`` starting at ``t0_s``.

    A degree-9 polynomial in s = (t - t0)/T whose first four derivatives vanish at both ends,
    so the reference and its snap are continuous everywhere (no initial-snap transient).
    """

    # coefficients of s^5..s^9 for 126 s^5 - 420 s^6 + 540 s^7 - 315 s^8 + 70 s^9
    _C = (126.0, -420.0, 540.0, -315.0, 70.0)

    def __init__(self, start_rad=0.0, end_rad=1.0, duration_s=2.0, t0_s=0.0):
        self.start_rad, self.end_rad, self.duration_s, self.t0_s = _finite(
            start_rad=start_rad, end_rad=end_rad, duration_s=duration_s, t0_s=t0_s
        )
        if not self.duration_s > 0:
            raise ParameterError(f"duration_s must be > 0, got {duration_s}")
        # |d^d/dt^d of the polynomial| <= (sum of |coefficients| = 1471) 9!/(9-d)! |h| / T^d
        h, T = abs(self.end_rad - self.start_rad), self.duration_s
        _bounded(
            f"minimum-snap from {start_rad} to {end_rad} rad over {duration_s} s",
            lambda: (
                [abs(self.start_rad) + h, self.t0_s + T]
                + [1471 * math.perm(9, d) * h / T**d for d in range(1, 5)]
            ),
        )

    def derivatives(self, t):
        T = self.duration_s
        s = min(max((t - self.t0_s) / T, 0.0), 1.0)
        h = self.end_rad - self.start_rad
        out = [0.0] * 5
        for i, c in enumerate(self._C):
            n = 5 + i
            for d in range(5):
                if n - d < 0:
                    continue
                fall = math.perm(n, d)
                out[d] += c * fall * s ** (n - d)
        inside = 0.0 < (t - self.t0_s) < T
        return tuple(
            [self.start_rad + h * out[0]]
            + [h * out[d] / T**d if inside else 0.0 for d in range(1, 5)]
        )

    def settings(self):
        return {"kind": "minimum-snap", **vars(self)}


def from_spec(spec):
    """A trajectory from a short text spec, e.g. ``cosine:0.5:3.14159`` or ``constant:0.2``."""
    kind, *args = spec.split(":")
    kinds = {
        "cosine": Cosine,
        "constant": Constant,
        "minimum-snap": MinimumSnap,
        "minsnap": MinimumSnap,
    }
    if kind not in kinds:
        raise ParameterError(f"unknown trajectory kind {kind!r} (cosine, constant, minimum-snap)")
    names = list(inspect.signature(kinds[kind]).parameters)
    if len(args) > len(names):
        raise ParameterError(
            f"bad trajectory spec {spec!r}: {kind} takes at most {len(names)} "
            f"values ({':'.join(names)})"
        )
    values = []
    for name, a in zip(names, args, strict=False):
        try:
            values.append(float(a))
        except ValueError:
            raise ParameterError(
                f"bad trajectory spec {spec!r}: {name} {a!r} is not a number"
            ) from None
    try:
        return kinds[kind](*values)
    except ParameterError as exc:
        raise ParameterError(f"bad trajectory spec {spec!r}: {exc}") from None
