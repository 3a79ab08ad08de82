"""One QP solve as a sequence of stages: stack, scale, warm start, ADMM, polish, report."""

from __future__ import annotations

import jax.numpy as jnp

from jaxloco.qp import admm, problem, scaling
from jaxloco.qp.polish import polish_stalled
from jaxloco.qp.problem import Problem
from jaxloco.qp.scaling import ScaledQP
from jaxloco.qp.settings import Numeric, Static
from jaxloco.qp.types import MAX_ITER, NAN_INPUT, NUMERICAL_ERROR, SOLVED, UNSOLVED, QPSolution

TRACE_COUNT = [0]  # incremented each time the solver is traced (no-recompile test)


def solve_one(s: Static, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm) -> QPSolution:
    """ADMM on one problem (no batch axes).

    Args:
        s: static options.
        P, q, A, b, G, h, lb, ub: the data, one dtype, ``A``/``G`` possibly with 0 rows.
        x0: ``(n,)`` unscaled start; y0: ``(m_eq + m_in + n,)`` stacked unscaled duals
            ``[y; z; w]``; rho0: penalty (zeros and the default ρ for a cold start).
        prm: ``(6,)`` the traced options in :data:`jaxloco.qp.settings.NUMERIC` order.
    """
    TRACE_COUNT[0] += 1
    prob = problem.stack(P, q, A, b, G, h, lb, ub)
    sq = scaling.scale(prob, s.scaling_iters)
    num = Numeric(*(prm[i] for i in range(6)))
    x, z, y, rho = admm.warm_start(sq, x0, y0, rho0, num.rho)
    state, rho, status, iters = admm.iterate(s, prob, sq, num, (x, z, y), rho,
                                             admm.initial_status(prob))  # fmt: skip
    x, z, y = state
    status = jnp.where(status == UNSOLVED, MAX_ITER, status)
    if s.polish:
        x, z, y, status = polish_stalled(prob, sq, x, z, y, status, s.polish_iters, num.tol)
    return report(prob, sq, x, y, status, iters, rho)


def report(prob: Problem, sq: ScaledQP, x, y, status, iters, rho) -> QPSolution:
    """The unscaled :class:`QPSolution` of a scaled iterate, with residuals on the data."""
    me, mc = prob.n_eq, prob.C.shape[0]
    xu = sq.D * x
    yu = sq.E * y / sq.c
    finite = jnp.all(jnp.isfinite(xu)) & jnp.all(jnp.isfinite(yu))
    status = jnp.where(~prob.valid, NAN_INPUT, jnp.where(finite, status, NUMERICAL_ERROR))
    xu = jnp.where(jnp.isfinite(xu) & prob.valid, xu, 0.0)
    yu = jnp.where(jnp.isfinite(yu) & prob.valid, yu, 0.0)
    Cx = jnp.concatenate([prob.C @ xu, xu])
    r_prim = jnp.max(jnp.maximum(jnp.maximum(Cx - prob.u, prob.l - Cx), 0.0))
    stat = prob.P @ xu + prob.q + prob.C.T @ yu[:mc] + yu[mc:]
    return QPSolution(
        x=xu,
        y=yu[:me],
        z=yu[me:mc],
        w=yu[mc:],
        status=status.astype(jnp.int32),
        converged=status == SOLVED,
        iterations=jnp.asarray(iters, jnp.int32),
        primal_residual=r_prim,
        dual_residual=jnp.max(jnp.abs(stat)),
        objective=0.5 * xu @ prob.P @ xu + prob.q @ xu,
        rho=rho,
    )
