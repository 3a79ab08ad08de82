"""Host-side MINLP centroidal planner (thesis chapter 5): NumPy + PySCIPOpt, never under jit.

``plan(scenario, timing)`` builds and solves the MINLP of 5.4 and returns a plan document
(``jaxloco.plan/1``); ``verify(plan)`` re-checks a plan independently of the solver.

Modules, one concern each:

- :mod:`.scenario` -- scenarios as data (regions, contacts, conditions, Table 5.2);
- :mod:`.regions` -- region geometry: world box, distances, the step graph;
- :mod:`.problem` -- the MINLP model of 5.4 in PySCIPOpt;
- :mod:`.scip` -- SCIP settings profiles (5.6), statistics, SCIP's feasibility check;
- :mod:`.sequences` -- contact-sequence enumeration and order (5.4.5);
- :mod:`.footholds` -- foothold LPs and SCIP's global foothold check;
- :mod:`.nlp_points`, :mod:`.nlp_stages`, :mod:`.sequence_nlp`, :mod:`.parametric_nlp`
  -- the fixed-sequence NLPs (CasADi + Ipopt): start points, Ipopt stages and homotopy,
  the per-sequence and the parametric builder;
- :mod:`.search` -- the contact-sequence search (strategy ``"sequence"``);
- :mod:`.model_nlp`, :mod:`.mccormick` -- the MINLP read back as an NLP (Ipopt baseline)
  and the McCormick warm start (strategy ``"mccormick"``);
- :mod:`.solve`, :mod:`.api` -- the strategies behind one call, and :func:`plan`;
- :mod:`.study` -- one case of a planner table (Tables 5.3, 5.4), recorded;
- :mod:`.document`, :mod:`.verifier` -- plan documents and their independent verifier.

The scenario, document and verifier names need NumPy only. The solver names need the
``planner`` extra (PySCIPOpt, CasADi) and are imported on first use, so that reading and
verifying plans works without it.
"""

import importlib

from .document import PLAN_SCHEMA, load_plan, make_plan, save_plan
from .regions import SWING
from .scenario import Region, Scenario, ScenarioError, load_scenario, parse_scenario
from .verifier import TOLERANCES as PLAN_TOLERANCES
from .verifier import VerificationError, format_report, verify

# name -> module of the solver side (PySCIPOpt, CasADi)
_SOLVER_NAMES = {
    "plan": "api",
    "PlanningError": "problem",
    "Problem": "problem",
    "build": "problem",
    "solution_from_values": "problem",
    "PROFILES": "scip",
    "check_in_scip": "scip",
    "STRATEGIES": "solve",
    "solve_problem": "solve",
    "candidate_sequences": "sequences",
    "foothold_margin": "footholds",
    "footholds_feasible": "footholds",
    "footholds_global": "footholds",
    "SequenceNLP": "sequence_nlp",
    "ParametricSequenceNLP": "parametric_nlp",
    "solve_sequences": "search",
    "CasadiNLP": "model_nlp",
    "solve_ipopt_baseline": "model_nlp",
    "solve_mccormick": "mccormick",
    "CASE_CONFIGS": "study",
    "format_case_time": "study",
    "solver_info": "study",
    "solve_case": "study",
    "write_study": "study",
}


def __getattr__(name):
    if name in _SOLVER_NAMES:
        try:
            module = importlib.import_module(f"{__name__}.{_SOLVER_NAMES[name]}")
        except ModuleNotFoundError as e:
            if e.name not in ("pyscipopt", "casadi"):
                raise
            raise ModuleNotFoundError(
                f"jaxloco.planners.{name} needs {e.name}: pip install 'jaxloco[planner]'",
                name=e.name,
            ) from e
        value = getattr(module, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_SOLVER_NAMES))


__all__ = [
    "CASE_CONFIGS",
    "PLAN_SCHEMA",
    "PLAN_TOLERANCES",
    "PROFILES",
    "STRATEGIES",
    "SWING",
    "CasadiNLP",
    "ParametricSequenceNLP",
    "PlanningError",
    "Problem",
    "Region",
    "Scenario",
    "ScenarioError",
    "SequenceNLP",
    "VerificationError",
    "build",
    "candidate_sequences",
    "check_in_scip",
    "foothold_margin",
    "footholds_feasible",
    "footholds_global",
    "format_case_time",
    "format_report",
    "load_plan",
    "load_scenario",
    "make_plan",
    "parse_scenario",
    "plan",
    "save_plan",
    "solution_from_values",
    "solve_ipopt_baseline",
    "solve_mccormick",
    "solve_problem",
    "solve_case",
    "solve_sequences",
    "solver_info",
    "verify",
    "write_study",
]
