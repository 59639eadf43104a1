"""Fit pneumatic units and their controller to the hinges of any MJCF model (``pneuseal fit``).

One or several hinges are fitted together. From the joints' own dynamics in the model, with
every other joint held as its own actuators hold it (position servos sag under their loads;
their damping, armature, gravity and the inertial coupling are MuJoCo's), the fit chooses:

1. **Size** (``build.scaled`` factor s of Table 1's unit, per joint). The torque each joint
   needs along the references is MuJoCo's inverse dynamics with every fitted hinge on its own
   reference at once (``mj_inverse``: coupled inertia incl. armature, Coriolis, gravity, joint
   damping and springs) plus the unit's own hinge friction and the amplitude of its hinge
   disturbance. At size s, pressures at a given (x, theta) are those of Table 1 and the torque
   is s times Table 1's, so the torque reachable at theta without either chamber falling below
   ``volume_floor`` of its trapped volume is s tau_1(theta): s is the smallest factor (two
   significant digits, rounded up) for which that covers the demand times (1 +
   ``torque_margin``) at every sample of the references.
2. **Start.** The pistons' rest positions and the motor forces at the references' start: the
   static equilibrium there (``equilibrium.solve``). The recommendation assumes the run starts
   there (``runner.run(initial="equilibrium")``, ``pneuseal simulate --initial equilibrium``).
3. **Gains**, for every candidate controller (TDE, TDE with learning, any other given). The
   coupled sampled-data loop of all units (``linearize.closed_loop``: plant, sensors, one
   controller per unit) is assembled at operating points: static equilibria across each
   joint's range (the other fitted joints at either end of theirs), and the states along the
   references where the pistons also carry the dynamic load (``linearize.linearize_at``):
   beta = d theta''''/dF grows with chamber compression, so the points that matter are on the
   trajectory, not at rest. beta_bar (per joint) is the smallest for which every point stays
   stable with the units' input gains multiplied by ``gain_margin`` (all together) and the
   slowest mode decays at ``min_decay_rate_1_s`` or faster: first one scale on every joint's
   largest beta, then each joint lowered on its own; two significant digits, rounded up. tau_c
   is the candidate's default, else ``tau_c_candidates_s`` in turn.
   **Scheduled beta_bar** (``FitOptions.schedule``): each candidate that takes
   ``beta_bar_schedule`` (the TDE family) is also tried with beta_bar scheduled on its joint's
   measured angle, beta_bar(theta) = b g(theta): g is the model's own linearised beta along the
   joint's reference over ``schedule_points`` angles, divided by its peak (``schedule_shape``),
   and b the smallest peak meeting the same margins, searched as beta_bar is. Along the
   references the linear loop includes the schedule's slope term, with the motor force's rate
   there (``linearize.LinearPlant.u_rate``).
4. **Check.** A nonlinear run per candidate, all fitted joints together on their references
   from the equilibrium. The candidate whose run tracks best (smallest RMS over the joints of
   their RMS errors) is recommended and stored in the model (``pneuseal:U:controller`` holds
   ``controller=NAME beta_bar=... tau_c=...``, and ``beta_bar_schedule=ANGLE:BETA_BAR,...``
   for a schedule). A scheduled candidate competes only if it beats the same controller with a
   constant beta_bar both in the linear margins (largest spectral radius along the references)
   and in its check (``schedule_verdict``); the report gives both either way. The fit fails if
   no candidate completes.

Any condition that cannot be met raises ``FitError`` naming it and by how much.
"""

import csv
import io
import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from . import build, equilibrium, gas, runner
from .controllers.tunables import schedule_text
from .equilibrium import piston_for_torque
from .errors import FitError, ModelError, ParameterError, SimulationError
from .linearize import closed_loop, linearize_at
from .mjcf import PREFIX, controller_text, existing_units, read_text
from .model import PneumaticModel
from .params import UnitParams
from .simulation import Settings
from .trajectories import Cosine, from_spec

START = "equilibrium"  # the start the recommended settings assume
CANDIDATES = ("tde", "tde-learning")  # controllers every fit tries


MAX_CHECK_DURATION_S = 600.0  # [s]; the default check is 4 s


def csv_text(rows):
    """The report's CSV: one line per row dict, floats to 6 significant digits."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


@dataclass
class FitOptions:
    """The fit's stated margins and search limits (SI)."""

    volume_floor: float = 0.4  # min chamber volume / its trapped volume V_i0
    torque_margin: float = 0.25  # reach >= (1 + margin) x demand
    gain_margin: float = 1.5  # stable with the unit's input gain x gain_margin
    min_decay_rate_1_s: float = 2.0  # slowest closed-loop mode at least this fast [1/s]
    # TDE's default (the paper's 1/15 s) first
    tau_c_candidates_s: tuple = (runner.default("tde", "tau_c"), 1 / 30, 1 / 60, 1 / 10, 1 / 5)
    max_size_factor: float = 100.0
    min_size_factor: float = 0.1  # floor for joints that need (almost) no torque
    beta_bar_max: float = 1e5
    static_points: int = 9  # equilibria across the range
    reference_points: int = 40  # samples of the reference (a cosine's whole period, else the check)
    check_duration_s: float = 4.0  # nonlinear check on the reference
    control_period_s: float = Settings().control_period_s
    controllers: tuple = CANDIDATES  # candidate controllers the nonlinear check chooses from
    # also try each candidate that takes one with beta_bar scheduled on its joint's angle
    # (``schedule_shape``), kept only where it beats the constant gain, linear and nonlinear
    schedule: bool = True
    schedule_points: int = 13  # points of the schedule's table over the reference's span
    gamma_factors: tuple = (
        1.0,
        1 / 3,
        1 / 10,
    )  # learning factors tried, x the controller's default

    def validate(self):
        if not self.controllers:
            raise ParameterError("the fit needs at least one candidate controller")
        for name in ("schedule_points", "static_points", "reference_points"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 2):
                raise ParameterError(f"{name} must be an integer >= 2, got {v!r}")
        if not 0 < self.volume_floor < 1:
            raise ParameterError(f"volume_floor must be in (0, 1), got {self.volume_floor}")
        for name in ("torque_margin",):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ParameterError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.min_size_factor <= self.max_size_factor:
            raise ParameterError(
                f"need 0 < min_size_factor <= max_size_factor, got "
                f"{self.min_size_factor}, {self.max_size_factor}"
            )
        if not self.gain_margin >= 1:
            raise ParameterError(f"gain_margin must be >= 1, got {self.gain_margin}")
        if not self.min_decay_rate_1_s >= 0:
            raise ParameterError(f"min_decay_rate_1_s must be >= 0, got {self.min_decay_rate_1_s}")
        if not 0 < self.check_duration_s <= MAX_CHECK_DURATION_S:
            # the check samples the reference and simulates this long: bounded before allocating
            raise ParameterError(
                f"check duration must be > 0 and at most {MAX_CHECK_DURATION_S:g} s, "
                f"got {self.check_duration_s}"
            )
        return self


@dataclass
class OperatingPoint:
    kind: str  # "static" (equilibrium) or "reference" (dynamic load on the piston)
    t_s: float  # reference time (static: nan)
    theta_rad: float
    torque_nm: float  # torque the unit carries there [N m]
    x_m: float
    v1_ratio: float  # V1 / V10
    v2_ratio: float
    p1_pa: float
    p2_pa: float
    force_n: float  # motor force balancing the gas on the piston there [N]
    qpos: np.ndarray = field(repr=False, default=None)
    ctrl: np.ndarray = field(repr=False, default=None)
    beta: float = math.nan
    spectral_radius: float = math.nan
    slowest_rate_1_s: float = math.nan  # decay rate of the slowest closed-loop mode [1/s]
    gain_margin: float = math.nan  # largest factor on the unit's input gain keeping it stable


