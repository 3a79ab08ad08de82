"""Jittable, batched, differentiable convex QP solver for whole-body control.

Solves, for one problem or a batch of problems with leading batch axes,

    minimise    ½ xᵀ P x + qᵀ x
    subject to  A x = b,   G x ≤ h,   lb ≤ x ≤ ub,

the QP that the momentum-based whole-body controller solves every tick
(thesis 3.3.3, problem (3.14)–(3.19): ~36 joint accelerations plus 32 contact-basis
weights ρ, the centroidal-momentum equality and bounds 0 ≤ ρ ≤ ρ_max). The thesis
used OSQP on one CPU core; this module is an OSQP-style ADMM (Stellato et al. 2020)
written for ``jit``/``vmap``:

* constraints are stacked as ``l ≤ C x ≤ u`` with ``C = [A; G; I]`` (the bound rows
  are kept as a diagonal, never materialised), Ruiz equilibration of the KKT matrix
  plus a cost scaling on the curvature of P (badly scaled task weights 1 / 10 / 0.001
  converge);
* the equality rows are eliminated exactly inside each ADMM step through the Schur
  complement of ``[[P + σI + ρ Gᵀ G + ρ B², Aᵀ], [A, -1/ρ_eq]]`` (mathematically
  OSQP's reduced matrix ``P + σI + Cᵀ diag(ρ) C``, but its conditioning stays that of
  P: formed directly, the 10³ρ equality penalty gave cond 10⁶–10⁸ on the real Atlas
  QPs, and float32 ADMM converged on 5.6 % of them); the system is factorised (dense
  Cholesky) and inverted once per ρ, so each iteration is one ``(n + m_eq)²`` product
  (float32 adds one step of iterative refinement); ρ is re-estimated by the OSQP
  residual-balancing rule (not before 20 steps at one ρ) and the matrix refactorised when
  it moves 5×, at most ``max_rho_updates`` times;
* infeasibility is reported only from Banjac et al. (2019) certificates, computed on
  the successive differences δy (primal) and δx (dual) of the iterates;
* a solve that runs out of iterations is *polished*: the active set read from (z, y)
  defines an equality-constrained QP solved by a few proximal method-of-multipliers
  steps on one more factorisation, accepted only if it lowers the KKT error;
* with the structure hint ``diagonal_tail=k`` (the WBC's contact weights: a diagonal,
  decoupled cost block), those variables are eliminated before the factorisation and the
  per-step operator shrinks from ``(n + m_eq)²`` to ``(n - k + m_eq)²`` (74² to 42² on
  the Atlas QP; CPU, batch 128, fixed warm steps: 2.1× the generic solve's solves/s);
* a fixed iteration cap (``lax.while_loop`` of unrolled blocks of ``check_every``
  steps) or, with ``fixed_iterations=True``, exactly ``max_iter`` steps and no
  convergence test inside the loop (batched GPU use); static shapes, and a status code
  instead of exceptions inside ``jit``;
* ``jax.grad`` through ``solve`` w.r.t. ``P, q, A, b, G, h, lb, ub`` by implicit
  differentiation of the KKT conditions at the returned active set (``custom_vjp``).

Measured with ``experiments/bench_qp.py`` (float32, tol 1e-4 relative; docs/qp.md has
the tables): on 64 real Atlas WBC QPs (``_qp_problems.atlas_wbc_problems``: n = 68, 6
equalities, 32 bounded contact weights) every cold solve converged, in 22 iterations
median (max 41), and every warm start from the previous tick in 12 (max 15), objectives
within 7e-6 of Clarabel (the first revision: 5.6 % converged in 100 iterations on an
H100). Why ADMM and not an interior point: each interior-point iteration factorises an
n×n and an m×m matrix (qpax 0.1.4, the batched JAX PDIP, took 50 of them and was ≥ 3.7×
slower than every jaxloco mode at batch 1…128 on the loaded CPU, ≥ 7.4× idle), the
ADMM factorises once per ρ and iterates with matrix-vector products (~2 µs per step at
n = 68 on CPU), which is what a GPU batches well, and it is the method that gains from
warm starting. Under ``vmap`` the ``while_loop`` runs until the slowest problem of the
batch stops (finished problems are frozen) and each ρ stage refactorises the whole batch;
``fixed_iterations=True`` with ``max_rho_updates=0`` and ``polish=False`` makes a
batched warm-started solve one factorisation plus ``max_iter`` batched GEMVs (30 warm
steps solved all 64 real QPs). On one H100 (256 real QPs tiled to the batch) that mode
gives 6.3e5 solves/s at batch 65536 (warm while loop 3.5e5, cold 2.3e5, all 100 %
solved but 1 of 256 in the fixed mode), against 4.7e4 for qpax, which converged on none;
with ``diagonal_tail=32`` 1.39e6 (1.25e6 at batch 16384; warm 8.7e5, cold 5.7e5), 2.2×
the generic solve in the same run.

CPU latency (one problem, the default while loop): a warm solve inside a jitted loop
(``lax.scan`` of 64 real QPs) took 170–181 µs median on the idle 2-core machine (three
runs; 146–162 µs with ``diagonal_tail=32``) and 187–276 µs under the load of parallel
jobs, against 403 µs for the previous revision side by side in one process (234 µs
now). At batch 1 on XLA CPU the time goes to op count and LAPACK, not flops: the
explicit KKT inverse (Cholesky 15 µs, ``L⁻¹`` 12 µs from a right-sided triangular solve,
35 µs from the left-sided one, ``L⁻ᵀL⁻¹`` 8 µs),
Ruiz (2.5 µs a pass; 5 passes give the iteration counts of 10 on the real, WBC-like and
random test sets), ~2 µs per ADMM step, a few µs per convergence check (the certificates
are evaluated only when the iterate has not converged), and the unscaled report. Steps
inlined into the large top-level computation ran ~2× slower than the same steps in a loop
of two or more trips, so on CPU the step loop keeps ≥ 2 trips. Called from Python
instead, a compiled solve adds ~100–200 µs of dispatch (11 output and 19 input buffers):
a controller should jit its whole tick.

Warm start: pass the previous tick's solution, ``solve(..., init=previous)``; its
``x``, the duals ``y, z, w`` and the penalty ``rho`` are reused (a non-finite ``init``
is ignored). Example::

    sol = solve(P, q, A=A, b=b, lb=lb, ub=ub)          # one problem
    sol = solve(P2, q2, A=A2, b=b2, lb=lb, ub=ub, init=sol)   # next tick
    sols = jax.vmap(lambda P, q: solve(P, q, lb=lb, ub=ub))(Ps, qs)   # batched
    # or simply pass arrays with leading batch axes: solve(Ps, qs, lb=lb, ub=ub)

Dual sign convention (as OSQP): stationarity reads ``P x + q + Aᵀ y + Gᵀ z + w = 0``
with ``z ≥ 0`` and ``w_i > 0`` where ``x_i = ub_i``, ``w_i < 0`` where ``x_i = lb_i``.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from jaxloco._checks import is_concrete
from jaxloco._qp_steps import polish as _polish
from jaxloco._qp_steps import ruiz as _ruiz

# Status codes (QPSolution.status).
UNSOLVED = 0
SOLVED = 1
MAX_ITER = 2
PRIMAL_INFEASIBLE = 3
DUAL_INFEASIBLE = 4
NUMERICAL_ERROR = 5
NAN_INPUT = 6
STATUS_NAMES = {
    UNSOLVED: "unsolved",
    SOLVED: "solved",
    MAX_ITER: "max_iter",
    PRIMAL_INFEASIBLE: "primal_infeasible",
    DUAL_INFEASIBLE: "dual_infeasible",
    NUMERICAL_ERROR: "numerical_error",
    NAN_INPUT: "nan_input",
}

_INF = 1e20  # |bound| above this is treated as infinite
_RHO_MIN, _RHO_MAX, _RHO_EQ_SCALE = 1e-6, 1e6, 1e3
_RHO_INTERVAL = 20  # ADMM steps at one ρ before it may be re-estimated

_TRACE_COUNT = [0]  # incremented each time the solver is traced (no-recompile test)


class QPSolution(NamedTuple):
    """Result of :func:`solve`; every field carries the batch axes of the inputs.

    Attributes:
        x: ``(..., n)`` primal solution (finite; zeros when the input was invalid).
        y: ``(..., m_eq)`` equality duals.
        z: ``(..., m_in)`` inequality duals, ``z ≥ 0``.
        w: ``(..., n)`` bound duals, ``> 0`` at ``ub``, ``< 0`` at ``lb``.
        status: ``(...)`` int32, one of ``SOLVED, MAX_ITER, PRIMAL_INFEASIBLE,
            DUAL_INFEASIBLE, NUMERICAL_ERROR, NAN_INPUT`` (see ``STATUS_NAMES``).
        converged: ``(...)`` bool, ``status == SOLVED``.
        iterations: ``(...)`` int32 ADMM iterations used.
        primal_residual: ``(...)`` ``max(|A x - b|, (G x - h)₊, bound violation)``.
        dual_residual: ``(...)`` ``‖P x + q + Aᵀ y + Gᵀ z + w‖∞``.
        objective: ``(...)`` ``½ xᵀ P x + qᵀ x``.
        rho: ``(...)`` ADMM penalty at exit (reused by a warm start).
    """

    x: jax.Array
    y: jax.Array
    z: jax.Array
    w: jax.Array
    status: jax.Array
    converged: jax.Array
    iterations: jax.Array
    primal_residual: jax.Array
    dual_residual: jax.Array
    objective: jax.Array
    rho: jax.Array


class _Settings(NamedTuple):
    """Static (shape/graph-changing) options; the numeric ones travel as ``prm``."""

    check_every: int
    scaling_iters: int
    adaptive_rho: bool
    max_rho_updates: int
    polish: bool
    polish_iters: int
    refine: int  # iterative-refinement steps per ADMM step
    fixed_iters: int  # 0: iterate to convergence (while loop); > 0: exactly this many
    diagonal_tail: int = 0  # trailing variables with a decoupled diagonal cost block


# ----------------------------------------------------------------------------- KKT


def _kkt_factor(Ps, As, Gs, Bs, rv, reg, mask=None):
    """Factor the ADMM linear system with the equality rows kept apart:

        [[K0, Aᵀ], [A, -R⁻¹]],   K0 = P + reg·I + Gᵀ diag(ρ_G) G + diag(ρ_B B²),

    (R = ρ_eq) by Cholesky of K0 and of the Schur complement S = R⁻¹ + A K0⁻¹ Aᵀ. This
    is the reduced matrix ``K0 + Aᵀ R A`` of OSQP solved by the Woodbury identity: K0
    keeps the conditioning of P (the equality penalty 10³ρ no longer enters it; formed
    directly, cond(K) reached 10⁶–10⁸ on Atlas WBC QPs and float32 ADMM diverged).
    Returns ``(L0, W, Ls)`` with ``W = K0⁻¹ Aᵀ``."""
    rv = rv if mask is None else rv * mask
    me, mi = As.shape[0], Gs.shape[0]
    n = Ps.shape[0]
    rg, rb = rv[me : me + mi], rv[me + mi :]
    K0 = Ps + reg * jnp.eye(n, dtype=Ps.dtype) + Gs.T @ (rg[:, None] * Gs) + jnp.diag(rb * Bs * Bs)
    L0 = jnp.linalg.cholesky(K0)
    W = jsl.cho_solve((L0, True), As.T)
    S = jnp.diag(1.0 / rv[:me]) + As @ W
    return L0, W, jnp.linalg.cholesky(S)


def _kkt_solve(fac, r, t):
    """Solve ``K0 x + Aᵀ μ = r, A x - R⁻¹ μ = t``: returns ``(x, μ)``."""
    L0, W, Ls = fac
    mu = jsl.cho_solve((Ls, True), W.T @ r - t)
    return jsl.cho_solve((L0, True), r) - W @ mu, mu


def _kkt_operator(Ps, As, Gs, Bs, rv, reg, tail=0):
    """The explicit inverse of the system of :func:`_kkt_factor`, ``(n + m_eq)²``, and
    the system itself (for the refinement step): each ADMM step is then one
    matrix-vector product (~0.3 µs at n = 68 on CPU instead of ~5 µs for the triangular
    solves, and a plain batched GEMV on GPU) plus one per refinement step.

    ``K0⁻¹ = L⁻ᵀ L⁻¹`` from one triangular inversion (cheaper than two solves against the
    identity).

    With ``tail = k > 0`` the last k variables have a diagonal block ``d`` of K0 that is
    decoupled from the others (see ``solve(diagonal_tail=...)``); they are eliminated
    first, ``x_t = (r_t - A_tᵀ μ) / d``, and the operator is the inverse of the reduced
    system ``[[K_hh, A_hᵀ], [A_h, -(R⁻¹ + A_t d⁻¹ A_tᵀ)]]`` of size ``(n - k + m_eq)²``
    (42 instead of 74 for the Atlas WBC QP: 3.1× fewer bytes per step, 6.7× fewer
    Cholesky flops). Returns ``(Kinv, Kfull, A_t, 1/d)`` (the last two empty for k = 0)."""
    me, mi = As.shape[0], Gs.shape[0]
    n = Ps.shape[0]
    h = n - tail
    dt = Ps.dtype
    rg, rb = rv[me : me + mi], rv[me + mi :]
    kdiag = reg + rb * Bs * Bs
    K0 = Ps[:h, :h] + jnp.diag(kdiag[:h])
    if mi:
        Gh = Gs[:, :h]
        K0 = K0 + Gh.T @ (rg[:, None] * Gh)
    dinv = 1.0 / (jnp.diagonal(Ps)[h:] + kdiag[h:])
    Ah, At = As[:, :h], As[:, h:]
    # K0 is symmetric by construction (no symmetrising pass); L⁻¹ from the right-sided
    # solve X L = I: on XLA CPU ~15 µs faster at n = 68 than the left-sided one.
    L = jax.lax.linalg.cholesky(K0, symmetrize_input=False)
    Linv = jax.lax.linalg.triangular_solve(L, jnp.eye(h, dtype=dt), left_side=False, lower=True)
    K0inv = Linv.T @ Linv
    if me == 0:
        return K0inv, K0, At, dinv
    W = K0inv @ Ah.T
    S22 = jnp.diag(1.0 / rv[:me])
    if tail:
        S22 = S22 + (At * dinv[None, :]) @ At.T
    S = S22 + Ah @ W
    Sinv = jsl.cho_solve((jnp.linalg.cholesky(S), True), jnp.eye(me, dtype=dt))
    N = W @ Sinv
    M = K0inv - N @ W.T
    Kinv = jnp.block([[M, N], [N.T, -Sinv]])
    Kfull = jnp.block([[K0, Ah.T], [Ah, -S22]])
    return Kinv, Kfull, At, dinv


# ----------------------------------------------------------------------------- core


def _solve_core(s: _Settings, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm):
    """ADMM on one problem. y0 is the stacked unscaled dual [y; z; w] (zeros: cold);
    prm = [max_iter, tol, eps_infeasible, rho, sigma, alpha] (traced: no recompiles)."""
    _TRACE_COUNT[0] += 1
    dt = q.dtype
    n, me, mi = q.shape[0], A.shape[0], G.shape[0]
    mc = me + mi
    finfo = jnp.finfo(dt)

    # ---- input validity: NaN anywhere, Inf in P, q, A, b, G, or wrong-signed Inf bounds.
    # (One reduction over all flags: on XLA CPU each small reduction costs ~1 µs.)
    bad = [~jnp.isfinite(a).ravel() for a in (P, q, A, b, G)]
    bad += [jnp.isnan(h) | (h == -jnp.inf), jnp.isnan(lb) | (lb == jnp.inf)]
    valid = ~jnp.any(jnp.concatenate(bad + [jnp.isnan(ub) | (ub == -jnp.inf)]))
    z0 = lambda a: jnp.where(jnp.isfinite(a), a, 0.0)
    P, q, A, b, G = (z0(a) for a in (P, q, A, b, G))
    P = 0.5 * (P + P.T)
    C = jnp.concatenate([A, G], 0)
    l = jnp.concatenate([b, jnp.full(mi, -jnp.inf, dt), jnp.where(jnp.isnan(lb), -jnp.inf, lb)])
    u = jnp.concatenate(
        [b, jnp.where(jnp.isnan(h), jnp.inf, h), jnp.where(jnp.isnan(ub), jnp.inf, ub)]
    )
    l = jnp.where(l < -_INF, -jnp.inf, l)
    u = jnp.where(u > _INF, jnp.inf, u)
    l_fin, u_fin = jnp.isfinite(l), jnp.isfinite(u)
    is_eq = l_fin & u_fin & (u - l <= 1e-12 * (1.0 + jnp.abs(l)))
    is_free = ~l_fin & ~u_fin

    # ---- scaling
    D, E, c = _ruiz(P, C, q, s.scaling_iters)
    Ps = c * D[:, None] * P * D[None, :]
    qs = c * D * q
    Cs = E[:mc, None] * C * D[None, :]
    As, Gs = Cs[:me], Cs[me:]
    Bs = E[mc:] * D
    ls, us = E * l, E * u
    bs = ls[:me]
    lb_s, ub_s = ls[me:], us[me:]  # the inequality and bound rows ("box" rows)

    def Cf(x):
        return jnp.concatenate([Cs @ x, Bs * x])

    def CT(v):
        return Cs.T @ v[:mc] + Bs * v[mc:]

    def Cbf(x):  # box rows only
        return jnp.concatenate([Gs @ x, Bs * x])

    def CbT(v):
        return Gs.T @ v[:mi] + Bs * v[mi:]

    def rho_vec(rho):
        return jnp.where(is_eq, _RHO_EQ_SCALE * rho, jnp.where(is_free, _RHO_MIN, rho))

    kkt = functools.partial(_kkt_factor, Ps, As, Gs, Bs)

    tail = s.diagonal_tail
    h = n - tail

    def kop(rv, reg):
        Kinv, Kfull, At, dinv = _kkt_operator(Ps, As, Gs, Bs, rv, reg, tail)
        return Kinv, (Kfull if s.refine else None), At, dinv  # no refinement: no Kfull

    # ---- warm start (unscaled -> scaled); ignored when not finite
    max_iter, tol, eps_inf, rho_default, sigma, alpha = (prm[i] for i in range(6))
    rho = rho0
    warm_ok = jnp.all(jnp.isfinite(x0)) & jnp.all(jnp.isfinite(y0)) & jnp.isfinite(rho) & (rho > 0)
    rho = jnp.clip(jnp.where(warm_ok, rho, rho_default), _RHO_MIN, _RHO_MAX)
    x = jnp.where(warm_ok, x0, 0.0) / D
    y = jnp.where(warm_ok, y0, 0.0) * c / E
    z = jnp.clip(Cf(x), ls, us)

    def step(Kop, rv, state):
        """One OSQP step. The equality rows are eliminated exactly through the Schur
        complement (see :func:`_kkt_factor`), so their large penalty never multiplies
        data: ``A x̃ - b = (μ - y_eq) / ρ_eq`` gives the equality dual update."""
        x, z, y = state
        rb = rv[me:]
        r0 = sigma * x - qs + CbT(rb * z[me:] - y[me:])
        t = bs - y[:me] / rv[:me]
        Kinv, Kfull, At, dinv = Kop
        if tail:  # eliminate the diagonal tail first (see _kkt_operator)
            r_t = r0[h:] * dinv
            rhs = jnp.concatenate([r0[:h], t - At @ r_t])
        else:
            rhs = jnp.concatenate([r0, t])
        v = Kinv @ rhs
        for _ in range(s.refine):
            # Iterative refinement on the un-inverted system: the explicit inverse is
            # accurate to ~cond(K0)·eps only, which sets float32's attainable tolerance.
            v = v + Kinv @ (rhs - Kfull @ v)
        mu = v[h:]
        if tail:
            xt = jnp.concatenate([v[:h], r_t - (At.T @ mu) * dinv])
        else:
            xt = v[:n]
        x_new = alpha * xt + (1.0 - alpha) * x
        y_eq = y[:me] + alpha * (mu - y[:me])
        zr = alpha * Cbf(xt) + (1.0 - alpha) * z[me:]
        zb = jnp.clip(zr + y[me:] / rb, lb_s, ub_s)
        yb = y[me:] + rb * (zr - zb)
        return x_new, jnp.concatenate([bs, zb]), jnp.concatenate([y_eq, yb])

    inv_E, inv_D = 1.0 / E, 1.0 / D
    q_nrm = jnp.max(jnp.abs(qs * inv_D))

    def residuals(x, z, y):
        Cx, Px, CTy = Cf(x), Ps @ x, CT(y)
        # One stacked reduction per space: on XLA CPU each small reduction costs ~1 µs.
        mp = jnp.max(jnp.abs(jnp.stack([Cx - z, Cx, z])) * inv_E, axis=1)
        md = jnp.max(jnp.abs(jnp.stack([Px + qs + CTy, Px, CTy])) * inv_D, axis=1)
        r_p, n_p = mp[0], jnp.maximum(mp[1], mp[2])
        r_d, n_d = md[0] / c, jnp.maximum(jnp.maximum(md[1], md[2]), q_nrm) / c
        return r_p, r_d, tol + tol * n_p, tol + tol * n_d, n_p, n_d

    def primal_infeasible(dy):
        eps = eps_inf
        dyu = E * dy
        nrm = jnp.max(jnp.abs(dyu), initial=0.0)
        ok_ct = jnp.max(jnp.abs(CT(dy) / D)) <= eps * nrm
        supp = jnp.sum(jnp.where(u_fin, u, 0.0) * jnp.maximum(dyu, 0.0)) + jnp.sum(
            jnp.where(l_fin, l, 0.0) * jnp.minimum(dyu, 0.0)
        )
        ok_sign = jnp.all(jnp.where(u_fin, True, dyu <= eps * nrm)) & jnp.all(
            jnp.where(l_fin, True, dyu >= -eps * nrm)
        )
        return (nrm > 10 * finfo.tiny) & ok_ct & ok_sign & (supp <= -eps * nrm)

    def dual_infeasible(dx):
        eps = eps_inf
        nrm = jnp.max(jnp.abs(D * dx))
        ok_p = jnp.max(jnp.abs(Ps @ dx / D)) / c <= eps * nrm
        ok_q = jnp.dot(qs, dx) / c <= -eps * nrm
        Cdx = Cf(dx) / E
        ok_c = jnp.all(
            jnp.where(u_fin, Cdx <= eps * nrm, True) & jnp.where(l_fin, Cdx >= -eps * nrm, True)
        )
        return (nrm > 10 * finfo.tiny) & ok_p & ok_q & ok_c

    def run(Kop, rv, st, k):
        # Unrolled by check_every: fused blocks instead of a loop of tiny ops, while the
        # compiled graph (and compile time) stays bounded for long fixed-iteration runs.
        if k <= 0:
            return st
        # Steps inlined into a large computation (a loop of one trip, or an unrolled
        # remainder) ran ~2× slower on XLA CPU than the same steps as a loop body of two
        # or more trips (measured: 20 fixed steps 260 µs as 10 + 9 inline + 1, 160 µs as
        # loops): the unroll u leaves at least two trips, the remainder is a loop too.
        body = lambda _, st: step(Kop, rv, st)
        if jax.default_backend() != "cpu":  # each trip syncs with the host: fewest trips
            return jax.lax.fori_loop(0, k, body, st, unroll=max(1, min(k, s.check_every)))
        u = max(1, min(s.check_every, k // 2))
        st = jax.lax.fori_loop(0, k - k % u, body, st, unroll=u)
        r = k % u
        if r == 1:
            st = step(Kop, rv, st)
        elif r > 1:
            st = jax.lax.fori_loop(0, r, body, st)
        return st

    def classify(st, prev, rho):
        """Status after a step from ``prev`` to ``st`` and the residual-balancing ρ."""
        x, z, y = st
        r_p, r_d, e_p, e_d, n_p, n_d = residuals(x, z, y)
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y)) & jnp.all(jnp.isfinite(z))
        conv = (r_p <= e_p) & (r_d <= e_d)

        def certificates():
            return jnp.where(
                primal_infeasible(y - prev[2]),
                PRIMAL_INFEASIBLE,
                jnp.where(dual_infeasible(x - prev[0]), DUAL_INFEASIBLE, UNSOLVED),
            ).astype(jnp.int32)

        # The certificates only for an unconverged, finite iterate (a real branch unbatched;
        # under vmap both sides run, as before).
        cert = jax.lax.cond(conv | ~finite, lambda: jnp.int32(UNSOLVED), certificates)
        status = jnp.where(~finite, NUMERICAL_ERROR, jnp.where(conv, SOLVED, cert))
        status = status.astype(jnp.int32)
        # OSQP residual balancing: ask for a new ρ when it is off by more than 5×.
        ratio = (r_p / jnp.maximum(n_p, 1e-30)) / jnp.maximum(r_d / jnp.maximum(n_d, 1e-30), 1e-30)
        rho_new = jnp.clip(rho * jnp.sqrt(ratio), _RHO_MIN, _RHO_MAX)
        want = ((rho_new > 5.0 * rho) | (rho_new < 0.2 * rho)) & (status == UNSOLVED)
        return status, rho_new, want

    n_stages = 1 + (s.max_rho_updates if s.adaptive_rho else 0)
    Kop = kop(rho_vec(rho), sigma)
    # Crossed bounds (l_i > u_i) are their own infeasibility certificate.
    crossed = jnp.any(l > u)
    init_status = jnp.where(valid, jnp.where(crossed, PRIMAL_INFEASIBLE, UNSOLVED), NAN_INPUT)
    init_status = init_status.astype(jnp.int32)

    if s.fixed_iters:
        # Fixed-iteration mode (batched GPU use): exactly fixed_iters steps, no
        # data-dependent loop; the stages split them evenly, with a residual-balancing ρ
        # update (refactorisation) between stages; the status is that of the last iterate.
        st = (x, z, y)
        n_st = max(1, min(n_stages, s.fixed_iters // _RHO_INTERVAL))
        sizes = [s.fixed_iters // n_st + (i < s.fixed_iters % n_st) for i in range(n_st)]
        for i, k in enumerate(sizes):
            rv = rho_vec(rho)
            if i < len(sizes) - 1:
                st = run(Kop, rv, st, k)
                _, rho_new, want = classify(st, st, rho)
                rho = jnp.where(want, rho_new, rho)
                Kop = jax.lax.cond(want, lambda r=rho: kop(rho_vec(r), sigma), lambda K=Kop: K)
            else:
                prev = run(Kop, rv, st, k - 1)
                st = step(Kop, rv, prev)
        x, z, y = st
        status, _, _ = classify(st, prev, rho)
        status = jnp.where(init_status == UNSOLVED, status, init_status)
        iters = jnp.int32(s.fixed_iters)
    else:
        n_blocks = jnp.maximum(jnp.ceil(max_iter / s.check_every), 1.0).astype(jnp.int32)

        def block(carry, Kop, allow_update):
            """check_every ADMM steps, then the convergence / certificate / ρ checks."""
            x, z, y, rho, _, k, status, _ = carry
            rv = rho_vec(rho)
            prev = run(Kop, rv, (x, z, y), s.check_every - 1)
            st = step(Kop, rv, prev)
            status, rho_new, want = classify(st, prev, rho)
            return *st, rho, rho_new, k + 1, status, want & allow_update

        # ρ stages: a fixed number of factorisations (1 + max_rho_updates), each followed by
        # ADMM blocks until convergence, the cap, or a request for a new ρ. Under vmap the
        # refactorisation is then a static count, not one per check.
        def stage(outer):
            i, carry, Kop = outer
            x, z, y, rho, rho_new, k, status, want = carry
            rho = jnp.where(want, rho_new, rho)
            # i is not batched: stage 0 never refactorises, also under vmap (where the
            # inner, batched cond becomes a select that refactorises every problem).
            Kop = jax.lax.cond(
                i > 0,
                lambda: jax.lax.cond(want, lambda: kop(rho_vec(rho), sigma), lambda: Kop),
                lambda: Kop,
            )
            carry = (x, z, y, rho, rho, k, status, jnp.zeros((), bool))
            last = i == n_stages - 1
            # ρ is re-estimated only after _RHO_INTERVAL steps at the current value: the
            # residual ratio of the first few (warm-started) steps is noise, and acting on
            # it sent ρ 5–20× off (a warm start then took 170 instead of 10 iterations).
            min_blocks = k + max(1, -(-_RHO_INTERVAL // s.check_every))
            carry = jax.lax.while_loop(
                lambda c: (c[6] == UNSOLVED) & (c[5] < n_blocks) & ~c[7],
                lambda c: block(c, Kop, ~last & (c[5] + 1 >= min_blocks)),
                carry,
            )
            return i + 1, carry, Kop

        # A while loop over the stages: once every problem (of a vmapped batch) is done,
        # no further stage, and no further batched refactorisation, runs.
        carry = (x, z, y, rho, rho, jnp.int32(0), init_status, jnp.zeros((), bool))
        _, carry, _ = jax.lax.while_loop(
            lambda o: (o[0] < n_stages) & (o[1][6] == UNSOLVED) & (o[1][5] < n_blocks),
            stage,
            (jnp.int32(0), carry, Kop),
        )
        x, z, y, rho, _, k, status, _ = carry
        iters = k * s.check_every
    status = jnp.where(status == UNSOLVED, MAX_ITER, status)

    if s.polish:
        # Only a solve that ran out of iterations is polished (a real branch unbatched;
        # under vmap both sides run, so batched callers may prefer polish=False).
        def polished():
            r_p, r_d, e_p, e_d, _, _ = residuals(x, z, y)
            err = jnp.maximum(r_p / e_p, r_d / e_d)
            xp, zp, yp, errp = _polish(
                s, x, z, y, ls, us, is_eq, me, qs, Cf, Cbf, CbT, kkt, residuals, E, c, dt
            )
            # Check the candidate itself: under vmap, XLA CPU's vectorised max/maximum drop
            # NaN (batch >= ~50), so a NaN polish can report errp = 0 and be taken.
            ok_p = jnp.all(jnp.isfinite(xp)) & jnp.all(jnp.isfinite(yp)) & jnp.all(~jnp.isnan(zp))
            take = ok_p & (errp < err)
            new = tuple(jnp.where(take, a, b_) for a, b_ in ((xp, x), (zp, z), (yp, y)))
            err = jnp.where(take, errp, err)
            return *new, jnp.where(err <= 1.0, SOLVED, MAX_ITER).astype(jnp.int32)

        x, z, y, status = jax.lax.cond(
            status == MAX_ITER, polished, lambda: (x, z, y, status.astype(jnp.int32))
        )

    # ---- unscale, report
    xu = D * x
    yu = E * y / c
    finite = jnp.all(jnp.isfinite(xu)) & jnp.all(jnp.isfinite(yu))
    status = jnp.where(~valid, NAN_INPUT, jnp.where(finite, status, NUMERICAL_ERROR))
    xu = jnp.where(jnp.isfinite(xu) & valid, xu, 0.0)
    yu = jnp.where(jnp.isfinite(yu) & valid, yu, 0.0)
    Cx = jnp.concatenate([C @ xu, xu])
    r_prim = jnp.max(jnp.maximum(jnp.maximum(Cx - u, l - Cx), 0.0))
    stat = P @ xu + q + C.T @ yu[:mc] + yu[mc:]
    r_dual = jnp.max(jnp.abs(stat))
    obj = 0.5 * xu @ P @ xu + q @ xu
    return QPSolution(
        x=xu,
        y=yu[:me],
        z=yu[me:mc],
        w=yu[mc:],
        status=status.astype(jnp.int32),
        converged=status == SOLVED,
        iterations=jnp.asarray(iters, jnp.int32),
        primal_residual=r_prim,
        dual_residual=r_dual,
        objective=obj,
        rho=rho,
    )


# ----------------------------------------------------------------------------- autodiff


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _solve_diff(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm):
    return _solve_core(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm)


def _solve_fwd(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm):
    sol = _solve_core(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm)
    return sol, (P, q, A, G, lb, ub, sol, x0, y0, rho0, prm)


def _solve_bwd(s, res, g):
    with jax.default_matmul_precision("highest"):
        return _solve_bwd_impl(s, res, g)


def _solve_bwd_impl(s, res, g):
    """Implicit differentiation of the KKT conditions at the returned active set.

    With C = [A; G; I], the active rows M (equalities, inequalities and bounds with a
    nonzero dual) held at their bound d, a perturbation satisfies
    ``K [dx; dy] = [-(dP x + dq + dCᵀ y); M (dd - dC x)]`` with the symmetric
    ``K = [[P, Cᵀ M], [M C, -(I - M)]]``; one solve with ``K`` gives all cotangents.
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
    # Inactive duals are zero up to rounding; strict complementarity is assumed.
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
    zeros = lambda a: None if a is None else jnp.zeros_like(a)
    return (gP, gq, gA, gb, gG, gh, glb, gub, zeros(x0), zeros(y0), zeros(rho0), zeros(prm))


