"""Package discovery for the mapped folders of pyproject.toml's ``package-dir``.

setuptools' automatic discovery searches one root; jaxloco installs four folders of the
repository (``jaxloco/``, ``envs/``, ``planners/``, ``models/``) as one package tree, so the
packages under each are found here and named after their place in ``jaxloco``.
"""

from setuptools import find_packages, setup

ROOTS = {
    "jaxloco": "jaxloco",
    "jaxloco.envs": "envs",
    "jaxloco.planners": "planners",
    "jaxloco.models": "models",
}


def packages() -> list[str]:
    """Every package of the installed tree: each root and the packages below it."""
    found = []
    for name, folder in ROOTS.items():
        found.append(name)
        found += [f"{name}.{sub}" for sub in find_packages(folder)]
    return sorted(found)


setup(packages=packages())