@dataclass
class FitResult:
    model_source: str
    joint: str
    unit: str
    range_rad: tuple
    reference: dict
    options: FitOptions
    size_factor: float
    size_needed: float  # before rounding
    size_where: str  # where the demand binds
    size_diagnosis: str  # what sets the size
    beta_bar: float
    tau_c_s: float
    piston_rest_m: float
    start_force_n: float
    start: str
    points: list
    check: dict
    notes: list
    start_theta_rad: float = 0.0
    spec: object = field(repr=False, default=None)
    controller: str = "tde"  # the recommended controller
    settings: dict = None  # its settings for this unit (beta_bar, tau_c, ...)
    arm: object = field(repr=False, default=None)  # the ArmFit this joint belongs to

    @property
    def controller_settings(self):
        return (
            dict(self.settings)
            if self.settings is not None
            else {"beta_bar": self.beta_bar, "tau_c": self.tau_c_s}
        )

    def beta_bar_at(self, theta):
        """The recommended beta_bar at hinge angle ``theta`` [rad]: its schedule's value, if any."""
        return beta_bar_at(self.controller_settings, theta)

    def rows(self):
        out = []
        for p in self.points:
            out.append(
                {
                    "kind": p.kind,
                    "t_s": p.t_s,
                    "theta_rad": p.theta_rad,
                    "torque_nm": p.torque_nm,
                    "x_m": p.x_m,
                    "v1_over_v10": p.v1_ratio,
                    "v2_over_v20": p.v2_ratio,
                    "p1_kpa": p.p1_pa / 1e3,
                    "p2_kpa": p.p2_pa / 1e3,
                    "motor_force_n": p.force_n,
                    "beta": p.beta,
                    "beta_over_beta_bar": p.beta / self.beta_bar_at(p.theta_rad),
                    "spectral_radius": p.spectral_radius,
                    "slowest_rate_1_s": p.slowest_rate_1_s,
                    "gain_margin_left": p.gain_margin / self.options.gain_margin,
                }
            )
        return out

    def to_csv(self):
        return csv_text(self.rows())

    def to_markdown(self, heading="#"):
        o = self.options
        worst = max(self.points, key=lambda p: p.beta)
        lo_gm = min(self.points, key=lambda p: p.gain_margin)
        tau_c = (
            f"**{self.tau_c_s:.4g} s** (1/{1 / self.tau_c_s:.3g})"
            if math.isfinite(self.tau_c_s)
            else "(the controller has none)"
        )
        lines = [
            f"{heading} Fit of unit `{self.unit}` on joint `{self.joint}` ({self.model_source})",
            "",
            f"Range {self.range_rad[0]:g} to {self.range_rad[1]:g} rad; "
            f"reference {self.reference}.",
            "",
            "| recommendation | value |",
            "|---|---|",
            f"| size factor (Table 1 = 1) | **{self.size_factor:g}** "
            f"(needed {self.size_needed:.3g}: {self.size_where}) |",
            f"| controller | **{self.controller}** "
            f"({mjcf_text(self.controller, self.controller_settings)}) |",
            f"| beta_bar | **{self.beta_bar:g}** |",
            f"| tau_c | {tau_c} |",
            f"| start | **{self.start}**: piston at {self.piston_rest_m:.4g} m, motor force "
            f"{self.start_force_n:.4g} N at theta = {self.start_theta_rad:.4g} rad |",
            "",
            self.size_diagnosis,
            "",
            f"Margins: chambers >= {o.volume_floor:.0%} of their trapped volume; reach >= "
            f"{1 + o.torque_margin:g} x demand; at every operating point the sampled loop (L = "
            f"{o.control_period_s * 1e3:g} ms) stays stable with the unit's input gain x "
            f"{o.gain_margin:g} and its slowest mode decays at >= {o.min_decay_rate_1_s:g} 1/s.",
            "",
            f"Largest beta {worst.beta:.4g} ({worst.kind}, theta = {worst.theta_rad:.3g} rad, "
            f"V1/V10 = {worst.v1_ratio:.2f}, V2/V20 = {worst.v2_ratio:.2f}): beta/beta_bar = "
            f"{worst.beta / self.beta_bar_at(worst.theta_rad):.3g}. Smallest gain margin left: "
            f"{lo_gm.gain_margin / o.gain_margin:.3g} x the required {o.gain_margin:g} "
            f"({lo_gm.kind}, theta = {lo_gm.theta_rad:.3g} rad).",
            "",
            f"Nonlinear check ({self.check['duration_s']:g} s on the reference from the "
            f"equilibrium, friction and disturbances on): {self.check['status']}; RMS error "
            f"{_fmt(self.check.get('rms_error_rad'))} rad after {self.check['settle_s']:g} s, "
            f"max |error| {_fmt(self.check.get('max_abs_error_rad'))} rad, smallest chamber "
            f"{_fmt(self.check.get('min_volume_ratio'))} of its volume, RMS |F_m| "
            f"{_fmt(self.check.get('rms_force_n'))} N. Linearised at the states it visited "
            f"(every 0.2 s): beta/beta_bar up to {_fmt(self.check.get('max_beta_over_beta_bar'))}, "
            f"spectral radius up to {_fmt(self.check.get('max_spectral_radius'))}.",
            "",
        ]
        for n in self.notes:
            lines.append(f"- {n}")
        if self.notes:
            lines.append("")
        rows = self.rows()
        keys = list(rows[0])
        lines.append("| " + " | ".join(keys) + " |")
        lines.append("|" + "---|" * len(keys))
        for r in rows:
            lines.append("| " + " | ".join(_fmt(r[k]) for k in keys) + " |")
        return "\n".join(lines) + "\n"


def beta_bar_at(settings, theta):
    """beta_bar of controller ``settings`` at hinge angle ``theta`` [rad]: the value of its
    ``beta_bar_schedule`` there (linear, held beyond the ends), else its constant beta_bar."""
    table = settings.get("beta_bar_schedule")
    if table is None:
        return settings.get("beta_bar", math.nan)
    angles, values = zip(*table, strict=True)
    return float(np.interp(theta, angles, values))


def mjcf_text(name, settings):
    """The controller text a unit stores for controller ``name`` with ``settings``."""
    return controller_text({"controller": name, **settings})


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def _round_up(value, digits=2):
    """``value`` rounded up to ``digits`` significant digits (9.12 -> 9.2, 263.1 -> 270)."""
    if value <= 0:
        return value
    e = math.floor(math.log10(value)) - digits + 1
    q = 10.0**e
    return math.ceil(value / q - 1e-9) * q


# --- loading and preparing the model ----------------------------------------------------------


def load_spec(path):
    """``MjSpec`` of an MJCF file; a missing or malformed file is a one-line ``ModelError``."""
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        spec.copy().compile()
    except (ValueError, OSError) as exc:
        text = str(exc).strip()
        first = " ".join(text.split())[:200] if text else "unknown error"
        raise ModelError(f"{path}: the model does not load: {first}") from None
    return spec


def prepare(spec, joint, name):
    """Paper options on, any unit or actuator already on ``joint`` removed, keyframes dropped.

    Returns the notes saying what was changed.
    """
    j = spec.joint(joint)
    if j is None:
        raise ModelError(f"no joint named {joint!r} in the model")
    if j.type != mujoco.mjtJoint.mjJNT_HINGE:
        raise ModelError(f"joint {joint!r} is a {j.type.name[6:].lower()} joint, not a hinge")
    notes = []
    for unit, hinge in existing_units(spec).items():
        if hinge == joint:
            build.remove_pneumatic_unit(spec, unit)
            notes.append(f"replaced the model's unit {unit!r} on {joint}")
    for a in list(spec.actuators):
        if a.trntype == mujoco.mjtTrn.mjTRN_JOINT and a.target == joint:
            notes.append(
                f"removed actuator {a.name or '(unnamed)'!r} on {joint}: the unit drives it"
            )
            spec.delete(a)
    if len(spec.keys):
        notes.append(f"dropped {len(spec.keys)} keyframe(s): their sizes no longer match")
        for k in list(spec.keys):
            spec.delete(k)
    build.use_paper_options(spec)
    return notes


def joint_range(m, joint, given=None):
    """The fit range [rad]: ``given`` (checked against the joint's limits) or the limits."""
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
    limited = bool(m.jnt_limited[jid])
    lim = tuple(float(v) for v in m.jnt_range[jid]) if limited else None
    if given is None:
        if not limited:
            raise ParameterError(f"joint {joint!r} has no limits: give the range (--range LO HI)")
        return lim
    lo, hi = (float(v) for v in given)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ParameterError(f"range {lo:g} to {hi:g} rad: need finite LO < HI")
    if limited and (lo < lim[0] - 1e-12 or hi > lim[1] + 1e-12):
        raise ParameterError(
            f"range {lo:g} to {hi:g} rad is outside joint {joint!r}'s limits "
            f"{lim[0]:g} to {lim[1]:g} rad"
        )
    return lo, hi


def unit_name_for(joint):
    """A unit name derived from its hinge: ``elbow_joint`` -> ``elbow`` (':' and spaces -> '_')."""
    base = (
        joint[: -len("_joint")]
        if joint.endswith("_joint") and len(joint) > len("_joint")
        else joint
    )
    return "".join("_" if c == ":" or c.isspace() else c for c in base)


