"""Options of :func:`jaxloco.qp.solve`: one :class:`Settings` tuple, checked and split
into the static part (which shapes the compiled graph) and the traced numbers."""

from __future__ import annotations

import math
from typing import NamedTuple

from jaxloco._checks import is_concrete


class Settings(NamedTuple):
    """Options of the ADMM solver :func:`jaxloco.qp.solve` (defaults as listed).

    ``max_iter, tol, eps_infeasible, rho, sigma, alpha`` are traced: changing them does
    not recompile (with ``fixed_iterations=True``, ``max_iter`` is static). The others
    change the compiled graph.

    Attributes:
        max_iter: ADMM iteration cap, rounded up to a multiple of ``check_every``.
        tol: absolute and relative tolerance on the primal and dual residuals (OSQP's
            ``eps_abs = eps_rel``): the primal residual relative to ``max(‖Cx‖, ‖z‖)``,
            the dual one relative to ``max(‖Px‖, ‖Cᵀy‖, ‖q‖)``.
        eps_infeasible: tolerance of the primal and dual infeasibility certificates.
        rho: initial ADMM penalty (a warm start brings its own).
        sigma: proximal weight; ``None``: 1e-6 in float64, 1e-4 in float32 (σ also bounds
            the condition number of the KKT system, which float32 needs).
        alpha: over-relaxation, in ``(0, 2)``.
        check_every: ADMM steps between convergence checks, certificates and ρ updates.
        scaling_iters: Ruiz equilibration passes (0: no scaling).
        adaptive_rho: re-estimate ρ by residual balancing; the KKT system is refactorised
            when the estimate moves 5× (never before 20 steps at one ρ).
        max_rho_updates: at most this many ρ updates (refactorisations) per solve.
        polish: when the ADMM stops at ``max_iter``, refine its estimate on the active set
            (kept only if it lowers the KKT error; a converged solve is returned as is).
            Under ``vmap`` the polish is computed for every problem of the batch.
        polish_iters: method-of-multipliers steps of the polish.
        fixed_iterations: run exactly ``max_iter`` steps (static) with no convergence test
            inside the loop, for batched GPU use; ``status`` is that of the last iterate.
        refine: iterative-refinement steps per ADMM step (``None``: 1, any dtype). Without
            it float32 reaches about 1e-4 relative on WBC QPs, not 1e-5, and float64 can
            stall just above a 1e-9 tolerance on LPs.
        diagonal_tail: structure hint ``k``: the last ``k`` variables have a diagonal cost
            block decoupled from the others (``P[:n-k, n-k:] = 0``, ``P[n-k:, n-k:]``
            diagonal) and appear in no ``G`` row, as the contact weights ρ of the WBC QP
            (3.14) do. They are eliminated before the factorisation, which shrinks the
            per-step system from ``n + m_eq`` to ``n - k + m_eq`` (same iterates up to
            rounding). Concrete data that contradict it raise ``ValueError``; traced data
            cannot be checked, but the residuals use the full data, so a false hint ends
            as ``MAX_ITER``, never as a wrong ``SOLVED``.
    """

    max_iter: int = 4000
    tol: float = 1e-5
    eps_infeasible: float = 1e-5
    rho: float = 0.1
    sigma: float | None = None
    alpha: float = 1.6
    check_every: int = 10
    scaling_iters: int = 5
    adaptive_rho: bool = True
    max_rho_updates: int = 3
    polish: bool = True
    polish_iters: int = 4
    fixed_iterations: bool = False
    refine: int | None = None
    diagonal_tail: int = 0


NUMERIC = ("max_iter", "tol", "eps_infeasible", "rho", "sigma", "alpha")
"""The traced fields of :class:`Settings`, in the order of :class:`Numeric`."""


class Numeric(NamedTuple):
    """The traced options, as arrays inside the solver."""

    max_iter: object
    tol: object
    eps_infeasible: object
    rho: object
    sigma: object
    alpha: object


class Static(NamedTuple):
    """The options that shape the compiled graph (hashable: a ``jit`` static argument)."""

    check_every: int
    scaling_iters: int
    adaptive_rho: bool
    max_rho_updates: int
    polish: bool
    polish_iters: int
    refine: int
    fixed_iters: int  # 0: iterate to convergence (while loop); > 0: exactly this many
    diagonal_tail: int


def resolve(settings: Settings | None, overrides: dict) -> Settings:
    """``settings`` (default :class:`Settings()`) with the keyword ``overrides`` applied.

    Raises:
        TypeError: ``settings`` is not a :class:`Settings` or an override names no field.
    """
    if settings is None:
        settings = Settings()
    elif not isinstance(settings, Settings):
        raise TypeError(f"settings must be a jaxloco.qp.Settings; got {type(settings).__name__}")
    unknown = sorted(set(overrides) - set(Settings._fields))
    if unknown:
        raise TypeError(f"unknown solver options {unknown}; the options are {Settings._fields}")
    return settings._replace(**overrides) if overrides else settings


def split(st: Settings, n: int) -> tuple[Static, tuple]:
    """Check ``st`` for a problem with ``n`` variables and split it.

    Returns:
        ``(static, numeric)``: the :class:`Static` part and the traced values in
        :data:`NUMERIC` order (concrete ones as Python floats, ``sigma`` possibly ``None``).

    Raises:
        ValueError: an option out of its range.
    """
    if int(st.check_every) < 1:
        raise ValueError(f"check_every must be >= 1; got {st.check_every}")
    if int(st.scaling_iters) < 0:
        raise ValueError(f"scaling_iters must be >= 0; got {st.scaling_iters}")
    if int(st.max_rho_updates) < 0:
        raise ValueError(f"max_rho_updates must be >= 0; got {st.max_rho_updates}")
    if int(st.polish_iters) < 0:
        raise ValueError(f"polish_iters must be >= 0; got {st.polish_iters}")
    if st.refine is not None and int(st.refine) < 0:
        raise ValueError(f"refine must be >= 0; got {st.refine}")
    tail = int(st.diagonal_tail)
    if not 0 <= tail <= n:
        raise ValueError(f"diagonal_tail must be in [0, {n}]; got {st.diagonal_tail}")
    fixed = 0
    if st.fixed_iterations:
        m = st.max_iter
        if not is_concrete(m) or int(m) != m or int(m) < 1:
            raise ValueError(f"fixed_iterations needs a static integer max_iter >= 1; got {m}")
        fixed = int(m)
    numeric = tuple(getattr(st, f) for f in NUMERIC)
    for name, v in zip(NUMERIC[:5], numeric, strict=False):
        if v is not None and is_concrete(v) and not 0 < float(v) < math.inf:
            raise ValueError(f"{name} must be finite and > 0; got {v}")
    if is_concrete(st.alpha) and not 0 < float(st.alpha) < 2:
        raise ValueError(f"alpha must be in (0, 2); got {st.alpha}")
    static = Static(
        check_every=int(st.check_every),
        scaling_iters=int(st.scaling_iters),
        adaptive_rho=bool(st.adaptive_rho),
        max_rho_updates=int(st.max_rho_updates),
        polish=bool(st.polish),
        polish_iters=int(st.polish_iters),
        refine=1 if st.refine is None else int(st.refine),
        fixed_iters=fixed,
        diagonal_tail=tail,
    )
    numeric = tuple(float(v) if v is not None and is_concrete(v) else v for v in numeric)
    return static, numeric
