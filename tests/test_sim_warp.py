"""MJX's Warp implementation against its JAX implementation on Atlas (needs warp-lang:
``make warp``; runs on a CUDA GPU or, slowly, on the CPU)."""

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytestmark = pytest.mark.slow  # Warp compiles its kernels on first use (minutes on a CPU)

if importlib.util.find_spec("warp") is None:
    pytest.skip("needs warp-lang (make warp)", allow_module_level=True)

from jaxloco import robot as rb  # noqa: E402
from jaxloco import sim  # noqa: E402
from jaxloco.control import StandingController  # noqa: E402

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
    batch = 4
    rng = np.random.default_rng(0)
    v = jnp.asarray(0.05 * rng.standard_normal((batch, atlas.nv)), jnp.float32)
    mw = sim.sim_model(atlas, "warp")
    dj = sim.initial_data(atlas, batch).replace(qvel=v)
    dw = sim.initial_data(atlas, batch, model=mw).replace(qvel=v)
    qj = np.asarray(sim.open_loop(atlas.model, 10)(dj).qpos)
    qw = np.asarray(sim.open_loop(mw, 10)(dw).qpos)
    assert np.isfinite(qw).all()
    assert np.max(np.abs(qw - qj)) < SHORT_QPOS_TOL
    assert np.max(np.abs(qw[:, 2] - qj[:, 2])) < SHORT_PELVIS_Z_TOL_M


def test_closed_loop_agrees(atlas):
    batch, steps = 2, 100
    ctl = StandingController(atlas)
    rng = np.random.default_rng(1)
    force = np.zeros((batch, 3))
    force[:, :2] = rng.normal(size=(batch, 2)) * 60.0
    push = sim.Disturbances.pulse(jnp.asarray(force, jnp.float32), 0.1, 0.1)
    coms = {}
    for impl in ("jax", "warp"):
        model = None if impl == "jax" else sim.sim_model(atlas, "warp")
        d0 = sim.initial_data(atlas, batch, model=model)
        res = sim.simulate(atlas, ctl, d0, steps, push, impl=impl, log_every=steps)
        res = jax.block_until_ready(res)
        coms[impl] = np.asarray(res.log.com[:, -1])
        assert np.isfinite(coms[impl]).all()
        assert not np.any(np.asarray(res.summary.fell))
    assert np.max(np.abs(coms["warp"] - coms["jax"])) < COM_TOL_M