def with_units(spec, joints, names, sizes, controller_defaults=None):
    """(a copy of ``spec`` with a unit of size ``sizes[k]`` on each hinge ``joints[k]``, named
    ``names[k]``, with ``controller_defaults[k]``; its compiled ``PneumaticModel``)."""
    s = spec.copy()
    for k, (joint, name, size) in enumerate(zip(joints, names, sizes, strict=False)):
        build.add_pneumatic_unit(
            s,
            joint,
            name,
            build.scaled(UnitParams(), size),
            controller_defaults=controller_defaults[k] if controller_defaults else None,
        )
    return s, PneumaticModel(s.compile(), source="<fit>")


def with_unit(spec, joint, name, size, controller_defaults=None):
    """``with_units`` for one hinge."""
    return with_units(spec, [joint], [name], [size], [controller_defaults])


# --- torque demand and reach --------------------------------------------------------------------


def _sample_times(refs, opts):
    """Reference sample times: one whole period of the slowest cosine (whatever the check's
    length), else the check's span."""
    refs = refs if isinstance(refs, (list, tuple)) else [refs]
    spans = [
        2 * math.pi / r.omega_rad_s
        if isinstance(r, Cosine) and r.omega_rad_s > 0
        else opts.check_duration_s
        for r in refs
    ]
    return np.linspace(0.0, max(spans), opts.reference_points, endpoint=False)


def _rest_angles(pmodel):
    """Hinge angles at which the units are held when not on a reference (their qpos0)."""
    return np.array([pmodel.model.qpos0[u.hinge_qpos] for u in pmodel.units])


def demands(pmodel, indices, theta, theta_dot, theta_ddot, qpos):
    """Torques [N m] units ``indices`` must put on their hinges, each hinge at ``theta[k]`` with
    ``theta_dot[k]``, ``theta_ddot[k]`` at once (coupled inertia, Coriolis, gravity:
    ``mj_inverse``), every other joint held still (qacc = 0) at ``qpos``, plus each unit's hinge
    friction. Gas forces excluded."""
    m = pmodel.model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qvel[:] = 0.0
    d.qacc[:] = 0.0
    for k, i in enumerate(indices):
        u = pmodel.units[i]
        d.qpos[u.hinge_qpos] = theta[k]
        d.qvel[u.hinge_dof] = theta_dot[k]
        d.qacc[u.hinge_dof] = theta_ddot[k]
    mujoco.mj_inverse(m, d)  # no pneumatic callback is active here: qfrc_passive has no gas
    out = []
    for k, i in enumerate(indices):
        u = pmodel.units[i]
        p = u.params
        out.append(
            float(
                d.qfrc_inverse[u.hinge_dof]
                + p.hinge_viscous_nms_per_rad * theta_dot[k]
                + p.hinge_coulomb_nm * np.sign(theta_dot[k])
            )
        )
    return np.array(out)


def demand(pmodel, index, theta, theta_dot, theta_ddot, qpos):
    """``demands`` of one unit, the other joints held still."""
    return float(demands(pmodel, [index], [theta], [theta_dot], [theta_ddot], qpos)[0])


def breakdown(pmodel, indices, k, theta, theta_dot, theta_ddot, qpos, disturbance):
    """Unit ``indices[k]``'s demand split into its static, velocity (damping, friction, Coriolis)
    and inertial parts [N m], plus D1: (text, {part: torque}). ``theta`` etc.: every fitted
    hinge's, as ``demands`` takes them."""
    zero = np.zeros(len(indices))
    static = demands(pmodel, indices, theta, zero, zero, qpos)[k]
    moving = demands(pmodel, indices, theta, theta_dot, zero, qpos)[k]
    total = demands(pmodel, indices, theta, theta_dot, theta_ddot, qpos)[k]
    parts = {
        "static": static,
        "velocity (damping, friction)": moving - static,
        "inertial": total - moving,
        "disturbance D1": disturbance,
    }
    return ", ".join(f"{key} {v:+.3g}" for key, v in parts.items()) + " N m", parts


def _diagnosis(pmodel, index, parts, total, theta_dot):
    """One sentence naming what sets the size (the largest part of the binding demand)."""
    name, value = max(parts.items(), key=lambda kv: abs(kv[1]))
    share = abs(value) / max(abs(total), 1e-300)
    text = f"The size is set by the {name} torque: {value:+.3g} of {total:+.3g} N m ({share:.0%})"
    if name.startswith("velocity"):
        m = pmodel.model
        b = m.dof_damping[pmodel.units[index].hinge_dof]
        text += (
            f"; the joint's own damping is {b:.3g} N m s/rad, at {abs(theta_dot):.3g} rad/s. "
            "A slower reference, or a model without that damping (a gearbox's, not an "
            "exoskeleton's), needs a smaller unit"
        )
    elif name == "inertial":
        text += "; a slower reference needs a smaller unit"
    return text + "."


def stroke(params, theta, floor):
    """(x_lo, x_hi) [m]: piston positions keeping both chambers >= floor of their volumes."""
    A1, A2, V10, V20, _, _, C = params.geometry()
    return ((C * theta - (1 - floor) * V20) / A2, ((1 - floor) * V10 + C * theta) / A1)


def gas_torque(params, x, theta):
    g = params.geometry()
    return float(gas.coupling(x, theta, *g, params.ambient_pressure_pa)[1])


# --- linear analysis ------------------------------------------------------------------------------


def gain_settings(name, beta_bar, tau_c, gamma=None, shape=None):
    """The keyword settings of controller ``name`` the fit tunes: beta_bar, tau_c and the
    learning factor gamma, those it takes; with ``shape`` ((angles, g), g's peak 1) also
    ``beta_bar_schedule``, beta_bar x g(theta) (beta_bar is then the table's peak)."""
    accepted = runner.controller_parameters(name)
    out = {}
    for key, value in (("beta_bar", beta_bar), ("tau_c", tau_c), ("gamma", gamma)):
        if key in accepted and value is not None and math.isfinite(value):
            out[key] = float(value)
    if shape is not None and "beta_bar" in out:
        # four significant digits: a readable model text; the margins are checked on these
        out["beta_bar_schedule"] = tuple(
            (float(f"{a:.6g}"), float(f"{out['beta_bar'] * g:.4g}"))
            for a, g in zip(*shape, strict=True)
        )
    return out


def schedule_shape(points, n_points):
    """(angles, g): a unit's linearised beta along its reference over ``n_points`` angles
    spanning it, divided by its largest value; None when the reference does not move.

    The reference is cut where its angle turns (a cosine: the way up, the way down); each run
    is interpolated onto the angles it covers and the runs are averaged, so each direction of
    motion (whose dynamic load differs) counts once. ``points``: the unit's ``OperatingPoint``s.
    """
    ref = sorted((p for p in points if p.kind == "reference"), key=lambda p: p.t_s)
    th = np.array([p.theta_rad for p in ref])
    be = np.array([p.beta for p in ref])
    if len(th) < 2 or not th.max() - th.min() > 1e-9 or not np.all(np.isfinite(be)):
        return None
    grid = np.linspace(th.min(), th.max(), n_points)
    turns = [
        0,
        *(i for i in range(1, len(th) - 1) if (th[i] - th[i - 1]) * (th[i + 1] - th[i]) < 0),
        len(th) - 1,
    ]
    total, count = np.zeros(n_points), np.zeros(n_points)
    for a, b in zip(turns, turns[1:], strict=False):
        t, v = th[a : b + 1], be[a : b + 1]
        order = np.argsort(t)
        t, v = t[order], v[order]
        inside = (grid >= t[0] - 1e-12) & (grid <= t[-1] + 1e-12)
        total[inside] += np.interp(grid[inside], t, v)
        count[inside] += 1
    prof = total / np.maximum(count, 1)
    if not prof.max() > 0 or np.any(count == 0) or np.any(prof <= 0):
        return None
    return grid, prof / prof.max()


def _tunings(name, opts):
    """(tau_c, gamma) pairs tried in turn for controller ``name`` (None: it takes no such setting):
    its default tau_c, then ``tau_c_candidates_s``; for each, its default gamma times
    ``gamma_factors`` (more learning first)."""
    accepted = runner.controller_parameters(name)
    tcs = [None]
    if "tau_c" in accepted:
        tcs = [runner.default(name, "tau_c")]
        tcs += [v for v in opts.tau_c_candidates_s if v not in tcs]
    gammas = [None]
    if "gamma" in accepted:
        g0 = runner.default(name, "gamma")
        gammas = list(dict.fromkeys(g0 * f for f in opts.gamma_factors))
    return [(tc, g) for tc in tcs for g in gammas]


