"""MJX's Warp implementation against its JAX implementation on Atlas (GPU with warp-lang)."""

import importlib.util
import sys
from pathlib import Path

import jax
import pytest

pytestmark = pytest.mark.gpu

if jax.default_backend() != "gpu" or importlib.util.find_spec("warp") is None:
    pytest.skip("needs a CUDA GPU and warp-lang", allow_module_level=True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
import check_warp  # noqa: E402

from jaxloco import robot as rb  # noqa: E402

SHORT_QPOS_TOL = 1e-3  # rad / m after 10 open-loop steps (20 ms): same physics, float32
COM_TOL_M = 5e-3  # final CoM difference in closed loop after 1 s with pushes


@pytest.fixture(scope="module")
def atlas():
    return rb.load("atlas")


def test_open_loop_steps_agree(atlas):
    rows = check_warp.step_agreement(atlas, 16, horizons=(10,))
    assert rows[0]["finite"]
    assert rows[0]["max_abs_qpos_diff"] < SHORT_QPOS_TOL


def test_closed_loop_agrees(atlas):
    out = check_warp.closed_loop_agreement(atlas, 16, 500)
    for impl in ("jax", "warp"):
        assert out[impl]["finite"]
        assert out[impl]["fall_rate"] == 0.0
    assert out["max_final_com_diff_m"] < COM_TOL_M
