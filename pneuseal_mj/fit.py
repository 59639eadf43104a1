"""Fit a pneumatic unit and its TDE settings to one hinge of any MJCF model (``pneuseal fit``).

From the joint's own dynamics in the model, with every other joint held as its own actuators
hold it (position servos sag under their loads; their damping, armature, gravity and the
inertial coupling are MuJoCo's), the fit chooses:

1. **Size** (``build.scaled`` factor s of Table 1's unit). The torque the joint needs along the
   reference is MuJoCo's inverse dynamics of the hinge (``mj_inverse``: inertia incl. armature
   and coupling, gravity, joint damping and springs) plus the unit's own hinge friction and the
   amplitude of its hinge disturbance. At size s, pressures at a given (x, theta) are those of
   Table 1 and the torque is s times Table 1's, so the torque reachable at theta without either
   chamber falling below ``volume_floor`` of its trapped volume is s tau_1(theta): s is the
   smallest factor (two significant digits, rounded up) for which that covers the demand
   times (1 + ``torque_margin``) at every sample of the reference.
2. **Start.** The piston's rest position and the motor force at the reference's start: the
   static equilibrium there (``equilibrium.solve``). The recommendation assumes the run starts
   there (``runner.run(initial="equilibrium")``, ``pneuseal simulate --initial equilibrium``).
3. **Gains** (TDE beta_bar, tau_c). The sampled-data loop (``linearize.closed_loop``: plant,
   sensors, controllers) is assembled at operating points across the range: the static
   equilibria, and the states along the reference where the piston also carries the dynamic
   load (``linearize.linearize_at``): beta = d theta''''/dF grows with chamber compression, so
   the points that matter are on the trajectory, not at rest. beta_bar is the smallest value
   (two significant digits, rounded up) for which every point stays stable with the plant's
   input gain multiplied by ``gain_margin`` (TDE tolerates beta underestimated by less than
   about 2: the margin keeps beta / beta_bar below 2 / gain_margin). tau_c is the paper's 1/15
   s unless no beta_bar works with it, then slower candidates are tried.
4. **Check.** A nonlinear run of the fitted model on the reference from the equilibrium; the
   fit fails if it does not complete.

Any condition that cannot be met raises ``FitError`` naming it and by how much.
"""

import csv
import io
import math
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

import controllers as ctl

from . import build, equilibrium, gas, runner
from .errors import FitError, ModelError, ParameterError, SimulationError
from .equilibrium import piston_for_torque
from .linearize import closed_loop, linearize_at
from .model import PneumaticModel
from .mjcf import PREFIX, existing_units, read_text
from .params import UnitParams
from .simulation import Settings
from .trajectories import Cosine, from_spec

START = "equilibrium"   # the start the recommended settings assume


MAX_CHECK_DURATION_S = 600.0   # [s]; the default check is 4 s


@dataclass
class FitOptions:
    """The fit's stated margins and search limits (SI)."""

    volume_floor: float = 0.4           # min chamber volume / its trapped volume V_i0
    torque_margin: float = 0.25         # reach >= (1 + margin) x demand
    gain_margin: float = 1.5            # stable with the unit's input gain x gain_margin
    min_decay_rate_1_s: float = 2.0     # slowest closed-loop mode at least this fast [1/s]
    # TDE's default (the paper's 1/15 s) first
    tau_c_candidates_s: tuple = (runner.default("tde", "tau_c"), 1 / 30, 1 / 60, 1 / 10, 1 / 5)
    max_size_factor: float = 100.0
    min_size_factor: float = 0.1        # floor for joints that need (almost) no torque
    beta_bar_max: float = 1e5
    static_points: int = 9              # equilibria across the range
    reference_points: int = 40          # samples of the reference (a cosine's whole period, else the check)
    check_duration_s: float = 4.0       # nonlinear check on the reference
    control_period_s: float = Settings().control_period_s

    def validate(self):
        if not 0 < self.volume_floor < 1:
            raise ParameterError(f"volume_floor must be in (0, 1), got {self.volume_floor}")
        for name in ("torque_margin",):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ParameterError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.min_size_factor <= self.max_size_factor:
            raise ParameterError(f"need 0 < min_size_factor <= max_size_factor, got "
                                 f"{self.min_size_factor}, {self.max_size_factor}")
        if not self.gain_margin >= 1:
            raise ParameterError(f"gain_margin must be >= 1, got {self.gain_margin}")
        if not self.min_decay_rate_1_s >= 0:
            raise ParameterError(f"min_decay_rate_1_s must be >= 0, got {self.min_decay_rate_1_s}")
        if not 0 < self.check_duration_s <= MAX_CHECK_DURATION_S:
            # the check samples the reference and simulates this long: bounded before allocating
            raise ParameterError(f"check duration must be > 0 and at most {MAX_CHECK_DURATION_S:g} s, "
                                 f"got {self.check_duration_s}")
        return self


