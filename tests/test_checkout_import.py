"""The repository-level subpackages import from a plain checkout (no install), as on the GPU
runner, which puts the checkout and the carried wheels on PYTHONPATH."""

import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_envs_and_planners_import_without_the_editable_install():
    site = sysconfig.get_paths()["purelib"]
    # -S: no site module, so the editable install's .pth import hook is not loaded.
    code = (
        "import sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; "
        "import jaxloco.envs, jaxloco.planners; "
        "assert not any('editable' in type(f).__name__.lower() for f in sys.meta_path); "
        "print(jaxloco.envs.__file__, jaxloco.planners.__file__)"
    )
    out = subprocess.run(
        [sys.executable, "-S", "-c", code, str(ROOT), site],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    envs_file, planners_file = out.stdout.split()[-2:]
    assert Path(envs_file) == ROOT / "envs" / "__init__.py"
    assert Path(planners_file) == ROOT / "planners" / "__init__.py"
