"""The curated API of pneuseal_mj/__init__.py: cheap to import, each name its module's object."""

import importlib
import subprocess
import sys

import pytest

import pneuseal_mj


def test_import_loads_neither_mujoco_nor_numpy():
    code = (
        "import sys, pneuseal_mj\n"
        "print(sorted(m for m in ('mujoco', 'numpy', 'numba', 'rerun', 'gymnasium') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("name", pneuseal_mj.__all__)
def test_every_public_name_is_its_modules_object(name):
    value = getattr(pneuseal_mj, name)
    if name in pneuseal_mj._API:
        module, attribute = pneuseal_mj._API[name]
        assert value is getattr(importlib.import_module(f"pneuseal_mj.{module}"), attribute)
    assert name in dir(pneuseal_mj)


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such"):
        _ = pneuseal_mj.no_such


def test_the_api_runs_a_simulation():
    r = pneuseal_mj.run(
        pneuseal_mj.PneumaticModel.load(pneuseal_mj.model_path()),
        settings=pneuseal_mj.Settings(duration_s=0.05),
    )
    assert isinstance(r, pneuseal_mj.SimulationResult) and r.status == "completed"


def test_the_readmes_api_example_runs_and_prints_what_it_says(capsys, monkeypatch):
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    blocks = [
        b
        for b in re.findall(r"```python\n(.*?)```", (root / "README.md").read_text(), re.S)
        if "import pneuseal_mj as ps" in b
    ]
    assert len(blocks) == 1
    monkeypatch.chdir(root)  # the example's paths are the checkout's
    namespace = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)  # noqa: S102  the README's example
    namespace["env"].close()
    said = blocks[0].strip().splitlines()[-1].removeprefix("# ")
    assert capsys.readouterr().out.strip() == said