@dataclass
class OperatingPoint:
    kind: str                  # "static" (equilibrium) or "reference" (dynamic load on the piston)
    t_s: float                 # reference time (static: nan)
    theta_rad: float
    torque_nm: float           # torque the unit carries there [N m]
    x_m: float
    v1_ratio: float            # V1 / V10
    v2_ratio: float
    p1_pa: float
    p2_pa: float
    force_n: float             # motor force balancing the gas on the piston there [N]
    qpos: np.ndarray = field(repr=False, default=None)
    ctrl: np.ndarray = field(repr=False, default=None)
    beta: float = math.nan
    spectral_radius: float = math.nan
    slowest_rate_1_s: float = math.nan     # decay rate of the slowest closed-loop mode [1/s]
    gain_margin: float = math.nan   # largest factor on the unit's input gain keeping it stable


@dataclass
class FitResult:
    model_source: str
    joint: str
    unit: str
    range_rad: tuple
    reference: dict
    options: FitOptions
    size_factor: float
    size_needed: float          # before rounding
    size_where: str             # where the demand binds
    size_diagnosis: str         # what sets the size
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

    @property
    def controller_settings(self):
        return {"beta_bar": self.beta_bar, "tau_c": self.tau_c_s}

    def rows(self):
        out = []
        for p in self.points:
            out.append({
                "kind": p.kind, "t_s": p.t_s, "theta_rad": p.theta_rad, "torque_nm": p.torque_nm,
                "x_m": p.x_m, "v1_over_v10": p.v1_ratio, "v2_over_v20": p.v2_ratio,
                "p1_kpa": p.p1_pa / 1e3, "p2_kpa": p.p2_pa / 1e3, "motor_force_n": p.force_n,
                "beta": p.beta, "beta_over_beta_bar": p.beta / self.beta_bar,
                "spectral_radius": p.spectral_radius, "slowest_rate_1_s": p.slowest_rate_1_s,
                "gain_margin_left": p.gain_margin / self.options.gain_margin})
        return out

    def to_csv(self):
        rows = self.rows()
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        return buf.getvalue()

    def to_markdown(self):
        o = self.options
        worst = max(self.points, key=lambda p: p.beta)
        lo_gm = min(self.points, key=lambda p: p.gain_margin)
        lines = [
            f"# Fit of unit `{self.unit}` on joint `{self.joint}` ({self.model_source})", "",
            f"Range {self.range_rad[0]:g} to {self.range_rad[1]:g} rad; reference {self.reference}.", "",
            "| recommendation | value |", "|---|---|",
            f"| size factor (Table 1 = 1) | **{self.size_factor:g}** (needed {self.size_needed:.3g}: {self.size_where}) |",
            f"| TDE beta_bar | **{self.beta_bar:g}** |",
            f"| TDE tau_c | **{self.tau_c_s:.4g} s** (1/{1 / self.tau_c_s:.3g}) |",
            f"| start | **{self.start}**: piston at {self.piston_rest_m:.4g} m, motor force "
            f"{self.start_force_n:.4g} N at theta = {self.start_theta_rad:.4g} rad |",
            "",
            self.size_diagnosis, "",
            f"Margins: chambers >= {o.volume_floor:.0%} of their trapped volume; reach >= "
            f"{1 + o.torque_margin:g} x demand; at every operating point the sampled loop (L = "
            f"{o.control_period_s * 1e3:g} ms) stays stable with the unit's input gain x "
            f"{o.gain_margin:g} and its slowest mode decays at >= {o.min_decay_rate_1_s:g} 1/s.", "",
            f"Largest beta {worst.beta:.4g} ({worst.kind}, theta = {worst.theta_rad:.3g} rad, "
            f"V1/V10 = {worst.v1_ratio:.2f}, V2/V20 = {worst.v2_ratio:.2f}): beta/beta_bar = "
            f"{worst.beta / self.beta_bar:.3g}. Smallest gain margin left: "
            f"{lo_gm.gain_margin / o.gain_margin:.3g} x the required {o.gain_margin:g} "
            f"({lo_gm.kind}, theta = {lo_gm.theta_rad:.3g} rad).", "",
            f"Nonlinear check ({self.check['duration_s']:g} s on the reference from the "
            f"equilibrium, friction and disturbances on): {self.check['status']}; RMS error "
            f"{_fmt(self.check.get('rms_error_rad'))} rad after {self.check['settle_s']:g} s, "
            f"max |error| {_fmt(self.check.get('max_abs_error_rad'))} rad, smallest chamber "
            f"{_fmt(self.check.get('min_volume_ratio'))} of its volume, RMS |F_m| "
            f"{_fmt(self.check.get('rms_force_n'))} N. Linearised at the states it visited "
            f"(every 0.2 s): beta/beta_bar up to {_fmt(self.check.get('max_beta_over_beta_bar'))}, "
            f"spectral radius up to {_fmt(self.check.get('max_spectral_radius'))}.", ""]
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
    q = 10.0 ** e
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
            notes.append(f"removed actuator {a.name or '(unnamed)'!r} on {joint}: the unit drives it")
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
        raise ParameterError(f"range {lo:g} to {hi:g} rad is outside joint {joint!r}'s limits "
                             f"{lim[0]:g} to {lim[1]:g} rad")
    return lo, hi


