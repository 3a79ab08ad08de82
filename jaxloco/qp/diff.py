"""Reverse-mode derivatives of a QP solve by implicit differentiation of its KKT
conditions at the returned active set (a ``custom_vjp`` around :func:`core.solve_one`)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxloco.qp.core import solve_one
from jaxloco.qp.types import MAX_ITER, SOLVED


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def solve_diff(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm):
    """:func:`jaxloco.qp.core.solve_one` with gradients w.r.t. ``P, q, A, b, G, h, lb, ub``."""
    return solve_one(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm)


def _fwd(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm):
    sol = solve_one(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm)
    return sol, (P, q, A, G, lb, ub, sol, x0, y0, rho0, prm)


def _bwd(s, res, g):
    with jax.default_matmul_precision("highest"):
        return _cotangents(res, g)


def _cotangents(res, g):
    """Cotangents of the data from those of the solution.

    With ``C̃ = [A; G; I]`` and the active rows M (equalities, and inequalities and bounds
    with a nonzero dual) held at their bound d, a perturbation satisfies
    ``K [dx; dy] = [-(dP x + dq + dC̃ᵀ y); M (dd - dC̃ x)]`` with the symmetric
    ``K = [[P, C̃ᵀ M], [M C̃, -(I - M)]]``; one solve with ``K`` gives all cotangents.
    Strict complementarity is assumed; the cotangents are zero unless the solve ended
    ``SOLVED`` or ``MAX_ITER``.
    """
    P, q, A, G, lb, ub, sol, x0, y0, rho0, prm = res
    dt = q.dtype
    n, me, mi = q.shape[0], A.shape[0], G.shape[0]
    mc = me + mi
    x = sol.x
    yv = jnp.concatenate([sol.y, sol.z, sol.w])
    C = jnp.concatenate([A, G, jnp.eye(n, dtype=dt)], 0)
    m = mc + n
    is_eq_row = jnp.arange(m) < me
    # Inactive duals are zero up to rounding.
    thr = jnp.sqrt(jnp.finfo(dt).eps) * (1.0 + jnp.max(jnp.abs(yv), initial=0.0))
    act = is_eq_row | (jnp.abs(yv) > thr)
    Ps = 0.5 * (P + P.T)
    # Objective cotangent: d obj = (P x + q)ᵀ dx + ½ xᵀ dP x + dqᵀ x.
    gx = g.x + g.objective * (Ps @ x + q)
    gy = jnp.concatenate([g.y, g.z, g.w])
    mask = act.astype(dt)
    reg = 1e3 * jnp.finfo(dt).eps * (1.0 + jnp.max(jnp.abs(Ps)))
    K = jnp.block(
        [
            [Ps + reg * jnp.eye(n, dtype=dt), C.T * mask[None, :]],
            [mask[:, None] * C, -jnp.diag(1.0 - mask)],
        ]
    )
    v = jnp.linalg.solve(K, jnp.concatenate([gx, gy * mask]))
    vx, vy = v[:n], v[n:] * mask
    ok = jnp.isfinite(v).all() & ((sol.status == SOLVED) | (sol.status == MAX_ITER))
    vx = jnp.where(ok, vx, 0.0)
    vy = jnp.where(ok, vy, 0.0)
    gP = -0.5 * (jnp.outer(vx, x) + jnp.outer(x, vx)) + 0.5 * g.objective * jnp.outer(x, x)
    gq = -vx + g.objective * x
    gC = -jnp.outer(yv[:mc], vx) - jnp.outer(vy[:mc], x)
    gA, gG = gC[:me], gC[me:]
    gb = vy[:me]
    gh = vy[me:mc]
    w = sol.w
    gub = jnp.where(w > 0, vy[mc:], 0.0)
    glb = jnp.where(w < 0, vy[mc:], 0.0)
    zeros = lambda a: None if a is None else jnp.zeros_like(a)  # noqa: E731
    return (gP, gq, gA, gb, gG, gh, glb, gub, zeros(x0), zeros(y0), zeros(rho0), zeros(prm))


solve_diff.defvjp(_fwd, _bwd)
