"""The documentation: links that resolve, an API page for every module, a build without warnings."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def relative_links(path):
    for target in LINK.findall(path.read_text()):
        if "://" in target or target.startswith(("#", "mailto:")):
            continue
        yield target.split("#")[0]


@pytest.mark.parametrize(
    "page", ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md"))]
)
def test_relative_links_resolve(page):
    path = ROOT / page
    missing = [t for t in relative_links(path) if t and not (path.parent / t).exists()]
    assert not missing, f"{page} links to missing files: {missing}"


def test_the_link_check_sees_a_broken_link(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("see [the guide](GUIDE.md#top) and [the site](https://example.org)\n")
    assert list(relative_links(page)) == ["GUIDE.md"]


def test_every_module_has_an_api_page():
    documented = set()
    for page in (ROOT / "docs" / "api").glob("*.md"):
        documented |= set(re.findall(r"^::: (\S+)$", page.read_text(), re.M))
    modules = set()
    # the reference is read from the folders (mkdocstrings' paths: [.]): controllers/ is
    # documented as controllers.*, though it installs as pneuseal_mj.controllers
    for folder, package in (("pneuseal_mj", "pneuseal_mj"), ("controllers", "controllers")):
        for path in (ROOT / folder).rglob("*.py"):
            parts = list(path.relative_to(ROOT / folder).with_suffix("").parts)
            if parts[-1] == "__main__":
                continue
            if parts[-1] == "__init__":
                parts.pop()
            modules.add(".".join([package, *parts]))
    assert not modules - documented, (
        f"no API page lists {sorted(modules - documented)} (docs/api/*.md)"
    )
    assert not documented - modules, (
        f"API pages list modules that do not exist: {sorted(documented - modules)}"
    )


def mkdocs(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
    )


@pytest.mark.slow
def test_the_docs_build_without_warnings(tmp_path):
    # --strict turns every warning (a broken link, a docstring griffe cannot parse) into a failure;
    # not with --quiet, which hides the warnings from the count (measured: exit 0 on a broken link)
    done = mkdocs("--site-dir", str(tmp_path / "site"), cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    api = (tmp_path / "site" / "api" / "controllers.html").read_text()
    assert "hold_ramp" in api and "Exact discretisation of x" in api  # generated from the docstring


@pytest.mark.slow
def test_a_strict_build_fails_on_a_broken_link(tmp_path):
    # negative control for the build above: the same mkdocs, one page, one broken link
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text("# x\n\n[gone](GONE.md)\n")
    (tmp_path / "mkdocs.yml").write_text("site_name: x\n")
    done = mkdocs(cwd=tmp_path)
    assert done.returncode != 0 and "GONE.md" in done.stdout + done.stderr
