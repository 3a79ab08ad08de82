"""``jaxloco plan``: solve a scenario into a verified plan file (thesis chapter 5)."""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

from .api import VerificationError, plan
from .document import format_report, load_plan, save_plan, verify
from .minlp import PROFILES, PlanningError


def configure_parser(parser) -> None:
    parser.add_argument("--scenario", help="built-in scenario 1 or 2, or a scenario JSON file")
    parser.add_argument("--timing", choices=["variable", "fixed"], default="variable")
    parser.add_argument(
        "--dx",
        type=float,
        default=0.0,
        metavar="MM",
        help="displace the scenario's final region along x (mm), Table 5.4",
    )
    parser.add_argument(
        "--time-limit", type=float, default=None, metavar="S", help="solver time limit (CPU s)"
    )
    parser.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="thesis",
        help="SCIP settings profile (thesis 5.6 by default)",
    )
    parser.add_argument("--formulation", choices=["tight", "thesis"], default="tight")
    parser.add_argument(
        "--strategy",
        choices=["direct", "mccormick", "sequence"],
        default="sequence",
        help="contact-sequence search (default: Ipopt on fixed sequences, each plan checked "
        "by SCIP), SCIP on the MINLP (the thesis's method) or the McCormick warm start",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="SCIP permutation seed; with --strategy sequence, the tie order of sequences",
    )
    parser.add_argument(
        "--durations",
        type=str,
        default=None,
        help="comma-separated piece durations for --timing fixed",
    )
    parser.add_argument(
        "--durations-from",
        type=str,
        default=None,
        metavar="PLAN",
        help="take fixed-timing durations from an earlier plan file",
    )
    parser.add_argument("--out", type=str, default=None, help="plan JSON to write")
    parser.add_argument(
        "--check",
        type=str,
        default=None,
        metavar="PLAN",
        help="only verify an existing plan file and print the report",
    )
    parser.add_argument("--verbose", action="store_true", help="show the SCIP log")
    parser.set_defaults(func=run)


def _write_atomic(doc: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=".plan-", suffix=".json")
    os.close(fd)
    try:
        save_plan(doc, tmp)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def run(args) -> int:
    if args.check:
        report = verify(load_plan(args.check))
        print(format_report(report))
        return 0 if report["ok"] else 1
    if not args.scenario or not args.out:
        raise ValueError("--scenario and --out are required (or --check PLAN)")
    durations = None
    if args.durations_from:
        durations = [p["duration"] for p in load_plan(args.durations_from)["pieces"]]
    if args.durations:
        try:
            durations = [float(x) for x in args.durations.split(",")]
        except ValueError:
            raise ValueError(
                f"--durations must be comma-separated numbers: {args.durations!r}"
            ) from None
    if durations is not None and args.timing != "fixed":
        raise ValueError("--durations/--durations-from need --timing fixed")
    try:
        doc = plan(
            args.scenario,
            args.timing,
            durations=durations,
            dx_mm=args.dx,
            profile=args.profile,
            formulation=args.formulation,
            time_limit=args.time_limit,
            seed=args.seed,
            verbose=args.verbose,
            strategy=args.strategy,
        )
    except PlanningError as e:
        print(f"jaxloco plan: {e}; no plan written", file=sys.stderr)
        return 1
    except VerificationError as e:
        print(format_report(e.report), file=sys.stderr)
        print(f"jaxloco plan: VERIFICATION FAILED: {e}; no plan written", file=sys.stderr)
        return 3
    _write_atomic(doc, Path(args.out))
    s = doc["solver"]
    print(
        json.dumps(
            {
                "out": str(args.out),
                "status": s["status"],
                "time_to_first_feasible_s": s["time_s"],
                "first_feasible_heuristic": s["first_feasible_heuristic"],
                "durations": [p["duration"] for p in doc["pieces"]],
                "verified": doc["verification"]["ok"],
                "worst": doc["verification"]["worst"],
            },
            indent=1,
        )
    )
    return 0
