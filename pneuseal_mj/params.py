"""Parameters of one pneumatic unit, and how they are stored inside an MJCF model.

A unit named ``U`` lives in the model's ``<custom>`` section, so a model file is complete:

    <text    name="pneuseal:U"             data="slide=<slide joint> hinge=<hinge joint>"/>
    <numeric name="pneuseal:U:gas"         data="A1 A2 V10 V20 m1 m2 R T delta r_out r_in P_atm [n]"/>
    <numeric name="pneuseal:U:friction"    data="hinge_viscous hinge_coulomb piston_viscous piston_coulomb"/>
    <numeric name="pneuseal:U:disturbance" data="hinge_amp hinge_omega hinge_phase piston_amp piston_omega piston_phase"/>
    <text    name="pneuseal:U:controller"  data="beta_bar=400 tau_c=0.05"/>   (optional)

The optional 13th gas value ``n`` is the polytropic exponent (absent: 1, isothermal, the
paper's gas; 1.4: adiabatic air). The optional controller text holds the model author's recommended controller settings for that
joint (keyword=value, numbers); command-line or Python options override them.

Units (SI): areas m^2, volumes m^3, air masses kg, R J/(kg K), T K, lengths m, pressure Pa;
hinge friction N m s/rad and N m, piston friction N s/m and N; disturbance amplitudes N m
(hinge) and N (piston), angular frequencies rad/s, phases rad.
"""

import math
from dataclasses import dataclass, fields, replace

from . import gas
from .errors import ModelError

PREFIX = "pneuseal:"

GAS_FIELDS = (
    "area_front_m2", "area_back_m2", "volume_front_m3", "volume_back_m3",
    "air_mass_front_kg", "air_mass_back_kg", "gas_constant_j_per_kg_k", "temperature_k",
    "vane_thickness_m", "vane_outer_radius_m", "vane_inner_radius_m", "ambient_pressure_pa",
)
FRICTION_FIELDS = (
    "hinge_viscous_nms_per_rad", "hinge_coulomb_nm", "piston_viscous_ns_per_m", "piston_coulomb_n",
)
DISTURBANCE_FIELDS = (
    "hinge_disturbance_nm", "hinge_disturbance_omega_rad_s", "hinge_disturbance_phase_rad",
    "piston_disturbance_n", "piston_disturbance_omega_rad_s", "piston_disturbance_phase_rad",
)
GROUPS = {"gas": GAS_FIELDS, "friction": FRICTION_FIELDS, "disturbance": DISTURBANCE_FIELDS}
# An optional value after the gas group: stored only when it differs from 1 (isothermal), so
# models without it keep their layout.
POLYTROPIC_FIELD = "polytropic_exponent"


