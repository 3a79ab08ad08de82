"""The jaxloco package holds only its own modules: the repository's other folders
(tests/, experiments/) never become importable as ``jaxloco.*``, installed or not."""

import importlib.util
import subprocess
import sys
import sysconfig
from pathlib import Path

import jaxloco

ROOT = Path(__file__).resolve().parents[1]


def test_package_search_path_is_its_own_folder():
    assert [Path(p).resolve() for p in jaxloco.__path__] == [ROOT / "jaxloco"]
    for name in ("jaxloco.tests", "jaxloco.experiments", "jaxloco.docs"):
        assert importlib.util.find_spec(name) is None, name


def test_source_tree_without_install_finds_models_but_not_repo_folders():
    site = sysconfig.get_paths()["purelib"]
    # -S: no site module, so the editable install's import hook is not loaded; the source
    # tree is first on sys.path, as in `PYTHONPATH=checkout python ...`.
    code = (
        "import sys, importlib.util; sys.path[:0] = [sys.argv[1], sys.argv[2]]; "
        "import jaxloco, jaxloco.lip, jaxloco._paths as p; "
        "assert not any('editable' in type(f).__name__.lower() for f in sys.meta_path); "
        "assert importlib.util.find_spec('jaxloco.tests') is None; "
        "assert importlib.util.find_spec('jaxloco.experiments') is None; "
        "print(p.MODELS_DIR)"
    )
    out = subprocess.run(
        [sys.executable, "-S", "-c", code, str(ROOT), site],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert Path(out.stdout.split()[-1]) == ROOT / "models"
