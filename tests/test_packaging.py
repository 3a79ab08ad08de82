"""jaxloco as a user installs it: the wheel built from this tree, installed (not editable)
into a fresh virtual environment, imports every module and finds its data files.

No network: the wheel is built with the installed setuptools (``--no-build-isolation``), and
the fresh environment sees the test environment's dependencies through a ``.pth`` line
(which adds the folder to ``sys.path`` without running the ``.pth`` files inside it, so the
editable install's import hook stays out).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

import jaxloco

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("jaxloco", "envs", "planners", "models", "pyproject.toml", "setup.py", "README.md")

# Imports every module of the installed package (by file, not by walking packages, so a
# subpackage whose __init__ fails is still named), loads the Atlas model and prints where
# the package and its models are.
IMPORT_ALL = r"""
import importlib, json, pathlib, sys, traceback
import jaxloco
root = pathlib.Path(jaxloco.__file__).parent
names = []
for path in sorted(root.rglob("*.py")):
    parts = path.relative_to(root).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    if parts == ("__main__",):
        continue  # runs the command line
    names.append(".".join(("jaxloco",) + parts))
failed = {}
for name in names:
    try:
        importlib.import_module(name)
    except Exception:
        failed[name] = traceback.format_exc(limit=3)
from jaxloco import robot
from jaxloco._paths import MODELS_DIR
atlas = robot.load("atlas")
print(json.dumps({"file": jaxloco.__file__, "models": str(MODELS_DIR), "modules": names,
                  "failed": failed, "atlas_nq": int(atlas.mj_model.nq)}))
"""


def _check(cmd, timeout=600, **kw):
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    assert out.returncode == 0, f"{cmd}\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, bin folder) of a fresh venv with the wheel of this tree installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
            shutil.copytree(path, src / name, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    dist = tmp / "dist"
    pip = [sys.executable, "-m", "pip"]
    _check([*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
            "-w", str(dist), str(src)])  # fmt: skip
    (wheel,) = dist.glob("jaxloco-*.whl")
    venv = tmp / "venv"
    _check([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    site = _check([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(site.stdout.strip(), "test-deps.pth").write_text("\n".join(sorted(deps)) + "\n")
    _check([*pip, "--python", str(python), "install", "-q", "--no-deps", "--no-index", str(wheel)])
    return python, venv / "bin", wheel, tmp


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["JAX_PLATFORMS"] = "cpu"
    return env


def test_version_is_single_sourced():
    with open(ROOT / "pyproject.toml", "rb") as f:
        assert tomllib.load(f)["project"]["version"] == jaxloco.__version__


def test_wheel_ships_models_and_scenarios_but_no_repository_folders(installed):
    *_, wheel, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    for data in (
        "jaxloco/models/atlas/atlas.xml",
        "jaxloco/models/vhip.xml",
        "jaxloco/models/lip.xml",
        "jaxloco/planners/scenarios/scenario_1.json",
    ):
        assert data in names
    tops = {n.split("/")[0] for n in names}
    assert tops == {"jaxloco", f"{wheel.name.split('-')[0]}-{jaxloco.__version__}.dist-info"}
    assert not any(n.startswith(("jaxloco/tests/", "jaxloco/experiments/")) for n in names)
    # every package folder of the tree is in the wheel (setup.py's discovery)
    for package, folder in {"jaxloco": "jaxloco", "jaxloco/envs": "envs",
                            "jaxloco/planners": "planners"}.items():  # fmt: skip
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.relative_to(ROOT / folder).as_posix()
            assert f"{package}/{rel}" in names, rel


def test_installed_wheel_imports_every_module_and_loads_atlas(installed, tmp_path):
    import json

    python, *_ = installed
    out = _check([str(python), "-c", IMPORT_ALL], cwd=tmp_path, env=_env())
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    site = Path(doc["file"]).parents[1]
    assert ROOT not in Path(doc["file"]).parents, doc["file"]  # not the source tree
    assert Path(doc["models"]) == site / "jaxloco" / "models"
    assert not doc["failed"], "\n".join(f"{k}:\n{v}" for k, v in doc["failed"].items())
    for name in ("jaxloco.cli", "jaxloco.envs", "jaxloco.planners", "jaxloco.robot"):
        assert name in doc["modules"]
    assert doc["atlas_nq"] > 30


def test_installed_console_script(installed, tmp_path):
    _, bin_dir, *_ = installed
    out = _check([str(bin_dir / "jaxloco"), "--version"], cwd=tmp_path, env=_env())
    assert out.stdout.strip() == f"jaxloco {jaxloco.__version__}"


@pytest.mark.slow
def test_installed_wheel_runs_stand(installed, tmp_path):
    _, bin_dir, *_ = installed
    cmd = [str(bin_dir / "jaxloco"), "stand", "--batch", "2", "--duration", "0.5",
           "--out", str(tmp_path / "stand"), "--no-render"]  # fmt: skip
    _check(cmd, timeout=1800, cwd=tmp_path, env=_env())  # compiles the controller (minutes)
    assert (tmp_path / "stand" / "summary.json").is_file()
