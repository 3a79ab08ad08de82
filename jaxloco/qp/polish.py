"""Active-set polish of an ADMM estimate that ran out of iterations (OSQP's solution
polishing, Stellato et al. 2020, sec. 4), kept only when it lowers the KKT error."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxloco.qp import kkt
from jaxloco.qp.admm import residuals
from jaxloco.qp.problem import Problem
from jaxloco.qp.scaling import ScaledQP
from jaxloco.qp.types import MAX_ITER, SOLVED

_PENALTY = 1e3  # larger penalties make K ill-conditioned: the polish then stalls at ~1e-9


def polish(prob: Problem, sq: ScaledQP, x, z, y, iters: int, tol):
    """Solve the equality-constrained QP on the active set guessed from ``(z, y)``.

    Proximal method-of-multipliers steps on one factorisation (the equality rows through
    their Schur complement, as in the ADMM).

    Args:
        prob, sq: the problem, unscaled and scaled. x, z, y: the scaled ADMM iterate.
        iters: method-of-multipliers steps (static). tol: the solve's tolerance.

    Returns:
        ``(x, z, y, err)``: the scaled candidate and its KKT error normalised by the
        tolerances (``< 1`` means converged).
    """
    ls, us, is_eq, me = sq.l, sq.u, prob.is_eq, prob.n_eq
    dt = x.dtype
    lower = jnp.isfinite(ls) & ((z - ls) < -y)
    upper = jnp.isfinite(us) & ((us - z) < y)
    act = is_eq | lower | upper
    d = jnp.where(is_eq | lower, ls, us)
    d = jnp.where(act, d, 0.0)
    rp = _PENALTY
    delta = 1e-7 if dt == jnp.float64 else 1e-4
    mask = act.astype(dt)
    fac = kkt.factor(sq.P, sq.A, sq.G, sq.B, jnp.full(mask.shape, rp, dt), delta,
                     mask.at[:me].set(1.0))  # fmt: skip
    yp = jnp.where(act, y, 0.0)
    db, mb = d[me:], mask[me:]

    def it(_, st):
        xp, yp = st
        r = delta * xp - sq.q + sq.mul_boxT(mb * (rp * db - yp[me:]))
        xp, mu = kkt.solve(fac, r, d[:me] - yp[:me] / rp)
        yb = yp[me:] + rp * mb * (sq.mul_box(xp) - db)
        return xp, jnp.concatenate([mu, yb])

    xp, yp = jax.lax.fori_loop(0, iters, it, (x, yp))
    zp = jnp.clip(sq.mul_C(xp), ls, us)
    r_p, r_d, e_p, e_d, _, _ = residuals(sq, tol, xp, zp, yp)
    # Duals must lie in the normal cone of the bounds: y ≤ 0 at a lower, ≥ 0 at an upper bound.
    yu = sq.E * yp / sq.c
    viol = jnp.max(
        jnp.where(lower & ~is_eq, jnp.maximum(yu, 0.0), 0.0)
        + jnp.where(upper & ~is_eq, jnp.maximum(-yu, 0.0), 0.0)
    )
    err = jnp.maximum(r_p / e_p, (r_d + viol) / e_d)
    err = jnp.where(jnp.isfinite(err), err, jnp.inf)
    return xp, zp, yp, err


def polish_stalled(prob: Problem, sq: ScaledQP, x, z, y, status, iters: int, tol):
    """:func:`polish` a solve that stopped at ``MAX_ITER`` and keep the candidate if it lowers
    the KKT error (``SOLVED`` if that error is within the tolerance); other statuses pass
    through. A real branch unbatched; under ``vmap`` both sides run.

    Returns:
        ``(x, z, y, status)``.
    """

    def polished():
        r_p, r_d, e_p, e_d, _, _ = residuals(sq, tol, x, z, y)
        err = jnp.maximum(r_p / e_p, r_d / e_d)
        xp, zp, yp, errp = polish(prob, sq, x, z, y, iters, tol)
        # Check the candidate itself: under vmap, XLA CPU's vectorised max/maximum drop NaN
        # (batch >= ~50), so a NaN polish can report errp = 0 and be taken.
        ok = jnp.all(jnp.isfinite(xp)) & jnp.all(jnp.isfinite(yp)) & jnp.all(~jnp.isnan(zp))
        take = ok & (errp < err)
        new = tuple(jnp.where(take, a, b) for a, b in ((xp, x), (zp, z), (yp, y)))
        err = jnp.where(take, errp, err)
        return *new, jnp.where(err <= 1.0, SOLVED, MAX_ITER).astype(jnp.int32)

    return jax.lax.cond(status == MAX_ITER, polished, lambda: (x, z, y, status.astype(jnp.int32)))
