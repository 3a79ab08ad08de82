"""Solve a built MINLP by one of three strategies and return the solution arrays.

``"sequence"`` (the default of :func:`jaxloco.planners.plan`): contact-sequence search
with Ipopt, every point checked by SCIP on the original MINLP (:mod:`.search`).
``"direct"``: SCIP on the MINLP, the thesis's method (5.6). ``"mccormick"``: the
McCormick-relaxation warm start of 5.4.9 (:mod:`.mccormick`). All three return a point of
the same, unmodified MINLP.
"""

from __future__ import annotations

import math
import time

from .mccormick import solve_mccormick
from .problem import PlanningError, Problem, solution_from_values
from .scip import configure, first_solution_heuristic, heuristics_that_found
from .search import solve_sequences

STRATEGIES = ("sequence", "direct", "mccormick")


def check_time_limit(time_limit: float | None) -> None:
    """Raise ``ValueError`` unless ``time_limit`` is ``None`` or a finite number > 0."""
    if time_limit is None:
        return
    if isinstance(time_limit, bool) or not isinstance(time_limit, int | float):
        raise ValueError(f"time_limit must be a number of CPU seconds, got {time_limit!r}")
    if not math.isfinite(time_limit) or time_limit <= 0:
        raise ValueError(f"time_limit must be finite and > 0 CPU seconds, got {time_limit!r}")


def solve_problem(
    problem: Problem,
    profile: str = "thesis",
    time_limit: float | None = None,
    seed: int | None = None,
    verbose: bool = False,
    strategy: str = "direct",
) -> dict:
    """Solve a built problem (thesis 5.4, 5.6); return the solution values and solver info.

    Args:
        problem: the built MINLP (:func:`jaxloco.planners.problem.build`).
        profile: SCIP settings profile (:data:`jaxloco.planners.scip.PROFILES`).
        time_limit: CPU s for the whole solve (``None``: no limit); finite and > 0.
        seed: SCIP permutation seed; for ``"sequence"``, the tie order of the sequences.
        verbose: show the solvers' logs.
        strategy: ``"direct"`` (SCIP on the MINLP, as in the thesis), ``"mccormick"``
            (McCormick-relaxation warm start, :mod:`jaxloco.planners.mccormick`) or
            ``"sequence"`` (contact-sequence enumeration + Ipopt on the fixed-sequence NLP,
            the point checked by SCIP on the original MINLP, :mod:`jaxloco.planners.search`).

    Returns:
        The solution arrays of :func:`~jaxloco.planners.problem.solution_from_values`.

    Raises:
        ValueError: an unknown strategy or profile, or a time limit that is not > 0.
        PlanningError: if the solver proves infeasibility or stops without a feasible point.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    check_time_limit(time_limit)
    m = problem.model
    t0 = time.perf_counter()
    extra = {}
    if strategy == "direct":
        settings = configure(m, profile, time_limit, seed, verbose)
        m.optimize()
        if m.getNSols() == 0:
            raise PlanningError(
                f"no feasible plan for scenario {problem.scenario.name!r} "
                f"(SCIP status: {m.getStatus()}, {time.perf_counter() - t0:.1f} s)"
            )
        first = min(m.getSols(), key=m.getSolTime)
        time_first = float(m.getSolTime(first))
        heuristic = first_solution_heuristic(m)
        extra = {"heuristics_found": heuristics_that_found(m)}
    elif strategy == "mccormick":

        def conf(model, limit):
            return configure(model, profile, limit, seed, verbose)

        try:
            values, extra = solve_mccormick(problem, conf, time_limit, verbose=verbose)
        except PlanningError as e:
            raise PlanningError(
                f"no feasible plan for scenario {problem.scenario.name!r}: {e}"
            ) from None
        settings = extra["settings"]
        time_first = extra["time_s"]
        heuristic = extra["heuristic"]
        extra = {"warm_start": {"rounds": extra["rounds"]}}
    else:  # "sequence"
        try:
            values, extra = solve_sequences(problem, time_limit, verbose=verbose, seed=seed)
        except PlanningError as e:
            raise PlanningError(
                f"no feasible plan for scenario {problem.scenario.name!r}: {e}"
            ) from None
        settings = {"ipopt": extra.pop("ipopt_options"), "sequence_order_seed": seed}
        time_first = extra.pop("time_s")
        heuristic = extra.pop("heuristic")
        extra = {"sequence_search": extra}
    wall = time.perf_counter() - t0
    if strategy == "direct":
        sol = m.getBestSol()
        values = {v.name: m.getSolVal(sol, v) for v in m.getVars()}
    info = {
        "name": "SCIP" if strategy != "sequence" else "Ipopt (jaxloco sequence search, CasADi)",
        "version": str(m.version()),
        "status": m.getStatus() if strategy == "direct" else "feasible",
        "checked_by": "SCIP checkSol (original problem)" if strategy == "sequence" else None,
        "time_s": time_first,
        "clock": "cpu",
        "wall_time_s": wall,
        "build_time_s": problem.build_time_s,
        "first_feasible_heuristic": heuristic,
        "settings": settings
        | {"formulation": problem.formulation, "timing": problem.timing, "strategy": strategy},
    } | extra
    return solution_from_values(problem, values, info)


__all__ = ["STRATEGIES", "check_time_limit", "solve_problem"]
