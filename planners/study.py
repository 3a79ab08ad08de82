"""Planner studies (thesis Tables 5.3, 5.4): solve one case under a named configuration.

A case is a scenario, a timing, a solver configuration (:data:`CASE_CONFIGS`, or ``"ipopt"``
for the complementarity baseline of 5.7.2), a Δx and a seed. :func:`solve_case` solves it,
verifies the plan and returns a flat record; solver failures are recorded, not raised, so
a table of many cases survives a case that finds no plan.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import casadi
import pyscipopt

from jaxloco.files import write_json, write_text_atomic

from .document import make_plan, save_plan
from .model_nlp import solve_ipopt_baseline
from .problem import PlanningError, build
from .scenario import load_scenario
from .solve import solve_problem
from .verifier import verify

# Named solver configurations: the thesis's SCIP setup (5.6) and the project's.
CASE_CONFIGS: dict[str, dict] = {
    "scip-thesis": {"profile": "thesis", "formulation": "thesis", "strategy": "direct"},
    "scip-tight": {"profile": "thesis", "formulation": "tight", "strategy": "direct"},
    "scip-mccormick": {"profile": "thesis", "formulation": "tight", "strategy": "mccormick"},
    # Contact-sequence search: Ipopt on fixed sequences, each point checked by SCIP.
    "sequence": {"profile": "thesis", "formulation": "tight", "strategy": "sequence"},
}
IPOPT_BASELINE = "ipopt"  # Ipopt on the complementarity reformulation (Table 5.3)


def solver_info() -> dict:
    """What a planner study's times depend on: CPUs, load, solver versions, the clock."""
    return {
        "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "scip": str(pyscipopt.Model().version()),
        "pyscipopt": pyscipopt.__version__,
        "casadi": casadi.__version__,
        "clock": "solver-reported CPU seconds",
    }


def write_study(json_path: str | Path, payload: dict, markdown: str) -> Path:
    """Write a study's result (strict JSON) and its Markdown table beside it (``.md``).

    Both files are written atomically, with the mode the umask gives; returns the JSON path.
    """
    json_path = Path(json_path)
    write_text_atomic(json_path.with_suffix(".md"), markdown)
    return write_json(json_path, payload, indent=1)


def solve_case(
    scenario: str,
    timing: str,
    config: str,
    time_limit: float,
    dx_mm: float = 0.0,
    seed: int | None = None,
    durations=None,
    plan_out: str | Path | None = None,
) -> dict:
    """Solve one case of a planner table and return its record (thesis 5.7).

    Args:
        scenario: a :func:`~jaxloco.planners.scenario.load_scenario` spec ("1", "2", path).
        timing: "variable" or "fixed".
        config: a key of :data:`CASE_CONFIGS` or ``"ipopt"``.
        time_limit: CPU s for the solve.
        dx_mm: Δx of the displaced region (Table 5.4).
        seed: SCIP permutation seed, or the tie order of the sequence search.
        durations: piece durations for fixed timing.
        plan_out: where to write the plan when it passes verification.

    Returns:
        The case, ``found``, ``status``, ``time_s`` (CPU s to the first feasible point),
        the first heuristic, ``verified`` and the worst constraint, the durations and
        contact regions, strategy details and ``wall_s``.

    Raises:
        ValueError: an unknown ``config`` (a malformed scenario raises ``ScenarioError``).
    """
    if config != IPOPT_BASELINE and config not in CASE_CONFIGS:
        raise ValueError(f"config must be one of {[*CASE_CONFIGS, IPOPT_BASELINE]}, got {config!r}")
    rec = {
        "scenario": scenario,
        "timing": timing,
        "config": config,
        "dx_mm": dx_mm,
        "seed": seed,
        "time_limit_s": time_limit,
    }
    t0 = time.perf_counter()
    c = CASE_CONFIGS.get(config, {})
    problem = build(
        load_scenario(scenario, dx_mm=dx_mm),
        timing=timing,
        durations=durations,
        formulation=c.get("formulation", "tight"),
    )
    try:
        if config == IPOPT_BASELINE:
            sol = solve_ipopt_baseline(problem, time_limit=time_limit)
        else:
            sol = solve_problem(
                problem, c["profile"], time_limit=time_limit, seed=seed, strategy=c["strategy"]
            )
    except PlanningError as e:
        return rec | {"found": False, "status": str(e), "verified": False} | _wall(t0)
    doc = make_plan(problem, sol)
    report = verify(doc)
    s = doc["solver"]
    rec |= {
        "found": True,
        "status": s["status"],
        "time_s": s["time_s"],
        "first_feasible_heuristic": s.get("first_feasible_heuristic"),
        "heuristics_found": s.get("heuristics_found"),
        "verified": report["ok"],
        "worst": report["worst"],
        "durations": [p["duration"] for p in doc["pieces"]],
        "contact_regions": [[c["region"] for c in p["contacts"].values()] for p in doc["pieces"]],
    }
    if "success" in s:
        rec["ipopt_success"] = s["success"]
        rec["max_violation"] = s["max_violation"]
    if "warm_start" in s:
        rec["warm_start"] = s["warm_start"]
    if "sequence_search" in s:
        ss = s["sequence_search"]
        rec["sequence_search"] = {
            "nlps_tried": len(ss["rounds"]),
            "rejected_by_lp": ss["n_rejected_by_lp"],
            "candidates": ss["n_candidates"],
            "sequence": ss["rounds"][-1]["sequence"],
            "scip_check": ss["rounds"][-1].get("scip_check"),
        }
    if plan_out is not None and report["ok"]:
        doc["verification"] = {"ok": True, "worst": report["worst"]}
        save_plan(doc, plan_out)
        rec["plan"] = str(plan_out)
    return rec | _wall(t0)


def _wall(t0: float) -> dict:
    return {"wall_s": time.perf_counter() - t0}


def format_case_time(rec: dict) -> str:
    """A record's time to the first feasible point as a table cell."""
    if not rec.get("found"):
        return f"no solution ({rec['time_limit_s']:.0f} s limit)"
    t = f"{rec['time_s']:.2f}"
    if not rec.get("verified"):
        t += " (verify FAILED: " + rec["worst"]["constraint"] + ")"
    return t


__all__ = [
    "CASE_CONFIGS",
    "IPOPT_BASELINE",
    "format_case_time",
    "solver_info",
    "solve_case",
    "write_study",
]