def _with_unit(spec, joint, name, size, controller_defaults=None):
    s = spec.copy()
    build.add_pneumatic_unit(s, joint, name, build.scaled(UnitParams(), size),
                             controller_defaults=controller_defaults)
    return s, PneumaticModel(s.compile(), source="<fit>")


# --- torque demand and reach --------------------------------------------------------------------

def _sample_times(ref, opts):
    """Reference sample times: one whole period of a cosine (whatever the check's length), else
    the check's span."""
    span = opts.check_duration_s
    if isinstance(ref, Cosine) and ref.omega_rad_s > 0:
        span = 2 * math.pi / ref.omega_rad_s
    return np.linspace(0.0, span, opts.reference_points, endpoint=False)


def _rest_angles(pmodel, index):
    """Hinge angles at which the other units are held (their qpos0)."""
    return np.array([pmodel.model.qpos0[u.hinge_qpos] for u in pmodel.units])


def demand(pmodel, index, theta, theta_dot, theta_ddot, qpos):
    """Torque [N m] unit ``index`` must put on its hinge: ``mj_inverse`` with the other joints
    held still (qacc = 0) at ``qpos``, plus the unit's hinge friction. Gas forces excluded."""
    m = pmodel.model
    u = pmodel.units[index]
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qpos[u.hinge_qpos] = theta
    d.qvel[:] = 0.0
    d.qvel[u.hinge_dof] = theta_dot
    d.qacc[:] = 0.0
    d.qacc[u.hinge_dof] = theta_ddot
    mujoco.mj_inverse(m, d)   # no pneumatic callback is active here: qfrc_passive has no gas
    p = u.params
    return float(d.qfrc_inverse[u.hinge_dof] + p.hinge_viscous_nms_per_rad * theta_dot
                 + p.hinge_coulomb_nm * np.sign(theta_dot))


def _breakdown(pmodel, index, theta, theta_dot, theta_ddot, qpos, disturbance):
    """A demand split into its static, velocity (damping, friction) and inertial parts [N m],
    plus D1: (text, {part: torque})."""
    static = demand(pmodel, index, theta, 0.0, 0.0, qpos)
    moving = demand(pmodel, index, theta, theta_dot, 0.0, qpos)
    total = demand(pmodel, index, theta, theta_dot, theta_ddot, qpos)
    parts = {"static": static, "velocity (damping, friction)": moving - static,
             "inertial": total - moving, "disturbance D1": disturbance}
    return ", ".join(f"{k} {v:+.3g}" for k, v in parts.items()) + " N m", parts


def _diagnosis(pmodel, index, parts, total, theta_dot):
    """One sentence naming what sets the size (the largest part of the binding demand)."""
    name, value = max(parts.items(), key=lambda kv: abs(kv[1]))
    share = abs(value) / max(abs(total), 1e-300)
    text = f"The size is set by the {name} torque: {value:+.3g} of {total:+.3g} N m ({share:.0%})"
    if name.startswith("velocity"):
        m = pmodel.model
        b = m.dof_damping[pmodel.units[index].hinge_dof]
        text += (f"; the joint's own damping is {b:.3g} N m s/rad, at {abs(theta_dot):.3g} rad/s. "
                 "A slower reference, or a model without that damping (a gearbox's, not an "
                 "exoskeleton's), needs a smaller unit")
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

