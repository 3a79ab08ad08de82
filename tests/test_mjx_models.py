"""models/vhip.xml and models/lip.xml: MuJoCo C physics, MJX against MuJoCo C step by step, MJX
closed-loop rollouts against the pure-JAX vhip.simulate (thesis 4.2, 4.5), and MJX LIP stepping
against the N-step closed form and lip.simulate_stepping (thesis 2.5).

Two MJX compiles in all (one VHIP rollout serving both controllers, one LIP rollout); the
step-by-step MuJoCo C checks replay the recorded MJX trajectories one step at a time."""

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxloco import lip, rollout, sweeps, vhip
from jaxloco import sweeps as models
from jaxloco.sweeps import lip_controller, lip_duration, lip_mjx_plant, lip_monitor, lip_params

C_ANALYTIC_ATOL = 1e-9  # MuJoCo C RK4 (1 ms) vs the exact solution under constant u
MJX_C_STEP_ATOL = 2e-5  # one MJX float32 step vs one MuJoCo C float64 step from the same state
TRAJ_ATOL_POS = 1e-2  # MJX (RK4 1 ms, u held per step: first order) vs vhip.simulate [m]
TRAJ_ATOL_VEL = 5e-2  # ... CoM velocity [m/s]
OUTCOME_RTOL = 2e-2  # peak leg force / time to converge, MJX vs vhip.simulate


def _exact_constant_u(x0, u, g, t):
    """Exact solution of cdd = (0, -g) + c u for constant u > 0 (4.3)."""
    w = math.sqrt(u)
    cx, cz, vx, vz = x0
    ch, sh = math.cosh(w * t), math.sinh(w * t)
    zs = g / u  # equilibrium of the vertical motion
    return np.array(
        [
            cx * ch + vx / w * sh,
            zs + (cz - zs) * ch + vz / w * sh,
            cx * w * sh + vx * ch,
            (cz - zs) * w * sh + vz * ch,
        ]
    )


@pytest.mark.parametrize("name", ["vhip", "lip"])
def test_leg_force_is_m_c_u_in_mujoco_c(name):
    """The leg actuator applies f_c = m c u (4.2): MuJoCo C matches the exact solution."""
    m = models.load_mj_model(name)
    d = mujoco.MjData(m)
    x0, u, g = np.array([-0.3, 1.1, 0.8, -0.2]), 7.5, 9.81
    d.qpos[:], d.qvel[:] = x0[:2], x0[2:]
    d.ctrl[:] = u
    n = 200
    for _ in range(n):
        mujoco.mj_step(m, d)
    x = np.concatenate([d.qpos, d.qvel])
    np.testing.assert_allclose(
        x, _exact_constant_u(x0, u, g, n * m.opt.timestep), atol=C_ANALYTIC_ATOL
    )
    # The leg is the foot->CoM tendon and pushes along it.
    mujoco.mj_forward(m, d)
    assert d.ten_length[0] == pytest.approx(np.hypot(*d.qpos), rel=1e-12)
    assert d.actuator_force[0] == pytest.approx(u * d.ten_length[0], rel=1e-12)


def test_lip_mocap_foot_moves_the_leg():
    """With the foot (CoP) at p the LIP dynamics are cdd_x = u (c_x - p)."""
    m = models.load_mj_model("lip")
    d = mujoco.MjData(m)
    d.qpos[:] = [0.1, 1.0]
    d.mocap_pos[0] = [0.25, 0.0, 0.0]
    d.ctrl[:] = 9.81
    mujoco.mj_forward(m, d)
    assert d.qacc[0] == pytest.approx(9.81 * (0.1 - 0.25), rel=1e-10)
    assert d.qacc[1] == pytest.approx(0.0, abs=1e-10)


# Hand-picked states (c_z = z_f, cd_z = 0 and 4-D ones), then a Sobol sample of the default
# sweep box; gravity differs per world.
X_HAND = np.array(
    [
        [-0.3, 1.0, 1.0, 0.0],  # in both regions (Fig. 4-3 top)
        [-0.3, 1.0, 0.8, 0.0],  # clipped only (Fig. 4-4)
        [-0.3, 1.0, 0.5, 0.0],  # in neither
        [0.4, 1.1, -1.6, 0.2],
        [-0.45, 0.9, 1.2, -0.1],
        [0.35, 1.0, -0.6, 0.0],  # in neither
    ],
    np.float32,
)
_BOX = sweeps.parse_box(None, sweeps.VHIP_STATE, sweeps.DEFAULT_VHIP_BOX, {"z_f": 1.0})
X0 = np.concatenate([X_HAND, np.asarray(sweeps.make_sampler("sobol", _BOX, 42, 5).sample(0, 42))])
G_WORLD = np.full(len(X0), 9.81, np.float32)
G_WORLD[3:5] = [12.0, 7.5]