_solve_diff.defvjp(_solve_fwd, _solve_bwd)


def _solve_batched(s, prm, P, q, A, b, G, h, lb, ub, x0, y0, rho0):
    batch = P.shape[:-2]
    if not batch:
        return _solve_diff(s, P, q, A, b, G, h, lb, ub, x0, y0, rho0, prm)
    nb = int(np.prod(batch))
    if nb == 1:  # no vmap: keeps lax.cond a real branch (the ρ refactorisations)
        one = [a.reshape(a.shape[len(batch) :]) for a in (P, q, A, b, G, h, lb, ub, x0, y0, rho0)]
        sol = _solve_diff(s, *one, prm)
        return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape), sol)
    flat = [
        a.reshape((nb,) + a.shape[len(batch) :]) for a in (P, q, A, b, G, h, lb, ub, x0, y0, rho0)
    ]
    sol = jax.vmap(lambda *a: _solve_diff(s, *a, prm))(*flat)
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), sol)


@functools.partial(jax.jit, static_argnums=(0,))
def _solve_jit(s, P, q, A, b, G, h, lb, ub, init, numeric):
    # Full float32 matmuls: TF32 (the GPU default) breaks the explicit-inverse ADMM.
    with jax.default_matmul_precision("highest"):
        return _solve_jit_impl(s, P, q, A, b, G, h, lb, ub, init, numeric)