def _controllers(pmodel, index, beta_bar, tau_c, dt):
    """The fitted unit's TDE and the other units' controllers with their recommended settings."""
    out = []
    for i, u in enumerate(pmodel.units):
        if i == index:
            out.append(ctl.TDE(dt=dt, beta_bar=beta_bar, tau_c=tau_c))
        else:
            opts = runner.with_model_defaults(u, "tde", {})
            out.append(runner.make_controller("tde", dt, opts))
    return out


def _scaled_input(plant, index, k):
    B = plant.B.copy()
    B[:, index] *= k
    return replace(plant, B=B)


def _rho(plant, cs, dt, index, k=1.0):
    p = plant if k == 1.0 else _scaled_input(plant, index, k)
    return closed_loop(p, cs, dt).spectral_radius


def _gain_margin(plant, cs, dt, index, hi=16.0):
    """Largest factor k in [1, hi] on the unit's input gain keeping the loop stable (1 % steps)."""
    if _rho(plant, cs, dt, index) >= 1:
        return 0.0
    if _rho(plant, cs, dt, index, hi) < 1:
        return hi
    lo = 1.0
    while hi / lo > 1.01:
        mid = math.sqrt(lo * hi)
        if _rho(plant, cs, dt, index, mid) < 1:
            lo = mid
        else:
            hi = mid
    return lo


def _choose_beta_bar(plants, pmodel, index, tau_c, opts):
    """Smallest beta_bar meeting, at every operating point: the slowest closed-loop mode decays
    at ``min_decay_rate_1_s`` or faster, and the loop stays stable with the unit's input gain
    times ``gain_margin``.

    These hold on a window of beta_bar only (too small: the TDE recursion diverges once beta /
    beta_bar exceeds about 2; too large: the command follows the estimate too slowly and the
    slowest mode creeps towards 1), so the window is found on a log grid from min(beta) / 10 to
    ``beta_bar_max``, its lower edge refined by bisection and rounded up to two significant
    digits. Returns (beta_bar or None, (worst slowest rate [1/s], beta_bar, point index)) where
    the second item is the best any margin-stable grid value achieved (for the error message).
    """
    dt = opts.control_period_s
    rho_max = math.exp(-opts.min_decay_rate_1_s * dt)
    best = (-math.inf, None, None)

    def ok(bb):
        nonlocal best
        cs = _controllers(pmodel, index, bb, tau_c, dt)
        rates = []
        for p in plants:
            if _rho(p, cs, dt, index, opts.gain_margin) >= 1:
                return False
            rates.append(-math.log(max(_rho(p, cs, dt, index), 1e-300)) / dt)
        k = int(np.argmin(rates))
        if rates[k] > best[0]:
            best = (rates[k], bb, k)
        return _rho_ok(rates[k], rho_max, dt)

    betas = [float(p.beta()[index]) for p in plants]
    grid = np.geomspace(max(min(betas) / 10, 1e-3), opts.beta_bar_max, 49)
    first = next((i for i, bb in enumerate(grid) if ok(bb)), None)
    if first is None:
        return None, best
    hi = grid[first]
    lo = grid[first - 1] if first > 0 else hi
    while hi / lo > 1.005:
        mid = math.sqrt(lo * hi)
        if ok(mid):
            hi = mid
        else:
            lo = mid
    bb = _round_up(hi)
    return (bb if ok(bb) else hi), best


def _rho_ok(rate, rho_max, dt):
    return math.exp(-rate * dt) <= rho_max


# --- the fit --------------------------------------------------------------------------------------

