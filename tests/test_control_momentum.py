"""Tests of the momentum QP and standing controller on Atlas (thesis 3.3.3, 3.3.4, 3.4.3),
float64, against MuJoCo C and Clarabel. Two jitted controller ticks are compiled per module:
the default (condensed QP, projected Newton) and the full QP with ``jaxloco.qp``."""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from jaxloco import robot as rb
from jaxloco._paths import MODELS_DIR
from jaxloco.control import CORNER_SITES, RobotObs, StandingController, momentum, observe
from jaxloco.control import contacts as ct

_CENTROIDAL_TOL = 1e-6  # N, N m: the QP's momentum-balance equality
_KIN_TOL = 1e-9  # Jacobians, biases vs MuJoCo C
_FD_TOL = 1e-5  # vs central differences
_QACC_TOL = 1e-6  # inverse dynamics -> MuJoCo forward dynamics (relative to |vdot|)
_CLARABEL_TOL = 1e-5  # relative objective
_FULL_TOL = 2e-3  # condensed vs full (jaxloco.qp, ADMM) solution, relative to max |x|


def _state(robot):
    rng = np.random.default_rng(0)
    q = np.array(robot.keyframes["stand"], dtype=float)
    q[:3] += [0.01, -0.005, -0.01]
    q[7:] += rng.uniform(-0.05, 0.05, size=robot.nq - 7)
    v = 0.1 * rng.normal(size=robot.nv)
    return q, v


@pytest.fixture(scope="module")
def tick64():
    with jax.enable_x64(True):
        robot = rb.load("atlas")
        # obs.data = None: the tick runs robot.forward from qpos/qvel (tested here against
        # MuJoCo C); test_terms_from_shared_data_equal_recomputed covers obs.data.
        ctl = StandingController(robot, max_iter=20, tol=1e-10)
        full = StandingController(
            robot,
            formulation="full",
            solver="jaxloco",
            max_iter=4000,
            tol=1e-8,
            solver_options=(),
        )
        params = ctl.default_params()
        q, v = _state(robot)
        data = observe(0.0, q, v)
        state = ctl.init(params, data)
        traces = [0]

        def tick(*args):
            traces[0] += 1
            return ctl.tick(*args)

        f = jax.jit(tick)
        out = f(params, state, data)
        jax.block_until_ready(out)
        out2 = f(params, out[0], data)  # warm-started second tick
        jax.block_until_ready(out2)
        out_full = jax.jit(full.tick)(params, full.init(params, data), data)
        yield dict(
            robot=robot,
            ctl=ctl,
            params=params,
            q=q,
            v=v,
            out=out,
            out2=out2,
            out_full=out_full,
            traces=traces,
            state=state,
            data=data,
        )


def test_qp_solution_satisfies_centroidal_dynamics(tick64):
    _, ctrl, info, aux = tick64["out"]
    qp = aux["qp"]
    assert bool(info.qp.converged)
    x = np.asarray(aux["x"])
    E, f = np.asarray(qp.E), np.asarray(qp.f)
    assert np.max(np.abs(E[:6] @ x - f[:6])) < _CENTROIDAL_TOL
    # The same identity through the physical quantities: A vdot + Adot v = w_g + sum w_i.
    T = aux["terms"]
    robot = tick64["robot"]
    vdot = x[: robot.nv]
    forces = np.asarray(info.forces)
    pts = np.asarray(aux["pts"])
    w = np.asarray(ct.total_wrench(pts, forces, np.asarray(T.data.com)))
    lhs = np.asarray(T.A) @ vdot + np.asarray(T.Adot_v)
    wg = np.r_[0, 0, 0, 0, 0, -9.81 * robot.total_mass]
    np.testing.assert_allclose(lhs, wg + w, atol=_CENTROIDAL_TOL)