def loop_controllers(pmodel, indices, name, settings, dt):
    """One controller per unit: controller ``name`` with ``settings[k]`` on unit ``indices[k]``,
    every other unit the controller its model text recommends (else TDE) with its settings."""
    out = []
    for i, u in enumerate(pmodel.units):
        if i in indices:
            out.append(runner.make_controller(name, dt, settings[indices.index(i)]))
        else:
            other = u.controller_name or "tde"
            out.append(runner.make_controller(other, dt, runner.with_model_defaults(u, other, {})))
    return out


def _scaled_input(plant, columns, k):
    B = plant.B.copy()
    B[:, columns] *= k
    return replace(plant, B=B)


def _rho(plant, cs, dt, columns=(), k=1.0):
    p = plant if k == 1.0 else _scaled_input(plant, list(columns), k)
    return closed_loop(p, cs, dt).spectral_radius


def _scalings(indices):
    """The input-gain uncertainty checked: every fitted unit's input gain times the margin at once.

    Scaling one unit's alone was checked too at first; it never bound (arm2, the Panda's three
    hinges): with beta = M^-1 (a positive diagonal), diag(k, 1) beta has its eigenvalues between
    those of beta and k beta (Ostrowski), so the joint scaling is the stricter one for the TDE
    recursion; the linearised beta is that product only approximately."""
    return [list(indices)]


def _gain_margin(plant, cs, dt, indices, hi=16.0):
    """Largest factor k in [1, hi] on the units' input gains (all at once) keeping
    the loop stable (1 % steps)."""
    if _rho(plant, cs, dt) >= 1:
        return 0.0
    out = hi
    for cols in _scalings(indices):
        if _rho(plant, cs, dt, cols, hi) < 1:
            continue
        lo, top = 1.0, hi
        while top / lo > 1.01:
            mid = math.sqrt(lo * top)
            if _rho(plant, cs, dt, cols, mid) < 1:
                lo = mid
            else:
                top = mid
        out = min(out, lo)
    return out


def _choose_beta_bar(plants, pmodel, indices, name, tau_c, opts, gamma=None, shapes=None):
    """Smallest beta_bar per fitted unit meeting, at every operating point: the slowest
    closed-loop mode decays at ``min_decay_rate_1_s`` or faster, and the loop stays stable with
    the units' input gains times ``gain_margin`` (all at once).

    These hold on a window of beta_bar only (too small: the TDE recursion diverges once beta /
    beta_bar exceeds about 2; too large: the command follows the estimate too slowly and the
    slowest mode creeps towards 1). One scale s on every unit's largest beta, beta_bar_k = s
    w_k, is searched on a log grid from min(beta) / 10 to ``beta_bar_max``, its lower edge
    refined by bisection; with several units each is then lowered alone by bisection (down to a
    quarter) while the conditions hold; each is rounded up to two significant digits. Returns
    (beta_bars or None, (worst slowest rate [1/s], beta_bars, point index)) where the second
    item is the best any margin-stable grid value achieved (for the error message).
    ``shapes``: per unit, a ``schedule_shape`` (beta_bar is then each table's peak) or None.
    """
    dt = opts.control_period_s
    rho_max = math.exp(-opts.min_decay_rate_1_s * dt)
    best = (-math.inf, None, None)
    n = len(indices)
    shapes = shapes or [None] * n

    def ok(bbs):
        nonlocal best
        cs = loop_controllers(
            pmodel,
            indices,
            name,
            [gain_settings(name, b, tau_c, gamma, sh) for b, sh in zip(bbs, shapes, strict=True)],
            dt,
        )
        rates = []
        for p in plants:
            if any(_rho(p, cs, dt, cols, opts.gain_margin) >= 1 for cols in _scalings(indices)):
                return False
            rates.append(-math.log(max(_rho(p, cs, dt), 1e-300)) / dt)
        k = int(np.argmin(rates))
        if rates[k] > best[0]:
            best = (rates[k], list(bbs), k)
        return _rho_ok(rates[k], rho_max, dt)

    betas = np.array([[float(p.beta()[i]) for i in indices] for p in plants])
    w = betas.max(axis=0)
    w = np.where(w > 0, w, 1.0)
    # ~9 % steps: the window of a coupled loop with learning can be that narrow (arm2: 10 %)
    grid = np.geomspace(max(betas.min() / 10, 1e-3), opts.beta_bar_max, 97) / w.max()
    first = next((i for i, s in enumerate(grid) if ok(s * w)), None)
    if first is None:
        return None, best
    hi = grid[first]
    lo = grid[first - 1] if first > 0 else hi
    while hi / lo > 1.005:
        mid = math.sqrt(lo * hi)
        if ok(mid * w):
            hi = mid
        else:
            lo = mid
    bbs = hi * w
    if n > 1:
        for k in range(n):
            top, low = bbs[k], bbs[k] / 4
            trial = bbs.copy()
            trial[k] = low
            if ok(trial):
                bbs = trial
                continue
            while top / low > 1.01:
                mid = math.sqrt(low * top)
                trial[k] = mid
                if ok(trial):
                    top = mid
                else:
                    low = mid
            bbs[k] = top
    rounded = np.array([_round_up(b) for b in bbs])
    return (rounded if ok(rounded) else bbs), best


def _rho_ok(rate, rho_max, dt):
    return math.exp(-rate * dt) <= rho_max


def coupling(plant, indices, beta_bars):
    """What decentralised loops ignore at one operating point, from the linearised input matrix
    beta_ij = d theta_i''''/dF_j of the fitted units: the largest cross-gain |beta_ij / beta_ii|
    (i != j), and the spectral radius of the TDE command recursion I - diag(1/beta_bar) beta
    against the decentralised prediction max_i |1 - beta_ii / beta_bar_i| (coupling ignored)."""
    B = plant.input_matrix()[np.ix_(indices, indices)]
    d = np.diag(B)
    n = len(indices)
    cross = max((abs(B[i, j] / d[i]) for i in range(n) for j in range(n) if i != j), default=0.0)
    G = np.eye(n) - B / np.asarray(beta_bars, float)[:, None]
    return {
        "cross_gain": float(cross),
        "recursion_radius": float(np.abs(np.linalg.eigvals(G)).max()),
        "decentralised_radius": float(np.abs(1 - d / np.asarray(beta_bars, float)).max()),
    }


# --- the results of a fit of several joints -----------------------------------------------------


@dataclass
class Candidate:
    """One candidate controller: its gains within the margins and its nonlinear check."""

    name: str
    status: str  # "completed", why the run stopped, or why it has no gains
    beta_bars: list = None  # per fitted unit (None: no gains within the margins)
    tau_c_s: float = math.nan
    settings: list = None  # per fitted unit, the keyword settings stored in the model
    rms_error_rad: list = None  # per fitted unit, the check's RMS error after the settle time
    max_abs_error_rad: list = None
    score_rad: float = math.nan  # RMS over the fitted units of their RMS errors
    min_gain_margin_left: float = math.nan  # smallest gain margin / the required one
    max_spectral_radius: float = math.nan  # largest over the operating points
    checks: list = field(repr=False, default=None)  # per fitted unit, the check dict
    rho: list = field(repr=False, default=None)  # per operating point
    gm: list = field(repr=False, default=None)
    scheduled: bool = False  # beta_bar scheduled on each joint's angle (``schedule_shape``)
    max_rho_reference: float = math.nan  # largest spectral radius along the references
    # largest |1 - beta / beta_bar(theta)| along the references: how far each TDE recursion
    # (eq. 25, the estimate's contraction per sample) is from deadbeat there
    max_tde_recursion_reference: float = math.nan
    mean_rho_reference: float = math.nan  # its mean over the reference points
    kept: bool = True  # a scheduled candidate: whether it beat the constant gain (``verdict``)
    verdict: str = ""  # a scheduled candidate: why it is kept or not

    @property
    def label(self):
        """How the report names it: the controller, and "scheduled" for a scheduled beta_bar."""
        return f"{self.name}, scheduled beta_bar" if self.scheduled else self.name


