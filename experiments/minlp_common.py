"""Shared runner for the chapter-5 planner experiments (Tables 5.3, 5.4)."""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from jaxloco.planners import minlp
from jaxloco.planners.nlp import solve_ipopt_baseline

from jaxloco import planners as pl

RESULTS = Path(__file__).parent / "results"

# SCIP configurations compared: the thesis's (5.6) and the project's.
CONFIGS = {
    "scip-thesis": {"profile": "thesis", "formulation": "thesis", "strategy": "direct"},
    "scip-tight": {"profile": "thesis", "formulation": "tight", "strategy": "direct"},
    "scip-mccormick": {"profile": "thesis", "formulation": "tight", "strategy": "mccormick"},
    # Contact-sequence search: Ipopt on fixed sequences, each point checked by SCIP.
    "sequence": {"profile": "thesis", "formulation": "tight", "strategy": "sequence"},
}


def machine() -> dict:
    import os

    return {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average_at_end": os.getloadavg(),
        "note": "CPU, 2 cores, shared with other jobs; times are solver-reported CPU seconds",
    }


def run_case(
    scenario: str,
    timing: str,
    config: str,
    time_limit: float,
    dx_mm: float = 0.0,
    seed: int | None = None,
    durations=None,
    plan_out: Path | None = None,
) -> dict:
    """Solve one case; never raises for solver failures (they are recorded)."""
    rec = {
        "scenario": scenario,
        "timing": timing,
        "config": config,
        "dx_mm": dx_mm,
        "seed": seed,
        "time_limit_s": time_limit,
    }
    t0 = time.perf_counter()
    try:
        sc = pl.load_scenario(scenario, dx_mm=dx_mm)
        problem = minlp.build(
            sc,
            timing=timing,
            durations=durations,
            formulation=CONFIGS.get(config, {}).get("formulation", "tight"),
        )
        if config == "ipopt":
            sol = solve_ipopt_baseline(problem, time_limit=time_limit)
        else:
            c = CONFIGS[config]
            sol = minlp.solve_problem(
                problem, c["profile"], time_limit=time_limit, seed=seed, strategy=c["strategy"]
            )
        doc = pl.make_plan(problem, sol)
        report = pl.verify(doc)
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
            "contact_regions": [
                [c["region"] for c in p["contacts"].values()] for p in doc["pieces"]
            ],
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
            pl.save_plan(doc, plan_out)
            rec["plan"] = str(plan_out)
    except pl.PlanningError as e:
        rec |= {"found": False, "status": str(e), "verified": False}
    rec["wall_s"] = time.perf_counter() - t0
    return rec


def write(name: str, payload: dict, markdown: str, quiet: bool = False) -> None:
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(payload, indent=1))
    (RESULTS / f"{name}.md").write_text(markdown)
    if not quiet:
        print(markdown)


def fmt_time(rec: dict) -> str:
    if not rec.get("found"):
        return f"no solution ({rec['time_limit_s']:.0f} s limit)"
    t = f"{rec['time_s']:.2f}"
    if not rec.get("verified"):
        t += " (verify FAILED: " + rec["worst"]["constraint"] + ")"
    return t
