"""Benchmark of jaxloco.qp on whole-body-control-sized QPs (issue 5).

Problems: the real momentum controller's QPs for Atlas
(``jaxloco._qp_problems.atlas_wbc_problems``: 36 joint accelerations + 32 contact
weights, 6 centroidal-dynamics equalities, 0 ≤ ρ ≤ ρ_max, at perturbed standing states and
one 2 ms tick later), and random Atlas-like WBC QPs (``wbc_problem``: + 6 hard-task
equalities, 4 inequalities, weights 10 / 1 / 1e-3).

Measured on the current JAX backend, same problems, device and dtype:
* real WBC QPs: converged fraction and iterations, cold and warm (previous tick), for
  the while-loop solver and the fixed-iteration mode, objective vs Clarabel;
* solves/s versus batch size for jaxloco (cold, warm, warm in fixed-iteration mode) and
  qpax 0.1.4 (batched JAX interior point);
* single-solve latency (batch 1, median and p99), cold and warm, through ``qp.solve``
  (Python checks + jit dispatch) and as a pre-compiled executable (dispatch excluded);
* serial CPU references: OSQP (setup+solve, and solve-only after an update with warm
  start) and Clarabel, when importable.

Usage::

    .venv/bin/python experiments/bench_qp.py --out experiments/results/bench_qp.json [--quick]

On GPU the batch sweep goes up to 65536 (``--max-batch``), in well under 3 minutes.
"""

from __future__ import annotations

import os

