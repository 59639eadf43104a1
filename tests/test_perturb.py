"""perturb.py: the one parser, checker and drawer of perturbations, for the sweep and the envs."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from pneuseal_mj import envs, perturb
from pneuseal_mj.errors import ParameterError, SweepSpecError
from pneuseal_mj.sweep import spec as sweep_plan

ROBUSTNESS = Path(__file__).resolve().parents[1] / "docs" / "sweeps" / "robustness_tde.toml"


def test_the_robustness_sweeps_draws_are_those_of_before_the_merge_of_the_two_parsers():
    # Golden values: computed by the sweep's own _standard_draws/drawn (commit 87132a9, before
    # perturb.py took them over) for all 200 samples x 15 parameters of robustness_tde.toml.
    p = sweep_plan.plan(ROBUSTNESS)
    h = hashlib.sha256()
    for point in p.points:
        for s in range(p.samples):
            for k, v in sweep_plan.drawn(p, point, s).items():
                h.update(k.encode())
                h.update(np.float64(v).tobytes())
    assert h.hexdigest() == "83f3650998b7ac6428341f70ba6599ebb09c837181dde68257ca173d0e6284b5"
    assert sweep_plan.drawn(p, p.points[0], 0)["sea.area_front_m2"] == 0.0009490071244404177
    assert sweep_plan.drawn(p, p.points[0], 199)["sea.piston_coulomb_n"] == 1.860121717541754


@pytest.mark.parametrize(
    "entry,match",
    [
        ({"relative": 0.5, "distribution": "normal"}, "normal distribution"),
        ({"relative": 1.5}, "relative = 1.5"),
        ({"relative": 0}, "relative"),
    ],
)
def test_sweep_and_env_refuse_the_same_spec_with_the_same_message(tmp_path, entry, match):
    name = "sea.piston_coulomb_n"
    with pytest.raises(ParameterError, match=match) as from_env:
        envs.PneumaticSEAEnv(duration_s=0.01, perturb={name: entry})
    fields = ", ".join(f"{k} = {v!r}".replace("'", '"') for k, v in entry.items())
    spec = tmp_path / "s.toml"
    spec.write_text(f'[perturb]\nsamples = 2\n"{name}" = {{ {fields} }}\n')
    with pytest.raises(SweepSpecError) as from_sweep:
        sweep_plan.plan(spec)
    assert str(from_sweep.value) == str(from_env.value)


def test_standard_draws_are_one_stream_per_name():
    a, b = perturb.parse_spec(
        {"sea.area_front_m2": {"relative": 0.1}, "sea.area_back_m2": {"relative": 0.1}}
    )
    assert not np.array_equal(perturb.standard_draws(3, a, 5), perturb.standard_draws(3, b, 5))
    # the first samples do not depend on how many are drawn
    assert np.array_equal(perturb.standard_draws(3, a, 5), perturb.standard_draws(3, a, 9)[:5])
