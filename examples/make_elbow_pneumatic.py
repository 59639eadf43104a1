"""Worked example (README): make the elbow of your own MJCF model pneumatic and control it.

    python examples/make_elbow_pneumatic.py [OUT.xml]

Writes the pneumatic model (default: out/elbow_pneumatic.xml under the working directory;
out/ is git-ignored) and prints the tracking metrics of a 4 s TDE run.
"""

import sys
from pathlib import Path

import mujoco

from pneuseal_mj import build, runner
from pneuseal_mj.model import PneumaticModel
from pneuseal_mj.params import UnitParams
from pneuseal_mj.simulation import Settings


def make(out_path):
    spec = mujoco.MjSpec.from_file(str(Path(__file__).with_name("elbow.xml")))
    build.use_paper_options(spec)  # RK4 at 0.1 ms, contacts off
    build.add_pneumatic_unit(
        spec,
        "elbow",
        "elbow",
        UnitParams(),  # Table 1 unit
        controller_defaults={"beta_bar": 250.0},
    )
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    Path(out_path).write_text(build.to_xml(spec))  # full-precision MJCF, complete on its own
    return PneumaticModel.load(out_path)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    pmodel = make(argv[0] if argv else "out/elbow_pneumatic.xml")
    result = runner.run(pmodel, settings=Settings(duration_s=4.0))
    for m in result.metrics():
        print(
            f"{m['unit']}: RMS error {m['rms_error_rad']:.2e} rad, "
            f"max |F_m| {m['max_abs_force_n']:.0f} N"
        )
    return result


if __name__ == "__main__":
    main()
