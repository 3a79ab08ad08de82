"""One call from a scenario to a verified plan document (thesis chapter 5)."""

from __future__ import annotations

from .document import make_plan
from .problem import build
from .scenario import Scenario, load_scenario
from .solve import check_time_limit, solve_problem
from .verifier import VerificationError, verify


def plan(
    scenario: Scenario | str,
    timing: str = "variable",
    *,
    durations=None,
    dx_mm: float = 0.0,
    profile: str = "thesis",
    formulation: str = "tight",
    time_limit: float | None = None,
    seed: int | None = None,
    verbose: bool = False,
    check: bool = True,
    strategy: str = "sequence",
) -> dict:
    """Solve the MINLP of thesis 5.4 for a scenario and return a verified plan document.

    Args:
        scenario: a :class:`Scenario` or a spec for :func:`load_scenario` ("1", "2", path).
        timing: "variable" or "fixed" (Table 5.3).
        durations: piece durations for fixed timing (default: the scenario's).
        dx_mm: Δx of the displaced region (Table 5.4), applied when ``scenario`` is a spec.
        profile: SCIP settings profile (:data:`jaxloco.planners.PROFILES`).
        formulation: "tight" or "thesis" (:func:`jaxloco.planners.build`).
        time_limit: CPU seconds for the solve (``None``: no limit); finite and > 0.
        seed: SCIP permutation seed (performance variability, 5.7.3); for ``"sequence"``,
            the tie order of the candidate sequences (``None``: lexicographic).
        verbose: show SCIP's log.
        check: run :func:`verify` and raise if the plan violates a constraint.
        strategy: "sequence" (default: contact-sequence search,
            :mod:`jaxloco.planners.search`), "direct" (SCIP on the MINLP, the thesis's
            method) or "mccormick" (relaxation warm start, 5.4.9).

    Returns:
        A ``jaxloco.plan/1`` document (dict), with ``verification`` holding the report.

    Raises:
        ScenarioError: malformed scenario. ValueError: a bad option (e.g. a time limit
            that is not finite and > 0). PlanningError: no feasible plan found.
        VerificationError: the plan fails :func:`verify`.
    """
    check_time_limit(time_limit)
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario, dx_mm=dx_mm)
    elif dx_mm:
        scenario = scenario.with_dx(dx_mm)
    problem = build(scenario, timing=timing, durations=durations, formulation=formulation)
    solution = solve_problem(
        problem, profile, time_limit=time_limit, seed=seed, verbose=verbose, strategy=strategy
    )
    doc = make_plan(problem, solution)
    if check:
        report = verify(doc)
        doc["verification"] = {"ok": report["ok"], "worst": report["worst"]}
        if not report["ok"]:
            w = report["worst"]
            raise VerificationError(
                f"plan violates {w['constraint']} by {w['violation']:.3e} "
                f"(tolerance {w['tolerance']:.1e})",
                report,
            )
    return doc


__all__ = ["VerificationError", "plan"]
