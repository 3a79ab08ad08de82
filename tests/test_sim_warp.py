"""MJX's Warp implementation against its JAX implementation on Atlas (needs warp-lang:
``make warp``; runs on a CUDA GPU or, slowly, on the CPU)."""

import importlib.util
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # Warp compiles its kernels on first use (minutes on a CPU)

if importlib.util.find_spec("warp") is None:
    pytest.skip("needs warp-lang (make warp)", allow_module_level=True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import check_warp  # noqa: E402

from jaxloco import robot as rb  # noqa: E402

# Zero-torque Atlas collapses from `stand`; both run 2 solver iterations per step, with
# different contact solvers, so joint angles drift apart by ~1e-3 rad in 20 ms while the
# pelvis height agrees to ~2e-5 m (measured on CPU).
SHORT_QPOS_TOL = 5e-3  # rad / m, after 10 open-loop steps (20 ms)
SHORT_PELVIS_Z_TOL_M = 2e-4
COM_TOL_M = 1e-3  # final CoM difference in closed loop (measured: 5e-5 m after 0.2 s)


@pytest.fixture(scope="module")
def atlas():
    return rb.load("atlas")


def test_open_loop_steps_agree(atlas):
    rows = check_warp.step_agreement(atlas, 4, horizons=(10,))
    assert rows[0]["finite"]
    assert rows[0]["max_abs_qpos_diff"] < SHORT_QPOS_TOL
    assert rows[0]["max_pelvis_z_diff_m"] < SHORT_PELVIS_Z_TOL_M


def test_closed_loop_agrees(atlas):
    out = check_warp.closed_loop_agreement(atlas, 2, 100)
    for impl in ("jax", "warp"):
        assert out[impl]["finite"]
        assert out[impl]["fall_rate"] == 0.0
    assert out["max_final_com_diff_m"] < COM_TOL_M
