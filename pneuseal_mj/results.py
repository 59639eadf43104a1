"""Saving results: npz with one array per quantity, and the run's settings as JSON inside.

Contract (scripts depend on it): ``t`` [s] and, per quantity in ``simulation.SERIES``, a float
array (``theta`` [rad], ``theta_ref`` [rad], ``x`` [m], ``force`` [N], ``p1``/``p2`` [Pa], ...).
With one pneumatic unit each array is 1-D (n,); with several it is (n, n_units) with columns in
the order of ``unit_names``. Row k is the state at t_k = k L and the command computed at t_k.
Controller internals are saved as ``<unit>.<signal>`` (1-D). ``settings_json`` holds the
settings, ``status`` "completed" or the message that stopped the run.
"""

import json

import numpy as np

from .errors import ParameterError


def jsonable(obj):
    """``obj`` with numpy scalars/arrays and other values turned into JSON types."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def save_npz(result, path):
    arrays = {"t": result.t}
    single = len(result.unit_names) == 1
    for name, arr in result.series.items():
        arrays[name] = arr[:, 0] if single else arr
    arrays["error"] = arrays["theta_ref"] - arrays["theta"]
    for unit, sig in zip(result.unit_names, result.signals):
        for name, arr in sig.items():
            arrays[f"{unit}.{name}"] = arr
            if single:
                arrays.setdefault(name, arr)
    arrays["unit_names"] = np.array(result.unit_names)
    arrays["settings_json"] = np.array(json.dumps(jsonable(result.settings)))
    arrays["status"] = np.array(result.status)
    arrays["metrics_json"] = np.array(json.dumps(jsonable(result.metrics())))
    try:
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    except OSError as exc:
        raise ParameterError(f"cannot write {path}: {exc.strerror}") from None
    return path


def load_npz(path):
    """Read an npz written by ``save_npz`` into a dict (settings decoded)."""
    with np.load(path) as z:
        out = {k: z[k] for k in z.files}
    out["settings"] = json.loads(str(out.pop("settings_json")))
    out["metrics"] = json.loads(str(out.pop("metrics_json")))
    out["status"] = str(out["status"])
    return out
