"""jaxloco.qp's statuses against OSQP and its solutions against Clarabel on random convex QPs
whose cost is nearly singular (``P = UUᵀ + 10⁻⁶ I``, ``U`` of rank n/3), float64.

Every problem here is feasible and bounded (P is positive definite), so an infeasibility
status is a false certificate; the minimiser may lie far away along a direction of
curvature 10⁻⁶, below the certificate tolerance.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloco import qp
from jaxloco.testing.qp_problems import QPData, near_singular_qp

osqp = pytest.importorskip("osqp")
clarabel = pytest.importorskip("clarabel")
sparse = pytest.importorskip("scipy.sparse")

_EPS = 1e-5  # tol and eps_infeasible, for all three solvers
_MAX_IT = 4000
_OBJ_RTOL = 1e-4  # objective vs Clarabel (tolerance 1e-5 on the residuals)
_SHAPE = (90, 6, 60)  # every problem is padded to it: one compilation
_SEED = 7
_FAR = 136  # the stream's problem whose minimiser lies 1.8e6 from the origin
_SET = range(124, 140)  # the seeded set (contains _FAR)


@pytest.fixture(autouse=True, scope="module")
def _x64():
    with jax.enable_x64(True):
        yield


@functools.cache
def _stream(seed: int, upto: int) -> tuple[QPData, ...]:
    rng = np.random.default_rng(seed)
    return tuple(near_singular_qp(rng) for _ in range(upto))


def _problem(i: int) -> QPData:
    return _stream(_SEED, max(_SET) + 1)[i]


def _pad(d: QPData) -> QPData:
    """Embed ``d`` into the shared shape (extra variables with P_ii = 1, q_i = 0; zero
    equality rows; inequality rows with h = +inf)."""
    n, me, mi = _SHAPE
    n0, me0, mi0 = d.q.size, d.b.size, d.h.size
    P = np.eye(n)
    P[:n0, :n0] = d.P
    A, G = np.zeros((me, n)), np.zeros((mi, n))
    A[:me0, :n0], G[:mi0, :n0] = d.A, d.G
    h = np.full(mi, np.inf)
    h[:mi0] = d.h
    pad = lambda v, fill: np.concatenate([v, np.full(n - n0, fill)])  # noqa: E731
    b = np.concatenate([d.b, np.zeros(me - me0)])
    return QPData(P, pad(d.q, 0.0), A, b, G, h, pad(d.lb, -np.inf), pad(d.ub, np.inf))


@functools.cache
def _jitted(**kw):
    return jax.jit(lambda *d: qp.solve(*d, tol=_EPS, eps_infeasible=_EPS, max_iter=_MAX_IT, **kw))


def _solve(d: QPData, **kw):
    sol = _jitted(**kw)(*[jnp.asarray(a, jnp.float64) for a in _pad(d)])
    return int(sol.status), float(sol.objective), np.asarray(sol.x)[: d.q.size]


def _osqp(d: QPData) -> str:
    n = d.q.size
    C = sparse.csc_matrix(np.vstack([d.A, d.G, np.eye(n)]))
    lo = np.concatenate([d.b, np.full(d.h.size, -np.inf), d.lb])
    hi = np.concatenate([d.b, d.h, d.ub])
    m = osqp.OSQP()
    m.setup(sparse.csc_matrix(np.triu(d.P)), d.q, C, lo, hi, verbose=False, eps_abs=_EPS,
            eps_rel=_EPS, eps_prim_inf=_EPS, eps_dual_inf=_EPS, max_iter=_MAX_IT)  # fmt: skip
    return str(m.solve().info.status)


def _clarabel(d: QPData) -> tuple[str, float]:
    n = d.q.size
    fl, fu = np.isfinite(d.lb), np.isfinite(d.ub)
    G = np.vstack([d.G, -np.eye(n)[fl], np.eye(n)[fu]])
    h = np.concatenate([d.h, -d.lb[fl], d.ub[fu]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    cones = [clarabel.ZeroConeT(d.b.size), clarabel.NonnegativeConeT(h.size)]
    r = clarabel.DefaultSolver(sparse.csc_matrix(np.triu(d.P)), d.q,
                               sparse.csc_matrix(np.vstack([d.A, G])),
                               np.concatenate([d.b, h]), cones, s).solve()  # fmt: skip
    return str(r.status), r.obj_val


def _check(d: QPData) -> tuple[int, str]:
    """Compare one problem with OSQP and Clarabel; returns (our status, OSQP's)."""
    status, obj, x = _solve(d)
    osqp_status = _osqp(d)
    clarabel_status, clarabel_obj = _clarabel(d)
    name = qp.status_name(status)
    # Feasible and bounded by construction: no infeasibility status is true, and none may
    # contradict two references that solve the problem.
    assert status != qp.PRIMAL_INFEASIBLE, name
    if osqp_status == "solved" or clarabel_status == "Solved":
        assert status != qp.DUAL_INFEASIBLE, (name, osqp_status, clarabel_status)
    if status == qp.SOLVED:
        viol = np.concatenate(
            [np.abs(d.A @ x - d.b), d.G @ x - d.h, d.lb - x, x - d.ub, [0.0]]
        ).max()
        assert viol <= 10 * _EPS * (1 + np.abs(x).max()), viol
        if clarabel_status == "Solved":
            assert abs(obj - clarabel_obj) <= _OBJ_RTOL * (1 + abs(clarabel_obj)), (
                obj,
                clarabel_obj,
            )
    return status, osqp_status


def test_far_minimiser_is_not_reported_unbounded():
    """A bounded QP whose minimiser lies ~1.8e6 away along directions of curvature 1e-6:
    OSQP solves it and Clarabel confirms; the ADMM's steps there have small curvature and
    descent (OSQP's dual-infeasibility tests pass) but shrink, so no certificate. With
    more penalty updates the same solve converges to Clarabel's answer."""
    d = _problem(_FAR)
    assert _osqp(d) == "solved"
    ref_status, ref_obj = _clarabel(d)
    assert ref_status == "Solved" and ref_obj < -1e6
    status, _ = _check(d)
    assert status in (qp.SOLVED, qp.MAX_ITER), qp.status_name(status)
    status, obj, _ = _solve(d, max_rho_updates=6)
    assert status == qp.SOLVED, qp.status_name(status)
    assert abs(obj - ref_obj) <= _OBJ_RTOL * abs(ref_obj)


def test_unbounded_direction_of_zero_curvature_is_still_certified():
    """The steady-step requirement keeps true certificates: the far problem with one
    direction of exactly zero curvature, descent and no constraint is unbounded."""
    d = _problem(_FAR)
    n = d.q.size
    P = d.P.copy()
    P[:, 0] = P[0, :] = 0.0
    e0 = np.zeros(n)
    e0[0] = 1.0
    free = d._replace(
        P=P,
        q=d.q - 3.0 * e0,
        A=d.A * (1 - e0),
        G=d.G * (1 - e0),
        lb=np.where(e0 > 0, -np.inf, d.lb),
        ub=np.where(e0 > 0, np.inf, d.ub),
    )
    assert _osqp(free) == "dual infeasible"
    status, _, _ = _solve(free)
    assert status == qp.DUAL_INFEASIBLE, qp.status_name(status)


@pytest.mark.slow
def test_seeded_set_statuses_agree_with_osqp_and_clarabel():
    """16 problems of the seeded stream: no false certificate, every SOLVED answer feasible
    and at Clarabel's objective, and SOLVED on most problems OSQP solves."""
    results = [_check(_problem(i)) for i in _SET]
    solved_by_osqp = [s for s, o in results if o == "solved"]
    assert len(solved_by_osqp) >= 12
    assert np.mean(np.asarray(solved_by_osqp) == qp.SOLVED) >= 0.75, results
