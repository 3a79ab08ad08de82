"""Thesis Table 5.4: variability of the time to first feasible point with Δx and SCIP seeds.

The final region (E2 in scenario 1, E4 in scenario 2) moves by Δx ∈ {-2, -1, 0, 1, 2} mm
along world x; each case runs with several SCIP permutation seeds. Writes
experiments/results/minlp_table_5_4.{json,md}.

    .venv/bin/python experiments/minlp_table_5_4.py --time-limit 400 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from minlp_common import fmt_time, machine, run_case, write  # noqa: E402

THESIS = {
    "1": {-2: 0.57, -1: 0.52, 0: 0.53, 1: 0.48, 2: 0.50},
    "2": {-2: 21.86, -1: None, 0: 21.83, 1: None, 2: None},
}


def _write(args, rows: list, quiet: bool = False) -> None:
    seeds_note = (
        "seeds permute the order of equally ranked contact sequences (none: lexicographic)"
        if args.config == "sequence"
        else "SCIP permutation seeds (randomization/permutationseed)"
    )
    md = [
        f"# Table 5.4: time to first feasible point vs Δx ({args.config}, {args.timing} timing)",
        "",
        f"Machine: {machine()['note']}. Time limit {args.time_limit:.0f} CPU s per solve; "
        f"{seeds_note}: {args.seeds}.",
        "",
        "| scenario | Δx (mm) | thesis (s) | here, per seed (s) | solved | median (s) |",
        "|---|---|---|---|---|---|",
    ]
    for scenario in args.scenarios:
        for dx in args.dx:
            rs = [r for r in rows if r["scenario"] == scenario and r["dx_mm"] == dx]
            if not rs:
                continue
            ok = [r["time_s"] for r in rs if r.get("found") and r.get("verified")]
            th = THESIS.get(scenario, {}).get(int(dx), "")
            th = "time limit (400)" if th is None else th
            med = f"{statistics.median(ok):.2f}" if ok else "-"
            md.append(
                f"| {scenario} | {dx:+.0f} | {th} | {'; '.join(fmt_time(r) for r in rs)} "
                f"| {len(ok)}/{len(rs)} | {med} |"
            )
    write(
        args.name,
        {
            "machine": machine(),
            "config": args.config,
            "time_limit_s": args.time_limit,
            "seeds": args.seeds,
            "seed_meaning": seeds_note,
            "complete": not quiet,
            "rows": rows,
        },
        "\n".join(md) + "\n",
        quiet=quiet,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-limit", type=float, default=400.0, help="CPU s per solve")
    ap.add_argument("--scenarios", nargs="+", default=["1", "2"])
    ap.add_argument("--dx", nargs="+", type=float, default=[-2, -1, 0, 1, 2])
    ap.add_argument(
        "--seeds",
        nargs="+",
        type=lambda x: None if x.lower() == "none" else int(x),
        default=[0, 1, 2],
        help="integers, or 'none' (no permutation / the deterministic order)",
    )
    ap.add_argument("--config", default="scip-thesis")
    ap.add_argument("--timing", default="variable")
    ap.add_argument("--name", default="minlp_table_5_4")
    args = ap.parse_args(argv)
    rows = []
    for scenario in args.scenarios:
        for dx in args.dx:
            for seed in args.seeds:
                rec = run_case(
                    scenario, args.timing, args.config, args.time_limit, dx_mm=dx, seed=seed
                )
                rows.append(rec)
                print(scenario, dx, seed, fmt_time(rec), flush=True)
                _write(args, rows, quiet=True)  # partial results survive an interrupted run
    _write(args, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
