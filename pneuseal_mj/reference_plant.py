"""An independent reference plant: the paper's equations in plain Python, read from the MJCF text.

It shares nothing with the path MuJoCo runs (``gas.py``, ``friction.py``, ``disturbance.py``,
``schema.py``, ``params.py``, ``mjcf.py`` and ``callback.py``): it reads the ``<custom>``
parameters (with its own slot numbers, not the schema's) and the bodies' masses, inertias and
centres of mass from the MJCF text itself (``xml.etree``), writes the forces in its own way, and
integrates them with its own RK4. A wrong gas law, ambient term, friction sign,
disturbance phase or parameter slot on either side therefore shows up as a difference between
the two plants (``tests/test_reference_plant.py``).

Physics (paper Section 2), per unit, SI units. Chamber volumes, with C the volume the three vane
chambers of a circuit sweep per radian (vane thickness delta, radii r_in < r_out):

    C = 3 delta (r_out^2 - r_in^2) / 2,   V1 = V10 - A1 x + C theta,   V2 = V20 + A2 x - C theta

Gas in each sealed circuit, polytropic with exponent n (n = 1, isothermal, the paper's Boyle law
P V = m R T, unless a 13th gas value gives n):

    P_i = P_i0 (V_i0 / V_i)^n,   P_i0 = m_i R T / V_i0

Generalised forces by virtual work: the outside of every chamber wall is at ambient pressure, so
a coordinate q feels sum_i (P_i - P_atm) dV_i/dq. Friction -(c_v v + c_c sgn v) on each joint,
disturbances a sin(omega t + phi), the motor force (gear x command) on the piston, gravity on
the link (and on the piston if its slide is not horizontal).

Supported models: each unit's slide and hinge joints sit on bodies directly under a chain of
jointless bodies, with explicit ``<inertial>`` elements, no body or inertial rotation, no child
bodies, no joint damping/stiffness/armature/friction loss/limits and unclamped actuators;
anything else raises ``ParameterError`` (use the MuJoCo plant).
"""

import math
import os
import xml.etree.ElementTree as ET

import numpy as np

from .errors import ChamberCollapseError, DivergenceError, ParameterError
from .observation import Observation

PREFIX = "pneuseal:"
GAS_VALUES = 12  # A1 A2 V10 V20 m1 m2 R T delta r_out r_in P_atm [, n]
FRICTION_VALUES = 4  # hinge viscous, hinge Coulomb, piston viscous, piston Coulomb
DISTURBANCE_VALUES = 6  # hinge a omega phi, piston a omega phi
_ROTATIONS = ("quat", "euler", "axisangle", "xyaxes", "zaxis")
_JOINT_PHYSICS = ("damping", "stiffness", "armature", "frictionloss", "range", "springref")


def _floats(text, what):
    try:
        return [float(v) for v in (text or "").split()]
    except ValueError:
        raise ParameterError(f"{what}: not a list of numbers: {text!r}") from None


def _numeric(el, what):
    vals = _floats(el.get("data"), what)
    size = el.get("size")
    if size is not None and int(size) > len(vals):
        vals += [0.0] * (int(size) - len(vals))  # MJCF pads a sized numeric with zeros
    return vals


def _vec(el, attr, default):
    v = el.get(attr)
    return np.array(_floats(v, attr) if v is not None else default, float)


