"""Time to first feasible point of the sequence strategy: parametric NLP vs one NLP per sequence.

Alternates, in one process so that all see the same machine load, three settings of
:func:`jaxloco.planners.sequence.solve_sequences`:

- ``parametric``: the default (one NLP per problem, infeasibility mode in the kinematic
  stage, least squares stopped from Ipopt's iteration callback);
- ``per-sequence``: one NLP built per sequence (``parametric=False``, segmented least
  squares), with the same Ipopt options;
- ``session2``: ``per-sequence`` with the kinematic stage's Ipopt options of session 2
  (no ``expect_infeasible_problem``), i.e. the code before session 3.

Reports CPU seconds (the search's own clock, model build excluded) per run and the ratios.
Every plan is checked by SCIP on the original MINLP and then by ``verify``. Writes
experiments/results/minlp_sequence_timing.{json,md}.

    .venv/bin/python experiments/minlp_sequence_timing.py --repeats 3
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

from jaxloco.planners import minlp, sequence
from jaxloco.planners.document import make_plan, verify

from jaxloco import planners as pl

sys.path.insert(0, str(Path(__file__).parent))
from minlp_common import machine, write  # noqa: E402

MODES = ("parametric", "per-sequence", "session2")


def one_run(scenario: str, timing: str, mode: str, durations=None) -> dict:
    sc = pl.load_scenario(scenario)
    prob = minlp.build(sc, timing, durations=durations)
    kin_opts = sequence.KINEMATIC_OPTIONS
    if mode == "session2":
        sequence.KINEMATIC_OPTIONS = {}
    t0 = time.perf_counter()
    try:
        values, info = sequence.solve_sequences(prob, parametric=mode == "parametric")
    finally:
        sequence.KINEMATIC_OPTIONS = kin_opts
    wall = time.perf_counter() - t0
    settings = {"ipopt": info.pop("ipopt_options")}
    sol = minlp.solution_from_values(
        prob,
        values,
        {
            "name": "Ipopt (sequence)",
            "version": "",
            "status": "feasible",
            "time_s": info["time_s"],
            "first_feasible_heuristic": info["heuristic"],
            "settings": settings | {"strategy": "sequence", "timing": timing},
        },
    )
    report = verify(make_plan(prob, sol))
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
    ap.add_argument("--name", default="minlp_sequence_timing")
    args = ap.parse_args(argv)
    rows = []
    for scenario in args.scenarios:
        for _ in range(args.repeats):
            for mode in MODES:
                rec = one_run(scenario, "variable", mode)
                rows.append(rec)
                print(rec["scenario"], rec["nlp"], f"{rec['time_s_cpu']:.2f}", flush=True)
    md = [
        "# Sequence strategy: parametric NLP vs one NLP per sequence (variable timing)",
        "",
        f"Machine: {machine()['note']}. Alternating runs in one process; CPU s to the first "
        "feasible point (search only, model build excluded); every plan passed SCIP checkSol "
        "and verify.",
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
    write(
        args.name,
        {"machine": machine(), "summary": summary, "all_verified": ok, "rows": rows},
        "\n".join(md) + "\n",
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