def _near(x, g, clipped):
    steps = jnp.asarray(sweeps.perturbations(_BOX.free)) * 0.01 * jnp.array([1, 1, 3.13, 3.13])
    return np.asarray(
        sweeps.near_boundary(
            lambda y: vhip.in_region_of_attraction(y, 1.0, g, clipped), jnp.asarray(x), steps
        )
    )


@pytest.fixture(scope="module")
def mjx_rollouts():
    """Closed-loop MJX rollouts (trajectories kept) of X0 for both controllers: one compile
    (the controller is a traced parameter). Gravity per world goes through opt.gravity."""
    plant = models.vhip_mjx_plant()
    out = {}
    for controller in ("clipped", "orbital_energy"):
        params = models.vhip_params(g=jnp.asarray(G_WORLD), clipped=controller == "clipped")
        out[controller] = rollout.rollout(
            plant,
            models.vhip_switch_controller,
            models.vhip_monitor(),
            params,
            jnp.asarray(X0),
            3.0,
            param_axes=models.VhipParams(None, 0, None, None, None),  # g per world
            trajectory=True,
        )
    return out


def _c_one_step(m, d, x, ctrl, g, foot=None):
    m.opt.gravity[:] = [0, 0, -g]
    d.qpos[:], d.qvel[:] = x[:2], x[2:4]
    d.ctrl[:] = ctrl
    if foot is not None:
        d.mocap_pos[0] = [foot, 0, 0]
    mujoco.mj_step(m, d)
    return np.concatenate([d.qpos, d.qvel])


def test_mjx_vhip_matches_mujoco_c_step_by_step(mjx_rollouts):
    """Every step of the MJX closed loop, redone by MuJoCo C from the same state and ctrl."""
    m = models.load_mj_model("vhip", models.MJX_TIMESTEP)
    d = mujoco.MjData(m)
    traj = mjx_rollouts["clipped"].trajectory
    x, u = (np.asarray(a, np.float64) for a in (traj.obs, traj.command))
    worst, moved = 0.0, 0.0
    for i in (0, 1, 3, 4):  # worlds that stay up for the whole horizon, two gravities
        prev = X0[i].astype(np.float64)
        for k in range(x.shape[1]):
            x_c = _c_one_step(m, d, prev, u[i, k], G_WORLD[i])
            worst = max(worst, float(np.max(np.abs(x_c - x[i, k]))))
            moved = max(moved, float(np.max(np.abs(x[i, k] - prev))))
            prev = x[i, k]
    assert worst < MJX_C_STEP_ATOL
    assert moved > 100 * MJX_C_STEP_ATOL


@pytest.mark.parametrize("controller", ["clipped", "orbital_energy"])
def test_mjx_rollout_matches_vhip_simulate(controller, mjx_rollouts):
    r = mjx_rollouts[controller]
    clipped = controller == "clipped"
    ref = vhip.simulate(X0, 1.0, G_WORLD, controller=controller, trajectory=True, decimation=1)
    bal = np.asarray(ref.balanced)
    near = _near(X0, G_WORLD, clipped)
    assert bal.any() and (~bal).any() and (~near).sum() > 30
    np.testing.assert_array_equal(np.asarray(r.outcomes["balanced"])[~near], bal[~near])
    np.testing.assert_array_equal(
        np.asarray(r.outcomes["balanced"])[~near],
        np.asarray(vhip.in_region_of_attraction(X0, 1.0, G_WORLD, clipped=clipped))[~near],
    )
    t_mjx, x_mjx = (np.asarray(a) for a in (r.trajectory.t, r.trajectory.obs))
    t_mjx = np.concatenate([np.zeros((len(X0), 1)), t_mjx], axis=1)  # prepend the start
    x_mjx = np.concatenate([X0[:, None], x_mjx], axis=1)
    t_ref, x_ref, _ = (np.asarray(a) for a in ref.trajectory)
    both = bal & np.asarray(r.outcomes["balanced"])
    for i in np.nonzero(both)[0]:
        keep = t_ref[i] <= 3.0
        for j in range(4):
            xi = np.interp(t_ref[i][keep], t_mjx[i], x_mjx[i, :, j])
            tol = TRAJ_ATOL_POS if j < 2 else TRAJ_ATOL_VEL
            assert np.max(np.abs(xi - x_ref[i][keep, j])) < tol, (i, j)
    for key, ref_v in (("peak_leg_force", ref.peak_leg_force), ("min_c_z", ref.min_c_z)):
        np.testing.assert_allclose(
            np.asarray(r.outcomes[key])[both], np.asarray(ref_v)[both], rtol=OUTCOME_RTOL
        )
    # The orbital-energy controller pulls (u < 0) outside (4.25); the clipped one never does.
    if clipped:
        assert np.all(np.asarray(r.outcomes["min_u"]) >= 0)
    else:
        assert np.all(np.asarray(r.outcomes["min_u"])[~bal & ~near] < 0)