class _Mjcf:
    """The few facts of an MJCF document the reference plant needs, read from its text."""

    def __init__(self, source):
        text = source
        self.where = "<mjcf text>"
        if "<" not in source:
            if not os.path.isfile(source):
                raise ParameterError(f"reference plant: model file not found: {source}")
            with open(source) as f:
                text = f.read()
            self.where = source
        try:
            self.root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ParameterError(f"{self.where}: malformed XML: {exc}") from None
        if self.root.find(".//include") is not None:
            raise ParameterError(f"{self.where}: <include> is not supported by the reference plant")
        self.parent = {c: p for p in self.root.iter() for c in p}
        for d in self.root.iter("default"):
            for j in d.iter("joint"):
                if any(j.get(a) for a in _JOINT_PHYSICS):
                    raise ParameterError(
                        f"{self.where}: joint defaults with physics the reference plant "
                        "does not model"
                    )
        comp = self.root.find("compiler")
        if comp is not None and comp.get("inertiafromgeom") == "true":
            raise ParameterError(f"{self.where}: inertiafromgeom='true' is not supported")
        opt = self.root.find("option")
        self.timestep = float(opt.get("timestep", 0.002)) if opt is not None else 0.002
        self.gravity = (
            _vec(opt, "gravity", [0, 0, -9.81]) if opt is not None else np.array([0, 0, -9.81])
        )
        flag = opt.find("flag") if opt is not None else None
        if flag is not None and flag.get("gravity") == "disable":
            self.gravity = np.zeros(3)

    def custom(self):
        """[(unit name, slide, hinge, gas, friction, disturbance)] in declaration order."""
        texts, numerics = [], {}
        for c in self.root.iter("custom"):
            for el in c:
                name = el.get("name", "")
                if not name.startswith(PREFIX):
                    continue
                if el.tag == "text" and ":" not in name[len(PREFIX) :]:
                    texts.append((name[len(PREFIX) :], el.get("data", "")))
                elif el.tag == "numeric":
                    numerics[name] = _numeric(el, name)
        units = []
        for unit, data in texts:
            pairs = dict(tok.split("=", 1) for tok in data.split() if "=" in tok)
            if "slide" not in pairs or "hinge" not in pairs:
                raise ParameterError(
                    f"{PREFIX}{unit}: expected 'slide=<joint> hinge=<joint>', got {data!r}"
                )
            groups = []
            for group, counts in (
                ("gas", (GAS_VALUES, GAS_VALUES + 1)),
                ("friction", (FRICTION_VALUES,)),
                ("disturbance", (DISTURBANCE_VALUES,)),
            ):
                key = f"{PREFIX}{unit}:{group}"
                if key not in numerics:
                    raise ParameterError(f'{self.where}: missing <numeric name="{key}">')
                if len(numerics[key]) not in counts:
                    raise ParameterError(
                        f"{key}: {len(numerics[key])} values, expected "
                        f"{' or '.join(map(str, counts))}"
                    )
                groups.append(numerics[key])
            units.append((unit, pairs["slide"], pairs["hinge"], *groups))
        if not units:
            raise ParameterError(f"{self.where}: no pneumatic unit declared")
        return units

    def joint(self, name, kind):
        """(body element, joint element) of the named joint, checked to be modelled here."""
        found = [j for j in self.root.iter("joint") if j.get("name") == name]
        if len(found) != 1:
            raise ParameterError(f"{self.where}: no single joint named {name!r}")
        j = found[0]
        if j.get("type", "hinge") != kind:
            raise ParameterError(f"{self.where}: joint {name!r} must be a {kind} joint")
        if j.get("class") or any(j.get(a) not in (None, "0", "0 0") for a in _JOINT_PHYSICS):
            raise ParameterError(
                f"{self.where}: joint {name!r} has a class or damping/stiffness/"
                "armature/friction loss/limits the reference plant does not model"
            )
        body = self.parent[j]
        if len(body.findall("joint")) + len(body.findall("freejoint")) != 1:
            raise ParameterError(f"{self.where}: body of joint {name!r} has more than one joint")
        for b in body.iter("body"):
            if b is not body and (b.find("joint") is not None or b.find("freejoint") is not None):
                raise ParameterError(
                    f"{self.where}: joint {name!r} carries jointed bodies: the model "
                    "couples its joints (use the MuJoCo plant)"
                )
        if body.find("body") is not None:
            raise ParameterError(
                f"{self.where}: body of joint {name!r} has child bodies (not supported)"
            )
        up = body
        while up is not None and up.tag == "body":
            if any(up.get(a) for a in _ROTATIONS):
                raise ParameterError(
                    f"{self.where}: rotated bodies are not supported ({up.get('name')!r})"
                )
            if up is not body and (
                up.find("joint") is not None or up.find("freejoint") is not None
            ):
                raise ParameterError(
                    f"{self.where}: joint {name!r} sits on a jointed body: the model "
                    "couples its joints (use the MuJoCo plant)"
                )
            up = self.parent.get(up)
        return body, j

    def inertial(self, body, name):
        """(mass [kg], COM in the body frame [m], inertia tensor about the COM [kg m^2])."""
        el = body.find("inertial")
        if el is None or any(el.get(a) for a in _ROTATIONS):
            raise ParameterError(
                f"{self.where}: body of joint {name!r} needs an unrotated <inertial>"
            )
        mass = float(el.get("mass"))
        if el.get("fullinertia"):
            xx, yy, zz, xy, xz, yz = _floats(el.get("fullinertia"), "fullinertia")
            J = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        else:
            J = np.diag(_vec(el, "diaginertia", [0, 0, 0]))
        return mass, _vec(el, "pos", [0, 0, 0]), J

    def gear(self, slide):
        acts = [a for sec in self.root.iter("actuator") for a in sec if a.get("joint") == slide]
        if len(acts) != 1:
            raise ParameterError(
                f"{self.where}: expected one actuator on joint {slide!r}, found {len(acts)}"
            )
        a = acts[0]
        if a.tag not in ("motor", "general") or any(
            a.get(k) for k in ("gainprm", "biasprm", "dyntype", "gaintype", "biastype")
        ):
            raise ParameterError(f"{self.where}: actuator on {slide!r} is not a plain motor")
        for rng, lim in (("ctrlrange", "ctrllimited"), ("forcerange", "forcelimited")):
            if a.get(rng) and a.get(lim) != "false":
                raise ParameterError(
                    f"{self.where}: clamped actuator on {slide!r} is not supported"
                )
        return _floats(a.get("gear", "1"), "gear")[0]


