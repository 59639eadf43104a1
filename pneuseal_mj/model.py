"""Loading MJCF models and giving their pneumatic units named accessors.

A ``PneumaticModel`` wraps one ``mujoco.MjModel`` and the units declared in its ``<custom>``
section (format: ``mjcf.py``). It knows, per unit, the qpos/dof addresses of the slide and the
hinge and the actuator that drives the slide.
"""

import importlib.resources
from pathlib import Path

import mujoco
import numpy as np

from .callback import userdata_size
from .errors import ModelError
from .mjcf import PREFIX, find_units, reserve_optional_slots, unit_of_text

DEFAULT_MODEL = "pneumatic_sea/pneumatic_sea.xml"
# beside each model: floor, light and camera around <include file="MODEL.xml"/>, for viewing
SCENE = "scene.xml"


# models/ beside pneuseal_mj/ in a source checkout; installed (also editable), the same folder
# is the package pneuseal_mj.models (pyproject's package-dir)
_CHECKOUT_MODELS = Path(__file__).resolve().parent.parent / "models"


def models_dir():
    """Folder holding the bundled MJCF models (installed package, or a checkout on sys.path)."""
    try:
        return Path(str(importlib.resources.files("pneuseal_mj.models")))
    except ModuleNotFoundError:
        # not installed: only a checkout's own models/, never another folder named models
        if (_CHECKOUT_MODELS / DEFAULT_MODEL).is_file():
            return _CHECKOUT_MODELS
        raise ModelError(
            "pneuseal_mj.models is not installed and no models/ folder is beside "
            f"pneuseal_mj/ ({_CHECKOUT_MODELS}): install the package (pip install -e .)"
        ) from None


def model_path(name=DEFAULT_MODEL):
    """Path of a bundled model, e.g. ``model_path("pneumatic_sea/pneumatic_sea.xml")``."""
    path = models_dir() / name
    if not path.is_file():
        raise ModelError(f"no bundled model {name!r} in {models_dir()}")
    return path


def bundled_models():
    """Every model under ``models/`` (one folder per model; its ``scene.xml`` is not a model)."""
    return sorted(p for p in models_dir().glob("*/*.xml") if p.name != SCENE)


def reserve_userdata(spec):
    """Make ``spec`` compile to a model with room for the pneumatic userdata block."""
    spec.nuserdata = max(
        spec.nuserdata,
        userdata_size(max(1, sum(unit_of_text(t.name) is not None for t in spec.texts))),
    )
    return spec


def _compile(make_spec, where):
    try:
        return reserve_optional_slots(reserve_userdata(make_spec())).compile()
    except ValueError as exc:
        # MuJoCo's message spans lines ("XML parse error 8:", then the reason): keep it all, on one.
        reason = (
            " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
            or "unknown error"
        )
        raise ModelError(f"{where}: malformed MJCF: {reason}") from None


class PneumaticModel:
    """An MjModel plus its pneumatic units.

    ``PneumaticModel.load(path)`` reads an MJCF file and ``from_xml_string(xml)`` a text;
    ``PneumaticModel(mjmodel, source=...)`` wraps a model built in memory (for instance with
    ``mujoco.MjSpec``; ``build.add_pneumatic_unit`` reserves the userdata it needs).

    The compiled callback keeps each simulation's switches, unit layout and collapse status in
    the last ``callback.userdata_size(n_units)`` entries of ``mjData.userdata``, so the model needs
    ``nuserdata`` at least that large; loading through this class adds them when the file has
    fewer, and the polytropic exponent's slot (n = 1) to every gas numeric without one.
    """

    def __init__(self, mjmodel, source="<in memory>"):
        self.model = mjmodel
        self.source = str(source)
        if mjmodel.signature == 0:
            # The compiled callback ignores signature-0 models (the compiler's own calls while a
            # model is being built); such a model would silently get no pneumatic forces.
            raise ModelError(
                f"{self.source}: the model has no compilation signature (an unpickled or copied "
                "MjModel?); load or compile it again, e.g. PneumaticModel.from_xml_string"
            )
        self.units = find_units(mjmodel)
        if not self.units:
            raise ModelError(
                f'{self.source}: no pneumatic unit declared (<text name="{PREFIX}NAME">)'
            )
        need = userdata_size(len(self.units))
        if mjmodel.nuserdata < need:
            raise ModelError(
                f'{self.source}: the model needs nuserdata >= {need} (<size nuserdata="{need}"/>) '
                f"for the pneumatic callback's per-simulation state, has {mjmodel.nuserdata}; "
                "load it with "
                "PneumaticModel.load / from_xml_string or build it with build.add_pneumatic_unit"
            )
        # The model's own name (<mujoco model="...">) is the first entry of the names buffer.
        self.name = bytes(mjmodel.names).split(b"\0", 1)[0].decode() or "model"

    @classmethod
    def load(cls, path=None):
        path = Path(path) if path is not None else model_path()
        if path.is_dir():
            raise ModelError(f"model path {path} is a directory, not an MJCF file")
        if not path.is_file():
            raise ModelError(f"model file not found: {path}")
        return cls(_compile(lambda: mujoco.MjSpec.from_file(str(path)), path), source=path)

    @classmethod
    def from_xml_string(cls, xml, source="<in memory>"):
        """A model from MJCF text (the userdata it needs added, as ``load`` does)."""
        return cls(_compile(lambda: mujoco.MjSpec.from_string(xml), source), source=source)

    @property
    def timestep(self):
        return float(self.model.opt.timestep)

    @property
    def unit_names(self):
        return [u.name for u in self.units]

    def unit(self, name):
        for u in self.units:
            if u.name == name:
                return u
        raise KeyError(f"no pneumatic unit {name!r}; units: {self.unit_names}")

    def make_data(self):
        return mujoco.MjData(self.model)

    def set_state(self, data, x=None, theta=None, qvel=None, qpos=None):
        """Set each unit's piston position [m] and hinge angle [rad] (sequences, one per unit),
        after the full configuration ``qpos`` if given."""
        mujoco.mj_resetData(self.model, data)
        if qpos is not None:
            data.qpos[:] = qpos
        for i, u in enumerate(self.units):
            if x is not None:
                data.qpos[u.slide_qpos] = x[i]
            if theta is not None:
                data.qpos[u.hinge_qpos] = theta[i]
        if qvel is not None:
            data.qvel[:] = qvel

    def index_arrays(self):
        """Integer arrays (slide_qpos, slide_dof, hinge_qpos, hinge_dof, actuator), one per unit."""
        cols = zip(
            *[
                (u.slide_qpos, u.slide_dof, u.hinge_qpos, u.hinge_dof, u.actuator)
                for u in self.units
            ],
            strict=True,
        )
        return tuple(np.array(c, dtype=np.intp) for c in cols)
