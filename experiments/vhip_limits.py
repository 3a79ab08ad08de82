"""How much of the VHIP region of attraction survives actuation and kinematic limits.

Thesis 4.7 leaves open what a maximum leg force and a maximum leg length do to the regions of
attraction of the orbital-energy controllers ("ground reaction forces and CoM heights may
become very large for high initial horizontal velocities ... More work is needed"). This
study answers it by sweep: a grid of initial states on the slice ``c_z = z_f, cd_z = 0`` of
Fig. 4-6 (``c_x`` in [-0.5, -0.05] m, ``cd_x`` in [0, 3] m/s), each rolled out (pure-JAX back
end of ``jaxloco.rollout``) under every combination of

* a maximum leg force ``F`` (units of ``m g``): the controller's ``u`` is saturated at
  ``u |c| <= F g`` (``vhip.closed_loop_control(max_leg_force=F)``);
* a maximum leg length ``L`` [m]: a rollout in which ``|c| > L`` counts as a failure,

for both controllers. All limit combinations run in one compiled program (the limits are
per-world traced parameters), chunked and double-buffered by the engine.

Reported: the fraction of the ideal region that is still balanced, relative to the closed
form ((4.5)&(4.7) or (4.25)) and relative to the limit-free simulation over the same horizon
(which differs from the closed form only where the horizon is too short for the very high
CoM arcs of large ``-cd_x / c_x``), plus maps of the surviving region.

Usage: python experiments/vhip_limits.py [--out FILE] [--quick] (default
``experiments/results/vhip_limits/<device>.json``)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxloco import results_path, rollout, run_info, sweeps, vhip
from jaxloco.files import write_json

Z_F, G = 1.0, vhip.G
FORCES = [np.inf, 10.0, 5.0, 3.0, 2.0, 1.5, 1.25]  # max leg force [m g]
LENGTHS = [np.inf, 2.0, 1.5, 1.3, 1.2]  # max leg length [m]
C_X = (-0.5, -0.05)
CD_X = (0.0, 3.0)


def _chunk_fn(duration: float):
    plant = sweeps.vhip_jax_plant()
    run = rollout.batched(
        plant, sweeps.vhip_switch_controller, sweeps.vhip_monitor(), duration, param_axes=0
    )

    def fn(clipped, x):
        # x: (B, 6) = state (4) + per-world (max_leg_force, max_leg_length); every
        # parameter is per world (param_axes=0)
        p = sweeps.VhipParams(
            z_f=jnp.full(x.shape[:1], Z_F, x.dtype),
            g=jnp.full(x.shape[:1], G, x.dtype),
            max_leg_force=x[:, 4],
            max_leg_length=x[:, 5],
            clipped=jnp.broadcast_to(clipped, x.shape[:1]),
        )
        out = run(p, x[:, :4]).outcomes
        return {k: out[k] for k in ("balanced", "peak_leg_force", "max_leg_length", "max_c_z")}

    return fn


def _columns(cx):
    return sorted({int(np.argmin(np.abs(cx - v))) for v in (-0.5, -0.3, -0.1)})


def _interval(cdx, balanced_col):
    """[min, max] of the balanced cd_x in one grid column (None if none)."""
    v = cdx[balanced_col]
    return [float(v.min()), float(v.max())] if v.size else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="result JSON (default: results_path)")
    ap.add_argument("--quick", action="store_true", help="coarser grid")
    ap.add_argument("--grid", type=int, default=None, help="points per axis (default 64)")
    ap.add_argument("--duration", type=float, default=5.0, help="horizon [s]")
    args = ap.parse_args(argv)
    n = args.grid or (24 if args.quick else 64)

    cx = np.linspace(*C_X, n)
    cdx = np.linspace(*CD_X, n)
    gx, gv = np.meshgrid(cx, cdx, indexing="ij")
    states = np.column_stack([gx.ravel(), np.full(n * n, Z_F), gv.ravel(), np.zeros(n * n)])
    combos = [(f, length) for f in FORCES for length in LENGTHS]
    x_all = np.concatenate(
        [np.column_stack([states, np.full(n * n, f), np.full(n * n, length)])
         for f, length in combos]
    ).astype(np.float32)  # fmt: skip
    total = len(x_all)

    fn = _chunk_fn(args.duration)
    t0 = time.perf_counter()
    results = {}
    for controller in ("clipped", "orbital_energy"):
        clipped = jnp.asarray(controller == "clipped")
        prog = rollout.compile_chunked(
            fn, clipped, 6, chunk_size=min(total, 1 << 15), cache_key=("vhip_limits", args.duration)
        )
        bal = np.zeros(total, bool)
        peak = np.zeros(total, np.float32)

        def on_chunk(k, start, out, bal=bal, peak=peak):
            bal[start : start + len(out["balanced"])] = out["balanced"]
            peak[start : start + len(out["balanced"])] = out["peak_leg_force"]

        rollout.run_chunked(
            prog, clipped, lambda s, c: x_all[s : s + c], total, on_chunk,
            desc=f"limits {controller}",
        )  # fmt: skip
        results[controller] = (bal.reshape(len(combos), n, n), peak.reshape(len(combos), n, n))
    wall = time.perf_counter() - t0

    rows = []
    summary = {}
    for controller, (bal, peak) in results.items():
        ideal = np.asarray(
            vhip.in_region_of_attraction(jnp.asarray(states), Z_F, G, controller == "clipped")
        ).reshape(n, n)
        free = bal[0]  # F = inf, L = inf
        table = np.zeros((len(FORCES), len(LENGTHS)))
        for i, (f, length) in enumerate(combos):
            b = bal[i]
            row = {
                "controller": controller,
                "max_leg_force_mg": None if np.isinf(f) else f,
                "max_leg_length_m": None if np.isinf(length) else length,
                "balanced_fraction_of_closed_form_region": float((b & ideal).sum() / ideal.sum()),
                "balanced_fraction_of_limit_free_simulation": float(
                    (b & free).sum() / max(free.sum(), 1)
                ),
                "balanced_outside_closed_form": int((b & ~ideal).sum()),
                "median_peak_leg_force_mg_of_balanced": float(np.median(peak[i][b]))
                if b.any()
                else None,
                # balanced cd_x interval [m/s] at a few c_x: the lower limit is the thesis's
                # (4.26)/(4.27); the limits add an upper one (4.7 Discussion)
                "cd_x_interval_at_c_x": {
                    f"{cx[j]:.2f}": _interval(cdx, b[j]) for j in _columns(cx)
                },
            }
            rows.append(row)
            table[FORCES.index(f), LENGTHS.index(length)] = row[
                "balanced_fraction_of_limit_free_simulation"
            ]
        summary[controller] = {
            "closed_form_states": int(ideal.sum()),
            "limit_free_balanced_states": int(free.sum()),
            "limit_free_vs_closed_form": float((free & ideal).sum() / ideal.sum()),
            "survival_table_rows_force_cols_length": table.tolist(),
        }

    out = Path(args.out or results_path("vhip_limits"))
    out.parent.mkdir(parents=True, exist_ok=True)
    png = out.with_suffix(".png")
    _plot(png, results, states, n, combos, summary)
    doc = {
        **run_info(),
        "study": "VHIP region of attraction under max leg force / max leg length (thesis 4.7)",
        "device_description": rollout.device_description(),
        "slice": {"c_z": Z_F, "cd_z": 0.0, "c_x": C_X, "cd_x": CD_X, "grid": [n, n]},
        "z_f": Z_F,
        "g": G,
        "horizon_s": args.duration,
        "max_leg_force_mg": [None if np.isinf(f) else f for f in FORCES],
        "max_leg_length_m": [None if np.isinf(x) else x for x in LENGTHS],
        "rollouts": 2 * total,
        "wall_s": wall,
        "summary": summary,
        "rows": rows,
        "plot": png.name,
    }
    write_json(out, doc)
    print(json.dumps(summary, indent=1))
    return 0


def _plot(path, results, states, n, combos, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), dpi=110)
    ext = (C_X[0], C_X[1], CD_X[0], CD_X[1])
    for r, (controller, (bal, _)) in enumerate(results.items()):
        ax = axes[r, 0]
        table = np.array(summary[controller]["survival_table_rows_force_cols_length"])
        im = ax.imshow(table, vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(LENGTHS)), ["inf" if np.isinf(x) else f"{x:g}" for x in LENGTHS])
        ax.set_yticks(range(len(FORCES)), ["inf" if np.isinf(x) else f"{x:g}" for x in FORCES])
        for i in range(table.shape[0]):
            for j in range(table.shape[1]):
                ax.text(j, i, f"{table[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="w" if table[i, j] < 0.6 else "k")  # fmt: skip
        ax.set_xlabel("max leg length [m]")
        ax.set_ylabel("max leg force [m g]")
        ax.set_title(f"{controller}: fraction of limit-free region kept", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
        ideal = np.asarray(
            vhip.in_region_of_attraction(jnp.asarray(states), Z_F, G, controller == "clipped")
        ).reshape(n, n)
        for c, (f, length) in enumerate([(3.0, np.inf), (np.inf, 1.3)]):
            ax = axes[r, 1 + c]
            i = combos.index((f, length))
            # 0: not balanceable, 1: in the closed form but not within the horizon,
            # 2: balanced without limits but not with them, 3: balanced with the limits
            img = np.where(bal[i], 3, np.where(bal[0], 2, np.where(ideal, 1, 0)))
            cmap = ListedColormap(["white", "lightgray", "tab:orange", "tab:green"])
            ax.imshow(img.T, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=-0.5,
                      vmax=3.5, interpolation="nearest")  # fmt: skip
            ax.contour(np.linspace(*C_X, n), np.linspace(*CD_X, n), ideal.T.astype(float),
                       levels=[0.5], colors="k", linewidths=1)  # fmt: skip
            lim = f"F <= {f:g} m g" if np.isfinite(f) else f"|c| <= {length:g} m"
            ax.set_title(f"{controller}, {lim}: green kept, orange lost", fontsize=9)
            ax.set_xlabel("c_x [m]")
            ax.set_ylabel("cd_x [m/s]")
    fig.suptitle("VHIP regions under actuation/kinematic limits (slice c_z = z_f, cd_z = 0); "
                 "black: closed-form boundary; gray: in it but not balanced within the horizon",
                 fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