# Single-threaded LAPACK/BLAS (jaxlib's CPU Cholesky/triangular solves call scipy's
# OpenBLAS): its thread pool otherwise stalls for milliseconds on a shared machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _pin_one_core():
    """Pin to one core (optional; on an oversubscribed machine it can starve the run)."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return cpus[-1]
    except (AttributeError, OSError):
        return None


def _timeit(fn, min_time=0.2, min_reps=3, max_reps=200):
    """Median wall time of ``fn()`` (blocking) over repetitions."""
    import jax

    ts = []
    t_start = time.perf_counter()
    while len(ts) < min_reps or (time.perf_counter() - t_start < min_time and len(ts) < max_reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), ts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="experiments/results/bench_qp.json")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--max-batch", type=int, default=None)
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--max-iter", type=int, default=300)
    ap.add_argument("--fixed-iters", type=int, default=30, help="fixed-iteration mode steps")
    ap.add_argument("--real", type=int, default=None, help="number of real Atlas WBC QPs")
    ap.add_argument("--no-real", action="store_true", help="random WBC-like QPs only")
    ap.add_argument("--pin", action="store_true", help="pin the process to one CPU core")
    args = ap.parse_args(argv)

    import jax

    backend = jax.default_backend()
    pinned = None
    if backend == "cpu" and args.pin:
        pinned = _pin_one_core()
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxloco import qp
    from jaxloco._qp_problems import QPData, atlas_wbc_problems, perturb, wbc_problem

    dt = jnp.float64 if args.dtype == "float64" else jnp.float32
    gpu = backend != "cpu"
    if args.max_batch is None:
        args.max_batch = (65536 if args.quick else 262144) if gpu else (256 if args.quick else 1024)
    sweep = [1, 1024, 16384, 65536, 262144] if gpu else [1, 4, 16, 64, 256, 1024]
    batches = [b for b in sweep if b <= args.max_batch]
    if args.quick:
        batches = [b for b in batches if b in (1, 16, 256, 16384, 65536)]

    # ---- problems: real Atlas WBC QPs (now, next tick) and random WBC-like ones
    t = time.perf_counter()
    n_real = 0 if args.no_real else (args.real or (1024 if gpu else 64))
    real = None
    if n_real:
        now, nxt_r = atlas_wbc_problems(n_real, seed=0)
        split = lambda d: [QPData(*[a[i] for a in d]) for i in range(n_real)]
        real = (split(now), split(nxt_r))
    real_build_s = time.perf_counter() - t
    rng = np.random.default_rng(0)
    synth0 = [wbc_problem(rng, n_eq_extra=6) for _ in range(64)]
    synth1 = [perturb(rng, d, 1e-3) for d in synth0]
    # The batch sweep runs on the real QPs when they were built.
    base, nxt = real if real is not None else (synth0, synth1)
    n_prob = len(base)
    n, me, mi = base[0].q.size, base[0].A.shape[0], base[0].G.shape[0]

    def stack(probs, B):
        idx = np.arange(B) % len(probs)
        return [
            jnp.asarray(np.stack([getattr(probs[i], f) for i in idx]), dt) for f in base[0]._fields
        ]

    opts = dict(tol=args.tol, max_iter=args.max_iter, polish=False)
    solve = functools.partial(qp.solve, **opts)
    fixed_opts = dict(
        tol=args.tol, max_iter=args.fixed_iters, fixed_iterations=True, polish=False,
        max_rho_updates=0,
    )  # fmt: skip
    solve_fixed = functools.partial(qp.solve, **fixed_opts)
    solve_polish = functools.partial(qp.solve, tol=args.tol, max_iter=args.max_iter, polish=True)

    # qpax: bounds become inequality rows (it has no bound handling).
    try:
        import qpax

        fl, fu = np.isfinite(base[0].lb), np.isfinite(base[0].ub)

        def qpax_one(P, q, A, b, G, h, lb, ub):
            eye = jnp.eye(n, dtype=P.dtype)
            Gq = jnp.concatenate([G, -eye[fl], eye[fu]])
            hq = jnp.concatenate([h, -lb[fl], ub[fu]])
            x, s, z, y, conv, it = qpax.solve_qp(
                P, q, A, b, Gq, hq, solver_tol=args.tol, max_iter=50
            )
            return x, conv, it

        qpax_batched = jax.jit(jax.vmap(qpax_one))
        qpax_version = getattr(qpax, "__version__", "0.1.4")
    except ImportError:
        qpax_batched, qpax_version = None, None

    # ---- reference objectives (Clarabel, float64 on the host)
    clarabel_solve, clarabel_t = None, None
    try:
        import clarabel
        import scipy.sparse as sp

        def clarabel_solve(d):
            fl, fu = np.isfinite(d.lb), np.isfinite(d.ub)
            Gm = np.vstack([d.G, -np.eye(n)[fl], np.eye(n)[fu]])
            hm = np.concatenate([d.h, -d.lb[fl], d.ub[fu]])
            Am = sp.csc_matrix(np.vstack([d.A, Gm]))
            cones = [clarabel.ZeroConeT(d.A.shape[0]), clarabel.NonnegativeConeT(Gm.shape[0])]
            st = clarabel.DefaultSettings()
            st.verbose = False
            s = clarabel.DefaultSolver(
                sp.csc_matrix(np.triu(d.P)), d.q, Am, np.concatenate([d.b, hm]), cones, st
            )
            return s.solve()

        n_ref = min(n_prob, 64)
        t = time.perf_counter()
        ref = [clarabel_solve(d) for d in nxt[:n_ref]]
        clarabel_t = (time.perf_counter() - t) / n_ref
        ref_obj = np.array([r.obj_val for r in ref])
    except ImportError:
        ref_obj = None

    osqp_res = None
    try:
        import osqp
        import scipy.sparse as sp

        def osqp_setup(d):
            m = osqp.OSQP()
            Cm = sp.csc_matrix(np.vstack([d.A, d.G, np.eye(n)]))
            lo = np.concatenate([d.b, np.full(mi, -np.inf), d.lb])
            hi = np.concatenate([d.b, d.h, d.ub])
            m.setup(
                sp.csc_matrix(np.triu(d.P)), d.q, Cm, lo, hi, verbose=False,
                eps_abs=args.tol, eps_rel=args.tol, polish=False, max_iter=4000,
            )  # fmt: skip
            return m, lo, hi

        pairs = list(zip(base, nxt, strict=True))[:64]
        t = time.perf_counter()
        ok, its = 0, []
        for _, d in pairs:
            m, _, _ = osqp_setup(d)
            r = m.solve()
            ok += r.info.status_val == 1
            its.append(r.info.iter)
        t_cold = (time.perf_counter() - t) / len(pairs)
        # warm: the next tick set up (P and A change: untimed), warm-started from the
        # previous tick's primal and dual solution, solve timed
        ts, its_w = [], []
        for d0, d1 in pairs:
            m, _, _ = osqp_setup(d0)
            r0 = m.solve()
            m, _, _ = osqp_setup(d1)
            m.warm_start(x=r0.x, y=r0.y)
            t = time.perf_counter()
            r = m.solve()
            ts.append(time.perf_counter() - t)
            its_w.append(r.info.iter)
        osqp_res = {
            "setup_solve_s": t_cold,
            "warm_solve_s": float(np.median(ts)),
            "solved_fraction": ok / len(pairs),
            "iterations_median_cold": float(np.median(its)),
            "iterations_median_warm": float(np.median(its_w)),
            "version": getattr(osqp, "__version__", None),
        }
    except ImportError:
        pass

    def rel_err(obj):
        if ref_obj is None:
            return None
        o = np.asarray(obj, np.float64)[: len(ref_obj)]
        r = ref_obj[: len(o)]
        return float(np.median(np.abs(o - r) / (1 + np.abs(r))))

    def summary(s, obj_err=True):
        st = np.asarray(s.status)
        it = np.asarray(s.iterations)
        return {
            "solved_fraction": float(np.mean(st == qp.SOLVED)),
            "iterations_median": float(np.median(it)),
            "iterations_p90": float(np.percentile(it, 90)),
            "iterations_max": int(np.max(it)),
            "objective_rel_err_median": rel_err(s.objective) if obj_err else None,
        }

    # ---- real WBC QPs: convergence (the gap 1), one batch of all of them
    real_wbc = None
    if real is not None:
        d0, d1 = stack(real[0], n_real), stack(real[1], n_real)
        kw1 = dict(opts, check_every=1)  # exact iteration counts
        prev = qp.solve(*d0, **kw1)
        real_wbc = {
            "n_problems": n_real,
            "build_s": real_build_s,
            "tol": args.tol,
            "cold": summary(qp.solve(*d1, **kw1)),
            "warm": summary(qp.solve(*d1, init=prev, **kw1)),
            "cold_polish_defaults": summary(qp.solve(*d1, tol=args.tol, max_iter=args.max_iter)),
        }
        # fixed-iteration mode (one compilation each): warm as in the sweep, cold with
        # twice the steps and one ρ update
        k = args.fixed_iters
        real_wbc[f"fixed{k}_warm"] = summary(qp.solve(*d1, init=prev, **fixed_opts))
        fk = dict(fixed_opts, max_iter=2 * k, max_rho_updates=1)
        real_wbc[f"fixed{2 * k}_cold"] = summary(qp.solve(*d1, **fk))
        print("real WBC QPs:", json.dumps(real_wbc), flush=True)

    rows = []
    for B in batches:
        d0, d1 = stack(base, B), stack(nxt, B)
        row = {"batch": B}
        t0 = time.perf_counter()
        prev = solve(*d0)
        jax.block_until_ready(prev)
        cold = solve(*d1)
        warm = solve(*d1, init=prev)
        fixed = solve_fixed(*d1, init=prev)
        jax.block_until_ready((cold, warm, fixed))
        row["compile_s"] = time.perf_counter() - t0
        tc, _ = _timeit(lambda d1=d1: solve(*d1).x)
        tw, _ = _timeit(lambda d1=d1, prev=prev: solve(*d1, init=prev).x)
        tf, _ = _timeit(lambda d1=d1, prev=prev: solve_fixed(*d1, init=prev).x)
        for name, t, s in (("cold", tc, cold), ("warm", tw, warm), ("fixed_warm", tf, fixed)):
            row[name] = {"time_s": t, "solves_per_s": B / t, **summary(s)}
        if qpax_batched is not None:
            out = qpax_batched(*d1)
            jax.block_until_ready(out)
            tq, _ = _timeit(lambda d1=d1: qpax_batched(*d1)[0])
            x = np.asarray(out[0], np.float64)
            obj = [
                0.5 * xi @ nxt[i % n_prob].P @ xi + nxt[i % n_prob].q @ xi
                for i, xi in enumerate(x[:n_prob])
            ]
            row["qpax"] = {
                "time_s": tq,
                "solves_per_s": B / tq,
                "converged_fraction": float(np.mean(np.asarray(out[1]) == 1)),
                "iterations_median": float(np.median(np.asarray(out[2]))),
                "objective_rel_err_median": rel_err(obj),
            }
        rows.append(row)
        q_sps = row.get("qpax", {}).get("solves_per_s", float("nan"))
        print(
            f"batch {B:6d}: cold {B / tc:10.0f}/s warm {B / tw:10.0f}/s fixed {B / tf:10.0f}/s "
            f"qpax {q_sps:10.0f}/s (it cold {row['cold']['iterations_median']:.0f} warm "
            f"{row['warm']['iterations_median']:.0f})",
            flush=True,
        )

    # ---- single-solve latency (batch 1), cold and warm, distinct problems each call
    n_lat = 100 if args.quick else 400
    lat = {}
    n1 = min(n_prob, 64)
    one0 = [[jnp.asarray(a, dt) for a in d] for d in base[:n1]]
    one1 = [[jnp.asarray(a, dt) for a in d] for d in nxt[:n1]]
    prev1 = [solve(*d) for d in one0]

    def exe(fn, with_init):
        """Pre-compiled executable of fn (jit dispatch and Python checks excluded)."""
        if with_init:
            f = jax.jit(lambda P, q, A, b, G, h, lb, ub, w: fn(P, q, A, b, G, h, lb, ub, init=w))
            return f.lower(*one1[0], prev1[0]).compile()
        return jax.jit(fn).lower(*one1[0]).compile()

    cases = {
        "cold": (lambda k: solve(*one1[k % n1]).x),
        "warm": (lambda k: solve(*one1[k % n1], init=prev1[k % n1]).x),
        "cold_polish": (lambda k: solve_polish(*one1[k % n1]).x),
    }
    c_cold, c_warm = exe(solve, False), exe(solve, True)
    cases["cold_compiled"] = lambda k: c_cold(*one1[k % n1]).x
    cases["warm_compiled"] = lambda k: c_warm(*one1[k % n1], prev1[k % n1]).x
    for name, fn in cases.items():
        jax.block_until_ready(fn(0))
        ts = []
        for k in range(n_lat):
            t = time.perf_counter()
            jax.block_until_ready(fn(k))
            ts.append(time.perf_counter() - t)
        ts = np.array(ts) * 1e6
        lat[name] = {"median_us": float(np.median(ts)), "p99_us": float(np.percentile(ts, 99))}
        med, p99 = lat[name]["median_us"], lat[name]["p99_us"]
        print(f"latency {name}: median {med:.0f} us, p99 {p99:.0f} us")

    # In-executable latency: the n1 warm (cold) solves run one after another inside one
    # compiled lax.scan, as inside a jitted control loop; per solve, no dispatch and no
    # output-buffer handling (which costs ~5 µs per returned array at batch 1 on CPU).
    stk = lambda rows: [jnp.stack(c) for c in zip(*rows, strict=True)]
    seq_d1 = stk(one1)
    seq_prev = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *prev1)

    def _seq(with_init):
        def body(acc, a):
            sol = solve(*a[:8], init=a[8]) if with_init else solve(*a[:8])
            return acc + sol.x[0], None

        args = (*seq_d1, seq_prev) if with_init else tuple(seq_d1)
        f = jax.jit(lambda *a: jax.lax.scan(body, jnp.zeros((), dt), a)[0])
        return f.lower(*args).compile(), args

    for name, with_init in (("cold_in_executable", False), ("warm_in_executable", True)):
        f, sargs = _seq(with_init)
        jax.block_until_ready(f(*sargs))
        ts = []
        for _ in range(max(5, n_lat // 10)):
            t = time.perf_counter()
            jax.block_until_ready(f(*sargs))
            ts.append((time.perf_counter() - t) / n1)
        ts = np.array(ts) * 1e6
        lat[name] = {
            "median_us": float(np.median(ts)),
            "p99_us": float(np.percentile(ts, 99)),
            "note": f"mean over {n1} sequential solves in one lax.scan; median/p99 over runs",
        }
        print(f"latency {name}: median {lat[name]['median_us']:.0f} us per solve")

    dev = jax.devices()[0]
    best = max(max(r["warm"]["solves_per_s"], r["fixed_warm"]["solves_per_s"]) for r in rows)
    result = {
        "benchmark": "bench_qp",
        "backend": backend,
        "device": getattr(dev, "device_kind", str(dev)),
        "n_devices": jax.device_count(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "pinned_cpu": pinned,
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "jax_version": jax.__version__,
        "dtype": args.dtype,
        "quick": args.quick,
        "problem_set": "atlas_wbc_problems" if real is not None else "wbc_problem",
        "problem": {
            "n": n,
            "m_eq": me,
            "m_in": mi,
            "n_bounded": int(np.isfinite(base[0].ub).sum()),
        },
        "settings": opts,
        "fixed_settings": fixed_opts,
        "real_wbc": real_wbc,
        "batches": rows,
        "best_warm_solves_per_s": best,
        "latency_batch1": lat,
        "osqp_serial_cpu": osqp_res,
        "clarabel_serial_cpu_s": clarabel_t,
        "qpax_version": qpax_version,
        "targets": {
            "latency_median_le_200us": lat["warm_compiled"]["median_us"] <= 200.0,
            "solves_per_s_ge_1e6": best >= 1e6,
            "real_wbc_converged_ge_99pct": None
            if real_wbc is None
            else real_wbc["cold"]["solved_fraction"] >= 0.99,
        },
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    _plot(result, out.with_suffix(".png"))
    return 0


def _plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    B = [r["batch"] for r in res["batches"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.loglog(B, [r["cold"]["solves_per_s"] for r in res["batches"]], "o-", label="jaxloco.qp cold")
    ax.loglog(B, [r["warm"]["solves_per_s"] for r in res["batches"]], "s-", label="jaxloco.qp warm")
    fx = res["fixed_settings"]["max_iter"]
    ax.loglog(
        B,
        [r["fixed_warm"]["solves_per_s"] for r in res["batches"]],
        "d-",
        label=f"jaxloco.qp warm, fixed {fx} it",
    )
    if all("qpax" in r for r in res["batches"]):
        ax.loglog(B, [r["qpax"]["solves_per_s"] for r in res["batches"]], "^-", label="qpax (PDIP)")
    if res["osqp_serial_cpu"]:
        ax.axhline(
            1 / res["osqp_serial_cpu"]["warm_solve_s"], color="k", ls="--", label="OSQP warm, 1 CPU"
        )
    if res["clarabel_serial_cpu_s"]:
        ax.axhline(1 / res["clarabel_serial_cpu_s"], color="gray", ls=":", label="Clarabel, 1 CPU")
    ax.set_xlabel("batch size")
    ax.set_ylabel("solves / s")
    ax.set_title(f"WBC QP (n={res['problem']['n']}), {res['device']}, {res['dtype']}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