def fit(model_path, joint, name, range_rad=None, reference=None, options=None):
    """Fit unit ``name`` to hinge ``joint`` of the MJCF file ``model_path``; returns ``FitResult``.

    ``reference``: a trajectory or text spec (default: a cosine over the range, period 2 s).
    Raises ``ModelError``/``ParameterError`` for bad input and ``FitError`` when no size or
    gain meets the conditions.
    """
    opts = (options or FitOptions()).validate()
    spec = load_spec(model_path)
    notes = prepare(spec, joint, name)
    # The other joints' configuration at each angle does not depend on the unit's size; a unit of
    # the largest allowed size holds any load it can hold without deep compression, so Newton
    # finds the equilibria even where Table 1's unit could not. Reach is Table 1's times s.
    _, pm1 = _with_unit(spec, joint, name, opts.max_size_factor)
    m = pm1.model
    lo, hi = joint_range(m, joint, range_rad)
    if reference is None:
        ref = Cosine((hi - lo) / 2, math.pi, lo)
    else:
        ref = from_spec(reference) if isinstance(reference, str) else reference
    index = pm1.unit_names.index(name)
    p1 = replace(UnitParams(), slide_joint=pm1.units[index].params.slide_joint, hinge_joint=joint)
    dt = opts.control_period_s
    t_check = np.arange(0.0, opts.check_duration_s, dt)
    q_check = np.array([ref.derivatives(t)[0] for t in t_check])
    if q_check.min() < lo - 1e-9 or q_check.max() > hi + 1e-9:
        raise ParameterError(f"the reference spans {q_check.min():.4g} to {q_check.max():.4g} rad, "
                             f"outside the range {lo:g} to {hi:g} rad")
    rest = _rest_angles(pm1, index)

    def angles(theta):
        a = rest.copy()
        a[index] = theta
        return a

    # 1. size: demand along the reference against the Table 1 unit's reach
    times = _sample_times(ref, opts)
    refpts = []
    need, where, diagnosis = 0.0, "", ""
    d1 = p1.hinge_disturbance_nm
    for t in times:
        th, thd, thdd = ref.derivatives(t)[:3]
        eq = equilibrium.solve(pm1, angles(th))
        tau = demand(pm1, index, th, thd, thdd, eq.qpos)
        x_lo, x_hi = stroke(p1, th, opts.volume_floor)
        if x_lo >= x_hi:
            raise FitError("range", f"theta = {th:.3g} rad exceeds the vane's swept volume: no piston "
                           f"position keeps both chambers above {opts.volume_floor:.0%}")
        reach_hi, reach_lo = gas_torque(p1, x_hi, th), gas_torque(p1, x_lo, th)
        for tau_d in (tau + d1, tau - d1):
            reach = reach_hi if tau_d > 0 else reach_lo
            if tau_d * reach <= 0:   # this direction is not reachable at any size
                raise FitError("size", f"at theta = {th:.3g} rad the unit cannot push {tau_d:+.3g} N m "
                               f"with both chambers above {opts.volume_floor:.0%} (its torque there is "
                               f"{reach_lo:.3g} to {reach_hi:.3g} N m per unit size)")
            s = (1 + opts.torque_margin) * tau_d / reach
            if s > need:
                text, parts = _breakdown(pm1, index, th, thd, thdd, eq.qpos, tau_d - tau)
                need, where = s, f"{abs(tau_d):.3g} N m at theta = {th:.3g} rad, t = {t:.3g} s: {text}"
                diagnosis = _diagnosis(pm1, index, parts, tau_d, thd)
        refpts.append((t, th, tau, eq))
    size = max(_round_up(need), opts.min_size_factor)
    if size > opts.max_size_factor:
        raise FitError("size", f"the unit would have to be {need:.3g}x Table 1 (limit "
                       f"{opts.max_size_factor:g}x) to reach, with both chambers above "
                       f"{opts.volume_floor:.0%} of their volume, {1 + opts.torque_margin:g} x {where}")

    # 2. the fitted unit; static and reference operating points
    _, pm = _with_unit(spec, joint, name, size)
    params = pm.units[index].params
    points = []
    for th in np.linspace(lo, hi, opts.static_points):
        eq = equilibrium.solve(pm, angles(th))
        points.append(_point(pm, index, params, "static", math.nan, th, eq.qpos, eq.ctrl))
    for t, th, tau, eq1 in refpts:
        # the other joints sit as with any unit (it only holds its own hinge); the piston
        # where the gas carries the whole demand, dynamic part included
        x_lo, x_hi = stroke(params, th, opts.volume_floor)
        q = eq1.qpos.copy()
        q[pm.units[index].slide_qpos] = piston_for_torque(params, th, tau, x_lo, x_hi)
        points.append(_point(pm, index, params, "reference", t, th, q, eq1.ctrl))
    # the other units' loops change with this one's settings: their ranges are checked too
    for i, (vlo, vhi) in other_ranges(pm, index).items():
        for th in np.linspace(vlo, vhi, min(5, opts.static_points)):
            a = rest.copy()
            a[i] = th
            eq = equilibrium.solve(pm, a)
            points.append(_point(pm, index, params, f"static, {pm.units[i].name} at {th:.3g} rad",
                                 math.nan, float(rest[index]), eq.qpos, eq.ctrl))
    plants = [linearize_at(pm, p.qpos, ctrl=p.ctrl) for p in points]
    for p, plant in zip(points, plants):
        p.beta = float(plant.beta()[index])

    # 3. gains
    bb = tau_c = None
    bests = []
    for tc in opts.tau_c_candidates_s:
        bb, best = _choose_beta_bar(plants, pm, index, tc, opts)
        if bb is not None:
            tau_c = tc
            break
        bests.append((tc, best))
    if bb is None:
        raise FitError("gain", _gain_failure(bests, points, plants, opts, pm, index))
    cs = _controllers(pm, index, bb, tau_c, dt)
    for p, plant in zip(points, plants):
        p.spectral_radius = _rho(plant, cs, dt, index)
        p.slowest_rate_1_s = -math.log(max(p.spectral_radius, 1e-300)) / dt
        p.gain_margin = _gain_margin(plant, cs, dt, index)

    # 4. start and nonlinear check
    th0 = ref.derivatives(0.0)[0]
    eq0 = equilibrium.solve(pm, angles(th0))
    settings = {"beta_bar": bb, "tau_c": tau_c}
    final_spec, final = _with_unit(spec, joint, name, size, controller_defaults=settings)
    final_spec.add_text(name=f"{PREFIX}{name}:fit",
                        data=f"start={START} size_factor={size!r} piston_rest_m={float(eq0.x[index])!r} "
                             f"start_force_n={float(eq0.force[index])!r} range_rad={lo!r},{hi!r}")
    check = run_check(final, index, ref, rest, opts, params)
    if check["status"] != "completed":
        raise FitError("check", f"the nonlinear run on the reference from the equilibrium stopped: "
                       f"{check['status']}")
    return FitResult(str(model_path), joint, name, (lo, hi), ref.settings(), opts, size, need, where,
                     diagnosis, bb, tau_c, float(eq0.x[index]), float(eq0.force[index]), START, points, check,
                     notes, th0, final_spec)


