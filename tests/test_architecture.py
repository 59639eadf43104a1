"""The layer contract of docs/ARCHITECTURE.md, read from the source: imports point down, not round.

Every import statement of every module is parsed with ``ast``, those inside functions included
(a lazy import is still a dependency). A module may import its own layer or one below; the
controllers import nothing of ``pneuseal_mj``; no module uses another's private names; and the
graph has no cycle. The lazy table of
``pneuseal_mj/__init__.py`` (``importlib.import_module`` on a name from ``_API``) is not an
import statement, so it is the one way up the layers, as intended: ``import pneuseal_mj``
stays cheap and ``ps.run`` still works.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# folder -> the package it installs as (setup.py)
PACKAGES = {"pneuseal_mj": "pneuseal_mj", "controllers": "pneuseal_mj.controllers"}
CONTROLLERS = "pneuseal_mj.controllers"

# lowest first; a module may import modules of its own layer or of a lower one
LAYERS = {
    "support": {"pneuseal_mj", "errors", "files", "memory", "gl_backend", "progress"},
    "physics": {"gas", "friction", "disturbance", "schema", "metrics", "trajectories"},
    "model and callback": {
        "params",
        "mjcf",
        "model",
        "overrides",
        "struct_layout",
        "callback_kernel",
        "callback_cache",
        "callback",
        "build",
        "equilibrium",
    },
    "plants": {"observation", "reference_plant", "native_step", "plants"},
    "loop": {
        "sensors",
        "registry",
        "recorder",
        "results",
        "sampling",
        "simulation",
        "loop_build",
        "runner",
        "batch",
    },
    "applications": {
        "__main__",
        "cli",
        "run_options",
        "sweep",
        "perturb",
        "envs",
        "fit",
        "linearize",
        "rerun",
        "studies",
        "render",
        "video",
        "live",
    },
}
# A subpackage is one application: its modules share its layer (their order inside it is
# checked by test_sweep_layers.py for the sweep).
SUBPACKAGES = {"studies", "sweep", "rerun", "envs"}
# The controllers are beside the physics: pure Python/numpy, they import nothing of pneuseal_mj.
CONTROLLERS_LAYER = "physics"


KNOWN_PRIVATE_USES = set()  # none left: a module uses another's public names only


def modules():
    found = {}
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join([package, *parts])] = path
    return found


def imported(module, path, known):
    """Project modules ``module`` imports anywhere in its source (functions included)."""
    is_package = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                if not is_package:
                    parts.pop()
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:  # a name inside a module -> that module
                name = name.rpartition(".")[0]
            if name and name != module:
                out.add(name)
    return out


def private_uses(module, path, known):
    """(module, "other._name") for each private name of another project module used here."""
    is_package = path.name == "__init__.py"
    bound, out = {}, set()
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name in known and a.asname:
                    bound[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = module.split(".")
                if not is_package:
                    parts.pop()
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            for a in node.names:
                if f"{base}.{a.name}" in known:
                    bound[a.asname or a.name] = f"{base}.{a.name}"
                elif base in known and a.name.startswith("_") and not a.name.startswith("__"):
                    out.add((module, f"{base}.{a.name}"))
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in bound
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and bound[node.value.id] != module
        ):
            out.add((module, f"{bound[node.value.id]}.{node.attr}"))
    return out


MODULES = modules()
GRAPH = {m: imported(m, p, MODULES) for m, p in MODULES.items()}


def layer(module):
    if module == CONTROLLERS or module.startswith(CONTROLLERS + "."):
        return CONTROLLERS_LAYER
    short = module.removeprefix("pneuseal_mj.") if module != "pneuseal_mj" else module
    short = short.split(".")[0] if short.split(".")[0] in SUBPACKAGES else short
    for name, members in LAYERS.items():
        if short in members:
            return name
    raise AssertionError(
        f"{module} has no layer: add it to LAYERS here and to docs/ARCHITECTURE.md"
    )


RANK = {name: i for i, name in enumerate(LAYERS)}


def cycles(graph):
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, found, counter = {}, {}, set(), [], [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    component = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        component.add(w)
                        if w == v:
                            break
                    if len(component) > 1:
                        found.append(component)
    return found


def test_the_parser_sees_imports_inside_functions():
    # cli imports rerun.log only inside a function: the contract must still see it
    assert "pneuseal_mj.rerun.log" in GRAPH["pneuseal_mj.cli"]
    assert "pneuseal_mj.controllers.linsys" in GRAPH["pneuseal_mj.controllers.eso"]  # a sibling
    assert "pneuseal_mj.sweep.spec" in GRAPH["pneuseal_mj.sweep.figures"]
    assert "pneuseal_mj.batch" in GRAPH["pneuseal_mj.sweep.execute"]  # two levels up
    assert "pneuseal_mj.studies.paper" in GRAPH["pneuseal_mj.studies.fig4"]
    assert len(MODULES) > 40


def test_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [{"a", "b", "c"}]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_every_module_has_a_layer():
    for module in MODULES:
        layer(module)


def test_imports_point_down_the_layers():
    upward = [
        f"{a} ({layer(a)}) imports {b} ({layer(b)})"
        for a, targets in GRAPH.items()
        for b in targets
        if RANK[layer(b)] > RANK[layer(a)]
    ]
    assert not upward, "imports against the layers:\n" + "\n".join(sorted(upward))


def test_controllers_import_nothing_of_the_simulation():
    outside = [
        f"{a} imports {b}"
        for a, targets in GRAPH.items()
        if a.startswith(CONTROLLERS)
        for b in targets
        if not b.startswith(CONTROLLERS)
    ]
    assert not outside, outside


def test_no_import_cycles():
    found = cycles(GRAPH)
    assert not found, "import cycles: " + "; ".join(" <-> ".join(sorted(c)) for c in found)


def test_no_module_uses_another_modules_private_names():
    found = set().union(*(private_uses(m, p, MODULES) for m, p in MODULES.items()))
    new = sorted(found - KNOWN_PRIVATE_USES)
    assert not new, "private names used across modules: " + ", ".join(
        f"{a} uses {b}" for a, b in new
    )
    gone = sorted(KNOWN_PRIVATE_USES - found)
    assert not gone, f"no longer used, drop from KNOWN_PRIVATE_USES: {gone}"


def test_the_private_name_check_sees_both_forms(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from . import fit\nfrom .runner import _hidden\nfit._with_unit(1)\n")
    known = {"pneuseal_mj", "pneuseal_mj.fit", "pneuseal_mj.runner", "pneuseal_mj.m"}
    assert private_uses("pneuseal_mj.m", src, known) == {
        ("pneuseal_mj.m", "pneuseal_mj.fit._with_unit"),
        ("pneuseal_mj.m", "pneuseal_mj.runner._hidden"),
    }