def schedule_verdict(scheduled, constant):
    """(kept, why): a scheduled candidate earns its place over the same controller with a
    constant beta_bar only if both measures show a gain: the linear one (largest spectral
    radius along the references lower) and the nonlinear check (RMS over the joints lower)."""
    if scheduled.settings is None:
        return False, "no scheduled gains within the margins"
    if constant is None or constant.settings is None:
        return True, "kept: the constant gain has none within the margins"
    lin = scheduled.max_rho_reference < constant.max_rho_reference
    both = scheduled.status == "completed" and constant.status == "completed"
    check = scheduled.status == "completed" and (
        not both or scheduled.score_rad < constant.score_rad
    )
    why = (
        f"spectral radius along the references {scheduled.max_rho_reference:.5g} against "
        f"{constant.max_rho_reference:.5g} ({'lower' if lin else 'not lower'}); check "
        + (
            f"RMS {scheduled.score_rad:.3g} against {constant.score_rad:.3g} rad "
            f"({'lower' if check else 'not lower'})"
            if both
            else f"{scheduled.status} against {constant.status}"
        )
    )
    return lin and check, ("kept: " if lin and check else "not kept: ") + why


@dataclass
class ArmFit:
    """A fit of one or more joints together (``fit_joints``)."""

    model_source: str
    joints: list  # FitResult per fitted joint (the recommended controller's numbers)
    candidates: list  # Candidate per controller tried
    controller: str  # the recommended one
    coupling: list  # per operating point: kind, t_s, angles, cross_gain, radii
    options: FitOptions
    notes: list
    spec: object = field(repr=False, default=None)
    controller_label: str = None  # the recommended candidate's ``Candidate.label``

    def rows(self):
        out = []
        for j in self.joints:
            for r in j.rows():
                out.append({"unit": j.unit, "joint": j.joint, **r})
        return out

    def to_csv(self):
        return csv_text(self.rows())

    def to_markdown(self):
        o = self.options
        units = ", ".join(f"`{j.unit}` on `{j.joint}`" for j in self.joints)
        lines = [
            f"# Fit of {units} ({self.model_source})",
            "",
            f"Recommended controller: **{self.controller_label or self.controller}** "
            "(the candidate whose nonlinear check tracks best, all fitted joints on their "
            "references together from the equilibrium).",
            "",
            "## Candidates",
            "",
            "Each candidate's beta_bar (and tau_c) are the smallest meeting the same margins (gain "
            f"margin {o.gain_margin:g} on the units' input gains, all at once; slowest "
            f"mode >= {o.min_decay_rate_1_s:g} 1/s) at every operating point; its check is "
            f"{o.check_duration_s:g} s with friction and disturbances on, "
            "RMS after the settle time.",
            "",
            "A scheduled beta_bar (beta_bar x g(theta), g the linearised beta along the joint's "
            "reference over its peak; beta_bar below is the table's peak) is kept only if its "
            "largest spectral radius along the references and its check's RMS are both lower "
            "than the same controller's with a constant beta_bar.",
            "",
            "| controller | beta_bar | tau_c [s] | check | "
            + " | ".join(f"RMS error {j.unit} [rad]" for j in self.joints)
            + " | RMS over joints [rad] | smallest gain margin left | largest spectral radius "
            "| spectral radius along the references, largest / mean "
            "| max abs(1 - beta/beta_bar) along the references |",
            "|---|---|---|---|" + "---|" * len(self.joints) + "---|---|---|---|---|",
        ]
        for c in self.candidates:
            bb = " / ".join(f"{b:g}" for b in c.beta_bars) if c.beta_bars is not None else "-"
            tc = f"{c.tau_c_s:.4g}" if math.isfinite(c.tau_c_s) else "-"
            errs = c.rms_error_rad or [None] * len(self.joints)
            mark = "**" if c.label == self.controller_label else ""
            lines.append(
                f"| {mark}{c.label}{mark} | {bb} | {tc} | {c.status} | "
                + " | ".join(_fmt(e) for e in errs)
                + f" | {_fmt(c.score_rad)} | {_fmt(c.min_gain_margin_left)} | "
                f"{_fmt(c.max_spectral_radius)} | {c.max_rho_reference:.5g} / "
                f"{c.mean_rho_reference:.5g} | {_fmt(c.max_tde_recursion_reference)} |"
            )
        lines.append("")
        for c in self.candidates:
            if c.scheduled:
                tables = [
                    f"`--joint-option {j.unit}:beta_bar_schedule="
                    f"{schedule_text(s['beta_bar_schedule'])}`"
                    for j, s in zip(self.joints, c.settings or [], strict=False)
                    if "beta_bar_schedule" in s
                ]
                lines.append(
                    f"- {c.label}: {c.verdict}."
                    + (f" Its tables: {', '.join(tables)}." if tables else "")
                )
        if any(c.scheduled for c in self.candidates):
            lines.append("")
        if len(self.joints) > 1:
            lines += [
                "## Coupling",
                "",
                "What the decentralised loops ignore, from the linearised input matrix beta_ij = "
                "d theta_i''''/dF_j at each operating point, under the recommended beta_bar: the "
                "largest cross-gain |beta_ij / beta_ii|, and the spectral radius of the TDE "
                "command recursion I - diag(1/beta_bar) beta against the decentralised prediction "
                "max |1 - beta_ii/beta_bar_i| (each loop alone).",
                "",
            ]
            cp = self.coupling
            worst = max(cp, key=lambda r: r["cross_gain"])
            rec = max(cp, key=lambda r: r["recursion_radius"])
            lines += [
                f"Largest cross-gain {worst['cross_gain']:.3g} ({worst['kind']}, angles "
                f"{_angles(worst['angles'])} rad). "
                f"Largest recursion radius {rec['recursion_radius']:.3g} "
                f"where the decentralised prediction is {rec['decentralised_radius']:.3g} "
                f"({rec['kind']}, "
                f"angles {_angles(rec['angles'])} rad).",
                "",
                "| kind | t [s] | angles [rad] | cross-gain | recursion radius "
                "| decentralised prediction |",
                "|---|---|---|---|---|---|",
            ]
            for r in cp:
                lines.append(
                    f"| {r['kind']} | {_fmt(r['t_s'])} | {_angles(r['angles'])} | "
                    f"{r['cross_gain']:.3g} | "
                    f"{r['recursion_radius']:.3g} | {r['decentralised_radius']:.3g} |"
                )
            lines.append("")
        for n in self.notes:
            lines.append(f"- {n}")
        if self.notes:
            lines.append("")
        for j in self.joints:
            lines.append(j.to_markdown(heading="##"))
        return "\n".join(lines)


def _angles(a):
    return "(" + ", ".join(f"{v:.3g}" for v in a) + ")"


# --- the fit --------------------------------------------------------------------------------------


def _per_joint(value, n, what, is_single):
    if value is None:
        return [None] * n
    if is_single(value):
        if n != 1:
            raise ParameterError(
                f"{what}: one given for {n} joints; give one per joint, in joint order"
            )
        return [value]
    value = list(value)
    if len(value) != n:
        raise ParameterError(
            f"{what}: {len(value)} given for {n} joints; give one per joint, in joint order"
        )
    return value


def _static_combos(ranges, points):
    """Fitted angles of the static points: each joint across its range, the others at the low
    and at the high end of theirs (one sweep for one joint)."""
    n = len(ranges)
    out = []
    for k, (lo, hi) in enumerate(ranges):
        ends = (0, 1) if n > 1 else (0,)
        for e in ends:
            for th in np.linspace(lo, hi, points):
                combo = tuple(float(th) if i == k else float(ranges[i][e]) for i in range(n))
                if combo not in out:
                    out.append(combo)
    return out


@dataclass
class _LoopPoint:
    kind: str
    t_s: float
    angles: tuple
    qpos: np.ndarray
    ctrl: np.ndarray
    per: list  # OperatingPoint per fitted unit


def _loop_point(pm, indices, params, kind, t, angles, qpos, ctrl):
    per = [_point(pm, i, params[k], kind, t, angles[k], qpos, ctrl) for k, i in enumerate(indices)]
    c = ctrl.copy()
    for i, p in zip(indices, per, strict=False):
        c[pm.units[i].actuator] = p.force_n
    return _LoopPoint(kind, float(t), tuple(float(a) for a in angles), qpos.copy(), c, per)


