"""Benchmark: rollouts/s of ``vhip.simulate`` (3 s horizon) versus a fixed-step RK4 baseline.

The baseline is the plain kernel: the clipped controller (4.22) integrated by RK4 at a fixed
1 ms step in ``lax.scan`` (float32). It is fast but diverges for some states inside the
region of attraction; the JSON reports both speed and accuracy (agreement with the
closed-form region on the same states) for both.

Usage: python experiments/bench_vhip.py [--out PATH] [--quick] [--batches 1000,10000]
[--unroll U] [--accuracy-samples N]; the result goes to ``experiments/results/bench_vhip/
<device>.json`` (+ ``.png``) by default.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco import integrators, results_path, run_info, vhip
from jaxloco.studies import vhip_roa

Z_F, G, DURATION = 1.0, vhip.G, 3.0


@functools.partial(jax.jit, static_argnames="n_steps")
def baseline_rk4(x0, n_steps=3000):
    """Fixed-step RK4, 1 ms, clipped controller; 3 s = 3000 steps."""

    def f(y):
        return vhip.dynamics(y, vhip.clipped_control(y, Z_F, G), G)

    xf = integrators.rk4(f, x0, 1e-3, n_steps, unroll=4)
    return vhip.is_balanced(xf, Z_F) & jnp.all(jnp.isfinite(xf), axis=-1)


def _ours(x0, dt, unroll=1):
    r = vhip.simulate(x0, Z_F, G, controller="clipped", dt=dt, duration=DURATION, unroll=unroll)
    return r.balanced


def _time(fn, x, repeats):
    jax.block_until_ready(fn(x))  # compile + warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="result JSON (default: results_path)")
    p.add_argument("--quick", action="store_true", help="small batches only")
    p.add_argument("--batches", default=None, help="comma-separated batch sizes")
    p.add_argument("--unroll", type=int, default=1, help="scan unroll of vhip.simulate")
    p.add_argument("--accuracy-samples", type=int, default=20_000)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)

    backend = jax.default_backend()
    device = jax.devices()[0]
    if args.batches:
        batches = [int(b) for b in args.batches.split(",")]
    elif args.quick:
        batches = [1_000, 10_000]
    elif backend == "cpu":
        batches = [1_000, 10_000, 100_000]
    else:
        batches = [1_000, 10_000, 100_000, 1_000_000, 4_000_000]
    rows = []
    dt = 0.01
    for n in batches:
        x = jnp.asarray(vhip_roa.sample_box(n, seed=0, z_f=Z_F, g=G), jnp.float32)
        t_ours = _time(lambda y: _ours(y, dt, args.unroll), x, args.repeats)
        t_base = _time(baseline_rk4, x, args.repeats)
        row = {
            "batch": n,
            "ours_s": t_ours,
            "ours_rollouts_per_s": n / t_ours,
            "baseline_s": t_base,
            "baseline_rollouts_per_s": n / t_base,
            "speed_ratio_ours_over_baseline": t_base / t_ours,
            "ours_steps": vhip.default_max_steps(DURATION, dt),
            "baseline_steps": 3000,
        }
        rows.append(row)
        print(json.dumps(row))
    # Accuracy on the same states (closed form (4.7) with (4.5) as the reference).
    n_acc = args.accuracy_samples
    x = jnp.asarray(vhip_roa.sample_box(n_acc, seed=1, z_f=Z_F, g=G), jnp.float32)
    closed = np.asarray(vhip.in_region_of_attraction(x, Z_F, G, clipped=True))
    near = vhip_roa.near_boundary(np.asarray(x), Z_F, G, True)
    ours8 = np.asarray(vhip.simulate(x, Z_F, G, duration=8.0, dt=dt).balanced)
    r3 = vhip.simulate(x, Z_F, G, duration=DURATION, dt=dt)
    ours3 = np.asarray(r3.balanced)
    failed3 = np.asarray(r3.fell | r3.pulled)
    base = np.asarray(baseline_rk4(x))
    base8 = np.asarray(baseline_rk4(x, n_steps=8000))

    def agree(b):
        return float((b == closed)[~near].mean())

    accuracy = {
        "samples": n_acc,
        "off_boundary": int((~near).sum()),
        "agreement_ours_8s": agree(ours8),
        "agreement_ours_3s": agree(ours3),
        "in_region_undecided_ours_3s": int((closed & np.asarray(r3.undecided) & ~near).sum()),
        "in_region_failed_ours_3s": int((closed & failed3 & ~near).sum()),
        "agreement_baseline_3s": agree(base),
        "agreement_baseline_8s": agree(base8),
        "in_region_but_baseline_8s_fails": int((closed & ~base8 & ~near).sum()),
        "in_region_but_ours_8s_fails": int((closed & ~ours8 & ~near).sum()),
        "note": (
            "3 s is too short for states whose cubic height trajectory climbs metres high "
            "(vhip.simulate reports them undecided; they balance later, see the 8 s "
            "agreements). In this box the fixed 1 ms RK4 baseline fails off the boundary only "
            "by that horizon effect; its divergence near the foot shows on rarer states "
            "(tests/test_vhip.py)."
        ),
    }
    out = {
        **run_info(),
        "benchmark": "vhip.simulate rollouts/s, 3 s horizon, clipped controller, float32",
        "dt_rescaled_s": dt,
        "unroll": args.unroll,
        "rows": rows,
        "accuracy": accuracy,
    }
    path = Path(args.out) if args.out else results_path("bench_vhip")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        b = [r["batch"] for r in rows]
        ax.loglog(b, [r["ours_rollouts_per_s"] for r in rows], "o-", label="vhip.simulate")
        ax.loglog(b, [r["baseline_rollouts_per_s"] for r in rows], "s--", label="fixed RK4 1 ms")
        ax.set_xlabel("batch")
        ax.set_ylabel("rollouts/s (3 s horizon)")
        ax.set_title(f"VHIP rollouts, {getattr(device, 'device_kind', backend)}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(path.with_suffix(".png"), dpi=110)
    except Exception as e:  # plotting is optional on bare GPU images
        print("plot skipped:", e)
    print(json.dumps(accuracy, indent=2))
    print("wrote", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
