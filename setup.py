"""Package discovery; everything else is in pyproject.toml.

``models/`` and ``controllers/`` stay at the top of the repository, where a reader looks for them,
and install inside the namespace as ``pneuseal_mj.models`` and ``pneuseal_mj.controllers`` (a
distribution named ``controllers`` exists on the package index). pyproject.toml's ``find`` cannot
rename a found folder, so the discovery lives here: ``find_packages`` under each root, prefixed.
"""

from setuptools import find_packages, setup

# folder at the top of the repository -> the package it installs as
INSIDE = {"models": "pneuseal_mj.models", "controllers": "pneuseal_mj.controllers"}


def packages():
    """(package names, package_dir) of the distribution."""
    found = find_packages(include=["pneuseal_mj", "pneuseal_mj.*"])
    for folder, name in INSIDE.items():
        found += [name] + [f"{name}.{sub}" for sub in find_packages(folder)]
    return found, {name: folder for folder, name in INSIDE.items()}


if __name__ == "__main__":  # setuptools' build backend runs this file as __main__
    names, dirs = packages()
    setup(packages=names, package_dir=dirs)