def fit_joints(
    model_path, joints, names=None, ranges=None, references=None, options=None, controllers=None
):
    """Fit a unit to each hinge ``joints[k]`` of the MJCF file ``model_path``, all together;
    returns ``ArmFit``.

    ``names``: the units' names (default: derived from the joints, ``unit_name_for``);
    ``ranges``: one (lo, hi) [rad] or None (the joint's limits) per joint; ``references``: one
    trajectory or text spec or None (a cosine over the range, period 2 s) per joint;
    ``controllers``: candidate controllers besides ``options.controllers`` (specs as
    ``runner.make_controller`` takes them). Raises ``ModelError``/``ParameterError`` for bad
    input and ``FitError`` when no size or gain meets the conditions or no candidate's check
    completes.
    """
    opts = (options or FitOptions()).validate()
    joints = [joints] if isinstance(joints, str) else list(joints)
    n = len(joints)
    if n == 0:
        raise ParameterError("give at least one joint to fit")
    if len(set(joints)) != n:
        raise ParameterError(f"a joint is listed twice: {joints}")
    names = (
        [unit_name_for(j) for j in joints]
        if names is None
        else _per_joint(names, n, "--name", lambda v: isinstance(v, str))
    )
    if len(set(names)) != n:
        raise ParameterError(f"two units would share a name: {names}")
    ranges = _per_joint(
        ranges, n, "--range", lambda v: len(v) == 2 and not isinstance(v[0], (list, tuple))
    )
    references = _per_joint(
        references, n, "--reference", lambda v: not isinstance(v, (list, tuple))
    )
    candidates = list(dict.fromkeys([*opts.controllers, *(controllers or [])]))
    for c in candidates:
        runner.controller_parameters(c)  # an unknown controller is an input error, before any work
    spec = load_spec(model_path)
    notes = []
    for j, nm in zip(joints, names, strict=False):
        notes += prepare(spec, j, nm)
    # The other joints' configuration at each angle does not depend on the units' sizes; units
    # of the largest allowed size hold any load they can hold without deep compression, so
    # Newton finds the equilibria even where Table 1's unit could not. Reach is Table 1's times s.
    _, pm1 = with_units(spec, joints, names, [opts.max_size_factor] * n)
    m = pm1.model
    rngs = [joint_range(m, j, r) for j, r in zip(joints, ranges, strict=False)]
    refs = []
    for (lo, hi), r in zip(rngs, references, strict=False):
        if r is None:
            refs.append(Cosine((hi - lo) / 2, math.pi, lo))
        else:
            refs.append(from_spec(r) if isinstance(r, str) else r)
    idx = [pm1.unit_names.index(nm) for nm in names]
    dt = opts.control_period_s
    t_check = np.arange(0.0, opts.check_duration_s, dt)
    where_j = (lambda k: f"joint {joints[k]!r}: ") if n > 1 else (lambda k: "")
    for k, ((lo, hi), ref) in enumerate(zip(rngs, refs, strict=False)):
        q_check = np.array([ref.derivatives(t)[0] for t in t_check])
        if q_check.min() < lo - 1e-9 or q_check.max() > hi + 1e-9:
            raise ParameterError(
                f"{where_j(k)}the reference spans {q_check.min():.4g} to {q_check.max():.4g} "
                f"rad, outside the range {lo:g} to {hi:g} rad"
            )
    rest = _rest_angles(pm1)

    def angles(ths):
        a = rest.copy()
        a[idx] = ths
        return a

    # 1. size: the coupled demand along the references against the Table 1 unit's reach
    p1 = UnitParams()
    d1 = p1.hinge_disturbance_nm
    times = _sample_times(refs, opts)
    refpts = []
    need, where, diagnosis = [0.0] * n, [""] * n, [""] * n
    for t in times:
        ths, thds, thdds = (
            np.array(v) for v in zip(*(r.derivatives(t)[:3] for r in refs), strict=False)
        )
        eq = equilibrium.solve(pm1, angles(ths))
        taus = demands(pm1, idx, ths, thds, thdds, eq.qpos)
        for k in range(n):
            th, tau = ths[k], taus[k]
            x_lo, x_hi = stroke(p1, th, opts.volume_floor)
            if x_lo >= x_hi:
                raise FitError(
                    "range",
                    f"{where_j(k)}theta = {th:.3g} rad exceeds the vane's swept volume: "
                    f"no piston position keeps both chambers above {opts.volume_floor:.0%}",
                )
            reach_hi, reach_lo = gas_torque(p1, x_hi, th), gas_torque(p1, x_lo, th)
            for tau_d in (tau + d1, tau - d1):
                reach = reach_hi if tau_d > 0 else reach_lo
                if tau_d * reach <= 0:  # this direction is not reachable at any size
                    raise FitError(
                        "size",
                        f"{where_j(k)}at theta = {th:.3g} rad the unit cannot push "
                        f"{tau_d:+.3g} N m with both chambers above {opts.volume_floor:.0%} (its "
                        f"torque there is {reach_lo:.3g} to {reach_hi:.3g} N m per unit size)",
                    )
                s = (1 + opts.torque_margin) * tau_d / reach
                if s > need[k]:
                    text, parts = breakdown(pm1, idx, k, ths, thds, thdds, eq.qpos, tau_d - tau)
                    need[k] = s
                    where[k] = (
                        f"{abs(tau_d):.3g} N m at theta = {th:.3g} rad, t = {t:.3g} s: {text}"
                    )
                    diagnosis[k] = _diagnosis(pm1, idx[k], parts, tau_d, thds[k])
        refpts.append((t, ths, taus, eq))
    sizes = [max(_round_up(v), opts.min_size_factor) for v in need]
    for k in range(n):
        if sizes[k] > opts.max_size_factor:
            raise FitError(
                "size",
                f"{where_j(k)}the unit would have to be {need[k]:.3g}x Table 1 (limit "
                f"{opts.max_size_factor:g}x) to reach, with both chambers above "
                f"{opts.volume_floor:.0%} of their volume, {1 + opts.torque_margin:g} x {where[k]}",
            )

    # 2. the fitted units; static and reference operating points of the coupled loop
    _, pm = with_units(spec, joints, names, sizes)
    params = [pm.units[i].params for i in idx]
    points = []
    for combo in _static_combos(rngs, opts.static_points):
        eq = equilibrium.solve(pm, angles(combo))
        points.append(_loop_point(pm, idx, params, "static", math.nan, combo, eq.qpos, eq.ctrl))
    for t, ths, taus, eq1 in refpts:
        # the other joints sit as with any units (each only holds its own hinge); the pistons
        # where the gas carries each unit's whole demand, dynamic part included
        q = eq1.qpos.copy()
        for k, i in enumerate(idx):
            x_lo, x_hi = stroke(params[k], ths[k], opts.volume_floor)
            q[pm.units[i].slide_qpos] = piston_for_torque(params[k], ths[k], taus[k], x_lo, x_hi)
        points.append(_loop_point(pm, idx, params, "reference", t, ths, q, eq1.ctrl))
    # the model's other units' loops change with these settings: their ranges are checked too
    for i, (vlo, vhi) in other_ranges(pm, idx).items():
        for th in np.linspace(vlo, vhi, min(5, opts.static_points)):
            a = rest.copy()
            a[i] = th
            eq = equilibrium.solve(pm, a)
            points.append(
                _loop_point(
                    pm,
                    idx,
                    params,
                    f"static, {pm.units[i].name} at {th:.3g} rad",
                    math.nan,
                    tuple(rest[idx]),
                    eq.qpos,
                    eq.ctrl,
                )
            )
    plants = [linearize_at(pm, p.qpos, ctrl=p.ctrl) for p in points]
    for p, plant in zip(points, plants, strict=False):
        beta = plant.beta()
        for k, i in enumerate(idx):
            p.per[k].beta = float(beta[i])
    # the motor forces' rates along the references [N/s]: a scheduled beta_bar's linear term
    # (``controllers.tde.TDE.linear_gain``) depends on how fast the command moves there
    ref_ix = [j for j, p in enumerate(points) if p.kind == "reference"]
    if len(ref_ix) >= 2:
        t_ref = np.array([points[j].t_s for j in ref_ix])
        rates = np.zeros((len(ref_ix), len(pm.units)))
        for k, i in enumerate(idx):
            rates[:, i] = np.gradient([points[j].per[k].force_n for j in ref_ix], t_ref)
        for r, j in enumerate(ref_ix):
            plants[j] = replace(plants[j], u_rate=rates[r])
    shapes = [schedule_shape([p.per[k] for p in points], opts.schedule_points) for k in range(n)]
    variants = []
    for c in candidates:
        variants.append((c, False))
        accepted = runner.controller_parameters(c)
        if (
            opts.schedule
            and {"beta_bar", "beta_bar_schedule"} <= set(accepted)
            and any(sh is not None for sh in shapes)
        ):
            variants.append((c, True))

    # 3. gains per candidate, within the same margins
    results = []
    for c, scheduled in variants:
        accepted = runner.controller_parameters(c)
        cand = Candidate(c, "no gains within the margins", scheduled=scheduled)
        cand_shapes = shapes if scheduled else None
        if "beta_bar" not in accepted:
            bbs, tc, bests = None, math.nan, []
            cs = loop_controllers(pm, idx, c, [{}] * n, dt)
            try:
                good = all(
                    all(_rho(p, cs, dt, cols, opts.gain_margin) < 1 for cols in _scalings(idx))
                    and _rho(p, cs, dt) <= math.exp(-opts.min_decay_rate_1_s * dt)
                    for p in plants
                )
            except ParameterError as exc:  # no linear model of this controller
                good, cand.status = False, f"no linear analysis: {exc}"
            if good:
                bbs, cand.settings = [], [{}] * n
        else:
            bests, bbs = [], None
            for tc, g in _tunings(c, opts):
                bbs, best = _choose_beta_bar(plants, pm, idx, c, tc, opts, g, cand_shapes)
                if bbs is not None:
                    break
                bests.append((tc if tc is not None else math.nan, best))
            if bbs is not None:
                cand.settings = [
                    gain_settings(c, b, tc, g, cand_shapes[k] if scheduled else None)
                    for k, b in enumerate(bbs)
                ]
                cand.beta_bars = [float(b) for b in bbs]
                cand.tau_c_s = tc if tc is not None else math.nan
            else:
                cand.status = "no gains within the margins: " + _gain_failure(
                    bests, points, plants, opts, pm, idx
                )
        if cand.settings is not None:
            cs = loop_controllers(pm, idx, c, cand.settings, dt)
            cand.rho = [_rho(plant, cs, dt) for plant in plants]
            cand.gm = [_gain_margin(plant, cs, dt, idx) for plant in plants]
            cand.min_gain_margin_left = min(cand.gm) / opts.gain_margin
            cand.max_spectral_radius = max(cand.rho)
            along = [cand.rho[j] for j in ref_ix]
            if along:
                cand.max_rho_reference = max(along)
                cand.mean_rho_reference = float(np.mean(along))
                cand.max_tde_recursion_reference = max(
                    abs(1 - p.beta / beta_bar_at(s, p.theta_rad))
                    for j in ref_ix
                    for p, s in zip(points[j].per, cand.settings, strict=True)
                )
        results.append(cand)
    if all(c.settings is None for c in results):
        if len(results) == 1:
            raise FitError(
                "gain",
                results[0].status[len("no gains within the margins: ") :]
                if results[0].status.startswith("no gains within the margins: ")
                else results[0].status,
            )
        raise FitError(
            "gain",
            "no candidate controller has gains within the margins: "
            + "; ".join(f"{c.name}: {c.status}" for c in results),
        )

    # 4. start and the nonlinear check of every candidate with gains
    th0 = np.array([r.derivatives(0.0)[0] for r in refs])
    eq0 = equilibrium.solve(pm, angles(th0))
    finals = {}
    for cand in results:
        if cand.settings is None:
            continue
        final_spec, final = with_units(
            spec, joints, names, sizes, [{"controller": cand.name, **s} for s in cand.settings]
        )
        for k, i in enumerate(idx):
            lo, hi = rngs[k]
            final_spec.add_text(
                name=f"{PREFIX}{names[k]}:fit",
                data=f"start={START} size_factor={sizes[k]!r} "
                f"piston_rest_m={float(eq0.x[i])!r} start_force_n={float(eq0.force[i])!r} "
                f"range_rad={lo!r},{hi!r}",
            )
        checks, status = run_check(final, idx, refs, rest, opts, params)
        cand.status, cand.checks = status, checks
        if status == "completed":
            cand.rms_error_rad = [ch["rms_error_rad"] for ch in checks]
            cand.max_abs_error_rad = [ch["max_abs_error_rad"] for ch in checks]
            cand.score_rad = float(np.sqrt(np.mean(np.square(cand.rms_error_rad))))
        finals[cand.label] = final_spec
    for cand in results:
        if cand.scheduled:
            constant = next((x for x in results if x.name == cand.name and not x.scheduled), None)
            cand.kept, cand.verdict = schedule_verdict(cand, constant)
    done = [c for c in results if c.status == "completed" and c.kept]
    if not done:
        raise FitError(
            "check",
            "the nonlinear run on the references from the equilibrium stopped: "
            + "; ".join(f"{c.label}: {c.status}" for c in results),
        )
    chosen = min(done, key=lambda c: c.score_rad)
    cs = loop_controllers(pm, idx, chosen.name, chosen.settings, dt)
    for p, rho, gm in zip(points, chosen.rho, chosen.gm, strict=False):
        for op in p.per:
            op.spectral_radius = rho
            op.slowest_rate_1_s = -math.log(max(rho, 1e-300)) / dt
            op.gain_margin = gm
    bb_for_coupling = [s.get("beta_bar", math.nan) for s in chosen.settings]
    cp = (
        [
            {
                "kind": p.kind,
                "t_s": p.t_s,
                "angles": p.angles,
                **coupling(plant, idx, bb_for_coupling),
            }
            for p, plant in zip(points, plants, strict=False)
        ]
        if n > 1
        else []
    )
    arm = ArmFit(
        str(model_path),
        [],
        results,
        chosen.name,
        cp,
        opts,
        notes,
        finals[chosen.label],
        chosen.label,
    )
    for k, i in enumerate(idx):
        s = chosen.settings[k]
        arm.joints.append(
            FitResult(
                str(model_path),
                joints[k],
                names[k],
                rngs[k],
                refs[k].settings(),
                opts,
                sizes[k],
                need[k],
                where[k],
                diagnosis[k],
                s.get("beta_bar", math.nan),
                s.get("tau_c", math.nan),
                float(eq0.x[i]),
                float(eq0.force[i]),
                START,
                [p.per[k] for p in points],
                chosen.checks[k],
                notes,
                float(th0[k]),
                arm.spec,
                chosen.name,
                dict(s),
                arm,
            )
        )
    return arm


