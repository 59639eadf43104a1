"""A plain `pneuseal simulate` imports only what it needs: no Rerun, plotting, SciPy, Gymnasium,
Ray, and with the compiled callback cached, no numba."""

import json
import subprocess
import sys

import pytest

from pneuseal_mj import callback

PROBE = """
import json, sys
from pneuseal_mj import cli
rc = cli.main(["simulate", "--duration", "0.01", "--quiet", "--out", sys.argv[1]])
print(json.dumps({"rc": rc, "modules": sorted(sys.modules)}))
"""

# third-party packages a run without --rrd/--rerun has no use for, and the project's own
# modules of other commands
NOT_NEEDED = {
    "rerun",
    "matplotlib",
    "scipy",
    "gymnasium",
    "ray",
    "pyarrow",
    "numba",
    "hypothesis",
    "tqdm",
    "pneuseal_mj.fit",
    "pneuseal_mj.sweep",
    "pneuseal_mj.studies",
    "pneuseal_mj.rerun.log",
    "pneuseal_mj.callback_kernel",
}


@pytest.mark.slow
def test_a_plain_simulation_imports_only_what_it_needs(tmp_path):
    callback.compiled_callback()  # the cache is filled (this checkout's, or PNEUSEAL_CACHE_DIR)
    out = subprocess.run(
        [sys.executable, "-c", PROBE, str(tmp_path / "r.npz")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout.strip().splitlines()[-1])
    assert seen["rc"] == 0 and (tmp_path / "r.npz").is_file()
    loaded = {m for m in seen["modules"] if m in NOT_NEEDED or m.split(".")[0] in NOT_NEEDED}
    assert not loaded
    assert (
        "llvmlite.binding" in seen["modules"] and "mujoco" in seen["modules"]
    )  # what it does need


def test_every_command_is_still_on_the_full_command_line():
    from pneuseal_mj import cli

    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    assert {"simulate", "fit", "reproduce", "sweep", "sweep-command"} <= set(sub.choices)
    sub = next(a for a in cli.build_parser(simulate_only=True)._actions if a.dest == "command")
    assert set(sub.choices) == {"simulate"}
