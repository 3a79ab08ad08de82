"""The momentum-based control QP (thesis 3.3.3) and its solution.

Decision variables ``x = (vdot_d, rho)``: the desired joint accelerations (``nv``) and the
contact-basis multipliers (``n_rho = n_points * n_rays``). The QP is

    minimise    sum_{i in I_o} ||J_i vdot - d_i||^2_{C_i} + ||rho||^2_{C_rho} + ||vdot||^2_{C_vdot}
    subject to  J_i vdot = d_i                    (i in I_c, hard tasks)
                A vdot + Adot v = w_g + Q rho     (centroidal dynamics, 3.1)
                0 <= rho <= rho_max

with ``Q`` the stacked grasp maps (3.14) about the CoM and ``w_g = (0, m g)``. It is
assembled here as ``1/2 x^T P x + q^T x`` s.t. ``E x = f``, ``lb <= x <= ub``
(:class:`MomentumQP`) and solved with :func:`jaxloco.qp.solve` (default) or jaxopt's
``BoxOSQP`` (``solver="boxosqp"``, for comparison), warm started from the previous tick.

Condensed form (:func:`condense`, :func:`solve_condensed`): ``vdot`` is unbounded and enters
only the quadratic task costs and the equalities, so for fixed ``rho`` its optimum is the
solution of an equality-constrained least-squares problem, affine in ``rho``:
``vdot(rho) = vdot0 + K rho``. Substituting it leaves a box QP in the 32 multipliers alone,
``min 1/2 rho^T H rho + g^T rho``, ``0 <= rho <= rho_max``, with the same minimiser as the
full QP. Every iterate is then physically consistent: after clipping ``rho`` to its box,
``vdot(rho)`` satisfies the centroidal dynamics to rounding and the forces lie in the
friction cones, whatever the iteration count, so a fixed small number of warm-started
iterations per tick degrades only optimality, never feasibility.

Wrenches and momenta are ``(angular, linear)`` (thesis 2.3).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from jaxloco import qp as jqp
from jaxloco.control.tasks import MotionTask, soft_cost
from jaxloco.qp import box as boxqp

SOLVERS = ("jaxloco", "boxosqp")
"""Solvers of the full QP (:func:`solve`)."""

CONDENSED_SOLVERS = ("newton", "jaxloco", "boxosqp")
"""Solvers of the condensed QP (:func:`solve_condensed`): ``"newton"`` is the projected
Newton method of :mod:`jaxloco.qp.box`."""

# QP status codes shared by both back ends (same values as jaxloco.qp).
SOLVED, MAX_ITER, OTHER = 1, 2, 5


class MomentumQP(NamedTuple):
    """An assembled momentum QP: ``min 1/2 x^T P x + q^T x`` s.t. ``E x = f``, ``lb <= x <= ub``.

    Attributes:
      P: ``(n, n)``; q: ``(n,)``; E: ``(m, n)`` (the first 6 rows are the centroidal
      dynamics); f: ``(m,)``; lb, ub: ``(n,)``. ``n = nv + n_rho``.
    """

    P: jax.Array
    q: jax.Array
    E: jax.Array
    f: jax.Array
    lb: jax.Array
    ub: jax.Array


class QPInfo(NamedTuple):
    """Solver-independent summary of one solve.

    Attributes:
      status: int32, ``SOLVED`` (1), ``MAX_ITER`` (2) or another failure code.
      converged: bool.
      iterations: int32.
      primal_residual: max violation of the equalities and bounds.
      centroidal_residual: ``max |A vdot + Adot v - w_g - Q rho|`` (N, N m).
    """

    status: jax.Array
    converged: jax.Array
    iterations: jax.Array
    primal_residual: jax.Array
    centroidal_residual: jax.Array


def gravity_wrench(mass, gravity) -> jax.Array:
    """Gravitational wrench in the centroidal frame, ``w_g = (0, m g)`` (2.6)."""
    g = jnp.asarray(gravity)
    return jnp.concatenate([jnp.zeros_like(g), mass * g])


def assemble(
    *,
    A,
    Adot_v,
    grasp,
    mass,
    gravity,
    rho_max,
    soft: Sequence[tuple[MotionTask, Any]] = (),
    hard: Sequence[MotionTask] = (),
    c_vdot=0.05,
    c_rho=0.001,
) -> MomentumQP:
    """Assemble the momentum QP of 3.3.3.

    Args:
      A: ``(6, nv)`` centroidal momentum matrix ``(angular; linear)`` about the CoM.
      Adot_v: ``(6,)`` ``Adot v``.
      grasp: ``(6, n_rho)`` stacked grasp maps ``Q`` (3.14) about the CoM.
      mass: total mass, kg.
      gravity: ``(3,)`` gravitational acceleration, e.g. ``(0, 0, -9.81)``.
      rho_max: ``(n_rho,)`` multiplier upper bounds (0 for inactive contacts).
      soft: ``(task, weight)`` pairs of the objective (set ``I_o``); weight scalar or
        per-row.
      hard: tasks enforced as equalities (set ``I_c``).
      c_vdot: joint acceleration regularisation ``C_vdot = c_vdot I`` (3.4.2: 0.05).
      c_rho: multiplier regularisation ``C_rho = c_rho I`` (3.4.2: 0.001).

    Returns:
      The :class:`MomentumQP`.
    """
    A = jnp.asarray(A)
    nv = A.shape[-1]
    n_rho = grasp.shape[-1]
    dt = A.dtype
    Pv = 2.0 * c_vdot * jnp.eye(nv, dtype=dt)
    qv = jnp.zeros(nv, dt)
    if soft:
        # All soft tasks as one stacked task: one J^T C J product instead of one per task.
        w = [jnp.broadcast_to(jnp.asarray(wt, dt), t.d.shape) for t, wt in soft]
        stacked = MotionTask(
            jnp.concatenate([t.J for t, _ in soft]), jnp.concatenate([t.d for t, _ in soft])
        )
        Pt, qt, _ = soft_cost(stacked, jnp.concatenate(w))
        Pv = Pv + Pt
        qv = qv + qt
    P = jnp.zeros((nv + n_rho, nv + n_rho), dt)
    P = P.at[:nv, :nv].set(Pv).at[nv:, nv:].set(2.0 * c_rho * jnp.eye(n_rho, dtype=dt))
    q = jnp.concatenate([qv, jnp.zeros(n_rho, dt)])
    # Centroidal dynamics (3.1): A vdot - Q rho = w_g - Adot v.
    E = [jnp.concatenate([A, -grasp], axis=1)]
    f = [gravity_wrench(mass, gravity) - Adot_v]
    for task in hard:
        E.append(jnp.concatenate([task.J, jnp.zeros((task.J.shape[0], n_rho), dt)], axis=1))
        f.append(task.d)
    lb = jnp.concatenate([jnp.full(nv, -jnp.inf, dt), jnp.zeros(n_rho, dt)])
    ub = jnp.concatenate([jnp.full(nv, jnp.inf, dt), jnp.asarray(rho_max, dt)])
    return MomentumQP(P, q, jnp.concatenate(E, 0), jnp.concatenate(f), lb, ub)


def _centroidal_residual(qp: MomentumQP, x):
    return jnp.max(jnp.abs(qp.E[:6] @ x - qp.f[:6]), initial=0.0)


def _primal_residual(qp: MomentumQP, x):
    eq = jnp.max(jnp.abs(qp.E @ x - qp.f), initial=0.0)
    bnd = jnp.max(jnp.maximum(qp.lb - x, 0.0) + jnp.maximum(x - qp.ub, 0.0))
    return jnp.maximum(eq, bnd)


def init_warm_start(qp: MomentumQP, solver: str = "jaxloco", rho: float = 0.1):
    """A warm-start state equivalent to a cold start (zeros), with the solver's pytree
    structure, so it can sit in a ``lax.scan`` carry from the first tick."""
    check_solver(solver)
    n, m = qp.q.shape[-1], qp.f.shape[-1]
    dt = qp.q.dtype
    if solver == "jaxloco":
        z = jnp.zeros((0,), dt)
        return jqp.QPSolution(
            x=jnp.zeros(n, dt),
            y=jnp.zeros(m, dt),
            z=z,
            w=jnp.zeros(n, dt),
            status=jnp.int32(0),
            converged=jnp.bool_(False),
            iterations=jnp.int32(0),
            primal_residual=jnp.asarray(0.0, dt),
            dual_residual=jnp.asarray(0.0, dt),
            objective=jnp.asarray(0.0, dt),
            rho=jnp.asarray(rho, dt),
        )
    from jaxopt.base import KKTSolution  # optional dependency (the "control" extra)

    zeros_box = jnp.zeros(m + n, dt)
    return KKTSolution(
        primal=(jnp.zeros(n, dt), zeros_box), dual_eq=zeros_box, dual_ineq=(zeros_box, zeros_box)
    )


def check_solver(solver: str, allowed=SOLVERS) -> None:
    """``ValueError`` unless ``solver`` is one of ``allowed``."""
    if solver not in allowed:
        raise ValueError(f"solver must be one of {allowed}; got {solver!r}")


def solve(
    qp: MomentumQP,
    warm,
    *,
    solver: str = "jaxloco",
    max_iter: int = 200,
    tol: float = 1e-4,
    **options,
) -> tuple[jax.Array, Any, QPInfo]:
    """Solve a momentum QP from a warm start.

    Args:
      qp: the assembled QP.
      warm: the previous tick's solver state (:func:`init_warm_start` for the first).
      solver: ``"jaxloco"`` (:func:`jaxloco.qp.solve`, OSQP-style ADMM) or ``"boxosqp"``
        (``jaxopt.BoxOSQP`` with a dense LU KKT solve).
      max_iter: iteration cap.
      tol: solver tolerance.
      **options: passed to the solver.

    Returns:
      ``(x, warm, info)``: the solution ``(vdot, rho)`` stacked, the new warm start and a
      :class:`QPInfo`.
    """
    check_solver(solver)
    if solver == "jaxloco":
        sol = jqp.solve(
            qp.P,
            qp.q,
            A=qp.E,
            b=qp.f,
            lb=qp.lb,
            ub=qp.ub,
            init=warm,
            max_iter=max_iter,
            tol=tol,
            **options,
        )
        x = sol.x
        info = QPInfo(
            status=sol.status.astype(jnp.int32),
            converged=sol.converged,
            iterations=sol.iterations.astype(jnp.int32),
            primal_residual=_primal_residual(qp, x),
            centroidal_residual=_centroidal_residual(qp, x),
        )
        return x, sol, info

    from jaxopt import BoxOSQP  # optional dependency (the "control" extra)

    options.setdefault("eq_qp_solve", "lu")
    box = BoxOSQP(tol=tol, maxiter=max_iter, **options)
    C = jnp.concatenate([qp.E, jnp.eye(qp.q.shape[-1], dtype=qp.E.dtype)], axis=0)
    lo = jnp.concatenate([qp.f, qp.lb])
    hi = jnp.concatenate([qp.f, qp.ub])
    res = box.run(init_params=warm, params_obj=(qp.P, qp.q), params_eq=C, params_ineq=(lo, hi))
    x = res.params.primal[0]
    ok = jax.lax.convert_element_type(res.state.status == 1, jnp.bool_)  # BoxOSQP.SOLVED
    status = jnp.where(ok, SOLVED, jnp.where(res.state.iter_num >= max_iter, MAX_ITER, OTHER))
    info = QPInfo(
        status=status.astype(jnp.int32),
        converged=ok,
        iterations=jnp.asarray(res.state.iter_num, jnp.int32),
        primal_residual=_primal_residual(qp, x),
        centroidal_residual=_centroidal_residual(qp, x),
    )
    return x, res.params, info


class CondensedQP(NamedTuple):
    """The momentum QP with ``vdot`` eliminated (see the module docstring).

    ``min 1/2 rho^T H rho + g^T rho`` s.t. ``lb <= rho <= ub``; then
    ``vdot = vdot0 + K rho``.

    Attributes:
      H: ``(n_rho, n_rho)``, ``= W^T W + diag(e)``; g: ``(n_rho,)``; lb, ub: ``(n_rho,)``;
      K: ``(nv, n_rho)``; vdot0: ``(nv,)``;
      W: ``(m, n_rho)`` whitened equality map ``L_S^-1 E_rho``; e: ``(n_rho,)`` the diagonal
      of the ``rho`` cost block.
    """

    H: jax.Array
    g: jax.Array
    lb: jax.Array
    ub: jax.Array
    K: jax.Array
    vdot0: jax.Array
    W: jax.Array
    e: jax.Array


def _jacobi(M):
    d = jnp.diagonal(M)
    return jax.lax.rsqrt(jnp.where(d > 0, d, 1.0))


def condense(qp: MomentumQP, nv: int) -> CondensedQP:
    """Eliminate ``vdot`` from a momentum QP (3.3.3) whose cost does not couple ``vdot`` and
    ``rho`` and has a diagonal ``rho`` block (as :func:`assemble` builds it), and whose
    ``vdot`` is unbounded.

    With ``P_v, q_v`` the ``vdot`` block of the cost, ``E_v vdot + E_rho rho = f`` the
    equalities (centroidal dynamics (3.1), hard tasks) and ``S = E_v P_v^-1 E_v^T``:
    ``vdot(rho) = P_v^-1 (E_v^T S^-1 (f + E_v u - E_rho rho)) - u`` with ``u = P_v^-1 q_v``,
    and the reduced cost has ``H = E_rho^T S^-1 E_rho + P_rho``,
    ``g = q_rho - E_rho^T S^-1 (f + E_v u)``. Two Cholesky factorisations (``nv`` and the
    number of equalities, after Jacobi scaling); ``E_v`` must have full row rank.

    Args:
      qp: the full QP.
      nv: number of joint accelerations (static).

    Returns:
      The :class:`CondensedQP`.
    """
    P, q, E, f = qp.P, qp.q, qp.E, qp.f
    Pv, Pr, qv, qr = P[:nv, :nv], P[nv:, nv:], q[:nv], q[nv:]
    Dv = _jacobi(Pv)
    Ev = E[:, :nv] * Dv[None, :]
    Er = E[:, nv:]
    # Three triangular solves with stacked right-hand sides (each LAPACK call is a
    # separate op): Y = L^-1 E_v^T and y = L^-1 D_v q_v; then W, r, Z against L_S; then
    # G = L^-T Z^T and u = L^-T y. E_v u = Y^T y needs no solve of its own.
    m = Ev.shape[0]
    n_rho = Er.shape[1]
    L = jnp.linalg.cholesky(Dv[:, None] * Pv * Dv[None, :])
    Yy = jsl.solve_triangular(L, jnp.concatenate([Ev.T, (Dv * qv)[:, None]], 1), lower=True)
    Y, y = Yy[:, :m], Yy[:, m]  # (nv, m), (nv,)
    S = Y.T @ Y
    Ds = _jacobi(S)
    Ls = jnp.linalg.cholesky(Ds[:, None] * S * Ds[None, :])
    rhs = Ds[:, None] * jnp.concatenate([Er, (f + Y.T @ y)[:, None], Y.T], 1)
    WrZ = jsl.solve_triangular(Ls, rhs, lower=True)
    W, r, Z = WrZ[:, :n_rho], WrZ[:, n_rho], WrZ[:, n_rho + 1 :]  # (m, n_rho), (m,), (m, nv)
    Gu = jsl.solve_triangular(L.T, jnp.concatenate([Z.T, y[:, None]], 1), lower=False)
    G, u = Gu[:, :m], Gu[:, m]  # (nv, m), (nv,)
    e = jnp.diagonal(Pr)
    H = W.T @ W + jnp.diag(e)
    g = qr - W.T @ r
    K = -Dv[:, None] * (G @ W)
    vdot0 = Dv * (G @ r - u)
    return CondensedQP(H, g, qp.lb[nv:], qp.ub[nv:], K, vdot0, W, e)


def init_warm_start_condensed(n_rho: int, solver: str = "jaxloco", dtype=jnp.float32, rho=0.1):
    """:func:`init_warm_start` for the condensed QP (``n_rho`` variables, no equalities)."""
    check_solver(solver, CONDENSED_SOLVERS)
    z = jnp.zeros
    if solver == "newton":
        return z(n_rho, dtype)
    qp0 = MomentumQP(
        z((n_rho, n_rho), dtype),
        z(n_rho, dtype),
        z((0, n_rho), dtype),
        z(0, dtype),
        z(n_rho, dtype),
        z(n_rho, dtype),
    )
    return init_warm_start(qp0, solver, rho)


def solve_condensed(
    qp: MomentumQP,
    warm,
    nv: int,
    *,
    solver: str = "newton",
    max_iter: int = 4,
    tol: float = 1e-4,
    **options,
) -> tuple[jax.Array, Any, QPInfo]:
    """Solve a momentum QP through its condensed form (:func:`condense`).

    The box QP in ``rho`` goes to the projected Newton method of
    :mod:`jaxloco.qp.box` (``"newton"``, default) or to the solvers of :func:`solve`
    (``jaxloco.qp`` or jaxopt ``BoxOSQP``), warm started; its answer is clipped to the box
    and mapped back to ``vdot``. The returned :class:`QPInfo` residuals are those of the
    full QP.

    Args:
      qp: the full QP (from :func:`assemble`, no cost coupling of ``vdot`` and ``rho``).
      warm: the previous tick's solver state (:func:`init_warm_start_condensed`).
      nv: number of joint accelerations (static).
      solver, max_iter, tol, **options: as in :func:`solve`.

    Returns:
      ``(x, warm, info)`` with ``x = (vdot, rho)`` of the full QP.
    """
    check_solver(solver, CONDENSED_SOLVERS)
    c = condense(qp, nv)
    if solver == "newton":
        res = boxqp.solve(c.W, c.e, c.g, c.lb, c.ub, warm, max_iter=max_iter, tol=tol, **options)
        rho, warm = res.x, res.x
        info = QPInfo(res.status, res.status == SOLVED, res.iterations, res.residual, res.residual)
    else:
        box = MomentumQP(c.H, c.g, jnp.zeros((0, c.g.shape[-1]), c.g.dtype), c.g[:0], c.lb, c.ub)
        rho, warm, info = solve(box, warm, solver=solver, max_iter=max_iter, tol=tol, **options)
    rho = jnp.clip(rho, c.lb, c.ub)
    x = jnp.concatenate([c.vdot0 + c.K @ rho, rho])
    info = info._replace(
        primal_residual=_primal_residual(qp, x), centroidal_residual=_centroidal_residual(qp, x)
    )
    return x, warm, info


def split(x, nv: int) -> tuple[jax.Array, jax.Array]:
    """``x -> (vdot, rho)``."""
    return x[..., :nv], x[..., nv:]
