"""Tests of AtlasBalance (MJX). Compiling MJX Atlas takes minutes on a shared CPU, so every
test that steps the physics is ``slow``; the fast tests cover configuration and spaces.

References: MuJoCo C (``mujoco.mj_step``) for one control period; Gymnasium's ``check_env``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from jaxloco.envs import AtlasBalance

MJX_VS_C_ATOL = 3e-2  # qpos after one 0.02 s period: float32 MJX vs float64 C; the feet touch
# down in this period and the ankles differ by ~0.02 rad (contact solver), the rest by < 1e-3


def _offscreen_gl_works() -> bool:
    """Whether MuJoCo can open an offscreen GL context here (checked in a subprocess)."""
    code = (
        "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>');"
        "r = mujoco.Renderer(m, 8, 8); r.close()"
    )
    try:
        return subprocess.run([sys.executable, "-c", code], timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


GL = _offscreen_gl_works() if os.environ.get("MUJOCO_GL") else False


def test_atlas_config_and_spaces():
    env = AtlasBalance()
    assert env.action_size == 30
    assert env.observation_size == 100
    assert env.backend == "mjx"
    assert env._n_frames == 20
    assert env.render_modes == ("rgb_array",)
    assert AtlasBalance(control="torque").config.control == "torque"
    with pytest.raises(ValueError, match="control"):
        AtlasBalance(control="velocity")
    with pytest.raises(ValueError, match="multiple"):
        AtlasBalance(dt=0.0125)
    with pytest.raises(ValueError, match="keyframe"):
        AtlasBalance(keyframe="nope")
    with pytest.raises(ValueError, match="push_force_range"):
        AtlasBalance(push_force_range=(10.0, 1.0))


def test_gymnasium_make_render_modes():
    """``gymnasium.make`` sees the render modes before it builds the env: no warning for
    ``rgb_array``, and ``rgb_array_list`` gets Gymnasium's RenderCollection wrapper."""
    import gymnasium
    from gymnasium.wrappers import RenderCollection

    from jaxloco import envs

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make(envs.gym_id("AtlasBalance"), render_mode="rgb_array")
    assert env.unwrapped.render_mode == "rgb_array"
    assert env.unwrapped.metadata["render_modes"] == ["rgb_array"]
    assert isinstance(
        gymnasium.make(envs.gym_id("AtlasBalance"), render_mode="rgb_array_list"),
        RenderCollection,
    )
    for name in ("VHIPBalance", "LIPStepRecovery"):  # no MuJoCo scene to render
        with pytest.raises(ValueError, match="render_mode must be one of"):
            gymnasium.make(envs.gym_id(name), render_mode="rgb_array")


@pytest.fixture(scope="module")
def atlas():
    env = AtlasBalance()
    reset = jax.jit(env.reset)
    step = jax.jit(env.step)
    return env, reset, step


@pytest.mark.slow
def test_atlas_step_matches_mujoco_c(atlas):
    env, reset, step = atlas
    state = reset(jax.random.PRNGKey(0))
    action = jnp.asarray(np.linspace(-0.5, 0.5, env.action_size), jnp.float32)
    out = step(state, action)
    # Same control period in MuJoCo C: PD law every physics step, no push before 0.5 s.
    mj = env.robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = np.asarray(state.pipeline_state.qpos)
    d.qvel[:] = np.asarray(state.pipeline_state.qvel)
    q_target = np.asarray(env._q0[7:]) + env.config.action_scale * np.asarray(action)
    kp, kd, eff = (np.asarray(a, np.float64) for a in (env._kp, env._kd, env._effort))
    for _ in range(env._n_frames):
        d.ctrl[:] = np.clip(kp * (q_target - d.qpos[7:]) - kd * d.qvel[6:], -eff, eff)
        mujoco.mj_step(mj, d)
    np.testing.assert_allclose(np.asarray(out.pipeline_state.qpos), d.qpos, atol=MJX_VS_C_ATOL)
    assert float(out.done) == 0.0 and float(out.reward) > 0.0
    # A second step does not recompile (reset and step outputs have identical avals).
    step(out, action)
    assert step._cache_size() == 1


@pytest.mark.slow
def test_atlas_push_and_termination(atlas):
    env, reset, step = atlas
    state = reset(jax.random.PRNGKey(1))
    state.info["push_time"] = jnp.zeros(())  # push right away
    out = step(state, jnp.zeros(env.action_size))
    assert float(out.metrics["pushed"]) == 1.0
    bad = step(state, jnp.full(env.action_size, jnp.nan))
    assert float(bad.done) == 1.0 and float(bad.metrics["invalid_action"]) == 1.0
    assert np.all(np.isfinite(np.asarray(bad.obs)))


@pytest.mark.slow
def test_atlas_check_env():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    from jaxloco import envs

    env = gymnasium.make(envs.gym_id("AtlasBalance"))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env.unwrapped, skip_render_check=not GL)


@pytest.mark.slow
@pytest.mark.skipif(not GL, reason="no offscreen OpenGL (set MUJOCO_GL=egl or osmesa)")
def test_atlas_render_rgb_array(atlas):
    env, reset, _ = atlas
    img = env.render(reset(jax.random.PRNGKey(0)), width=64, height=48)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8
    assert img.std() > 0
    env.close()
