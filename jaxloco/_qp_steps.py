"""Private pieces of :mod:`jaxloco.qp`: Ruiz equilibration and the active-set polish."""

from __future__ import annotations

import jax
import jax.numpy as jnp

_MIN_SCALING, _MAX_SCALING = 1e-4, 1e4
_Q_WEIGHT = 1e-3  # weight of ‖q‖∞ against P's mean column norm in the cost scaling


# ----------------------------------------------------------------------------- scaling


def _limit(v):
    return jnp.where(v < _MIN_SCALING, 1.0, jnp.minimum(v, _MAX_SCALING))


def ruiz(P, C, q, iters):
    """Ruiz equilibration of the KKT matrix [[P, Cᵀ], [C, 0]] with C = [C; I] (the bound
    rows), then one cost scaling (as OSQP): returns D (n,), E (m_c + n,), c such that
    P̄ = c D P D, q̄ = c D q, C̄ = E C D are balanced."""
    n, mc = q.shape[0], C.shape[0]
    dt = q.dtype
    aC = jnp.abs(C)
    # |K| without the bound rows: [[|P|, |C|ᵀ], [|C|, 0]] (the bound rows' identity block
    # enters through Eb below). One pass is then one fused broadcast-multiply-max
    # reduction and one elementwise update (the loop is unrolled: at batch 1 on CPU each
    # op costs more than its arithmetic).
    M = jnp.block([[jnp.abs(P), aC.T], [aC, jnp.zeros((mc, mc), dt)]])
    t, Eb = jnp.ones(n + mc, dt), jnp.ones(n, dt)
    for _ in range(iters):
        nrm = jnp.max(M * t[None, :], 1)
        nt = t * jnp.concatenate([jnp.maximum(nrm[:n], Eb), nrm[n:]])
        nb = Eb * t[:n]
        t, Eb = t / jnp.sqrt(_limit(nt)), Eb / jnp.sqrt(_limit(nb))
    s = jnp.concatenate([t, Eb])
    D, E = s[:n], s[n:]
    col = jnp.max(jnp.abs(P) * D[:, None], 0) * D
    # Cost scaling on the curvature of P first (OSQP uses max(mean col, ‖q‖∞)): on WBC QPs
    # ‖q‖ is 10³–10⁴ × P's scale, and normalising by it left P̄ ~ 10⁻² so that the default
    # ρ = 0.1 was 100× too large (Atlas QPs: 100 → 30 iterations, objective 3e-3 → 1e-5).
    # ‖q‖ still decides when P is (nearly) zero, as for an LP.
    c = 1.0 / _limit(jnp.maximum(jnp.mean(col), _Q_WEIGHT * jnp.max(D * jnp.abs(q))))
    return D, E, c


def polish(s, x, z, y, ls, us, is_eq, me, qs, Cf, Cbf, CbT, kkt, residuals, E, c, dt):
    """Solve the equality-constrained QP on the active set guessed from (z, y) by proximal
    method-of-multipliers steps (one factorisation, the equality rows through their Schur
    complement as in the ADMM); returns the candidate and its KKT error normalised by the
    tolerances (< 1 means converged)."""
    from jaxloco.qp import _kkt_solve

    lower = jnp.isfinite(ls) & ((z - ls) < -y)
    upper = jnp.isfinite(us) & ((us - z) < y)
    act = is_eq | lower | upper
    d = jnp.where(is_eq | lower, ls, us)
    d = jnp.where(act, d, 0.0)
    f64 = dt == jnp.float64
    rp = 1e3  # larger penalties make K ill-conditioned: the polish then stalls at ~1e-9
    delta = 1e-7 if f64 else 1e-4
    mask = act.astype(dt)
    fac = kkt(jnp.full(mask.shape, rp, dt), delta, mask.at[:me].set(1.0))
    yp = jnp.where(act, y, 0.0)
    db, mb = d[me:], mask[me:]

    def it(_, st):
        xp, yp = st
        r = delta * xp - qs + CbT(mb * (rp * db - yp[me:]))
        xp, mu = _kkt_solve(fac, r, d[:me] - yp[:me] / rp)
        yb = yp[me:] + rp * mb * (Cbf(xp) - db)
        return xp, jnp.concatenate([mu, yb])

    xp, yp = jax.lax.fori_loop(0, s.polish_iters, it, (x, yp))
    zp = jnp.clip(Cf(xp), ls, us)
    r_p, r_d, e_p, e_d, _, _ = residuals(xp, zp, yp)
    # Duals must lie in the normal cone of the bounds: y ≤ 0 at a lower, ≥ 0 at an upper bound.
    yu = E * yp / c
    viol = jnp.max(
        jnp.where(lower & ~is_eq, jnp.maximum(yu, 0.0), 0.0)
        + jnp.where(upper & ~is_eq, jnp.maximum(-yu, 0.0), 0.0)
    )
    err = jnp.maximum(r_p / e_p, (r_d + viol) / e_d)
    err = jnp.where(jnp.isfinite(err), err, jnp.inf)
    return xp, zp, yp, err