def _slow_model_mode(plant, pm, index, rate_min):
    """(rate [1/s], joint name) of the slowest open-loop mode not on any unit's joints (those
    have their controllers), if it decays slower than ``rate_min``: no controller on this joint
    can speed it up."""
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
            return -float(w[i].real), mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(m.dof_jntid[dof]))
    return None


def _gain_failure(bests, points, plants, opts, pm, index):
    tried = ", ".join(f"1/{1 / c:.3g}" for c in opts.tau_c_candidates_s)
    head = (f"no beta_bar <= {opts.beta_bar_max:g} with tau_c in {tried} s keeps every operating "
            f"point stable with gain margin {opts.gain_margin:g} and its slowest mode faster than "
            f"{opts.min_decay_rate_1_s:g} 1/s")
    stable = [(tc, b) for tc, b in bests if b[1] is not None]
    m = pm.model
    dof = pm.units[index].hinge_dof
    joint = f" (the joint's damping {m.dof_damping[dof]:.3g} N m s/rad, armature {m.dof_armature[dof]:.3g} kg m^2)"
    slow = _slow_model_mode(plants[0], pm, index, opts.min_decay_rate_1_s)
    if slow is not None:
        joint += (f"; the model itself has a mode decaying at {slow[0]:.3g} 1/s, mostly joint "
                  f"{slow[1]!r}, which no controller on this joint can speed up")
    others = [u.name for i, u in enumerate(pm.units) if i != index]
    if others:
        joint += (f"; its loop is coupled to unit(s) {', '.join(others)} under their recommended "
                  "settings (decentralised TDE loops interact through the mass matrix)")
    if not stable:
        return head + ": none is stable with that margin" + joint
    tc, (rate, bb, k) = max(stable, key=lambda item: item[1][0])
    p = points[k]
    return (head + f"; best: tau_c = 1/{1 / tc:.3g} s, beta_bar = {bb:.3g}: slowest mode "
            f"{rate:.3g} 1/s at theta = {p.theta_rad:.3g} rad ({p.kind}), short by "
            f"{opts.min_decay_rate_1_s - rate:.2g} 1/s" + joint)


