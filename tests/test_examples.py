"""The README's worked example runs and tracks: it cannot rot silently."""

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "make_elbow_pneumatic.py"


def test_make_elbow_pneumatic_example(tmp_path):
    spec = importlib.util.spec_from_file_location("example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    result = mod.main([str(tmp_path / "elbow_pneumatic.xml")])
    assert (tmp_path / "elbow_pneumatic.xml").is_file()
    m = result.metrics()[0]
    assert result.status == "completed" and m["unit"] == "elbow"
    # a forearm close to the paper's link (I ~ 0.037 kg m^2, mgh ~ 1.8 N m): paper-level tracking
    assert m["rms_error_rad"] < 1e-3
