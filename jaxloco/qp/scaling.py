"""Ruiz equilibration of the QP and the scaled problem the ADMM iterates on."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco.qp.problem import Problem

_MIN_SCALING, _MAX_SCALING = 1e-4, 1e4
_Q_WEIGHT = 1e-3  # weight of ‖q‖∞ against P's mean column norm in the cost scaling


def _limit(v):
    return jnp.where(v < _MIN_SCALING, 1.0, jnp.minimum(v, _MAX_SCALING))


def ruiz(P, C, q, iters: int):
    """Ruiz equilibration of the KKT matrix ``[[P, C̃ᵀ], [C̃, 0]]``, ``C̃ = [C; I]``, then
    one cost scaling (Stellato et al. 2020, sec. 5.1).

    Args:
        P: ``(n, n)``; C: ``(m_c, n)`` (without the bound rows); q: ``(n,)``.
        iters: equilibration passes (static; 0 gives no scaling).

    Returns:
        ``(D, E, c)``: ``(n,)``, ``(m_c + n,)`` and a scalar such that ``P̄ = c D P D``,
        ``q̄ = c D q``, ``C̄ = E C̃ D`` are balanced.
    """
    n, mc = q.shape[0], C.shape[0]
    dt = q.dtype
    aC = jnp.abs(C)
    # |K| without the bound rows (their identity block enters through Eb below). One pass is
    # then one fused broadcast-multiply-max reduction and one elementwise update (the loop
    # is unrolled: at batch 1 on CPU each op costs more than its arithmetic).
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
    # The cost is scaled on the curvature of P (OSQP uses max(mean column, ‖q‖∞)): on WBC QPs
    # ‖q‖ is 10³–10⁴ × P's scale, and normalising by it leaves P̄ ~ 10⁻², so that the default
    # ρ = 0.1 is 100× too large. ‖q‖ still decides when P is (nearly) zero, as for an LP.
    c = 1.0 / _limit(jnp.maximum(jnp.mean(col), _Q_WEIGHT * jnp.max(D * jnp.abs(q))))
    return D, E, c


class ScaledQP(NamedTuple):
    """The equilibrated problem: ``x̄ = x / D``, rows scaled by ``E``, cost by ``c``.

    Attributes:
        P, q: ``c D P D``, ``c D q``. C: ``E C D`` for the rows ``[A; G]``; A, G: its
            blocks. B: ``(n,)`` the bound rows, ``E_b D`` (a diagonal).
        l, u: scaled row bounds ``E l``, ``E u``. D, E, c: the scaling.
    """

    P: jax.Array
    q: jax.Array
    C: jax.Array
    A: jax.Array
    G: jax.Array
    B: jax.Array
    l: jax.Array
    u: jax.Array
    D: jax.Array
    E: jax.Array
    c: jax.Array

    def mul_C(self, x):
        """``C̃ x`` for all rows ``[A; G; I]``."""
        return jnp.concatenate([self.C @ x, self.B * x])

    def mul_CT(self, v):
        """``C̃ᵀ v`` for all rows."""
        mc = self.C.shape[0]
        return self.C.T @ v[:mc] + self.B * v[mc:]

    def mul_box(self, x):
        """``[G; I] x``: the inequality and bound ("box") rows."""
        return jnp.concatenate([self.G @ x, self.B * x])

    def mul_boxT(self, v):
        """``[G; I]ᵀ v``."""
        mi = self.G.shape[0]
        return self.G.T @ v[:mi] + self.B * v[mi:]


def scale(prob: Problem, iters: int) -> ScaledQP:
    """Equilibrate ``prob`` with :func:`ruiz` (``iters`` passes)."""
    me, mc = prob.n_eq, prob.C.shape[0]
    D, E, c = ruiz(prob.P, prob.C, prob.q, iters)
    Cs = E[:mc, None] * prob.C * D[None, :]
    return ScaledQP(
        P=c * D[:, None] * prob.P * D[None, :],
        q=c * D * prob.q,
        C=Cs,
        A=Cs[:me],
        G=Cs[me:],
        B=E[mc:] * D,
        l=E * prob.l,
        u=E * prob.u,
        D=D,
        E=E,
        c=c,
    )
