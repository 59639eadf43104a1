"""The mutation run's list stays aimed at the code: every snippet it mutates is found exactly once.

``scripts/mutations.py`` refuses to start when a snippet is missing (a mutation of nothing would
count as killed by nothing), so a snippet that drifted from the code it was written against
breaks the whole run, and nothing else notices: the run is not part of CI. This check is.
"""

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "mutations.py"


def _mutations_module():
    spec = importlib.util.spec_from_file_location("mutations_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_mutation_snippet_is_found_exactly_once():
    mutations = _mutations_module()
    assert len(mutations.MUTATIONS) >= 36
    mutations.check_snippets(mutations.MUTATIONS)  # SystemExit naming the stale ones


def test_a_stale_snippet_is_reported():
    mutations = _mutations_module()
    name, path, original, replacement, tests = mutations.MUTATIONS[0]
    try:
        mutations.check_snippets([(name, path, original + "# not in the file", replacement, tests)])
    except SystemExit as exc:
        assert name in str(exc)
    else:
        raise AssertionError("a snippet that is not in the file passed the check")
