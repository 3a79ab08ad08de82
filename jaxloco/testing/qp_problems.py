"""QPs of the momentum-based whole-body controller (thesis 3.3.3) for tests and benchmarks.

* :func:`wbc_problem`: random QPs with the controller's structure (host-side NumPy);
* :func:`atlas_wbc_problems`: the real controller's QPs for Atlas at perturbed standing
  states and one control tick later (built with
  :class:`jaxloco.control.balance.StandingController`; one compilation per process);
* :func:`random_qp`, :func:`perturb`: generic random QPs and the "next tick".

Shared by the QP tests and ``experiments/bench_qp.py``; the returned data are NumPy arrays
(nothing here is meant to run under ``jit``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxloco import robot as rb
from jaxloco.control.balance import StandingController
from jaxloco.control.obs import observe


class QPData(NamedTuple):
    """Dense QP data ``min ½xᵀPx + qᵀx  s.t.  Ax = b, Gx ≤ h, lb ≤ x ≤ ub`` (NumPy)."""

    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    b: np.ndarray
    G: np.ndarray
    h: np.ndarray
    lb: np.ndarray
    ub: np.ndarray


def _contact_basis(rng, n_points: int, n_basis: int, mu: float) -> np.ndarray:
    """Grasp map Q (6, n_points·n_basis) of friction-cone extreme rays at random points
    under two feet (thesis (3.10)): columns are [r × β; β] in a CoM-centred world frame."""
    cols = []
    for i in range(n_points):
        foot_y = 0.12 if i < n_points // 2 else -0.12
        r = np.array([rng.uniform(-0.1, 0.15), foot_y + rng.uniform(-0.05, 0.05), -0.9])
        for k in range(n_basis):
            ang = 2 * np.pi * k / n_basis
            beta = np.array([mu * np.cos(ang), mu * np.sin(ang), 1.0])
            beta /= np.linalg.norm(beta)
            cols.append(np.concatenate([np.cross(r, beta), beta]))
    return np.array(cols).T


def wbc_problem(
    rng: np.random.Generator,
    n_v: int = 36,
    n_points: int = 8,
    n_basis: int = 4,
    n_eq_extra: int = 0,
    n_in: int = 4,
    rho_max: float = 2000.0,
) -> QPData:
    """A feasible QP with the whole-body controller's structure (thesis 3.3.3).

    Variables ``x = [v̇ (n_v); ρ (n_points·n_basis)]``. Equalities: the centroidal
    momentum balance ``A v̇ - Q ρ = m g - Ȧ v`` (6 rows, thesis (3.13)) plus
    ``n_eq_extra`` hard motion-task rows. Cost: soft motion tasks
    ``Σ w_i ‖J_i v̇ - a_i‖²`` with weights spread over 1e-3…10, a momentum-rate task and
    small regularisation of v̇ and ρ (dense P). Bounds ``0 ≤ ρ ≤ rho_max``;
    ``n_in`` joint-acceleration-like inequalities, some of them active.
    """
    n_rho = n_points * n_basis
    n = n_v + n_rho
    mass = 150.0
    A_cmm = rng.standard_normal((6, n_v)) * 2.0
    A_cmm[:3, :3] += mass * np.eye(3)  # linear momentum responds to base linear accel.
    A_cmm[3:, 3:6] += 20.0 * np.eye(3)
    Q = _contact_basis(rng, n_points, n_basis, mu=0.8)
    vd_star = rng.standard_normal(n_v)
    rho_star = rng.uniform(0.0, 0.3 * rho_max, n_rho) * (rng.uniform(size=n_rho) < 0.7)
    Aeq = [np.hstack([A_cmm, -Q])]
    x_star = np.concatenate([vd_star, rho_star])
    if n_eq_extra:
        J = rng.standard_normal((n_eq_extra, n_v))
        Aeq.append(np.hstack([J, np.zeros((n_eq_extra, n_rho))]))
    A = np.vstack(Aeq)
    b = A @ x_star

    P = np.zeros((n, n))
    q = np.zeros(n)
    tasks = [(6, 10.0), (6, 1.0), (6, 1.0), (3, 1.0), (3, 1.0), (n_v - 6, 1e-3)]
    for rows, w in tasks:
        J = rng.standard_normal((rows, n_v))
        a = J @ vd_star + 0.5 * rng.standard_normal(rows)
        P[:n_v, :n_v] += w * J.T @ J
        q[:n_v] -= w * J.T @ a
    # momentum-rate task on the full x (couples v̇ and ρ: dense P)
    Am = A[:6]
    hd = b[:6] + rng.standard_normal(6) * 5.0
    P += 1e-2 * Am.T @ Am
    q -= 1e-2 * Am.T @ hd
    P[:n_v, :n_v] += 1e-4 * np.eye(n_v)
    P[n_v:, n_v:] += 1e-6 * np.eye(n_rho)
    G = np.hstack([rng.standard_normal((n_in, n_v)), np.zeros((n_in, n_rho))])
    slack = rng.uniform(0.0, 1.0, n_in) * (rng.uniform(size=n_in) < 0.5)
    h = G @ x_star + slack
    lb = np.concatenate([np.full(n_v, -np.inf), np.zeros(n_rho)])
    ub = np.concatenate([np.full(n_v, np.inf), np.full(n_rho, rho_max)])
    return QPData(0.5 * (P + P.T), q, A, b, G, h, lb, ub)


def perturb(rng: np.random.Generator, d: QPData, scale: float = 1e-2) -> QPData:
    """The next control tick: small changes of the task targets (q) and a
    feasible shift of the equality right-hand side, ``b + A δ`` with ``δ`` on the
    unbounded variables (the accelerations), so the new problem stays feasible."""
    free = ~np.isfinite(d.lb) & ~np.isfinite(d.ub)
    delta = np.where(free, scale * rng.standard_normal(d.q.shape), 0.0)
    # Moving the task targets shifts q inside the range of P: q - P δ'.
    shift = scale * rng.standard_normal(d.q.shape) * np.maximum(np.abs(d.ub), 1.0)
    shift = np.where(np.isfinite(shift), shift, scale)
    return d._replace(
        q=d.q - d.P @ shift,
        b=d.b + d.A @ delta,
        h=d.h + np.maximum(d.G @ delta, 0.0),
    )


def random_qp(
    rng: np.random.Generator,
    n: int,
    m_eq: int,
    m_in: int,
    rank: int | None = None,
    bounds: bool = True,
) -> QPData:
    """A random feasible convex QP; ``rank < n`` gives a rank-deficient P (kept bounded
    below by the constraints: a box on every variable when ``bounds``)."""
    r = n if rank is None else rank
    M = rng.standard_normal((n, r))
    P = M @ M.T / max(r, 1)
    q = rng.standard_normal(n)
    x0 = rng.uniform(-0.8, 0.8, n)
    A = rng.standard_normal((m_eq, n))
    b = A @ x0
    G = rng.standard_normal((m_in, n))
    h = G @ x0 + rng.uniform(0.0, 1.0, m_in) * (rng.uniform(size=m_in) < 0.6)
    if bounds:
        lb, ub = -np.ones(n), np.ones(n)
        lb[rng.uniform(size=n) < 0.2] = -np.inf if rank is None else -2.0
    else:
        lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    return QPData(P, q, A, b, G, h, lb, ub)


@functools.cache
def _atlas_builder():
    robot = rb.load("atlas")
    ctl = StandingController(robot)
    params = ctl.default_params()

    def one(q, v):
        # Rigid-body terms from (qpos, qvel) alone: no MJX forward pass needed here.
        return ctl.build_qp(params, ctl.terms(observe(0.0, q, v)))[0]

    return robot, jax.jit(jax.vmap(one))


def atlas_wbc_problems(
    batch: int, seed: int = 0, dt: float = 0.002, accel: float = 2.0
) -> tuple[QPData, QPData]:
    """Real Atlas momentum-controller QPs (thesis 3.3.3), stacked over ``batch``.

    States: the ``stand`` keyframe with the base moved by N(0, 1 cm) horizontally, joint
    angles perturbed by U(±0.05) rad and velocities N(0, 0.2) (as ``experiments/
    bench_wbc.py``). The second problem of each pair is the next control tick: the state
    integrated over ``dt`` with a random acceleration N(0, ``accel``).

    Returns:
        ``(now, next)``: two :class:`QPData` with leading axis ``batch``; ``n = 68``
        (36 accelerations + 32 contact weights), 6 equalities (centroidal dynamics),
        no inequality rows, bounds ``0 ≤ ρ ≤ ρ_max`` (float64 copies of the float32 data).
    """
    robot, build = _atlas_builder()
    rng = np.random.default_rng(seed)
    q0 = np.asarray(robot.keyframes["stand"], np.float64)
    q = np.repeat(q0[None], batch, 0)
    q[:, :2] += rng.normal(size=(batch, 2)) * 0.01
    q[:, 7:] += rng.uniform(-0.05, 0.05, size=(batch, robot.nq - 7))
    v = rng.normal(size=(batch, robot.nv)) * 0.2
    v1 = v + dt * accel * rng.normal(size=v.shape)
    q1 = q.copy()
    for i in range(batch):
        mujoco.mj_integratePos(robot.mj_model, q1[i], v1[i], dt)
    ft = robot.model.body_mass.dtype

    def qpdata(q, v):
        m = build(jnp.asarray(q, ft), jnp.asarray(v, ft))
        n = m.q.shape[-1]
        f64 = lambda a: np.asarray(a, np.float64)
        return QPData(
            f64(m.P), f64(m.q), f64(m.E), f64(m.f),
            np.zeros((batch, 0, n)), np.zeros((batch, 0)), f64(m.lb), f64(m.ub),
        )  # fmt: skip

    return qpdata(q, v), qpdata(q1, v1)


def near_singular_qp(rng: np.random.Generator, p_low_rank: float = 0.3) -> QPData:
    """A random feasible convex QP whose cost may be nearly singular.

    ``n`` uniform in 5…90, up to 6 equalities and 60 inequalities (all satisfied by a point
    of ``[-1, 1]ⁿ``), and ``P = U Uᵀ + 10⁻⁶ I`` with ``U`` of rank ``n / 3`` with
    probability ``p_low_rank`` (else ``P = M Mᵀ / n``, well conditioned): positive
    definite, so bounded, but with curvature 10⁻⁶ along ``2n/3`` directions, where the
    minimiser may lie far away. Each variable has the bound -2 (2) below (above) with
    probability 1/2.
    """
    n = int(rng.integers(5, 91))
    me, mi = int(rng.integers(0, 7)), int(rng.integers(0, 61))
    if rng.uniform() < p_low_rank:
        U = rng.standard_normal((n, max(1, n // 3)))
        P = U @ U.T + 1e-6 * np.eye(n)
    else:
        M = rng.standard_normal((n, n))
        P = M @ M.T / n
    q = rng.standard_normal(n)
    x0 = rng.uniform(-1.0, 1.0, n)
    A = rng.standard_normal((me, n))
    G = rng.standard_normal((mi, n))
    h = G @ x0 + rng.uniform(0.0, 1.0, mi)
    lb = np.where(rng.uniform(size=n) < 0.5, -np.inf, -2.0)
    ub = np.where(rng.uniform(size=n) < 0.5, np.inf, 2.0)
    return QPData(0.5 * (P + P.T), q, A, A @ x0, G, h, lb, ub)