def _solve_jit_impl(s, P, q, A, b, G, h, lb, ub, init, numeric):
    """Everything after the shape checks, inside one jit: casts, defaults for the
    missing blocks, warm-start unpacking and broadcasting of the batch axes (eager
    array ops in the wrapper would cost more than a warm-started solve on CPU)."""
    arrays = [a for a in (P, q, A, b, G, h, lb, ub) if a is not None]
    dt = jnp.result_type(*arrays, jnp.float32)
    if not jnp.issubdtype(dt, jnp.floating):
        dt = jnp.float32
    cast = lambda a: jnp.asarray(a, dt)
    n = P.shape[-1]
    A, b = (jnp.zeros((0, n), dt), jnp.zeros(0, dt)) if A is None else (cast(A), cast(b))
    G, h = (jnp.zeros((0, n), dt), jnp.zeros(0, dt)) if G is None else (cast(G), cast(h))
    lb = jnp.full((n,), -jnp.inf, dt) if lb is None else cast(lb)
    ub = jnp.full((n,), jnp.inf, dt) if ub is None else cast(ub)
    P, q = cast(P), cast(q)
    me, mi = A.shape[-2], G.shape[-2]
    # The proximal weight σ also bounds cond(K): float32 needs a larger one (1e-6 lets a
    # few WBC problems diverge in float32; 1e-4 solves all 64 of the benchmark set).
    default_sigma = 1e-6 if dt == jnp.float64 else 1e-4
    numeric = tuple(default_sigma if v is None else v for v in numeric)
    if s.refine < 0:  # default: one refinement step (see _solve_core.step)
        # float64 needs it too: with P = 0 and σ = 1e-6 the explicit inverse alone left an
        # equality-determined LP 5e-9 off at tol 1e-9 for 20000 steps (40 with one step).
        s = s._replace(refine=1)
    prm = jnp.stack([cast(v) for v in numeric])
    if init is None:
        x0, y0, rho0 = jnp.zeros(n, dt), jnp.zeros(me + mi + n, dt), prm[3]
    else:
        x0 = cast(init.x)
        y0 = jnp.concatenate([cast(init.y), cast(init.z), cast(init.w)], -1)
        rho0 = cast(init.rho)
    cores = ((n, n), (n,), (me, n), (me,), (mi, n), (mi,), (n,), (n,), (n,), (me + mi + n,), ())
    data = [P, q, A, b, G, h, lb, ub, x0, y0, rho0]
    batch = jnp.broadcast_shapes(
        *[a.shape[: a.ndim - len(cs)] for a, cs in zip(data, cores, strict=True)]
    )
    data = [jnp.broadcast_to(a, batch + cs) for a, cs in zip(data, cores, strict=True)]
    return _solve_batched(s, prm, *data)


