"""Jittable, batched, differentiable convex QP solvers for whole-body control.

:func:`solve` solves, for one problem or a batch with leading axes,

    minimise    ½ xᵀ P x + qᵀ x
    subject to  A x = b,   G x ≤ h,   lb ≤ x ≤ ub,

the QP the momentum-based whole-body controller solves every tick (thesis 3.3.3,
(3.14)–(3.19)), by an OSQP-style ADMM written for ``jit``/``vmap``/``grad`` (docs/qp.md).
:mod:`jaxloco.qp.box` solves the condensed form of the same QP (a box QP) by projected
Newton.

Modules: ``types`` (status codes, :class:`QPSolution`), ``settings`` (:class:`Settings`),
``problem`` (the stacked constraint form), ``scaling`` (Ruiz), ``kkt`` (the linear
system), ``certificates`` (infeasibility), ``admm`` (steps and loops), ``polish``,
``core`` (one solve), ``diff`` (implicit gradients), ``solver`` (:func:`solve`), ``box``.
"""

from jaxloco.qp import box
from jaxloco.qp.box import BoxQPResult
from jaxloco.qp.settings import Settings
from jaxloco.qp.solver import solve
from jaxloco.qp.types import (
    DUAL_INFEASIBLE,
    MAX_ITER,
    NAN_INPUT,
    NUMERICAL_ERROR,
    PRIMAL_INFEASIBLE,
    SOLVED,
    STATUS_NAMES,
    UNSOLVED,
    QPSolution,
    status_name,
)

__all__ = [
    "DUAL_INFEASIBLE",
    "MAX_ITER",
    "NAN_INPUT",
    "NUMERICAL_ERROR",
    "PRIMAL_INFEASIBLE",
    "SOLVED",
    "STATUS_NAMES",
    "UNSOLVED",
    "BoxQPResult",
    "QPSolution",
    "Settings",
    "box",
    "solve",
    "status_name",
]