# ------------------------------------------------------------------------------------ LIP

LIP_N = 2
_LIP_BOX = sweeps.parse_box(None, sweeps.LIP_STATE, sweeps.DEFAULT_LIP_BOX)
LIP_X0 = np.asarray(sweeps.make_sampler("sobol", _LIP_BOX, 32, 2).sample(0, 32))


@pytest.fixture(scope="module")
def lip_rollout():
    p = models.LIP_R_FOOT, models.LIP_L_MAX, models.LIP_DT_STEP
    params = lip_params(1.0, 9.81, *p, float(LIP_N))
    return rollout.rollout(
        lip_mjx_plant(),
        lip_controller,
        lip_monitor(),
        params,
        jnp.asarray(LIP_X0),
        lip_duration(LIP_N, models.LIP_DT_STEP, models.LIP_SETTLE),
        trajectory=True,
    )


def test_mjx_lip_matches_mujoco_c_step_by_step(lip_rollout):
    m = models.load_mj_model("lip", models.LIP_MJX_TIMESTEP)
    d = mujoco.MjData(m)
    traj = lip_rollout.trajectory
    obs, act = (np.asarray(a, np.float64) for a in (traj.obs, traj.command))
    worst = 0.0
    steps_seen = 0
    captured = np.nonzero(np.asarray(lip_rollout.outcomes["balanced"]))[0]
    for i in captured[:4]:  # worlds that fall are frozen once they escape
        prev = np.array([LIP_X0[i, 0], 1.0, LIP_X0[i, 1], 0.0])
        for k in range(obs.shape[1]):
            x_c = _c_one_step(m, d, prev, act[i, k, 0], 9.81, foot=act[i, k, 1])
            worst = max(worst, float(np.max(np.abs(x_c - obs[i, k, :4]))))
            prev = obs[i, k, :4]
        steps_seen += int(obs[i, -1, 6])
    assert worst < MJX_C_STEP_ATOL
    assert steps_seen > 0  # the foot was relocated along the way


def test_mjx_lip_stepping_matches_closed_form_and_brute_force(lip_rollout):
    w = math.sqrt(9.81)
    args = (LIP_N, models.LIP_R_FOOT, models.LIP_L_MAX, models.LIP_DT_STEP, w)
    c = np.column_stack([LIP_X0[:, 0], np.zeros(len(LIP_X0))])
    cd = np.column_stack([LIP_X0[:, 1], np.zeros(len(LIP_X0))])
    closed = np.asarray(lip.is_n_step_capturable(c, cd, np.zeros_like(c), *args))
    brute = lip.simulate_stepping(c, cd, np.zeros_like(c), *args)
    xi = LIP_X0[:, 0] + LIP_X0[:, 1] / w
    d_n = float(lip.capture_region_radius(LIP_N, *args[1:]))
    off = np.abs(np.abs(xi) - d_n) > 0.02
    bal = np.asarray(lip_rollout.outcomes["balanced"])
    assert closed[off].any() and (~closed[off]).any()
    np.testing.assert_array_equal(bal[off], closed[off])
    np.testing.assert_array_equal(bal[off], np.asarray(brute.captured)[off])
    steps = np.asarray(lip_rollout.outcomes["steps_taken"])
    np.testing.assert_array_equal(steps[off & bal], np.asarray(brute.n_steps_taken)[off & bal])
