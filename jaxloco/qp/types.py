"""Status codes and the result pytree of :func:`jaxloco.qp.solve`."""

from __future__ import annotations

from typing import NamedTuple

import jax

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


def status_name(status) -> str:
    """Human-readable name of a scalar status code.

    Args:
        status: an integer status code (a Python int or a scalar array).

    Returns:
        One of :data:`STATUS_NAMES`' values, or ``"unknown(<code>)"``.
    """
    return STATUS_NAMES.get(int(status), f"unknown({int(status)})")


class QPSolution(NamedTuple):
    """Result of :func:`jaxloco.qp.solve`; every field carries the batch axes of the inputs.

    Dual signs as OSQP: stationarity reads ``P x + q + Aᵀ y + Gᵀ z + w = 0``.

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
