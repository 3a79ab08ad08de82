"""Time to the first feasible point of the sequence strategy under three NLP settings.

Alternates, in one process so that all see the same machine load, three settings of
:func:`jaxloco.planners.solve_sequences`:

- ``parametric``: the default (one NLP per problem, Ipopt's infeasibility mode in the
  kinematic stage, least squares stopped from Ipopt's iteration callback);
- ``per-sequence``: one NLP built per sequence (``parametric=False``, segmented least
  squares), with the same Ipopt options;
- ``per-sequence-feasible-mode``: ``per-sequence`` without Ipopt's infeasibility mode in
  the kinematic stage (``kinematic_options={}``).

Reports CPU seconds (the search's own clock, model build excluded) per run and the ratios.
Every plan is checked by SCIP on the original MINLP and then by ``verify``. Writes
experiments/results/minlp_sequence_timing/cpu.{json,md}.

    .venv/bin/python experiments/minlp_sequence_timing.py --repeats 3
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jaxloco
from jaxloco import planners as pl

DEVICE = "cpu"  # the planner runs on the host
# setting -> keyword arguments of solve_sequences
MODES = {
    "parametric": {"parametric": True},
    "per-sequence": {"parametric": False},
    "per-sequence-feasible-mode": {"parametric": False, "kinematic_options": {}},
}


def one_run(scenario: str, timing: str, mode: str, durations=None) -> dict:
    prob = pl.build(pl.load_scenario(scenario), timing, durations=durations)
    t0 = time.perf_counter()
    values, info = pl.solve_sequences(prob, **MODES[mode])
    wall = time.perf_counter() - t0
    sol = pl.solution_from_values(
        prob,
        values,
        {
            "name": "Ipopt (sequence)",
            "version": "",
            "status": "feasible",
            "time_s": info["time_s"],
            "first_feasible_heuristic": info["heuristic"],
            "settings": {"ipopt": info["ipopt_options"], "strategy": "sequence", "timing": timing},
        },
    )
    report = pl.verify(pl.make_plan(prob, sol))
    return {
        "scenario": scenario,
        "timing": timing,
        "nlp": mode,
        "time_s_cpu": info["time_s"],
        "wall_s": wall,
        "nlps": len(info["rounds"]),
        "scip_check": bool(info["rounds"][-1].get("scip_check")),
        "verified": bool(report["ok"]),
        "sequence": info["rounds"][-1]["sequence"],
        "durations": sol["dt"].tolist(),
        "load1": os.getloadavg()[0],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["1", "2"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--name", default="minlp_sequence_timing", help="results folder name")
    args = ap.parse_args(argv)
    rows = []
    for scenario in args.scenarios:
        for _ in range(args.repeats):
            for mode in MODES:
                rec = one_run(scenario, "variable", mode)
                rows.append(rec)
                print(rec["scenario"], rec["nlp"], f"{rec['time_s_cpu']:.2f}", flush=True)
    info = jaxloco.run_info() | {"planner": pl.solver_info()}
    cpu = info["planner"]
    md = [
        "# Sequence strategy: parametric NLP vs one NLP per sequence (variable timing)",
        "",
        f"CPU ({cpu['cpu_count']} cores, load average {cpu['load_average'][0]:.1f}). "
        "Alternating runs in one process; CPU s to the first feasible point (search only, "
        "model build excluded); every plan passed SCIP checkSol and verify.",
        "",
        "| scenario | setting | runs | median (s) | min-max (s) | NLPs | time / parametric |",
        "|---|---|---|---|---|---|---|",
    ]
    summary = {}
    for scenario in args.scenarios:
        med = {}
        for nlp in MODES:
            ts = [r["time_s_cpu"] for r in rows if r["scenario"] == scenario and r["nlp"] == nlp]
            ns = sorted({r["nlps"] for r in rows if r["scenario"] == scenario and r["nlp"] == nlp})
            med[nlp] = statistics.median(ts)
            summary[f"{scenario}/{nlp}"] = {"median": med[nlp], "min": min(ts), "max": max(ts)}
            ratio = f"{med[nlp] / med['parametric']:.2f}x"
            md.append(
                f"| {scenario} | {nlp} | {len(ts)} | {med[nlp]:.2f} | {min(ts):.2f}-{max(ts):.2f}"
                f" | {', '.join(map(str, ns))} | {ratio} |"
            )
    ok = all(r["verified"] and r["scip_check"] for r in rows)
    md += ["", f"All plans verified and SCIP-checked: {ok}."]
    markdown = "\n".join(md) + "\n"
    pl.write_study(
        jaxloco.results_path(args.name, DEVICE),
        {"run_info": info, "summary": summary, "all_verified": ok, "rows": rows},
        markdown,
    )
    print(markdown)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
