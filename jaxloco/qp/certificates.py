"""Infeasibility certificates from the ADMM's successive differences (Banjac et al. 2019).

For a primal infeasible QP the dual steps ``δy`` converge to a certificate of primal
infeasibility; for a dual infeasible (unbounded) one the primal steps ``δx`` converge to a
direction of unbounded descent. Both tests are OSQP's, evaluated on the unscaled data;
the dual one also asks that ``δx`` has stopped changing (see :func:`dual_infeasible`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxloco.qp.problem import Problem
from jaxloco.qp.scaling import ScaledQP


def primal_infeasible(prob: Problem, sq: ScaledQP, dy, eps) -> jax.Array:
    """Whether the scaled dual step ``dy`` certifies primal infeasibility.

    With ``δy`` unscaled (``E dy``; the tests are homogeneous, so the cost scaling drops
    out): ``‖C̃ᵀ δy‖∞ ≤ ε ‖δy‖∞``, ``uᵀ max(δy, 0) + lᵀ min(δy, 0) ≤ -ε ‖δy‖∞`` and the
    sign of ``δy`` compatible with the rows' finite bounds.

    Args:
        prob: the unscaled problem (bounds). sq: the scaled one.
        dy: ``(m_eq + m_in + n,)`` difference of two successive scaled duals.
        eps: the certificate tolerance.
    """
    dyu = sq.E * dy
    nrm = jnp.max(jnp.abs(dyu), initial=0.0)
    ok_ct = jnp.max(jnp.abs(sq.mul_CT(dy) / sq.D)) <= eps * nrm
    supp = jnp.sum(jnp.where(prob.u_fin, prob.u, 0.0) * jnp.maximum(dyu, 0.0)) + jnp.sum(
        jnp.where(prob.l_fin, prob.l, 0.0) * jnp.minimum(dyu, 0.0)
    )
    ok_sign = jnp.all(jnp.where(prob.u_fin, True, dyu <= eps * nrm)) & jnp.all(
        jnp.where(prob.l_fin, True, dyu >= -eps * nrm)
    )
    tiny = 10 * jnp.finfo(dy.dtype).tiny
    return (nrm > tiny) & ok_ct & ok_sign & (supp <= -eps * nrm)


def dual_infeasible(prob: Problem, sq: ScaledQP, dx, dx_before, eps) -> jax.Array:
    """Whether the scaled primal step ``dx`` certifies dual infeasibility (unboundedness).

    OSQP's test on the unscaled step ``δx = D dx``: ``‖P δx‖∞ ≤ ε ‖δx‖∞``,
    ``qᵀ δx ≤ -ε ‖δx‖∞`` and ``C̃ δx`` in the recession cone of the row bounds up to
    ``ε ‖δx‖∞``. A direction along which P's curvature is merely small (an eigenvalue
    below ``ε``, as in ``P = UUᵀ + 10⁻⁶ I``) passes these tests while the iterate is still
    travelling towards a distant minimiser; there the steps shrink from one to the next,
    whereas for an unbounded problem they converge to a fixed direction (Banjac et al.
    2019, Thm. 5.1). So the step must also be steady:
    ``‖δx - δx_before‖∞ ≤ ε ‖δx‖∞``, with ``δx_before`` the step before it.

    Args:
        prob: the unscaled problem. sq: the scaled one.
        dx, dx_before: ``(n,)`` the last and the previous scaled primal step.
        eps: the certificate tolerance.
    """
    nrm = jnp.max(jnp.abs(sq.D * dx))
    steady = jnp.max(jnp.abs(sq.D * (dx - dx_before))) <= eps * nrm
    ok_p = jnp.max(jnp.abs(sq.P @ dx / sq.D)) / sq.c <= eps * nrm
    ok_q = jnp.dot(sq.q, dx) / sq.c <= -eps * nrm
    Cdx = sq.mul_C(dx) / sq.E
    ok_c = jnp.all(
        jnp.where(prob.u_fin, Cdx <= eps * nrm, True)
        & jnp.where(prob.l_fin, Cdx >= -eps * nrm, True)
    )
    tiny = 10 * jnp.finfo(dx.dtype).tiny
    return (nrm > tiny) & steady & ok_p & ok_q & ok_c
