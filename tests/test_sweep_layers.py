"""The sweep modules' imports point one way: cli -> sweep -> sweep_figures / sweep_recording ->
sweep_plan -> run_options, imports inside functions included; none uses argparse internals."""

import ast
from pathlib import Path

import pneuseal_mj

PACKAGE = Path(pneuseal_mj.__file__).parent
# each module and the modules below it (it may import those, and no other of these)
LAYERS = {
    "cli": {"sweep", "sweep_figures", "sweep_recording", "sweep_plan", "run_options"},
    "sweep": {"sweep_figures", "sweep_recording", "sweep_plan", "run_options"},
    "sweep_figures": {"sweep_plan", "run_options"},
    "sweep_recording": {"sweep_plan", "run_options"},
    "sweep_plan": {"run_options"},
    "run_options": set(),
}


def imported(module):
    """The pneuseal_mj modules ``module`` imports anywhere in its source (functions included)."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pneuseal_mj."):
            out.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            out.update(
                a.name.split(".")[1] for a in node.names if a.name.startswith("pneuseal_mj.")
            )
    return out


def test_the_sweep_modules_import_only_downwards():
    for module, below in LAYERS.items():
        wrong = (imported(module) & set(LAYERS)) - below
        assert not wrong, f"{module} imports {sorted(wrong)}, which are not below it"


def test_no_argparse_internals():
    for module in LAYERS:
        source = (PACKAGE / f"{module}.py").read_text()
        assert "argparse._" not in source and "._actions" not in source, module