# The per-unit constants in the order ``_unit_accelerations`` unpacks them.
_CONSTANTS = (
    "A1", "A2", "V10", "V20", "P10", "P20", "n", "C", "Patm",
    "cv_h", "cc_h", "cv_p", "cc_p", "a_h", "w_h", "ph_h", "a_p", "w_p", "ph_p",
    "B", "I", "g_cos", "g_sin", "f_slide", "gear",
)  # fmt: skip


def _per_unit(values, n):
    values = np.broadcast_to(np.asarray(values, dtype=float), (n,))
    return [float(v) for v in values]


def _sign(v):
    return 1.0 if v > 0 else -1.0 if v < 0 else 0.0


def _unit_gas(c, x, th):
    """(absolute pressures P1, P2 [Pa], volumes V1, V2 [m^3]) of one unit with
    constants ``c`` at piston position x [m] and hinge angle th [rad]; ``None`` pressures when a
    chamber has no volume left."""
    A1, A2, V10, V20, P10, P20, n, C = c[:8]
    V1 = V10 - A1 * x + C * th
    V2 = V20 + A2 * x - C * th
    if V1 <= 0 or V2 <= 0:
        return None, None, V1, V2
    return P10 * (V10 / V1) ** n, P20 * (V20 / V2) ** n, V1, V2


def _unit_accelerations(c, t, x, th, xd, thd, force_n):
    """(x_ddot [m/s^2], theta_ddot [rad/s^2], V1 [m^3], V2 [m^3]) of one unit with constants
    ``c`` (``_CONSTANTS``) at time t [s], state (x, theta, x_dot, theta_dot) and motor command
    ``force_n`` [N]. The volumes come back for the collapse check (``None`` accelerations when
    a chamber has no volume left)."""
    A1, A2, C = c[0], c[1], c[7]
    (cv_h, cc_h, cv_p, cc_p, a_h, w_h, ph_h, a_p, w_p, ph_p,
     mass, inertia, g_cos, g_sin, f_slide, gear) = c[9:]  # fmt: skip
    P1, P2, V1, V2 = _unit_gas(c, x, th)
    if P1 is None:
        return None, None, V1, V2
    g1, g2 = P1 - c[8], P2 - c[8]
    f_piston = (
        -g1 * A1
        + g2 * A2
        - cv_p * xd
        - cc_p * _sign(xd)
        + a_p * math.sin(w_p * t + ph_p)
        + gear * force_n
        + f_slide
    )
    t_hinge = (
        (g1 - g2) * C
        - cv_h * thd
        - cc_h * _sign(thd)
        + a_h * math.sin(w_h * t + ph_h)
        + g_cos * math.cos(th)
        + g_sin * math.sin(th)
    )
    return f_piston / mass, t_hinge / inertia, V1, V2