def other_ranges(pm, index):
    """{unit index: (lo, hi) [rad]} of the model's other units: the range recorded by their own
    fit (``pneuseal:V:fit``), else their hinge's limits, else only their rest angle (omitted)."""
    m = pm.model
    out = {}
    for i, v in enumerate(pm.units):
        if i == index:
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
    return OperatingPoint(kind, float(t), float(th), gas_torque(params, x, th), x, V1 / V10, V2 / V20,
                          float(P1), float(P2), force, qpos.copy(), ctrl)


def run_check(pmodel, index, ref, rest, opts, params):
    """Nonlinear run of the fitted model on the reference from the equilibrium (other units hold)."""
    from .trajectories import Constant
    refs = [ref if i == index else Constant(float(rest[i])) for i in range(len(pmodel.units))]
    settle = min(2.0, opts.check_duration_s / 2)
    st = Settings(duration_s=opts.check_duration_s, control_period_s=opts.control_period_s,
                  settle_time_s=settle)
    try:
        res = runner.run(pmodel, references=refs, settings=st, initial=START)
        status = res.status
    except SimulationError as exc:
        res, status = exc.result, str(exc)
    out = {"status": status, "duration_s": opts.check_duration_s, "settle_s": settle}
    if res is not None and res.n_samples:
        met = res.metrics()[index]
        A1, A2, V10, V20, _, _, C = params.geometry()
        V1, V2 = gas.volumes(res.x[:, index], res.theta[:, index], A1, A2, V10, V20, C)
        out.update(rms_error_rad=met["rms_error_rad"], max_abs_error_rad=met["max_abs_error_rad"],
                   rms_force_n=met["rms_force_n"], max_abs_force_n=met["max_abs_force_n"],
                   min_volume_ratio=float(min((V1 / V10).min(), (V2 / V20).min())),
                   samples=res.n_samples)
        cfg = pmodel.units[index].controller_defaults
        cs = _controllers(pmodel, index, cfg["beta_bar"], cfg["tau_c"], opts.control_period_s)
        rows = along_run(pmodel, index, res, cs, every_s=0.2)
        if rows:
            out.update(max_beta_over_beta_bar=max(r[5] for r in rows) / cfg["beta_bar"],
                       max_spectral_radius=max(r[6] for r in rows))
    return out


def along_run(pmodel, index, result, controllers, every_s=0.1, max_points=60):
    """Linearised loop at states a run visited: (t, theta, x, V1/V10, V2/V20, beta, rho) rows.

    The recorded hinge angle and piston position of unit ``index`` (the other joints placed at
    their equilibrium for that angle, velocities zero) are linearised by ``linearize_at`` and
    closed with ``controllers``. This is where a loop stable at rest loses stability: beta
    follows the compression the motion needs, not the static one.
    """
    dt = result.settings["control_period_s"]
    step = max(1, int(round(every_s / dt)))
    ks = list(range(0, result.n_samples, step))[:max_points]
    u = pmodel.units[index]
    rest = _rest_angles(pmodel, index)
    A1, A2, V10, V20, _, _, C = u.params.geometry()
    rows = []
    for k in ks:
        th, x = float(result.theta[k, index]), float(result.x[k, index])
        a = rest.copy()
        a[index] = th
        try:
            eq = equilibrium.solve(pmodel, a)
        except ParameterError:
            continue
        q = eq.qpos.copy()
        q[u.slide_qpos] = x
        V1, V2 = gas.volumes(x, th, A1, A2, V10, V20, C)
        if min(V1, V2) <= 0:
            break
        plant = linearize_at(pmodel, q, ctrl=eq.ctrl)
        rho = closed_loop(plant, controllers, dt).spectral_radius
        rows.append((float(result.t[k]), th, x, V1 / V10, V2 / V20, float(plant.beta()[index]), rho))
    return rows


def write(result, out_path, report_prefix=None):
    """Write the fitted model (full precision) and its report (Markdown and CSV); returns paths."""
    from pathlib import Path
    out = Path(out_path)
    prefix = Path(report_prefix) if report_prefix else out.with_suffix("")
    md, cv = Path(f"{prefix}.fit.md"), Path(f"{prefix}.fit.csv")
    out.write_text(build.to_xml(result.spec))
    md.write_text(result.to_markdown())
    cv.write_text(result.to_csv())
    return out, md, cv