def fit(model_path, joint, name, range_rad=None, reference=None, options=None, controllers=None):
    """Fit unit ``name`` to hinge ``joint`` of the MJCF file ``model_path``; returns its
    ``FitResult`` (``.arm``: the whole ``ArmFit``, with every candidate's numbers).

    ``reference``: a trajectory or text spec (default: a cosine over the range, period 2 s).
    Raises ``ModelError``/``ParameterError`` for bad input and ``FitError`` when no size or
    gain meets the conditions.
    """
    return fit_joints(
        model_path, [joint], [name], [range_rad], [reference], options, controllers
    ).joints[0]


def _slow_model_mode(plant, pm, rate_min):
    """(rate [1/s], joint name) of the slowest open-loop mode not on any unit's joints (those
    have their controllers), if it decays slower than ``rate_min``: no controller on the fitted
    joints can speed it up."""
    m = pm.model
    nv = m.nv
    units = {d for u in pm.units for d in (u.hinge_dof, u.slide_dof)}
    w, V = np.linalg.eig(plant.A)
    for i in np.argsort(-w.real):
        if -w[i].real >= rate_min:
            return None
        amp = np.abs(V[:nv, i]) + np.abs(V[nv:, i])
        dof = int(np.argmax(amp))
        if dof not in units:
            return -float(w[i].real), mujoco.mj_id2name(
                m, mujoco.mjtObj.mjOBJ_JOINT, int(m.dof_jntid[dof])
            )
    return None


