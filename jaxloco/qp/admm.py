"""The OSQP iteration (Stellato et al. 2020, Alg. 1) on the scaled problem: one step,
residuals and status, and the two loop drivers (to convergence, or a fixed count)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxloco.qp import kkt
from jaxloco.qp.certificates import dual_infeasible, primal_infeasible
from jaxloco.qp.problem import Problem
from jaxloco.qp.scaling import ScaledQP
from jaxloco.qp.settings import Numeric, Static
from jaxloco.qp.types import (
    DUAL_INFEASIBLE,
    NAN_INPUT,
    NUMERICAL_ERROR,
    PRIMAL_INFEASIBLE,
    SOLVED,
    UNSOLVED,
)

RHO_MIN, RHO_MAX, RHO_EQ_SCALE = 1e-6, 1e6, 1e3
RHO_INTERVAL = 20  # ADMM steps at one ρ before it may be re-estimated


def rho_vector(prob: Problem, rho):
    """Per-row penalties: ``10³ρ`` on equality rows, ``ρ_min`` on free rows, else ``ρ``."""
    return jnp.where(prob.is_eq, RHO_EQ_SCALE * rho, jnp.where(prob.is_free, RHO_MIN, rho))


def warm_start(sq: ScaledQP, x0, y0, rho0, rho_default):
    """The scaled start ``(x, z, y, ρ)`` from an unscaled ``x0``, stacked duals ``y0`` and
    penalty ``rho0``; a non-finite or non-positive warm start is replaced by a cold one."""
    ok = jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.isfinite(y0)) & jnp.isfinite(rho0) & (rho0 > 0)
    rho = jnp.clip(jnp.where(ok, rho0, rho_default), RHO_MIN, RHO_MAX)
    x = jnp.where(ok, x0, 0.0) / sq.D
    y = jnp.where(ok, y0, 0.0) * sq.c / sq.E
    z = jnp.clip(sq.mul_C(x), sq.l, sq.u)
    return x, z, y, rho


def initial_status(prob: Problem) -> jax.Array:
    """``NAN_INPUT`` for invalid data, ``PRIMAL_INFEASIBLE`` for crossed bounds (their own
    certificate), else ``UNSOLVED``."""
    crossed = jnp.any(prob.l > prob.u)
    status = jnp.where(prob.valid, jnp.where(crossed, PRIMAL_INFEASIBLE, UNSOLVED), NAN_INPUT)
    return status.astype(jnp.int32)


def residuals(sq: ScaledQP, tol, x, z, y):
    """Unscaled ∞-norm residuals of a scaled iterate and their tolerances.

    Returns:
        ``(r_p, r_d, eps_p, eps_d, n_p, n_d)``: primal ``‖C̃x - z‖``, dual
        ``‖Px + q + C̃ᵀy‖``, the tolerances ``tol (1 + n)`` and the norms ``n_p = max(‖C̃x‖,
        ‖z‖)``, ``n_d = max(‖Px‖, ‖C̃ᵀy‖, ‖q‖)`` they are relative to.
    """
    inv_E, inv_D = 1.0 / sq.E, 1.0 / sq.D
    q_nrm = jnp.max(jnp.abs(sq.q * inv_D))
    Cx, Px, CTy = sq.mul_C(x), sq.P @ x, sq.mul_CT(y)
    # One stacked reduction per space: on XLA CPU each small reduction costs ~1 µs.
    mp = jnp.max(jnp.abs(jnp.stack([Cx - z, Cx, z])) * inv_E, axis=1)
    md = jnp.max(jnp.abs(jnp.stack([Px + sq.q + CTy, Px, CTy])) * inv_D, axis=1)
    r_p, n_p = mp[0], jnp.maximum(mp[1], mp[2])
    r_d, n_d = md[0] / sq.c, jnp.maximum(jnp.maximum(md[1], md[2]), q_nrm) / sq.c
    return r_p, r_d, tol + tol * n_p, tol + tol * n_d, n_p, n_d


def make_step(sq: ScaledQP, sigma, alpha, refine: int, tail: int) -> Callable:
    """One ADMM step ``step(op, rv, (x, z, y)) -> (x, z, y)`` with the operator ``op`` of
    :func:`jaxloco.qp.kkt.operator` and row penalties ``rv``.

    The equality rows are eliminated exactly through the Schur complement, so their large
    penalty never multiplies data: ``A x̃ - b = (μ - y_eq) / ρ_eq`` gives the equality dual
    update, and their ``z`` stays at ``b``.
    """
    me = sq.A.shape[0]
    n = sq.q.shape[0]
    h = n - tail
    bs = sq.l[:me]
    lb_s, ub_s = sq.l[me:], sq.u[me:]

    def step(op: kkt.Operator, rv, state):
        x, z, y = state
        rb = rv[me:]
        r0 = sigma * x - sq.q + sq.mul_boxT(rb * z[me:] - y[me:])
        t = bs - y[:me] / rv[:me]
        if tail:  # eliminate the diagonal tail first (see kkt.operator)
            r_t = r0[h:] * op.dinv
            rhs = jnp.concatenate([r0[:h], t - op.At @ r_t])
        else:
            rhs = jnp.concatenate([r0, t])
        v = op.Kinv @ rhs
        for _ in range(refine):
            # Iterative refinement on the un-inverted system: the explicit inverse is
            # accurate to ~cond(K0)·eps only, which sets float32's attainable tolerance.
            v = v + op.Kinv @ (rhs - op.K @ v)
        mu = v[h:]
        xt = jnp.concatenate([v[:h], r_t - (op.At.T @ mu) * op.dinv]) if tail else v[:n]
        x_new = alpha * xt + (1.0 - alpha) * x
        y_eq = y[:me] + alpha * (mu - y[:me])
        zr = alpha * sq.mul_box(xt) + (1.0 - alpha) * z[me:]
        zb = jnp.clip(zr + y[me:] / rb, lb_s, ub_s)
        yb = y[me:] + rb * (zr - zb)
        return x_new, jnp.concatenate([bs, zb]), jnp.concatenate([y_eq, yb])

    return step


def run(step: Callable, op, rv, state, xb, k: int, check_every: int):
    """``k`` (static) steps from ``state``; returns the state and the ``x`` before the last
    step (``xb`` if ``k = 0``), which the dual certificate compares steps with."""
    if k <= 0:
        return state, xb
    body = lambda _, c: (step(op, rv, c[0]), c[0][0])  # noqa: E731
    c = (state, xb)
    # Unrolled by check_every: fused blocks instead of a loop of tiny ops, while the compiled
    # graph (and compile time) stays bounded for long fixed-iteration runs.
    if jax.default_backend() != "cpu":  # each trip syncs with the host: fewest trips
        return jax.lax.fori_loop(0, k, body, c, unroll=max(1, min(k, check_every)))
    # Steps inlined into a large computation (a loop of one trip, or an unrolled remainder)
    # run ~2× slower on XLA CPU than the same steps as a loop body of two or more trips
    # (20 fixed steps: 260 µs as 10 + 9 inline + 1, 160 µs as loops): the unroll u leaves at
    # least two trips, and the remainder is a loop too.
    u = max(1, min(check_every, k // 2))
    c = jax.lax.fori_loop(0, k - k % u, body, c, unroll=u)
    r = k % u
    if r == 1:
        c = body(0, c)
    elif r > 1:
        c = jax.lax.fori_loop(0, r, body, c)
    return c


class _Loop(NamedTuple):
    """What the drivers need: the step, the status test and the refactorisation."""

    step: Callable  # (op, rv, state) -> state
    classify: Callable  # (state, prev, x_before_prev, rho) -> (status, rho_new, want)
    operator: Callable  # rho -> kkt.Operator
    rho_vector: Callable  # rho -> row penalties


def make_classify(prob: Problem, sq: ScaledQP, tol, eps_inf) -> Callable:
    """``classify(st, prev, xpp, rho) -> (status, rho_new, want)``: the status after the step
    ``prev -> st`` (``xpp``: the ``x`` one step before ``prev``) and the residual-balancing
    ρ, with ``want`` when it is more than 5× off the current one."""

    def classify(st, prev, xpp, rho):
        x, z, y = st
        r_p, r_d, e_p, e_d, n_p, n_d = residuals(sq, tol, x, z, y)
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y)) & jnp.all(jnp.isfinite(z))
        conv = (r_p <= e_p) & (r_d <= e_d)

        def certificates():
            # As OSQP: no primal (dual) certificate for an iterate that is primal (dual)
            # feasible within the tolerance.
            p_inf = (r_p > e_p) & primal_infeasible(prob, sq, y - prev[2], eps_inf)
            d_inf = (r_d > e_d) & dual_infeasible(prob, sq, x - prev[0], prev[0] - xpp, eps_inf)
            status = jnp.where(d_inf, DUAL_INFEASIBLE, UNSOLVED)
            return jnp.where(p_inf, PRIMAL_INFEASIBLE, status).astype(jnp.int32)

        # The certificates only for an unconverged, finite iterate (a real branch unbatched;
        # under vmap both sides run).
        cert = jax.lax.cond(conv | ~finite, lambda: jnp.int32(UNSOLVED), certificates)
        status = jnp.where(~finite, NUMERICAL_ERROR, jnp.where(conv, SOLVED, cert))
        status = status.astype(jnp.int32)
        # OSQP residual balancing.
        ratio = (r_p / jnp.maximum(n_p, 1e-30)) / jnp.maximum(r_d / jnp.maximum(n_d, 1e-30), 1e-30)
        rho_new = jnp.clip(rho * jnp.sqrt(ratio), RHO_MIN, RHO_MAX)
        want = ((rho_new > 5.0 * rho) | (rho_new < 0.2 * rho)) & (status == UNSOLVED)
        return status, rho_new, want

    return classify


def iterate(s: Static, prob: Problem, sq: ScaledQP, num: Numeric, state, rho, status0):
    """Run the ADMM from ``state = (x, z, y)`` at penalty ``rho``.

    Args:
        s: static options. prob, sq: the problem, unscaled and scaled. num: traced options.
        status0: :func:`initial_status` (anything but ``UNSOLVED`` is kept).

    Returns:
        ``(state, rho, status, iterations)``; ``status`` is ``UNSOLVED`` where the cap was
        reached.
    """
    sigma = num.sigma

    def operator(rho):
        return kkt.operator(
            sq.P, sq.A, sq.G, sq.B, rho_vector(prob, rho), sigma, s.diagonal_tail, s.refine > 0
        )

    loop = _Loop(
        step=make_step(sq, sigma, num.alpha, s.refine, s.diagonal_tail),
        classify=make_classify(prob, sq, num.tol, num.eps_infeasible),
        operator=operator,
        rho_vector=lambda r: rho_vector(prob, r),
    )
    if s.fixed_iters:
        return _fixed(s, loop, state, rho, status0)
    return _to_convergence(s, loop, num.max_iter, state, rho, status0)


def _n_stages(s: Static) -> int:
    return 1 + (s.max_rho_updates if s.adaptive_rho else 0)


def _fixed(s: Static, loop: _Loop, st, rho, status0):
    """Exactly ``s.fixed_iters`` steps, no data-dependent loop (batched GPU use): the ρ
    stages split them evenly, with a residual-balancing ρ update (refactorisation) between
    stages; the status is that of the last iterate."""
    op = loop.operator(rho)
    n_st = max(1, min(_n_stages(s), s.fixed_iters // RHO_INTERVAL))
    sizes = [s.fixed_iters // n_st + (i < s.fixed_iters % n_st) for i in range(n_st)]
    xb = st[0]
    for i, k in enumerate(sizes):
        rv = loop.rho_vector(rho)
        if i < len(sizes) - 1:
            st, xb = run(loop.step, op, rv, st, xb, k, s.check_every)
            _, rho_new, want = loop.classify(st, st, xb, rho)
            rho = jnp.where(want, rho_new, rho)
            op = jax.lax.cond(want, lambda r=rho: loop.operator(r), lambda o=op: o)
        else:
            prev, xpp = run(loop.step, op, rv, st, xb, k - 1, s.check_every)
            st = loop.step(op, rv, prev)
    status, _, _ = loop.classify(st, prev, xpp, rho)
    status = jnp.where(status0 == UNSOLVED, status, status0)
    return st, rho, status, jnp.int32(s.fixed_iters)


def _to_convergence(s: Static, loop: _Loop, max_iter, st, rho, status0):
    """ADMM blocks of ``check_every`` steps until convergence, a certificate or the cap,
    in ρ stages: a fixed number of factorisations (``1 + max_rho_updates``), each followed
    by blocks until a block asks for a new ρ. Under ``vmap`` the refactorisation is then a
    static count, not one per check."""
    n_stages = _n_stages(s)
    n_blocks = jnp.maximum(jnp.ceil(max_iter / s.check_every), 1.0).astype(jnp.int32)

    def block(carry, op, allow_update):
        """check_every ADMM steps, then the convergence / certificate / ρ checks."""
        x, z, y, rho, _, k, status, _, xb = carry
        rv = loop.rho_vector(rho)
        prev, xpp = run(loop.step, op, rv, (x, z, y), xb, s.check_every - 1, s.check_every)
        st = loop.step(op, rv, prev)
        status, rho_new, want = loop.classify(st, prev, xpp, rho)
        return *st, rho, rho_new, k + 1, status, want & allow_update, prev[0]

    def stage(outer):
        i, carry, op = outer
        x, z, y, rho, rho_new, k, status, want, xb = carry
        rho = jnp.where(want, rho_new, rho)
        # i is not batched: stage 0 never refactorises, also under vmap (where the inner,
        # batched cond becomes a select that refactorises every problem).
        op = jax.lax.cond(
            i > 0,
            lambda: jax.lax.cond(want, lambda: loop.operator(rho), lambda: op),
            lambda: op,
        )
        carry = (x, z, y, rho, rho, k, status, jnp.zeros((), bool), xb)
        last = i == n_stages - 1
        # ρ is re-estimated only after RHO_INTERVAL steps at the current value: the residual
        # ratio of the first few (warm-started) steps is noise, and acting on it sends ρ
        # 5–20× off (a warm start then takes 170 instead of 10 iterations).
        min_blocks = k + max(1, -(-RHO_INTERVAL // s.check_every))
        carry = jax.lax.while_loop(
            lambda c: (c[6] == UNSOLVED) & (c[5] < n_blocks) & ~c[7],
            lambda c: block(c, op, ~last & (c[5] + 1 >= min_blocks)),
            carry,
        )
        return i + 1, carry, op

    # A while loop over the stages: once every problem (of a vmapped batch) is done, no
    # further stage, and no further batched refactorisation, runs.
    x, z, y = st
    carry = (x, z, y, rho, rho, jnp.int32(0), status0, jnp.zeros((), bool), x)
    _, carry, _ = jax.lax.while_loop(
        lambda o: (o[0] < n_stages) & (o[1][6] == UNSOLVED) & (o[1][5] < n_blocks),
        stage,
        (jnp.int32(0), carry, loop.operator(rho)),
    )
    x, z, y, rho, _, k, status, _, _ = carry
    return (x, z, y), rho, status, k * s.check_every
