"""An independent reference plant: the paper's equations in plain numpy, read from the MJCF text.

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


class ReferencePlant:
    """The pneumatic SEA units of an MJCF model (path or XML text), integrated by a numpy RK4.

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
        cols = {
            k: np.zeros(n)
            for k in (
                "A1",
                "A2",
                "V10",
                "V20",
                "P10",
                "P20",
                "n",
                "C",
                "Patm",
                "cv_h",
                "cc_h",
                "cv_p",
                "cc_p",
                "a_h",
                "w_h",
                "ph_h",
                "a_p",
                "w_p",
                "ph_p",
                "B",
                "I",
                "g_cos",
                "g_sin",
                "f_slide",
                "gear",
            )
        }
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
        self.state = np.zeros((4, n))  # rows: x, theta, x_dot, theta_dot
        if initial_x is not None:
            self.state[0] = initial_x
        if initial_theta is not None:
            self.state[1] = initial_theta
        self.time = 0.0
        self.command = np.zeros(n)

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
    def volumes(self, x, theta):
        p = self.p
        return p["V10"] - p["A1"] * x + p["C"] * theta, p["V20"] + p["A2"] * x - p["C"] * theta

    def pressures(self, x, theta):
        """Absolute chamber pressures (P1, P2) [Pa]."""
        V1, V2 = self.volumes(x, theta)
        p = self.p
        return p["P10"] * (p["V10"] / V1) ** p["n"], p["P20"] * (p["V20"] / V2) ** p["n"]

    def gas_forces(self, x, theta):
        """(piston force [N], hinge torque [N m]) of the air, by virtual work of gauge pressures."""
        P1, P2 = self.pressures(x, theta)
        p = self.p
        g1, g2 = P1 - p["Patm"], P2 - p["Patm"]
        # dV1/dx = -A1, dV2/dx = +A2; dV1/dtheta = +C, dV2/dtheta = -C
        return -g1 * p["A1"] + g2 * p["A2"], (g1 - g2) * p["C"]

    def accelerations(self, t, s):
        """(x_ddot [m/s^2], theta_ddot [rad/s^2]) at time t and state s, with the held command."""
        x, th, xd, thd = s
        V1, V2 = self.volumes(x, th)
        bad = (V1 <= 0) | (V2 <= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            chamber, volume = (1, V1[i]) if V1[i] <= 0 else (2, V2[i])
            raise ChamberCollapseError(self.unit_names[i], chamber, t, float(x[i]), float(volume))
        p = self.p
        F, tau = self.gas_forces(x, th)
        f_piston = (
            F
            - p["cv_p"] * xd
            - p["cc_p"] * np.sign(xd)
            + p["a_p"] * np.sin(p["w_p"] * t + p["ph_p"])
            + p["gear"] * self.command
            + p["f_slide"]
        )
        t_hinge = (
            tau
            - p["cv_h"] * thd
            - p["cc_h"] * np.sign(thd)
            + p["a_h"] * np.sin(p["w_h"] * t + p["ph_h"])
            + p["g_cos"] * np.cos(th)
            + p["g_sin"] * np.sin(th)
        )
        return f_piston / p["B"], t_hinge / p["I"]

    # --- plant interface ------------------------------------------------------------------
    def observe(self):
        x, th, xd, thd = self.state
        _, thdd = self.accelerations(self.time, self.state)
        return Observation(th.copy(), thd.copy(), thdd, x.copy(), xd.copy())

    def set_command(self, force_n):
        self.command = np.array(force_n, dtype=float)

    def _deriv(self, t, s):
        xdd, thdd = self.accelerations(t, s)
        return np.stack((s[2], s[3], xdd, thdd))

    def advance(self, nsteps):
        h = self.physics_dt
        for _ in range(nsteps):
            t, s = self.time, self.state
            k1 = self._deriv(t, s)
            k2 = self._deriv(t + h / 2, s + h / 2 * k1)
            k3 = self._deriv(t + h / 2, s + h / 2 * k2)
            k4 = self._deriv(t + h, s + h * k3)
            self.state = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.time = t + h
        if not np.isfinite(self.state).all():
            raise DivergenceError(f"non-finite state at t = {self.time:.4f} s")