@dataclass(frozen=True)
class UnitParams:
    """One pneumatic unit. Defaults are Table 1 of the paper and the uncertainties of Section 4.

    Table 1 lists the vane dimensions a = 0.04 m and b = 0.02 m as *diameters*; the radii are
    half of that. Only with radii 0.02/0.01 m does the linearised plant reproduce the paper's
    beta of about 152 (see README, "Choices where the paper is ambiguous").
    """

    slide_joint: str = "piston_slide"
    hinge_joint: str = "link_hinge"
    area_front_m2: float = 0.0011
    area_back_m2: float = 0.0009
    volume_front_m3: float = 0.0003
    volume_back_m3: float = 0.0003
    air_mass_front_kg: float = 3.6123e-4
    air_mass_back_kg: float = 3.6123e-4
    gas_constant_j_per_kg_k: float = 287.0
    temperature_k: float = 293.0
    vane_thickness_m: float = 0.03
    vane_outer_radius_m: float = 0.02
    vane_inner_radius_m: float = 0.01
    ambient_pressure_pa: float = 101325.0
    hinge_viscous_nms_per_rad: float = 0.02
    hinge_coulomb_nm: float = 0.02
    piston_viscous_ns_per_m: float = 2.0
    piston_coulomb_n: float = 2.0
    hinge_disturbance_nm: float = 0.61
    hinge_disturbance_omega_rad_s: float = 60.0
    hinge_disturbance_phase_rad: float = 0.0
    piston_disturbance_n: float = 1.0
    piston_disturbance_omega_rad_s: float = 60.0
    piston_disturbance_phase_rad: float = math.pi / 2  # cos(60 t) = sin(60 t + pi/2)
    polytropic_exponent: float = 1.0   # n of P V^n = const; 1 = isothermal (the paper)

    # --- derived quantities -------------------------------------------------------------
    @property
    def swept_volume_m3_per_rad(self):
        return gas.swept_volume_per_radian(
            self.vane_thickness_m, self.vane_outer_radius_m, self.vane_inner_radius_m)

    @property
    def m1RT_j(self):
        return self.air_mass_front_kg * self.gas_constant_j_per_kg_k * self.temperature_k

    @property
    def m2RT_j(self):
        return self.air_mass_back_kg * self.gas_constant_j_per_kg_k * self.temperature_k

    def geometry(self):
        """(A1, A2, V10, V20, m1RT, m2RT, C): the arguments the ``gas`` functions share."""
        return (self.area_front_m2, self.area_back_m2, self.volume_front_m3,
                self.volume_back_m3, self.m1RT_j, self.m2RT_j, self.swept_volume_m3_per_rad)

    def without_friction(self):
        return replace(self, **{f: 0.0 for f in FRICTION_FIELDS})

    def without_coulomb_friction(self):
        return replace(self, hinge_coulomb_nm=0.0, piston_coulomb_n=0.0)

    def with_friction(self, friction):
        """``friction``: True (as given), False (none) or "viscous" (no Coulomb term)."""
        if friction == "viscous":
            return self.without_coulomb_friction()
        if friction is True:
            return self
        if friction is False:
            return self.without_friction()
        raise ValueError(f"friction must be True, False or 'viscous', got {friction!r}")

    def without_disturbance(self):
        return replace(self, hinge_disturbance_nm=0.0, piston_disturbance_n=0.0)

    def group(self, name):
        values = [float(getattr(self, f)) for f in GROUPS[name]]
        if name == "gas" and self.polytropic_exponent != 1.0:
            values.append(float(self.polytropic_exponent))
        return values

    def validate(self, where="unit"):
        """Raise ModelError naming the first unphysical value."""
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type is float or isinstance(v, float):
                if not math.isfinite(v):
                    raise ModelError(f"{where}: {f.name} = {v} is not finite")
        for name in GAS_FIELDS:
            if name != "ambient_pressure_pa" and getattr(self, name) <= 0:
                raise ModelError(f"{where}: {name} = {getattr(self, name)} must be > 0")
        if not self.polytropic_exponent > 0:
            raise ModelError(f"{where}: polytropic_exponent = {self.polytropic_exponent} must be > 0")
        if self.ambient_pressure_pa < 0:
            raise ModelError(f"{where}: ambient_pressure_pa must be >= 0")
        if self.vane_inner_radius_m >= self.vane_outer_radius_m:
            raise ModelError(f"{where}: vane_inner_radius_m must be smaller than vane_outer_radius_m")
        for name in FRICTION_FIELDS:
            if getattr(self, name) < 0:
                raise ModelError(f"{where}: {name} = {getattr(self, name)} must be >= 0")
        # Each value may be finite while the gas law at rest overflows (huge areas, tiny volumes).
        try:
            g, n = self.geometry(), self.polytropic_exponent
            rest = [*g, *gas.pressures(0.0, 0.0, *g, n), *gas.coupling(0.0, 0.0, *g, self.ambient_pressure_pa, n),
                    gas.stiffness_x(0.0, 0.0, *g, n), gas.stiffness_theta(0.0, 0.0, *g, n)]
        except (OverflowError, ZeroDivisionError):
            rest = [math.inf]
        if not all(math.isfinite(v) for v in rest):
            raise ModelError(f"{where}: the gas law overflows at rest (pressures or stiffnesses are not "
                             "finite): areas, volumes or air masses are out of any physical range")
        return self


def parse_joint_text(text, where):
    """Parse ``"slide=NAME hinge=NAME"`` into (slide, hinge)."""
    expected = f"expected data=\"slide=<joint> hinge=<joint>\", got {text!r}"
    pairs = {}
    for tok in text.split():
        key, sep, value = tok.partition("=")
        if key not in ("slide", "hinge"):
            raise ModelError(f"{where}: unknown key {key!r} ({expected})")
        if not sep or not value or key in pairs:
            raise ModelError(f"{where}: {expected}")
        pairs[key] = value
    if len(pairs) != 2:
        raise ModelError(f"{where}: {expected}")
    return pairs["slide"], pairs["hinge"]


def parse_controller_text(text, where):
    """Parse ``"key=value key=value"`` (numbers) into a dict of recommended controller settings."""
    out = {}
    for tok in text.split():
        key, sep, value = tok.partition("=")
        try:
            if not sep or not key:
                raise ValueError
            out[key] = float(value)
        except ValueError:
            raise ModelError(f"{where}: expected key=number pairs, got {tok!r}") from None
        if not math.isfinite(out[key]):
            raise ModelError(f"{where}: {key} = {value} is not finite")
    return out


def controller_text(settings):
    """Inverse of ``parse_controller_text``."""
    return " ".join(f"{k}={float(v)!r}" for k, v in settings.items())


def from_groups(slide, hinge, groups, where):
    """Build UnitParams from the three numeric groups, checking their lengths."""
    values = {}
    for name, names in GROUPS.items():
        data = groups.get(name)
        if data is None:
            raise ModelError(f"{where}: missing <numeric name=\"{where}:{name}\">")
        optional = (POLYTROPIC_FIELD,) if name == "gas" else ()
        if len(data) not in (len(names), len(names) + len(optional)):
            raise ModelError(
                f"{where}:{name} has {len(data)} values, expected {len(names)} ({' '.join(names)})"
                + (f" or {len(names) + 1} (... {optional[0]})" if optional else ""))
        values.update(zip(names + optional, (float(v) for v in data)))
    return UnitParams(slide_joint=slide, hinge_joint=hinge, **values).validate(where)