def _gain_failure(bests, points, plants, opts, pm, indices):
    tried = ", ".join(f"1/{1 / c:.3g}" for c in opts.tau_c_candidates_s)
    head = (
        f"no beta_bar <= {opts.beta_bar_max:g} with tau_c in {tried} s keeps every operating "
        f"point stable with gain margin {opts.gain_margin:g} and its slowest mode faster than "
        f"{opts.min_decay_rate_1_s:g} 1/s"
    )
    stable = [(tc, b) for tc, b in bests if b[1] is not None]
    m = pm.model
    joint = "; ".join(
        (f"{pm.units[i].params.hinge_joint}: " if len(indices) > 1 else "the joint's ")
        + f"damping {m.dof_damping[pm.units[i].hinge_dof]:.3g} N m s/rad, armature "
        f"{m.dof_armature[pm.units[i].hinge_dof]:.3g} kg m^2"
        for i in indices
    )
    joint = f" ({joint})"
    slow = _slow_model_mode(plants[0], pm, opts.min_decay_rate_1_s)
    if slow is not None:
        joint += (
            f"; the model itself has a mode decaying at {slow[0]:.3g} 1/s, mostly joint "
            f"{slow[1]!r}, which no controller on this joint can speed up"
        )
    others = [u.name for i, u in enumerate(pm.units) if i not in indices]
    if others:
        joint += (
            f"; its loop is coupled to unit(s) {', '.join(others)} under their recommended "
            "settings (decentralised TDE loops interact through the mass matrix)"
        )
    if not stable:
        return head + ": none is stable with that margin" + joint
    tc, (rate, bb, k) = max(stable, key=lambda item: item[1][0])
    p = points[k]
    tc_text = f"tau_c = 1/{1 / tc:.3g} s, " if math.isfinite(tc) else ""
    return (
        head + f"; best: {tc_text}beta_bar = {' / '.join(f'{b:.3g}' for b in bb)}: slowest mode "
        f"{rate:.3g} 1/s at theta = "
        f"{_angles(p.angles) if len(p.angles) > 1 else f'{p.angles[0]:.3g}'} "
        f"rad ({p.kind}), short by {opts.min_decay_rate_1_s - rate:.2g} 1/s" + joint
    )


def other_ranges(pm, indices):
    """{unit index: (lo, hi) [rad]} of the model's units not in ``indices`` (an index or a list):
    the range recorded by their own fit (``pneuseal:V:fit``), else their hinge's limits, else
    only their rest angle (omitted)."""
    indices = [indices] if isinstance(indices, int) else list(indices)
    m = pm.model
    out = {}
    for i, v in enumerate(pm.units):
        if i in indices:
            continue
        tid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXT, f"{PREFIX}{v.name}:fit")
        rng = None
        if tid >= 0:
            pairs = dict(tok.split("=", 1) for tok in read_text(m, tid).split() if "=" in tok)
            if "range_rad" in pairs:
                rng = tuple(float(x) for x in pairs["range_rad"].split(","))
        if rng is None:
            jid = int(m.dof_jntid[v.hinge_dof])
            rest = float(m.qpos0[v.hinge_qpos])
            rng = tuple(float(x) for x in m.jnt_range[jid]) if m.jnt_limited[jid] else (rest, rest)
        if rng[1] > rng[0]:
            out[i] = rng
    return out


def _point(pm, index, params, kind, t, th, qpos, ctrl):
    u = pm.units[index]
    x = float(qpos[u.slide_qpos])
    A1, A2, V10, V20, _, _, C = params.geometry()
    V1, V2 = gas.volumes(x, th, A1, A2, V10, V20, C)
    P1, P2 = gas.pressures(x, th, *params.geometry())
    # the motor force that balances the gas on the piston there (at a static point: the
    # equilibrium's; along the reference it carries the dynamic load too)
    force = -float(gas.coupling(x, th, *params.geometry(), params.ambient_pressure_pa)[0])
    ctrl = ctrl.copy()
    ctrl[u.actuator] = force
    return OperatingPoint(
        kind,
        float(t),
        float(th),
        gas_torque(params, x, th),
        x,
        V1 / V10,
        V2 / V20,
        float(P1),
        float(P2),
        force,
        qpos.copy(),
        ctrl,
    )


def run_check(pmodel, indices, refs, rest, opts, params):
    """Nonlinear run of the fitted model, units ``indices`` on ``refs`` from the equilibrium, each
    under the controller its model text recommends (the other units hold their rest angles).
    Returns (one check dict per fitted unit, the run's status)."""
    from .trajectories import Constant

    all_refs = [
        refs[indices.index(i)] if i in indices else Constant(float(rest[i]))
        for i in range(len(pmodel.units))
    ]
    settle = min(2.0, opts.check_duration_s / 2)
    st = Settings(
        duration_s=opts.check_duration_s,
        control_period_s=opts.control_period_s,
        settle_time_s=settle,
    )
    try:
        res = runner.run(pmodel, references=all_refs, settings=st, initial=START)
        status = res.status
    except SimulationError as exc:
        res, status = exc.result, str(exc)
    outs = [
        {"status": status, "duration_s": opts.check_duration_s, "settle_s": settle} for _ in indices
    ]
    if res is not None and res.n_samples:
        mets = res.metrics()
        names = [u.controller_name or "tde" for u in pmodel.units]
        cs = [
            runner.make_controller(nm, opts.control_period_s, runner.with_model_defaults(u, nm, {}))
            for u, nm in zip(pmodel.units, names, strict=False)
        ]
        rows = along_run(pmodel, indices, res, cs, every_s=0.2)
        for k, i in enumerate(indices):
            met = mets[i]
            A1, A2, V10, V20, _, _, C = params[k].geometry()
            V1, V2 = gas.volumes(res.x[:, i], res.theta[:, i], A1, A2, V10, V20, C)
            outs[k].update(
                rms_error_rad=met["rms_error_rad"],
                max_abs_error_rad=met["max_abs_error_rad"],
                rms_force_n=met["rms_force_n"],
                max_abs_force_n=met["max_abs_force_n"],
                min_volume_ratio=float(min((V1 / V10).min(), (V2 / V20).min())),
                samples=res.n_samples,
            )
            defaults = pmodel.units[i].controller_defaults
            if rows and defaults.get("beta_bar"):
                outs[k].update(
                    max_beta_over_beta_bar=max(
                        r[5][k] / beta_bar_at(defaults, r[1][k]) for r in rows
                    ),
                    max_spectral_radius=max(r[6] for r in rows),
                )
    return outs, status


def along_run(pmodel, indices, result, controllers, every_s=0.1, max_points=60):
    """Linearised loop at states a run visited: (t, theta, x, V1/V10, V2/V20, beta, rho) rows.

    The recorded hinge angles and piston positions of units ``indices`` (the other joints placed
    at their equilibrium for those angles, velocities zero) are linearised by ``linearize_at``
    and closed with ``controllers``. This is where a loop stable at rest loses stability: beta
    follows the compression the motion needs, not the static one. ``indices``: one unit index
    (its values as numbers) or a list (each value a list, one entry per unit in it).
    """
    single = isinstance(indices, (int, np.integer))
    idx = [int(indices)] if single else list(indices)
    dt = result.settings["control_period_s"]
    step = max(1, int(round(every_s / dt)))
    ks = list(range(0, result.n_samples, step))[:max_points]
    rest = _rest_angles(pmodel)
    rows = []
    for k in ks:
        ths = [float(result.theta[k, i]) for i in idx]
        xs = [float(result.x[k, i]) for i in idx]
        a = rest.copy()
        a[idx] = ths
        try:
            eq = equilibrium.solve(pmodel, a)
        except ParameterError:
            continue
        q = eq.qpos.copy()
        v1s, v2s = [], []
        for i, th, x in zip(idx, ths, xs, strict=False):
            u = pmodel.units[i]
            q[u.slide_qpos] = x
            A1, A2, V10, V20, _, _, C = u.params.geometry()
            V1, V2 = gas.volumes(x, th, A1, A2, V10, V20, C)
            v1s.append(V1 / V10)
            v2s.append(V2 / V20)
        if min(min(v1s), min(v2s)) <= 0:
            break
        plant = linearize_at(pmodel, q, ctrl=eq.ctrl)
        rho = closed_loop(plant, controllers, dt).spectral_radius
        betas = [float(plant.beta()[i]) for i in idx]
        if single:
            rows.append((float(result.t[k]), ths[0], xs[0], v1s[0], v2s[0], betas[0], rho))
        else:
            rows.append((float(result.t[k]), ths, xs, v1s, v2s, betas, rho))
    return rows


def write(result, out_path, report_prefix=None):
    """Write the fitted model (full precision) and its report (Markdown and CSV); returns paths.

    ``result``: an ``ArmFit`` or one joint's ``FitResult`` (then its fit's whole report)."""
    from pathlib import Path

    report = result.arm if getattr(result, "arm", None) is not None else result
    out = Path(out_path)
    prefix = Path(report_prefix) if report_prefix else out.with_suffix("")
    md, cv = Path(f"{prefix}.fit.md"), Path(f"{prefix}.fit.csv")
    out.write_text(build.to_xml(report.spec))
    md.write_text(report.to_markdown())
    cv.write_text(report.to_csv())
    return out, md, cv
