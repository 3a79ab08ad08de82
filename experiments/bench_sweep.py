"""Benchmark: capturability-sweep throughput of the rollout engine, pure-JAX and MJX back ends.

Measures rollouts/s and simulated steps/s of VHIP region-of-attraction rollouts (clipped
controller (4.22), float32) through the engine of ``jaxloco.rollout`` (compiled chunk
program, sharded over all local devices, double-buffered), versus batch size, and the
end-to-end time of a complete sweep (``jaxloco.sweeps.sweep_vhip``: sampling, rollouts,
classification against (4.5)/(4.7), Parquet output), without the plot.

* pure JAX: Sundman-rescaled RK4 of ``jaxloco.vhip`` (fictitious step 0.01; ~484 steps per
  3 s rollout), 3 s horizon.
* MJX: ``models/vhip.xml``, RK4 at 1 ms, u held per step. Its steps/s do not depend on the
  horizon, so it runs a shorter horizon (``--mjx-duration``, default 0.3 s = 300 steps) and
  reports rollouts/s for the 3 s horizon as steps/s / 3000.

Targets (one H100): pure-JAX >= 1e6 rollouts/s; MJX >= 5e7 steps/s; a complete
1e7-rollout pure-JAX sweep in < 10 s.

Usage: python experiments/bench_sweep.py [--out FILE] [--quick] (default
``experiments/results/bench_sweep/<device>.json``; ``--agreement-out`` likewise
``bench_sweep_agreement/<device>.json``)
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import jax

from jaxloco import results_path, rollout, run_info, sweeps
from jaxloco.files import write_json

DURATION = 3.0
TARGETS = {
    "jax_rollouts_per_s": 1e6,
    "mjx_steps_per_s": 5e7,
    "sweep_1e7_wall_s": 10.0,
}


def _batches(backend: str, quick: bool) -> tuple[list[int], list[int], int]:
    """(jax batches, mjx batches, end-to-end sweep size) for the platform."""
    if backend == "cpu":
        if quick:
            return [1_000, 10_000], [64], 20_000
        return [1_000, 10_000, 100_000], [100, 1_000], 100_000
    if quick:
        return [10_000, 1_000_000], [10_000, 100_000], 1_000_000
    return (
        [1_000, 10_000, 100_000, 1_000_000, 10_000_000],
        [10_000, 100_000, 1_000_000],
        10_000_000,
    )


def _throughput(backend: str, n: int, duration: float, repeats: int) -> dict:
    """Rollouts/s of ``n`` worlds through compile_chunked + run_chunked (outcomes to host)."""
    box = sweeps.parse_box(None, sweeps.VHIP_STATE, sweeps.DEFAULT_VHIP_BOX, {"z_f": 1.0})
    dt = sweeps.JAX_DT if backend == "jax" else sweeps.MJX_TIMESTEP
    fn = sweeps.vhip_chunk_fn(
        backend, dt, None if backend == "jax" else 1, duration, box.free, 0.01
    )
    params = sweeps.vhip_params()
    mesh = rollout.local_mesh()
    t0 = time.perf_counter()
    # chunk size measured from device memory, equal chunks of the n worlds
    prog = rollout.compile_chunked(fn, params, 4, max_chunk_size=n, mesh=mesh)
    compile_s = time.perf_counter() - t0
    sampler = sweeps.make_sampler("uniform", box, n, seed=0)
    x_all = None
    if n <= prog.chunk_size:
        x_all = sampler.sample(0, n)  # pre-sampled: time the rollouts only

    def sample(start, count):
        return x_all[start : start + count] if x_all is not None else sampler.sample(start, count)

    balanced = [0]

    def on_chunk(k, start, out):
        balanced[0] += int(out["balanced"].sum())

    times = []
    for _ in range(repeats + 1):  # the first run warms up
        balanced[0] = 0
        t0 = time.perf_counter()
        rollout.run_chunked(prog, params, sample, n, on_chunk, progress=False)
        times.append(time.perf_counter() - t0)
    wall = float(min(times[1:]))
    steps = fn.steps_per_rollout
    row = {
        "batch": n,
        "chunk_size": prog.chunk_size,
        "compile_s": compile_s,
        "wall_s": wall,
        "rollouts_per_s": n / wall,
        "steps_per_rollout": steps,
        "steps_per_s": n * steps / wall,
        "balanced_fraction": balanced[0] / n,
        "program_bytes_per_device": prog.bytes_per_chunk,
    }
    if backend == "mjx":
        row["horizon_s"] = duration
        row["rollouts_per_s_3s_horizon"] = row["steps_per_s"] / round(DURATION / dt)
    return row


def _end_to_end(n: int, tmp: Path) -> dict:
    """Wall time of complete sweeps (no plot): first run (compiles the chunk program) and
    second run (reuses it)."""
    runs = []
    rollout.clear_programs()  # the first run compiles (unless the persistent cache hits)
    for i in range(2):
        out = tmp / f"e2e_{i}"
        t0 = time.perf_counter()
        s = sweeps.sweep_vhip(out, backend="jax", samples=n, progress=False, plot=False)
        wall = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in (out / "outcomes.parquet").glob("*.parquet"))
        runs.append(
            {
                "wall_s": wall,
                "compile_s": s["compile_time_s"],
                "rollout_and_io_s": s["rollout_time_s"],
                "rollouts_per_s_end_to_end": n / wall,
                "agreement": s["agreement"],
                "near_boundary_count": s["near_boundary_count"],
                "chunk_size": s["chunk_size"],
                "chunks": s["chunks"],
                "parquet_bytes": size,
            }
        )
        shutil.rmtree(out, ignore_errors=True)
    return {"samples": n, "first_run": runs[0], "second_run": runs[1]}


def agreement_table(out: Path, n_jax: int, n_mjx: int, n_lip_mjx: int) -> dict:
    """Off-boundary agreement of every sweep kind (VHIP both controllers, LIP N = 0..3) on
    both back ends, from complete sweeps (``jaxloco sweep`` with default boxes)."""

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for backend, n in (("jax", n_jax), ("mjx", n_mjx)):
            for controller in ("clipped", "orbital_energy"):
                s = sweeps.sweep_vhip(tmp / f"v_{backend}_{controller}", backend=backend,
                                      controller=controller, samples=n, sampler="sobol",
                                      progress=False, plot=False)  # fmt: skip
                rows.append({"model": "vhip", "controller": controller, **_brief(s)})
        for backend, n in (("jax", n_jax), ("mjx", n_lip_mjx)):
            for steps in range(4):
                s = sweeps.sweep_lip(tmp / f"l_{backend}_{steps}", steps=steps, backend=backend,
                              samples=n, sampler="sobol", progress=False, plot=False)  # fmt: skip
                rows.append({"model": "lip", "steps": steps, **_brief(s)})
    doc = {**run_info(), "device_description": rollout.device_description(), "rows": rows}
    write_json(out, doc)
    for r in rows:
        print(json.dumps(r))
    return doc


def _brief(s: dict) -> dict:
    keys = ("backend", "samples", "agreement", "near_boundary_count", "agreement_margin",
            "near_boundary_agreement", "wall_time_s", "rollouts_per_s")  # fmt: skip
    c = s["config"]
    return {**{k: s[k] for k in keys}, "dt": c["dt"], "substeps": c["substeps"],
            "off_boundary_samples": s["counts"]["off_boundary_samples"],
            "off_boundary_mismatches": s["counts"]["off_boundary_samples"]
            - s["counts"]["off_boundary_matches"]}  # fmt: skip


def _plot(path: Path, rows: dict, device: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=120)
    for backend, marker in (("jax", "o"), ("mjx", "s")):
        r = [x for x in rows[backend] if "steps_per_s" in x]
        if r:
            ax.loglog([x["batch"] for x in r], [x["steps_per_s"] for x in r], marker=marker,
                      label=f"{backend}: simulated steps/s")  # fmt: skip
    r = [x for x in rows["jax"] if "rollouts_per_s" in x]
    if r:
        ax.loglog([x["batch"] for x in r], [x["rollouts_per_s"] for x in r], "o--",
                  label="jax: rollouts/s (3 s horizon)")  # fmt: skip
    ax.axhline(TARGETS["mjx_steps_per_s"], color="tab:orange", ls=":", lw=1,
               label="MJX target 5e7 steps/s")  # fmt: skip
    ax.axhline(TARGETS["jax_rollouts_per_s"], color="tab:blue", ls=":", lw=1,
               label="JAX target 1e6 rollouts/s")  # fmt: skip
    ax.set_xlabel("batch (worlds)")
    ax.set_ylabel("throughput [1/s]")
    ax.set_title(f"VHIP sweep throughput ({device})", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="result JSON (default: results_path)")
    p.add_argument("--quick", action="store_true", help="fewer, smaller batches")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--mjx-duration", type=float, default=0.3, help="MJX horizon [s]")
    p.add_argument("--jax-batches", type=int, nargs="*", default=None)
    p.add_argument("--mjx-batches", type=int, nargs="*", default=None)
    p.add_argument("--e2e-samples", type=int, default=None, help="0 skips the full sweep")
    p.add_argument(
        "--agreement-out",
        nargs="?",
        const="",
        default=None,
        help="instead: write the agreement table of all sweep kinds to this JSON "
        "(no value: results_path)",
    )
    p.add_argument(
        "--agreement-samples",
        type=int,
        nargs=3,
        default=(100_000, 2_000, 1_000),
        metavar=("JAX", "MJX_VHIP", "MJX_LIP"),
    )
    args = p.parse_args(argv)
    if args.agreement_out is not None:
        out = Path(args.agreement_out or results_path("bench_sweep_agreement"))
        agreement_table(out, *args.agreement_samples)
        return 0

    backend = jax.default_backend()
    jax_b, mjx_b, e2e_n = _batches(backend, args.quick)
    jax_b = jax_b if args.jax_batches is None else args.jax_batches
    mjx_b = mjx_b if args.mjx_batches is None else args.mjx_batches
    e2e_n = e2e_n if args.e2e_samples is None else args.e2e_samples
    mesh = rollout.local_mesh()
    device = rollout.device_description(mesh)
    rows: dict[str, list] = {"jax": [], "mjx": []}
    t_all = time.perf_counter()
    for name, batches, duration in (("jax", jax_b, DURATION), ("mjx", mjx_b, args.mjx_duration)):
        for n in batches:
            try:
                row = _throughput(name, n, duration, args.repeats)
            except Exception as e:  # noqa: BLE001  (e.g. out of memory: record and go on)
                row = {"batch": n, "error": f"{type(e).__name__}: {e}"[:500]}
            rows[name].append(row)
            print(name, json.dumps(row))
    e2e = None
    if e2e_n:
        with tempfile.TemporaryDirectory() as tmp:
            e2e = _end_to_end(e2e_n, Path(tmp))
        print("end-to-end", json.dumps(e2e))

    def best(name, key):
        vals = [r[key] for r in rows[name] if key in r]
        return max(vals) if vals else None

    summary = {
        "jax_best_rollouts_per_s": best("jax", "rollouts_per_s"),
        "jax_best_steps_per_s": best("jax", "steps_per_s"),
        "mjx_best_steps_per_s": best("mjx", "steps_per_s"),
        "mjx_best_rollouts_per_s_3s_horizon": best("mjx", "rollouts_per_s_3s_horizon"),
    }
    if e2e is not None:
        summary["sweep_wall_s_second_run"] = e2e["second_run"]["wall_s"]
        summary["sweep_samples"] = e2e["samples"]
    met = {
        "jax_rollouts_per_s": (summary["jax_best_rollouts_per_s"] or 0)
        >= TARGETS["jax_rollouts_per_s"],
        "mjx_steps_per_s": (summary["mjx_best_steps_per_s"] or 0) >= TARGETS["mjx_steps_per_s"],
    }
    if e2e is not None and e2e["samples"] >= 10_000_000:
        met["sweep_1e7_wall_s"] = e2e["second_run"]["wall_s"] < TARGETS["sweep_1e7_wall_s"]
    out = Path(args.out or results_path("bench_sweep"))
    out.parent.mkdir(parents=True, exist_ok=True)
    png = out.with_suffix(".png")
    result = {
        **run_info(),
        "benchmark": "VHIP capturability-sweep throughput (jaxloco.rollout engine), float32",
        "device_description": device,
        "quick": args.quick,
        "controller": "clipped (4.22)",
        "horizon_s": DURATION,
        "jax_dt_fictitious_s": sweeps.JAX_DT,
        "mjx_timestep_s": sweeps.MJX_TIMESTEP,
        "mjx_horizon_s": args.mjx_duration,
        "rows": rows,
        "end_to_end": e2e,
        "summary": summary,
        "targets": TARGETS,
        "targets_met_here": met,
        "total_s": time.perf_counter() - t_all,
        "plot": png.name,
    }
    write_json(out, result)
    _plot(png, rows, device)
    print(json.dumps({"summary": summary, "targets_met_here": met}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