def test_contact_forces_in_cones_and_bounds(tick64):
    _, _, info, aux = tick64["out"]
    qp = aux["qp"]
    f = np.asarray(info.forces)
    assert np.all(f[:, 2] >= -1e-9)
    assert np.all(np.hypot(f[:, 0], f[:, 1]) <= ct.MU * f[:, 2] + 1e-6)
    rho = np.asarray(aux["x"])[tick64["robot"].nv :]
    assert np.all(rho >= -1e-7) and np.all(rho <= np.asarray(qp.ub)[tick64["robot"].nv :] + 1e-7)


def test_qp_matches_clarabel(tick64):
    clarabel = pytest.importorskip("clarabel")
    from scipy import sparse

    aux = tick64["out"][3]
    qp = aux["qp"]
    P, q, E, f = (np.asarray(a) for a in (qp.P, qp.q, qp.E, qp.f))
    lb, ub = np.asarray(qp.lb), np.asarray(qp.ub)
    n = q.size
    bnd = np.isfinite(lb) | np.isfinite(ub)
    idx = np.flatnonzero(bnd)
    Ab = sparse.vstack(
        [sparse.csc_matrix(E), sparse.eye(n, format="csc")[idx], -sparse.eye(n, format="csc")[idx]]
    ).tocsc()
    bb = np.concatenate([f, ub[idx], -lb[idx]])
    cones = [clarabel.ZeroConeT(E.shape[0]), clarabel.NonnegativeConeT(2 * idx.size)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(
        sparse.triu(sparse.csc_matrix(P)).tocsc(), q, Ab, bb, cones, settings
    )
    res = sol.solve()
    assert str(res.status) == "Solved"
    x = np.asarray(aux["x"])
    obj = 0.5 * x @ P @ x + q @ x
    np.testing.assert_allclose(obj, res.obj_val, rtol=_CLARABEL_TOL, atol=1e-6)


def test_terms_match_mujoco_c(tick64):
    robot, q, v = tick64["robot"], tick64["q"], tick64["v"]
    T = tick64["out"][3]["terms"]
    mj = robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(mj, d)
    for k, name in enumerate(("l_sole", "r_sole", "pelvis", *CORNER_SITES)):
        sid = robot.site_id(name)
        jp, jr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
        mujoco.mj_jacSite(mj, d, jp, jr, sid)
        if k >= 3:  # contact points: linear Jacobians only
            np.testing.assert_allclose(np.asarray(T.point_J[k - 3]), jp, atol=_KIN_TOL)
            continue
        np.testing.assert_allclose(np.asarray(T.J[k]), np.vstack([jr, jp]), atol=_KIN_TOL)
        jdp, jdr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
        mujoco.mj_jacDot(mj, d, jdp, jdr, d.site_xpos[sid], mj.site_bodyid[sid])
        np.testing.assert_allclose(np.asarray(T.Jdot_v[k]), np.r_[jdr @ v, jdp @ v], atol=_KIN_TOL)

    def momentum_at(t):
        dd = mujoco.MjData(mj)
        qq = q.copy()
        mujoco.mj_integratePos(mj, qq, v, t)
        dd.qpos[:], dd.qvel[:] = qq, v
        mujoco.mj_forward(mj, dd)
        mujoco.mj_subtreeVel(mj, dd)
        return np.r_[dd.subtree_angmom[1], mj.body_subtreemass[1] * dd.subtree_linvel[1]]

    M = np.zeros((mj.nv, mj.nv))
    mujoco.mj_fullM(mj, M, d.qM) if hasattr(d, "qM") else mujoco.mj_fullM(mj, d, M)
    np.testing.assert_allclose(np.asarray(T.data.M), M, atol=_KIN_TOL)
    np.testing.assert_allclose(np.asarray(T.data.bias), d.qfrc_bias, atol=_KIN_TOL)
    np.testing.assert_allclose(np.asarray(T.data.passive), d.qfrc_passive, atol=_KIN_TOL)
    np.testing.assert_allclose(np.asarray(T.A) @ v, momentum_at(0.0), atol=1e-9)
    np.testing.assert_allclose(np.asarray(T.data.com), d.subtree_com[1], atol=1e-12)
    h = 1e-6
    fd = (momentum_at(h) - momentum_at(-h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(T.Adot_v), fd, atol=_FD_TOL * max(1, np.abs(fd).max()))


def test_inverse_dynamics_reproduces_vdot_in_mujoco(tick64):
    """(3.3.4): apply the torques and the QP's contact forces in MuJoCo C (contacts off)."""
    robot, q, v = tick64["robot"], tick64["q"], tick64["v"]
    _, ctrl, info, aux = tick64["out"]
    ctl = tick64["ctl"]
    assert not bool(info.saturated)
    tau_full = np.asarray(aux["tau_full"])
    # Residual wrench across the floating joint vanishes (3.3.4).
    assert np.max(np.abs(tau_full[:6])) < 1e-5
    mj = robot.mj_model
    m2 = mujoco.MjModel.from_xml_path(str(MODELS_DIR / rb.MODELS["atlas"]))
    m2.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    d = mujoco.MjData(m2)
    d.qpos[:], d.qvel[:] = q, v
    d.ctrl[:] = np.asarray(ctrl)
    mujoco.mj_forward(m2, d)  # site positions, cdof and subtree CoM for mj_applyFT
    forces = np.asarray(info.forces)
    for i, s in enumerate(CORNER_SITES):
        sid = mj.site(s).id
        mujoco.mj_applyFT(
            m2, d, forces[i], np.zeros(3), d.site_xpos[sid], mj.site_bodyid[sid], d.qfrc_applied
        )
    mujoco.mj_forward(m2, d)
    vdot = np.asarray(aux["x"])[: robot.nv]
    np.testing.assert_allclose(d.qacc, vdot, atol=_QACC_TOL * max(1.0, np.abs(vdot).max()))
    assert ctl.robot is robot


def test_desired_momentum_rate_is_icp_law(tick64):
    """(3.15), (3.16) and the vertical PD from the measured CoM state, in closed form."""
    robot, v = tick64["robot"], tick64["v"]
    _, _, info, aux = tick64["out"]
    p = tick64["params"]
    T = aux["terms"]
    m = robot.total_mass
    c = np.asarray(T.data.com)
    cd = (np.asarray(T.A) @ v)[3:] / m
    z = c[2]
    omega = np.sqrt(9.81 / z)
    xi = c[:2] + cd[:2] / omega
    np.testing.assert_allclose(np.asarray(info.icp), xi, atol=1e-12)
    cop_d = xi + 3.0 * (xi - np.asarray(p.com_ref)[:2])
    pts = np.asarray(aux["pts"])
    cop_d = np.clip(cop_d, pts[:, :2].min(0), pts[:, :2].max(0))
    ldot = np.r_[
        m * 9.81 / z * (c[:2] - cop_d),
        m * (10.0 * (float(p.com_ref[2]) - z) - 2 * np.sqrt(10.0) * cd[2]),
    ]
    np.testing.assert_allclose(np.asarray(info.ldot_des), ldot, rtol=1e-10, atol=1e-9)
    # The QP (soft task, w = 1) tracks it closely when the CoP stays inside the feet.
    x = np.asarray(aux["x"])
    ldot_qp = (np.asarray(T.A) @ x[: robot.nv] + np.asarray(T.Adot_v))[3:]
    assert np.max(np.abs(ldot_qp - ldot)) < 0.02 * m * 9.81


def test_warm_start_and_no_recompile(tick64):
    s1 = tick64["out"][2].qp
    s2 = tick64["out2"][2].qp
    assert bool(s1.converged) and bool(s2.converged)
    assert int(s2.iterations) <= int(s1.iterations)
    assert int(s1.iterations) <= 6  # projected Newton from a cold start
    assert tick64["traces"][0] == 1


def test_condensed_equals_full_qp(tick64):
    """Eliminating vdot (momentum.condense) keeps the minimiser of the full QP."""
    aux = tick64["out"][3]
    _, _, info_f, aux_f = tick64["out_full"]
    qp, qp_f = aux["qp"], aux_f["qp"]
    assert bool(info_f.qp.converged)
    np.testing.assert_allclose(np.asarray(qp.P), np.asarray(qp_f.P))
    x, xf = np.asarray(aux["x"]), np.asarray(aux_f["x"])
    P, q = np.asarray(qp.P), np.asarray(qp.q)
    obj, obj_f = 0.5 * x @ P @ x + q @ x, 0.5 * xf @ P @ xf + q @ xf
    assert obj <= obj_f + _CLARABEL_TOL * abs(obj_f)  # the condensed solve is not worse
    np.testing.assert_allclose(obj, obj_f, rtol=_CLARABEL_TOL)
    np.testing.assert_allclose(x, xf, atol=_FULL_TOL * np.abs(xf).max())


def test_condense_is_exact_reparametrisation(tick64):
    """For any rho, (vdot0 + K rho, rho) satisfies the equalities, and the reduced cost
    differs from the full one by a constant."""
    qp = tick64["out"][3]["qp"]
    nv = tick64["robot"].nv
    with jax.enable_x64(True):
        c = jax.jit(momentum.condense, static_argnums=1)(qp, nv)
    P, q, E, f = (np.asarray(a) for a in (qp.P, qp.q, qp.E, qp.f))
    H, g, K, v0 = (np.asarray(a) for a in (c.H, c.g, c.K, c.vdot0))
    np.testing.assert_allclose(H, np.asarray(c.W).T @ np.asarray(c.W) + np.diag(c.e), atol=1e-9)
    rng = np.random.default_rng(1)
    gaps = []
    for _ in range(3):
        rho = rng.uniform(0, 100, size=g.size)
        x = np.r_[v0 + K @ rho, rho]
        np.testing.assert_allclose(E @ x, f, atol=_CENTROIDAL_TOL)
        gaps.append((0.5 * x @ P @ x + q @ x) - (0.5 * rho @ H @ rho + g @ rho))
    np.testing.assert_allclose(gaps, gaps[0], rtol=1e-9, atol=1e-6)


def test_terms_from_shared_data_equal_recomputed(tick64):
    """obs.data read from an mjx.Data filled by MuJoCo C's forward pass (as mjx.put_data
    converts it; the closed loop's shared path) gives the terms the tick computes with
    robot.forward from qpos/qvel."""
    robot, q, v = tick64["robot"], tick64["q"], tick64["v"]
    T = tick64["out"][3]["terms"]
    ctl = tick64["ctl"]
    mj = robot.mj_model
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(mj, d)
    with jax.enable_x64(True):
        dx = mjx.put_data(mj, d, impl="jax")
        obs = RobotObs(dx.time, dx.qpos, dx.qvel, rb.from_mjx_data(robot, dx))
        T2 = jax.jit(ctl.terms)(obs)
    for name in ("A", "Adot_v", "J", "Jdot_v", "point_J"):
        np.testing.assert_allclose(
            np.asarray(getattr(T2, name)), np.asarray(getattr(T, name)), atol=1e-8, err_msg=name
        )
    for name in ("com", "M", "bias", "passive", "site_pos", "site_R"):
        np.testing.assert_allclose(
            np.asarray(getattr(T2.data, name)),
            np.asarray(getattr(T.data, name)),
            atol=1e-8,
            err_msg=name,
        )


def test_bad_solver_name():
    with pytest.raises(ValueError):
        momentum.solve(None, None, solver="gurobi")
    with pytest.raises(ValueError):
        momentum.solve_condensed(None, None, 36, solver="gurobi")
    robot = rb.load("atlas")
    with pytest.raises(ValueError):
        StandingController(robot, solver="newton", formulation="full")
    with pytest.raises(ValueError):
        StandingController(robot, formulation="sparse")
    with pytest.raises(ValueError):
        StandingController(robot, max_iter=0)