class ReferencePlant:
    """The pneumatic SEA units of an MJCF model (path or XML text), integrated by its own RK4
    on Python floats.

    Same interface as ``plants.MuJoCoPlant``. Friction and disturbances are evaluated at every
    RK4 stage, as MuJoCo evaluates the passive callback.
    """

    def __init__(self, mjcf, friction=True, disturbance=True, initial_theta=None, initial_x=None):
        if friction not in (True, False, "viscous"):
            raise ParameterError(f"friction must be True, False or 'viscous', got {friction!r}")
        doc = _Mjcf(str(mjcf))
        units = doc.custom()
        n = len(units)
        self.unit_names = [u[0] for u in units]
        self.physics_dt = doc.timestep
        if not self.physics_dt > 0:
            raise ParameterError(f"physics timestep must be > 0, got {self.physics_dt}")
        cols = {k: np.zeros(n) for k in _CONSTANTS}
        for i, (name, slide, hinge, g, fr, di) in enumerate(units):
            A1, A2, V10, V20, m1, m2, R, T, delta, r_out, r_in, Patm = g[:12]
            n_poly = g[12] if len(g) == 13 else 1.0
            if (
                min(A1, A2, V10, V20, m1, m2, R, T, delta, r_out, r_in, n_poly) <= 0
                or r_in >= r_out
            ):
                raise ParameterError(f"{PREFIX}{name}:gas: non-physical values {g}")
            c = cols
            c["A1"][i], c["A2"][i], c["V10"][i], c["V20"][i], c["Patm"][i] = A1, A2, V10, V20, Patm
            c["P10"][i], c["P20"][i] = m1 * R * T / V10, m2 * R * T / V20
            c["n"][i] = n_poly
            c["C"][i] = 3.0 * delta * (r_out**2 - r_in**2) / 2.0
            if friction:
                c["cv_h"][i], c["cv_p"][i] = fr[0], fr[2]
                if friction is True:
                    c["cc_h"][i], c["cc_p"][i] = fr[1], fr[3]
            if disturbance:
                c["a_h"][i], c["w_h"][i], c["ph_h"][i] = di[:3]
                c["a_p"][i], c["w_p"][i], c["ph_p"][i] = di[3:]
            sbody, sj = doc.joint(slide, "slide")
            hbody, hj = doc.joint(hinge, "hinge")
            ms, _, _ = doc.inertial(sbody, slide)
            s_axis = _vec(sj, "axis", [0, 0, 1])
            s_axis = s_axis / np.linalg.norm(s_axis)
            c["B"][i] = ms
            c["f_slide"][i] = ms * float(doc.gravity @ s_axis)
            mh, com, J = doc.inertial(hbody, hinge)
            a = _vec(hj, "axis", [0, 0, 1])
            a = a / np.linalg.norm(a)
            r = com - _vec(hj, "pos", [0, 0, 0])
            r_perp = r - (r @ a) * a
            c["I"][i] = a @ J @ a + mh * (r_perp @ r_perp)
            # gravity torque about the axis with the COM arm rotated by theta (Rodrigues):
            # a . (R(theta) r x m g)
            #     = cos(theta) a.(r_perp x m g) + sin(theta) a.((a x r_perp) x m g)
            G = mh * doc.gravity
            c["g_cos"][i] = a @ np.cross(r_perp, G)
            c["g_sin"][i] = a @ np.cross(np.cross(a, r_perp), G)
            c["gear"][i] = doc.gear(slide)
        self.p = cols
        # The integrator works per unit on Python floats: a step is a few dozen operations on
        # one value per unit, where numpy's per-call cost would be many times the arithmetic.
        self._units = [tuple(float(cols[k][i]) for k in _CONSTANTS) for i in range(n)]
        self._x = [0.0] * n if initial_x is None else _per_unit(initial_x, n)
        self._th = [0.0] * n if initial_theta is None else _per_unit(initial_theta, n)
        self._xd, self._thd = [0.0] * n, [0.0] * n
        self.time = 0.0
        self.command = [0.0] * n

    @classmethod
    def from_model(cls, pmodel, **kwargs):
        """The reference twin of a loaded ``PneumaticModel``: it re-reads the model's MJCF file."""
        if not os.path.isfile(pmodel.source):
            raise ParameterError(
                f"{pmodel.source}: the reference plant reads an MJCF file; this model "
                "was built in memory (use the MuJoCo plant, or save it first)"
            )
        return cls(pmodel.source, **kwargs)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    # --- the paper's equations ------------------------------------------------------------
    def _gas(self, x, theta):
        return [
            _unit_gas(c, float(xi), float(ti))
            for c, xi, ti in zip(self._units, x, theta, strict=True)
        ]

    def pressures(self, x, theta):
        """Absolute chamber pressures (P1, P2) [Pa], arrays of one value per unit, at piston
        positions x [m] and hinge angles theta [rad] (one per unit)."""
        g = self._gas(x, theta)
        return np.array([v[0] for v in g]), np.array([v[1] for v in g])

    def gas_forces(self, x, theta):
        """(piston force [N], hinge torque [N m]) of the air per unit, by virtual work of the
        gauge pressures (as ``_unit_accelerations`` applies them)."""
        P1, P2 = self.pressures(x, theta)
        p = self.p
        g1, g2 = P1 - p["Patm"], P2 - p["Patm"]
        return -g1 * p["A1"] + g2 * p["A2"], (g1 - g2) * p["C"]

    def _accelerations(self, t, x, th, xd, thd):
        """Per unit (x_ddot, theta_ddot) at time t for the states given (lists, one float per
        unit), with the held command; raises ChamberCollapseError on a chamber without volume."""
        out = []
        for i, (c, f) in enumerate(zip(self._units, self.command, strict=True)):
            xdd, thdd, V1, V2 = _unit_accelerations(c, t, x[i], th[i], xd[i], thd[i], f)
            if xdd is None:
                chamber, volume = (1, V1) if V1 <= 0 else (2, V2)
                raise ChamberCollapseError(self.unit_names[i], chamber, t, x[i], volume)
            out.append((xdd, thdd))
        return out

    # --- plant interface ------------------------------------------------------------------
    def observe_values(self):
        """The true state at ``time``: five lists (theta, theta_dot, theta_ddot, x, x_dot) of
        one float per unit."""
        acc = self._accelerations(self.time, self._x, self._th, self._xd, self._thd)
        return list(self._th), list(self._thd), [a for _, a in acc], list(self._x), list(self._xd)

    def observe(self):
        return Observation(*(np.array(v, dtype=float) for v in self.observe_values()))

    def set_command(self, force_n):
        self.command = _per_unit(force_n, len(self._units))

    def advance(self, nsteps):
        h = self.physics_dt
        h2, h6 = h / 2, h / 6
        acc = self._accelerations
        x, th, xd, thd = self._x, self._th, self._xd, self._thd
        units = range(len(x))
        for _ in range(nsteps):
            t = self.time
            a1 = acc(t, x, th, xd, thd)
            x2 = [x[i] + h2 * xd[i] for i in units]
            th2 = [th[i] + h2 * thd[i] for i in units]
            xd2 = [xd[i] + h2 * a1[i][0] for i in units]
            thd2 = [thd[i] + h2 * a1[i][1] for i in units]
            a2 = acc(t + h2, x2, th2, xd2, thd2)
            x3 = [x[i] + h2 * xd2[i] for i in units]
            th3 = [th[i] + h2 * thd2[i] for i in units]
            xd3 = [xd[i] + h2 * a2[i][0] for i in units]
            thd3 = [thd[i] + h2 * a2[i][1] for i in units]
            a3 = acc(t + h2, x3, th3, xd3, thd3)
            x4 = [x[i] + h * xd3[i] for i in units]
            th4 = [th[i] + h * thd3[i] for i in units]
            xd4 = [xd[i] + h * a3[i][0] for i in units]
            thd4 = [thd[i] + h * a3[i][1] for i in units]
            a4 = acc(t + h, x4, th4, xd4, thd4)
            x = [x[i] + h6 * (xd[i] + 2 * xd2[i] + 2 * xd3[i] + xd4[i]) for i in units]
            th = [th[i] + h6 * (thd[i] + 2 * thd2[i] + 2 * thd3[i] + thd4[i]) for i in units]
            xd = [xd[i] + h6 * (a1[i][0] + 2 * a2[i][0] + 2 * a3[i][0] + a4[i][0]) for i in units]
            thd = [thd[i] + h6 * (a1[i][1] + 2 * a2[i][1] + 2 * a3[i][1] + a4[i][1]) for i in units]
            self._x, self._th, self._xd, self._thd = x, th, xd, thd
            self.time = t + h
        if not all(map(math.isfinite, (*x, *th, *xd, *thd))):
            raise DivergenceError(f"non-finite state at t = {self.time:.4f} s")
