"""Tests of AtlasBalance (MJX). Compiling MJX Atlas takes minutes on a shared CPU, so every
test that steps the physics is ``slow``; the fast tests cover configuration and spaces.

References: MuJoCo C (``mujoco.mj_step``) for one control period; Gymnasium's ``check_env``.
"""

from __future__ import annotations

import json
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


def _headless_env() -> dict:
    """This process's environment without a GL choice or a display (a headless machine)."""
    env = dict(os.environ)
    for name in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY"):
        env.pop(name, None)
    return env


def _run_headless(code: str, timeout: float) -> dict:
    """Run ``code`` in a child process without ``MUJOCO_GL``; its last stdout line is JSON."""
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=_headless_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# The env's frame of the stand keyframe against the stand GIF's view of the same state:
# equal images, and every body with geometry visible (segmentation of that view).
_RENDER_CHECK = """
import json, os
from jaxloco.envs import AtlasBalance  # picks MUJOCO_GL before mujoco is imported
from jaxloco.envs.base import State
import mujoco
import numpy as np
from mujoco import mjx
from jaxloco.control.render import stand_view

env = AtlasBalance()
mj = env.robot.mj_model
d = mujoco.MjData(mj)
d.qpos[:] = env.robot.keyframes["stand"]
mujoco.mj_forward(mj, d)
zero = np.zeros(())
state = State(mjx.put_data(mj, d), np.zeros(env.observation_size), zero, zero, {}, {})
w, h = 160, 120
img = env.render(state, width=w, height=h)
r = mujoco.Renderer(mj, h, w)
cam, opt = stand_view(d.qpos)
r.update_scene(d, camera=cam, scene_option=opt)
same = bool(np.array_equal(img, r.render()))
r.enable_segmentation_rendering()
r.update_scene(d, camera=cam, scene_option=opt)
seg = r.render()
ids = seg[..., 0][seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)]
seen = {int(mj.geom_bodyid[i]) for i in np.unique(ids)} - {0}
bodies = {int(b) for b in mj.geom_bodyid} - {0}
print(json.dumps({"gl": os.environ.get("MUJOCO_GL"), "shape": list(img.shape),
                  "dtype": str(img.dtype), "same": same, "bodies_seen": len(seen),
                  "bodies": len(bodies)}))
"""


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


def test_atlas_spec_max_episode_steps():
    import gymnasium

    from jaxloco import envs

    spec = gymnasium.spec(envs.gym_id("AtlasBalance"))
    assert spec.max_episode_steps == AtlasBalance.default_config().episode_length


def test_atlas_renders_the_whole_body_without_mujoco_gl():
    """Without ``MUJOCO_GL`` (headless) the env picks an offscreen back end itself (MuJoCo's
    GLFW default ends in ``FatalError``), lights the scene and shows every body, as the
    ``stand`` GIF's camera does."""
    got = _run_headless(_RENDER_CHECK, timeout=600)
    assert got["gl"] in ("egl", "osmesa")
    assert got["shape"] == [120, 160, 3] and got["dtype"] == "uint8"
    assert got["same"]
    assert got["bodies_seen"] == got["bodies"]


@pytest.mark.slow
def test_atlas_check_env_without_mujoco_gl():
    code = """
import json, warnings
import gymnasium
from gymnasium.utils.env_checker import check_env
from jaxloco import envs
env = gymnasium.make(envs.gym_id("AtlasBalance"), render_mode="rgb_array")
with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=".*infinity.*")
    check_env(env.unwrapped)
frame = env.unwrapped.render()
print(json.dumps({"shape": list(frame.shape)}))
"""
    assert _run_headless(code, timeout=1800)["shape"] == [240, 320, 3]


def test_render_without_gl_context_is_a_clear_error():
    """``mujoco`` imported first with no ``MUJOCO_GL`` on a headless machine: GLFW cannot
    open a context; the env says what to set instead of MuJoCo's ``FatalError``."""
    code = """
import json
import mujoco  # GLFW, chosen before the env could choose
from jaxloco.envs import AtlasBalance
from jaxloco.envs.base import State
from mujoco import mjx
import numpy as np
env = AtlasBalance()
d = mujoco.MjData(env.robot.mj_model)
mujoco.mj_forward(env.robot.mj_model, d)
state = State(mjx.put_data(env.robot.mj_model, d), np.zeros(100), 0.0, 0.0, {}, {})
try:
    env.render(state, 16, 16)
    print(json.dumps({"error": None}))
except RuntimeError as e:
    print(json.dumps({"error": str(e)}))
"""
    got = _run_headless(code, timeout=600)
    assert got["error"] is not None and "MUJOCO_GL=egl" in got["error"]


def test_atlas_pd_gains_vary_per_world():
    """Randomised PD gains reach the torques the MJX plant applies, world by world, as an env
    built with those gains computes them (no MJX step: the command writer only)."""
    from mujoco import mjx

    env = AtlasBalance()
    mj = env.robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = env.robot.keyframes["stand"]
    d.qpos[7:] += 0.05
    d.qvel[6:] = 0.3
    mujoco.mj_forward(mj, d)
    data = mjx.put_data(mj, d)
    action = jnp.linspace(-0.5, 0.5, env.action_size)
    kd_ratio = jnp.array([0.02, 0.05, 0.1])
    angle = jnp.array([0.4, 0.5, 0.8])

    def ctrl(kd, a):
        world = env.with_params(kd_ratio=kd, pd_saturation_angle=a)
        push = (jnp.asarray(10.0), jnp.zeros(3), world._gains())
        return env.apply_action(push, data, action).ctrl

    got = np.asarray(jax.jit(jax.vmap(ctrl))(kd_ratio, angle))
    for i in range(3):
        ref = AtlasBalance(kd_ratio=float(kd_ratio[i]), pd_saturation_angle=float(angle[i]))
        np.testing.assert_allclose(got[i], np.asarray(ref._torque(data, action)), rtol=1e-5)
    assert not np.allclose(got[0], got[1]) and not np.allclose(got[1], got[2])
    with pytest.raises(ValueError, match="cannot randomise"):
        env.with_params(dt=jnp.ones(3))
