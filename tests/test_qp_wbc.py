"""jaxloco.qp on the real Atlas whole-body-control QPs and in fixed-iteration mode."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloco import qp
from jaxloco.testing.qp_problems import atlas_wbc_problems, random_qp

clarabel = pytest.importorskip("clarabel")
sparse = pytest.importorskip("scipy.sparse")

_TOL = 1e-4  # the controller's tolerance (relative residuals)
_CONVERGED = 0.99  # >= 99 % of real WBC QPs converged
_COLD_MAX_IT = 60  # float32, cold, measured 23 median / 39 max on 64 problems
_WARM_MEDIAN_IT = 20  # warm start from the previous tick (measured 11)
_OBJ_REL = 1e-4  # float32 objective vs Clarabel (float64), relative
_N_PROB = 16
_FIXED_IT = 200  # fixed-iteration steps for random n = 8 QPs at tol 1e-7 (float64)
_ODD_IT = 23  # = 2 trips unrolled by 10 + a remainder loop of 2 + the last step
_SAME_ITERATE = 1e-12  # float64: the same steps in another loop structure


def _clarabel_obj(P, q, A, b, lb, ub, n_eq=None):
    """Clarabel's optimal objective; rows of ``A`` past ``n_eq`` are ``≤`` rows (then
    ``lb, ub`` are None), otherwise ``A x = b`` and the bounds ``lb ≤ x ≤ ub``."""
    n = q.size
    if n_eq is None:
        n_eq = A.shape[0]
        fl, fu = np.isfinite(lb), np.isfinite(ub)
        A = np.vstack([A, -np.eye(n)[fl], np.eye(n)[fu]])
        b = np.concatenate([b, -lb[fl], ub[fu]])
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-10
    cones = [clarabel.ZeroConeT(n_eq), clarabel.NonnegativeConeT(A.shape[0] - n_eq)]
    r = clarabel.DefaultSolver(
        sparse.csc_matrix(np.triu(P)), q, sparse.csc_matrix(A), b, cones, s
    ).solve()
    assert str(r.status) == "Solved"
    return r.obj_val


@pytest.mark.slow  # building the controller's QPs compiles the Atlas model (~1 min)
def test_real_atlas_wbc_qps_converge_cold_and_warm():
    """float32, as the controller runs it: cold solves converge in tens of iterations,
    warm starts from the previous tick in about ten, objectives match Clarabel."""
    now, nxt = atlas_wbc_problems(_N_PROB, seed=3)
    as32 = lambda d: [jnp.asarray(a, jnp.float32) for a in d]
    kw = dict(tol=_TOL, max_iter=200, check_every=1)
    prev = qp.solve(*as32(now), **kw)
    cold = qp.solve(*as32(nxt), **kw)
    warm = qp.solve(*as32(nxt), init=prev, **kw)
    for sol in (prev, cold, warm):
        assert np.mean(np.asarray(sol.converged)) >= _CONVERGED
    assert int(np.max(cold.iterations)) <= _COLD_MAX_IT
    assert np.median(warm.iterations) <= _WARM_MEDIAN_IT
    assert np.median(warm.iterations) < np.median(cold.iterations)
    for i in range(0, _N_PROB, 4):
        ref = _clarabel_obj(nxt.P[i], nxt.q[i], nxt.A[i], nxt.b[i], nxt.lb[i], nxt.ub[i])
        assert abs(float(warm.objective[i]) - ref) <= _OBJ_REL * abs(ref)
        assert abs(float(cold.objective[i]) - ref) <= _OBJ_REL * abs(ref)


def test_fixed_iterations_mode_is_honest():
    """fixed_iterations runs exactly max_iter steps (no while loop) and reports the status
    of the last iterate: enough steps give Clarabel's answer, too few say MAX_ITER."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(4)
        probs = [random_qp(rng, 8, 2, 3) for _ in range(4)]
        batch = [jnp.asarray(np.stack(a)) for a in zip(*probs, strict=True)]
        fix = qp.solve(*batch, tol=1e-7, max_iter=_FIXED_IT, fixed_iterations=True, polish=False)
        assert np.all(np.asarray(fix.iterations) == _FIXED_IT)
        assert np.all(np.asarray(fix.status) == qp.SOLVED)
        for i, d in enumerate(probs):
            G = np.vstack([d.G, -np.eye(8), np.eye(8)])
            h = np.concatenate([d.h, -d.lb, d.ub])
            keep = np.isfinite(h)
            ref = _clarabel_obj(d.P, d.q, np.vstack([d.A, G[keep]]), np.concatenate([d.b, h[keep]]),
                                None, None, n_eq=d.A.shape[0])  # fmt: skip
            np.testing.assert_allclose(float(fix.objective[i]), ref, rtol=1e-5, atol=1e-6)
        few = qp.solve(*batch, tol=1e-7, max_iter=3, fixed_iterations=True, polish=False)
        assert np.all(np.asarray(few.status) == qp.MAX_ITER)
        assert not np.any(np.asarray(few.converged))
        with pytest.raises(ValueError, match="fixed_iterations"):
            qp.solve(*batch, max_iter=2.5, fixed_iterations=True)


def test_fixed_iterations_count_independent_of_unrolling():
    """The step loop is split into unrolled trips plus a remainder (XLA CPU runs inlined
    steps slowly): any split must run exactly max_iter steps, i.e. the same iterate."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(7)
        probs = [random_qp(rng, 8, 2, 3) for _ in range(2)]
        batch = [jnp.asarray(np.stack(a)) for a in zip(*probs, strict=True)]
        kw = dict(tol=1e-12, max_iter=_ODD_IT, fixed_iterations=True, polish=False)
        xs = [np.asarray(qp.solve(*batch, check_every=ce, **kw).x) for ce in (1, 10)]
        for x in xs[1:]:
            np.testing.assert_allclose(x, xs[0], rtol=0, atol=_SAME_ITERATE)
        one_more = np.asarray(qp.solve(*batch, check_every=10, **dict(kw, max_iter=_ODD_IT + 1)).x)
        assert np.max(np.abs(one_more - xs[0])) > 1e3 * _SAME_ITERATE  # it is one step later
