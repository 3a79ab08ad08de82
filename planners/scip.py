"""SCIP settings profiles, SCIP's statistics, and SCIP's own check of a MINLP point (5.6).

Profiles name the settings of the thesis (5.6: feasibility emphasis, aggressive presolve
and heuristics, RENS off) and two alternatives. Times are SCIP's CPU clock
(``timing/clocktype = 1``): solver-reported times stay meaningful on a loaded machine.
"""

from __future__ import annotations

import os
import re
import tempfile

from pyscipopt import SCIP_PARAMEMPHASIS, SCIP_PARAMSETTING

PROFILES: dict[str, dict] = {
    # Thesis 5.6: feasibility emphasis, aggressive presolve and heuristics, RENS off.
    "thesis": {
        "emphasis": "feasibility",
        "presolve": "aggressive",
        "heuristics": "aggressive",
        "params": {"heuristics/rens/freq": -1},
    },
    # The thesis profile with separation off (less root LP work).
    "fast": {
        "emphasis": "feasibility",
        "presolve": "aggressive",
        "heuristics": "aggressive",
        "separating": "off",
        "params": {"heuristics/rens/freq": -1},
    },
    "default": {"emphasis": None, "presolve": "default", "heuristics": "default", "params": {}},
}


def configure(
    model,
    profile: str = "thesis",
    time_limit: float | None = None,
    seed: int | None = None,
    verbose: bool = False,
) -> dict:
    """Apply a SCIP settings profile (thesis 5.6, or an alternative) to ``model``.

    Args:
        model: a ``pyscipopt.Model``.
        profile: a key of :data:`PROFILES`.
        time_limit: ``limits/time`` in CPU s (SCIP's CPU clock), or ``None``.
        seed: SCIP's permutation seed (constraints and variables permuted), or ``None``.
        verbose: keep SCIP's log.

    Returns:
        The settings applied, by SCIP parameter name (for the plan's solver record).
    """
    if profile not in PROFILES:
        raise ValueError(f"unknown SCIP profile {profile!r}; choose from {sorted(PROFILES)}")
    prof = PROFILES[profile]
    settings = {"profile": profile}
    if not verbose:
        model.hideOutput()
    # CPU clock: solver-reported times stay meaningful on a shared, loaded machine.
    model.setParam("timing/clocktype", 1)
    if prof["emphasis"] == "feasibility":
        model.setEmphasis(SCIP_PARAMEMPHASIS.FEASIBILITY)
        settings["emphasis"] = "feasibility"
    setting = {
        "aggressive": SCIP_PARAMSETTING.AGGRESSIVE,
        "fast": SCIP_PARAMSETTING.FAST,
        "off": SCIP_PARAMSETTING.OFF,
        "default": SCIP_PARAMSETTING.DEFAULT,
    }
    model.setPresolve(setting[prof["presolve"]])
    model.setHeuristics(setting[prof["heuristics"]])
    settings["presolve"], settings["heuristics"] = prof["presolve"], prof["heuristics"]
    if prof.get("separating"):
        model.setSeparating(setting[prof["separating"]])
        settings["separating"] = prof["separating"]
    for key, val in prof["params"].items():
        model.setParam(key, val)
        settings[key] = val
    if time_limit is not None:
        model.setParam("limits/time", float(time_limit))
        settings["limits/time"] = float(time_limit)
    if seed is not None:
        model.setParam("randomization/permutationseed", int(seed))
        model.setParam("randomization/permuteconss", True)
        model.setParam("randomization/permutevars", True)
        settings["randomization/permutationseed"] = int(seed)
    return settings


def _statistics_text(model) -> str:
    fd, path = tempfile.mkstemp(suffix=".stats")
    os.close(fd)
    try:
        model.writeStatistics(path)
        with open(path) as fh:
            return fh.read()
    finally:
        os.unlink(path)


def first_solution_heuristic(model) -> str | None:
    """Name of the heuristic that found SCIP's first solution, from SCIP's statistics.

    Read from the "First Solution ... found by <heur>" line; ``None`` if there is none.
    """
    text = _statistics_text(model)
    match = re.search(r"First Solution\s*:.*found by <([^>]+)>", text)
    if match:
        return match.group(1)
    match = re.search(r"First Solution\s*:.*\((.*)\)", text)
    return match.group(1) if match else None


def heuristics_that_found(model) -> list[str]:
    """Primal heuristics with a nonzero "Found" count in SCIP's statistics table.

    SCIP credits sub-heuristics here (e.g. subnlp, called by bound or feaspump), while
    "First Solution" names the calling heuristic.
    """
    text = _statistics_text(model)
    out = []
    block = text.split("Primal Heuristics", 1)[-1].split("LNS (Scheduler)", 1)[0]
    for line in block.splitlines()[1:]:
        parts = line.split(":")
        if len(parts) != 2:
            continue
        cols = parts[1].split()
        if len(cols) >= 4 and cols[3].isdigit() and int(cols[3]) > 0:
            out.append(parts[0].strip())
    return out


def check_in_scip(problem, values: dict) -> bool:
    """SCIP's own feasibility check of a full assignment on the original MINLP.

    Args:
        problem: the built :class:`~jaxloco.planners.problem.Problem`.
        values: a value for every variable of ``problem.model``, by name.
    """
    m = problem.model
    sol = m.createSol()
    for v in m.getVars():
        m.setSolVal(sol, v, values[v.name])
    return bool(m.checkSol(sol, printreason=False, completely=True, original=True))


__all__ = [
    "PROFILES",
    "check_in_scip",
    "configure",
    "first_solution_heuristic",
    "heuristics_that_found",
]