# ----------------------------------------------------------------------------- public


def solve(
    P,
    q,
    A=None,
    b=None,
    G=None,
    h=None,
    lb=None,
    ub=None,
    *,
    init: QPSolution | None = None,
    max_iter: int = 4000,
    tol: float = 1e-5,
    eps_infeasible: float = 1e-5,
    rho: float = 0.1,
    sigma: float | None = None,
    alpha: float = 1.6,
    check_every: int = 10,
    scaling_iters: int = 5,
    adaptive_rho: bool = True,
    max_rho_updates: int = 3,
    polish: bool = True,
    polish_iters: int = 4,
    fixed_iterations: bool = False,
    refine: int | None = None,
    diagonal_tail: int = 0,
) -> QPSolution:
    """Solve the convex QP ``min ½xᵀPx + qᵀx  s.t.  Ax = b, Gx ≤ h, lb ≤ x ≤ ub``.

    Implements the whole-body-control QP of thesis 3.3.3 ((3.14)–(3.19)) with an
    OSQP-style ADMM (see the module docstring). Jittable, ``vmap``-able and
    differentiable (``jax.grad`` w.r.t. all data arrays via implicit differentiation of
    the KKT conditions). Inputs may carry common leading batch axes (broadcast), in which
    case every output field carries them too.

    Args:
        P: ``(..., n, n)`` positive semidefinite cost matrix (symmetrised internally).
        q: ``(..., n)`` linear cost.
        A, b: ``(..., m_eq, n)``, ``(..., m_eq)`` equality constraints, or ``None``.
        G, h: ``(..., m_in, n)``, ``(..., m_in)`` inequality constraints, or ``None``;
            ``h_i = +inf`` disables row ``i``.
        lb, ub: ``(..., n)`` bounds (``±inf`` for none), or ``None``.
        init: a previous :class:`QPSolution` of the same shapes to warm start from.
        max_iter: ADMM iteration cap (rounded up to a multiple of ``check_every``).
            The numeric options ``max_iter, tol, eps_infeasible, rho, sigma, alpha``
            are traced: changing them does not recompile.
        tol: absolute and relative tolerance on the primal and dual residuals.
        eps_infeasible: tolerance of the infeasibility certificates.
        rho, sigma, alpha: ADMM penalty (initial), proximal weight (default 1e-6 in
            float64, 1e-4 in float32), relaxation.
        check_every: iterations between convergence checks / ρ updates.
        scaling_iters: Ruiz equilibration passes (0 disables scaling; 5 and 10 gave the
            same iteration counts on the real Atlas QPs and on random WBC-like and
            generic QPs, in float32 and float64; 5 is ~12 µs cheaper on CPU).
        adaptive_rho: re-estimate ρ by residual balancing (refactorises when it moves 5×).
        max_rho_updates: at most this many ρ updates (refactorisations) per solve.
        polish: if the ADMM stops at ``max_iter``, refine its estimate on the active set
            (accepted only when it lowers the KKT error; a converged solve is returned as
            is). Under ``vmap`` the polish is computed for every problem of the batch.
        polish_iters: method-of-multipliers steps of the polish.
        fixed_iterations: run exactly ``max_iter`` ADMM steps (static, unrolled between
            the ρ stages) with no convergence test inside the loop, for batched GPU use;
            ``status``/``converged`` are then those of the last iterate.
        refine: iterative-refinement steps per ADMM step (default 1, any dtype): float32
            without it reaches about 1e-4 relative on WBC QPs, not 1e-5, and float64
            without it can stall just above a 1e-9 tolerance on LPs.
        diagonal_tail: structure hint ``k``: the last ``k`` variables have a diagonal
            cost block that is decoupled from the other variables (``P[:n-k, n-k:] = 0``,
            ``P[n-k:, n-k:]`` diagonal) and appear in no ``G`` row, as the contact
            weights ρ of the WBC QP (3.14) do. They are then eliminated before the
            factorisation, which shrinks the per-step system from ``n + m_eq`` to
            ``n - k + m_eq`` (same iterates up to rounding). Checked when the data are
            concrete (ValueError); under tracing a false hint cannot produce a wrong
            ``SOLVED``: the residuals are computed on the full data, so the solve
            reports ``MAX_ITER``.

    Returns:
        A :class:`QPSolution`. Invalid data (NaN anywhere, Inf in ``P, q, A, b, G``)
        yields ``status == NAN_INPUT`` and a zero ``x``; shape errors raise ValueError.
    """
    host = lambda a: a if a is None or isinstance(a, jax.Array | np.ndarray) else np.asarray(a)
    P, q, A, b, G, h, lb, ub = (host(a) for a in (P, q, A, b, G, h, lb, ub))
    shape = lambda a: tuple(np.shape(a))
    sP, sq = shape(P), shape(q)
    if len(sP) < 2 or sP[-1] != sP[-2]:
        raise ValueError(f"P must have shape (..., n, n); got {sP}")
    n = sP[-1]
    if len(sq) < 1 or sq[-1] != n:
        raise ValueError(f"q must have shape (..., {n}); got {sq}")
    batch_shapes = [sP[:-2], sq[:-1]]
    ms = []
    for name, Mx, vx in (("A/b", A, b), ("G/h", G, h)):
        if (Mx is None) != (vx is None):
            raise ValueError(f"{name} must be given together")
        if Mx is None:
            ms.append(0)
            continue
        sM, sv = shape(Mx), shape(vx)
        if len(sM) < 2 or sM[-1] != n:
            raise ValueError(f"{name[0]} must have shape (..., m, {n}); got {sM}")
        if len(sv) < 1 or sv[-1] != sM[-2]:
            raise ValueError(f"{name[2]} must have shape (..., {sM[-2]}); got {sv}")
        ms.append(sM[-2])
        batch_shapes += [sM[:-2], sv[:-1]]
    for name, v in (("lb", lb), ("ub", ub)):
        if v is not None:
            sv = shape(v)
            if len(sv) < 1 or sv[-1] != n:
                raise ValueError(f"{name} must have shape (..., {n}); got {sv}")
            batch_shapes.append(sv[:-1])
    if init is not None:
        want = {"x": n, "y": ms[0], "z": ms[1], "w": n}
        for f, m in want.items():
            sv = shape(getattr(init, f))
            if len(sv) < 1 or sv[-1] != m:
                raise ValueError(f"init.{f} must have shape (..., {m}); got {sv}")
        batch_shapes += [shape(init.x)[:-1], shape(init.rho)]
    try:
        np.broadcast_shapes(*batch_shapes)
    except ValueError:
        raise ValueError(f"leading (batch) axes do not broadcast: {batch_shapes}") from None
    if int(check_every) < 1:
        raise ValueError(f"check_every must be >= 1; got {check_every}")
    tail = int(diagonal_tail)
    if not 0 <= tail <= n:
        raise ValueError(f"diagonal_tail must be in [0, {n}]; got {diagonal_tail}")
    if tail:
        _check_diagonal_tail(P, G, tail)
    fixed = 0
    if fixed_iterations:
        if not is_concrete(max_iter) or int(max_iter) != max_iter or int(max_iter) < 1:
            raise ValueError(
                f"fixed_iterations needs a static integer max_iter >= 1; got {max_iter}"
            )
        fixed = int(max_iter)
    numeric = (max_iter, tol, eps_infeasible, rho, sigma, alpha)
    for name, v in zip(
        ("max_iter", "tol", "eps_infeasible", "rho", "sigma"), numeric, strict=False
    ):
        if v is not None and is_concrete(v) and not float(v) > 0:
            raise ValueError(f"{name} must be > 0; got {v}")
    if is_concrete(alpha) and not 0 < float(alpha) < 2:
        raise ValueError(f"alpha must be in (0, 2); got {alpha}")
    s = _Settings(
        int(check_every),
        int(scaling_iters),
        bool(adaptive_rho),
        int(max_rho_updates),
        bool(polish),
        int(polish_iters),
        -1 if refine is None else int(refine),
        fixed,
        tail,
    )
    numeric = tuple(float(v) if v is not None and is_concrete(v) else v for v in numeric)
    return _solve_jit(s, P, q, A, b, G, h, lb, ub, init, numeric)


def _check_diagonal_tail(P, G, k) -> None:
    """ValueError if concrete ``P``/``G`` contradict the ``diagonal_tail=k`` hint
    (non-finite entries are left to the solver, which reports ``NAN_INPUT``)."""
    h = np.shape(P)[-1] - k
    finite = lambda a: np.where(np.isfinite(a), a, 0.0)  # noqa: E731
    if is_concrete(P):
        Pn = finite(np.asarray(P))
        tail = Pn[..., h:, h:]
        off = tail - tail * np.eye(k, dtype=bool)
        if np.any(Pn[..., :h, h:] != 0) or np.any(Pn[..., h:, :h] != 0) or np.any(off != 0):
            raise ValueError(
                f"diagonal_tail={k}: P must be block diagonal with a diagonal last {k}x{k} block"
            )
    if G is not None and is_concrete(G) and np.any(finite(np.asarray(G))[..., h:] != 0):
        raise ValueError(f"diagonal_tail={k}: G must not involve the last {k} variables")


def status_name(status) -> str:
    """Human-readable name of a scalar status code."""
    return STATUS_NAMES.get(int(status), f"unknown({int(status)})")
