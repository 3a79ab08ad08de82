"""Tests for jaxloco.control.walking: a 1-world, 2-step Atlas walk in MJX on the CPU (the
feet land within 2.5 cm of the plan, no fall), and the rotation-to-quaternion helper
against scipy.

The footholds are checked by MuJoCo C forward kinematics at the final state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxloco import robot as rb
from jaxloco import sim
from jaxloco.control import StandingController
from jaxloco.control import walking as wk

_TOUCHDOWN_TOL = 0.025  # m, horizontal sole position vs the plan (issue target)
_SETTLE = 0.5  # s of standing after the plan's end


def test_mat_to_quat_against_scipy():
    rng = np.random.default_rng(1)
    for R in Rotation.random(20, random_state=rng).as_matrix():
        q = np.asarray(wk.mat_to_quat(jnp.asarray(R)))
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        want = np.array([w, x, y, z]) * np.sign(w)
        np.testing.assert_allclose(q, want, atol=1e-6)


@pytest.fixture(scope="module")
def walk():
    robot = rb.load("atlas")
    ctl = wk.WalkingController(StandingController(robot))
    params = ctl.default_params(n_steps=2)
    steps = int(round((float(params.plan.t_final) + _SETTLE) / 0.002))
    d0 = sim.initial_data(robot, 1)
    res = sim.simulate(robot, ctl, d0, steps, params=params, param_axes=None, log_every=steps)
    return dict(robot=robot, params=params, res=jax.block_until_ready(res))


@pytest.mark.slow  # compiles the walking closed loop (about 5 minutes on 2 cores)
def test_two_step_walk_lands_on_the_plan(walk):
    robot, params, res = walk["robot"], walk["params"], walk["res"]
    assert not bool(res.summary.fell[0])
    qpos = np.asarray(res.log.qpos[0, -1], float)
    mj = robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(mj, d)
    plan = params.plan
    for i in range(int(plan.n_steps)):
        f = int(plan.foot[i])
        sole = d.site_xpos[robot.site_id(("l_sole", "r_sole")[f])]
        err = np.linalg.norm(sole[:2] - np.asarray(plan.position[i, :2]))
        assert err <= _TOUCHDOWN_TOL, (i, f, err)
    # The robot walked: its CoM ended near the final ICP target (between the last feet).
    com_x = float(res.log.com[0, -1, 0])
    assert com_x > float(plan.position[0, 0])
