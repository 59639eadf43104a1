"""The sweep's modules import one way: cli -> sweep.execute -> sweep.figures / sweep.recording ->
sweep.spec -> run_options, imports inside functions included; none uses argparse internals."""

from test_architecture import GRAPH, MODULES

# each module and the modules below it (it may import those, and no other of these)
LAYERS = {
    "cli": {"sweep.execute", "sweep.figures", "sweep.recording", "sweep.spec", "run_options"},
    "sweep.execute": {"sweep.figures", "sweep.recording", "sweep.spec", "run_options"},
    "sweep.figures": {"sweep.spec", "run_options"},
    "sweep.recording": {"sweep.spec", "run_options"},
    "sweep.spec": {"run_options"},
    "run_options": set(),
}


def imported(module):
    return {m.removeprefix("pneuseal_mj.") for m in GRAPH[f"pneuseal_mj.{module}"]}


def test_the_sweep_modules_import_only_downwards():
    for module, below in LAYERS.items():
        wrong = (imported(module) & set(LAYERS)) - below
        assert not wrong, f"{module} imports {sorted(wrong)}, which are not below it"


def test_every_sweep_module_is_ordered_here():
    inside = {m.removeprefix("pneuseal_mj.") for m in MODULES if m.startswith("pneuseal_mj.sweep.")}
    assert inside <= set(LAYERS), f"not ordered in LAYERS: {sorted(inside - set(LAYERS))}"


def test_no_argparse_internals():
    for module in LAYERS:
        source = MODULES[f"pneuseal_mj.{module}"].read_text()
        assert "argparse._" not in source and "._actions" not in source, module
