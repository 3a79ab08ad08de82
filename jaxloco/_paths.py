"""Where jaxloco's data files are.

The MJCF models ship as package data of ``jaxloco.models`` (the repository's ``models/``
folder, mapped by pyproject.toml's ``package-dir``), so an editable install and an
installed wheel find them the same way.
"""

from __future__ import annotations

import importlib.util
from importlib import resources
from pathlib import Path


def _models_dir() -> Path:
    if importlib.util.find_spec("jaxloco.models") is not None:
        return Path(str(resources.files("jaxloco.models")))
    # A source tree imported without being installed: models/ beside jaxloco/.
    return Path(__file__).resolve().parent.parent / "models"


MODELS_DIR = _models_dir()
"""Folder of the MJCF files (``vhip.xml``, ``lip.xml``, ``atlas/atlas.xml``)."""

REPO_ROOT = Path(__file__).resolve().parent.parent
"""The source tree's root; meaningful in a checkout only (tests, experiments)."""
