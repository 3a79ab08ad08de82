"""Thesis Fig. 5-7: CoM trajectory and footholds of a plan, drawn from the plan file.

Writes experiments/results/minlp_fig_5_7/<scenario>.png (``scenario2.png`` for a plan of
``scenario_2``) unless ``--out`` is given.

    .venv/bin/python experiments/minlp_fig_5_7.py \
        --plan experiments/results/minlp_plans/scenario2_variable_sequence.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from jaxloco.planners import load_plan, verify  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

import jaxloco  # noqa: E402
from jaxloco import bezier  # noqa: E402


def plot(plan: dict, out: str, title: str | None = None) -> None:
    dt = np.array([p["duration"] for p in plan["pieces"]])
    com = bezier.PiecewiseBezier(dt, np.array([p["com"] for p in plan["pieces"]]))
    t = np.linspace(0, float(com.total_duration()), 400)
    c = com.evaluate(t)
    fig = plt.figure(figsize=(9, 7))
    ax = fig.add_subplot(111, projection="3d")
    for r in plan["regions"]:
        v = np.array(r["vertices"])
        ax.add_collection3d(Poly3DCollection([v], alpha=0.35, facecolor="0.5", edgecolor="k"))
        ax.text(*v.mean(axis=0), r["name"], fontsize=9)
    sc = ax.scatter(c[:, 0], c[:, 1], c[:, 2], c=t, cmap="viridis", s=4)
    brk = com.evaluate(com.breakpoints())
    ax.scatter(brk[:, 0], brk[:, 1], brk[:, 2], color="k", s=12, label="piece breaks")
    markers = {0: ("tab:blue", "o"), 1: ("tab:red", "s")}
    names = list(plan["pieces"][0]["contacts"])
    for j, name in enumerate(names):
        color, mk = markers.get(j, ("tab:green", "^"))
        pts = []
        for p in plan["pieces"]:
            ct = p["contacts"][name]
            if ct["region"] is not None and (not pts or not np.allclose(pts[-1], ct["position"])):
                pts.append(ct["position"])
        pts = np.array(pts)
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], color=color, marker=mk, s=40, label=name)
        for k, q in enumerate(pts):
            ax.text(q[0], q[1], q[2] + 0.03, str(k), color=color, fontsize=8)
    fig.colorbar(sc, ax=ax, shrink=0.6, label="t (s)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_box_aspect((np.ptp(c[:, 0]) + 0.6, np.ptp(c[:, 1]) + 0.6, 1.2))
    s = plan["solver"]
    scen = plan.get("scenario", {}).get("name", "")
    ax.set_title(
        title
        or f"{scen}: CoM trajectory and footholds\n{s['name']}, "
        f"{s.get('first_feasible_heuristic')}: first feasible {s['time_s']:.2f} CPU s, "
        f"T = {float(com.total_duration()):.2f} s",
        fontsize=10,
    )
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", required=True)
    ap.add_argument("--out", default=None, help="PNG to write (default: by the plan's scenario)")
    args = ap.parse_args(argv)
    plan = load_plan(args.plan)
    if args.out is None:
        name = str(plan.get("scenario", {}).get("name", "plan")).replace("_", "")
        args.out = jaxloco.results_path("minlp_fig_5_7", name).with_suffix(".png")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    report = verify(plan)
    if not report["ok"]:
        print(f"warning: plan fails verification: {report['worst']}", file=sys.stderr)
    plot(plan, args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
