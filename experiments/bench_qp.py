"""Benchmark of jaxloco.qp on whole-body-control-sized QPs.

Problems: the real momentum controller's QPs for Atlas
(``jaxloco.testing.qp_problems.atlas_wbc_problems``: 36 joint accelerations + 32 contact
weights, 6 centroidal-dynamics equalities, 0 ≤ ρ ≤ ρ_max, at perturbed standing states and
one 2 ms tick later); ``--no-real`` uses random Atlas-like WBC QPs (``wbc_problem``: + 6
hard-task equalities, 4 inequalities, weights 10 / 1 / 1e-3) instead.

Measured on the current JAX backend, same problems, device and dtype:

* single-solve latency (batch 1, median and p99), cold and warm: (a) a pre-compiled
  executable (``jax.jit(...).lower(...).compile()``, Python checks and tracing excluded,
  PjRt dispatch included), (b) through ``qp.solve`` (checks + jit dispatch), (c) inside
  one compiled ``lax.scan`` of 64 solves, as in a jitted control loop (no dispatch);
* solves/s versus batch for jaxloco in five modes, ``cold`` / ``warm`` (while loop to
  the tolerance), ``fixed_cold`` / ``fixed_warm`` (``fixed_iterations=True``: a fixed
  number of steps, one factorisation per ρ stage) and ``fixed_warm_generic`` (the same
  30 warm steps without the ``diagonal_tail`` structure hint; ``tail_speedup`` in the
  summary is ``fixed_warm / fixed_warm_generic`` per batch), and qpax 0.1.4 (batched JAX
  interior point) at every batch;
* real WBC QPs: converged fraction and exact iteration counts, objective vs Clarabel;
* serial CPU references: OSQP (setup+solve, and a warm-started solve) and Clarabel, when
  importable (they are not on the GPU machine).

The JSON is rewritten after every item, so a run that is killed still leaves its data;
an item that would start after ``--budget-s`` is recorded under ``skipped``.

Usage (the result goes to ``experiments/results/bench_qp/<device>.json`` and ``.png``)::

    .venv/bin/python experiments/bench_qp.py [--out PATH.json] [--quick]

GPU (``--quick``): batches 1, 1024, 16384, 65536 and a 150 s budget; without ``--quick``
1 … 262144.
"""

from __future__ import annotations

import os

# Single-threaded LAPACK/BLAS (jaxlib's CPU Cholesky/triangular solves call scipy's
# OpenBLAS): its thread pool otherwise stalls for milliseconds on a shared machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

MODES = ("cold", "warm", "fixed_cold", "fixed_warm", "fixed_warm_generic")
ITEMS = ("latency", "latency_sync", "osqp", "real_wbc", "sweep")


def _timeit(fn, min_time=0.3, min_reps=3, max_reps=200):
    """Median wall time of ``fn()`` (blocking) over repetitions."""
    import jax

    ts = []
    t_start = time.perf_counter()
    while len(ts) < min_reps or (time.perf_counter() - t_start < min_time and len(ts) < max_reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def _stats_us(ts):
    ts = np.asarray(ts) * 1e6
    return {"median_us": float(np.median(ts)), "p99_us": float(np.percentile(ts, 99))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out",
        default=None,
        help="result JSON (default: experiments/results/bench_qp/<device>.json)",
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--batches", default=None, help="comma-separated batch sizes")
    ap.add_argument("--tol", type=float, default=1e-4)
    ap.add_argument("--max-iter", type=int, default=300)
    ap.add_argument("--fixed-iters", type=int, default=30, help="fixed_warm steps (cold: 2×)")
    ap.add_argument("--real", type=int, default=None, help="number of real Atlas WBC QPs")
    ap.add_argument("--no-real", action="store_true", help="random WBC-like QPs only")
    ap.add_argument("--budget-s", type=float, default=None, help="start no item after this")
    ap.add_argument(
        "--diagonal-tail",
        default="auto",
        choices=["auto", "0"],
        help="structure hint for the real WBC QPs (auto: the 32 contact weights; 0: none)",
    )
    ap.add_argument("--items", default=None, help="comma-separated subset of " + ",".join(ITEMS))
    ap.add_argument(
        "--sync-dispatch", action="store_true", help="jax_cpu_enable_async_dispatch=False"
    )
    args = ap.parse_args(argv)
    t_start = time.perf_counter()

    import jax

    if args.sync_dispatch:
        jax.config.update("jax_cpu_enable_async_dispatch", False)

    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jaxloco import qp, results_path, run_info
    from jaxloco.files import write_json
    from jaxloco.testing.qp_problems import QPData, atlas_wbc_problems, perturb, wbc_problem

    backend = jax.default_backend()
    gpu = backend != "cpu"
    dt = jnp.float64 if args.dtype == "float64" else jnp.float32
    if args.batches:
        batches = [int(b) for b in args.batches.split(",")]
    elif gpu:
        batches = [1, 1024, 16384, 65536] if args.quick else [1, 256, 4096, 16384, 65536, 262144]
    else:
        batches = [1, 16, 128] if args.quick else [1, 4, 16, 64, 128, 1024]
    if args.budget_s is None:
        args.budget_s = (150.0 if args.quick else 500.0) if gpu else 900.0
    n_real = 0 if args.no_real else (args.real or (256 if gpu else 64))

    # The real WBC QPs have the structure qp.solve(diagonal_tail=...) exploits: the 32
    # contact weights (the bounded variables, last) have a diagonal, decoupled cost.
    tail = 0 if args.no_real or args.diagonal_tail == "0" else -1  # -1: set from the data
    opts = dict(tol=args.tol, max_iter=args.max_iter, polish=False)
    k = args.fixed_iters
    fixed_warm = dict(tol=args.tol, max_iter=k, fixed_iterations=True, polish=False,
                      max_rho_updates=0)  # fmt: skip
    fixed_cold = dict(fixed_warm, max_iter=2 * k, max_rho_updates=1)
    # fixed_warm_generic: a copy taken before the structure hint is added (below).
    mode_opts = {"cold": opts, "warm": opts, "fixed_cold": fixed_cold, "fixed_warm": fixed_warm,
                 "fixed_warm_generic": dict(fixed_warm)}  # fmt: skip
    out = Path(args.out or results_path("bench_qp"))
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {
        "benchmark": "bench_qp",
        **run_info(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average_start": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "jax_version": jax.__version__,
        "dtype": args.dtype,
        "quick": args.quick,
        "sync_dispatch": args.sync_dispatch,
        "budget_s": args.budget_s,
        "settings": {m: mode_opts[m] for m in MODES},
        "batches": [],
        "latency_batch1": {},
        "skipped": [],
        "errors": [],
    }

    def dump():
        result["elapsed_s"] = time.perf_counter() - t_start
        result["load_average_end"] = os.getloadavg() if hasattr(os, "getloadavg") else None
        write_json(out, result)

    def budget_ok(label):
        if time.perf_counter() - t_start > args.budget_s:
            result["skipped"].append({"item": label, "reason": "budget"})
            print(f"skipped {label} (budget)", flush=True)
            return False
        return True

    # ---- problems: real Atlas WBC QPs (now, next tick) or random WBC-like ones
    t = time.perf_counter()
    if n_real:
        base, nxt = atlas_wbc_problems(n_real, seed=0)
        problem_set = "atlas_wbc_problems"
    else:
        rng = np.random.default_rng(0)
        p0 = [wbc_problem(rng, n_eq_extra=6) for _ in range(64)]
        p1 = [perturb(rng, d, 1e-3) for d in p0]
        base, nxt = (QPData(*[np.stack(a) for a in zip(*ps, strict=True)]) for ps in (p0, p1))
        problem_set = "wbc_problem"
    n_prob = base.q.shape[0]
    n, me, mi = base.q.shape[1], base.A.shape[1], base.G.shape[1]
    if tail < 0:
        tail = int(np.isfinite(base.ub[0]).sum())
        assert np.isfinite(base.ub[0, n - tail :]).all(), "bounded variables must come last"
        for o in (opts, fixed_warm, fixed_cold):
            o["diagonal_tail"] = tail
    result["diagonal_tail"] = tail
    result["problem_set"] = problem_set
    result["problem_build_s"] = time.perf_counter() - t
    result["problem"] = {
        "n": n, "m_eq": me, "m_in": mi, "n_bounded": int(np.isfinite(base.ub[0]).sum()),
        "n_problems": n_prob,
    }  # fmt: skip
    dev0 = [jnp.asarray(a, dt) for a in base]
    dev1 = [jnp.asarray(a, dt) for a in nxt]
    print(f"{problem_set}: {n_prob} problems, n = {n}, built in {result['problem_build_s']:.1f} s")
    dump()

    def tile(d, B):
        idx = jnp.arange(B) % n_prob
        return [jnp.take(a, idx, axis=0) for a in d]

    # ---- reference objectives (Clarabel, float64 on the host)
    ref_obj, clarabel_solve = None, None
    try:
        import clarabel
        import scipy.sparse as sp

        def clarabel_solve(i):
            d = QPData(*[a[i] for a in nxt])
            fl, fu = np.isfinite(d.lb), np.isfinite(d.ub)
            Gm = np.vstack([d.G, -np.eye(n)[fl], np.eye(n)[fu]])
            hm = np.concatenate([d.h, -d.lb[fl], d.ub[fu]])
            Am = sp.csc_matrix(np.vstack([d.A, Gm]))
            cones = [clarabel.ZeroConeT(me), clarabel.NonnegativeConeT(Gm.shape[0])]
            st = clarabel.DefaultSettings()
            st.verbose = False
            s = clarabel.DefaultSolver(
                sp.csc_matrix(np.triu(d.P)), d.q, Am, np.concatenate([d.b, hm]), cones, st
            )
            return s.solve()

        n_ref = min(n_prob, 64)
        t = time.perf_counter()
        ref_obj = np.array([clarabel_solve(i).obj_val for i in range(n_ref)])
        result["clarabel_serial_cpu_s"] = (time.perf_counter() - t) / n_ref
    except ImportError:
        result["clarabel_serial_cpu_s"] = None

    def rel_err(obj):
        if ref_obj is None:
            return None
        o = np.asarray(obj, np.float64)[: len(ref_obj)]
        r = ref_obj[: len(o)]
        return float(np.median(np.abs(o - r) / (1 + np.abs(r))))

    def summary(s):
        st, it = np.asarray(s.status), np.asarray(s.iterations)
        return {
            "solved_fraction": float(np.mean(st == qp.SOLVED)),
            "iterations_median": float(np.median(it)),
            "iterations_p90": float(np.percentile(it, 90)),
            "iterations_max": int(np.max(it)),
            "objective_rel_err_median": rel_err(s.objective[:n_prob]),
        }

    # qpax: bounds become inequality rows (it has no bound handling).
    qpax_batched = None
    try:
        import qpax

        fl, fu = np.isfinite(base.lb[0]), np.isfinite(base.ub[0])

        def qpax_one(P, q, A, b, G, h, lb, ub):
            eye = jnp.eye(n, dtype=P.dtype)
            Gq = jnp.concatenate([G, -eye[fl], eye[fu]])
            hq = jnp.concatenate([h, -lb[fl], ub[fu]])
            x, s, z, y, conv, it = qpax.solve_qp(
                P, q, A, b, Gq, hq, solver_tol=args.tol, max_iter=50
            )
            return x, conv, it

        qpax_batched = jax.jit(jax.vmap(qpax_one))
        result["qpax_version"] = getattr(qpax, "__version__", "0.1.4")
    except ImportError:
        result["qpax_version"] = None

    # ---- items
    def latency():
        """Batch-1 latency: (a) compiled executable, (b) qp.solve, (c) inside lax.scan."""
        lat = result["latency_batch1"]
        n1 = min(n_prob, 64)
        one0 = [[a[i] for a in dev0] for i in range(n1)]
        one1 = [[a[i] for a in dev1] for i in range(n1)]
        reps = 100 if (args.quick or gpu) else 400
        f_cold = jax.jit(lambda *d: qp.solve(*d, **opts))
        f_warm = jax.jit(lambda *d: qp.solve(*d[:8], init=d[8], **opts))
        c_cold = f_cold.lower(*one1[0]).compile()
        prev1 = [c_cold(*d) for d in one0]
        c_warm = f_warm.lower(*one1[0], prev1[0]).compile()
        cases = {
            "cold_compiled": lambda i: c_cold(*one1[i % n1]),
            "warm_compiled": lambda i: c_warm(*one1[i % n1], prev1[i % n1]),
            "cold_solve": lambda i: qp.solve(*one1[i % n1], **opts),
            "warm_solve": lambda i: qp.solve(*one1[i % n1], init=prev1[i % n1], **opts),
        }
        for name, fn in cases.items():
            jax.block_until_ready(fn(0))
            ts, cpu = [], []
            for i in range(reps):
                t, tc = time.perf_counter(), time.process_time()
                jax.block_until_ready(fn(i))
                ts.append(time.perf_counter() - t)
                cpu.append(time.process_time() - tc)
            # CPU time of the process (all its threads): less inflated by other load.
            lat[name] = {**_stats_us(ts), "cpu_time_median_us": float(np.median(cpu) * 1e6)}
            print(f"latency {name}: {lat[name]}", flush=True)
            dump()
        # (c) n1 solves one after another inside one compiled lax.scan (a jitted control
        # loop): per solve, no dispatch, no output buffers; median/p99 over repetitions.
        seq1 = [jnp.stack(c) for c in zip(*one1, strict=True)]
        seq_prev = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *prev1)
        for name, warm in (("cold_in_scan", False), ("warm_in_scan", True)):

            def body(acc, a, warm=warm):
                sol = qp.solve(*a[:8], init=a[8], **opts) if warm else qp.solve(*a[:8], **opts)
                return acc + sol.x[0], sol.iterations

            sargs = (*seq1, seq_prev) if warm else tuple(seq1)
            f = jax.jit(lambda *a, body=body: jax.lax.scan(body, jnp.zeros((), dt), a))
            f = f.lower(*sargs).compile()
            its = np.asarray(f(*sargs)[1])
            ts, cpu = [], []
            for _ in range(max(10, reps // 4)):
                t, tc = time.perf_counter(), time.process_time()
                jax.block_until_ready(f(*sargs))
                ts.append((time.perf_counter() - t) / n1)
                cpu.append((time.process_time() - tc) / n1)
            lat[name] = {
                **_stats_us(ts),
                "cpu_time_median_us": float(np.median(cpu) * 1e6),
                "iterations_median": float(np.median(its)),
                "note": f"mean over {n1} sequential solves in one lax.scan; median/p99 over runs",
            }
            print(f"latency {name}: {lat[name]}", flush=True)
            dump()

    cold_exe = {}  # batch -> compiled cold solve (also makes the warm starts)

    def sweep_item(B, mode):
        row = next((r for r in result["batches"] if r["batch"] == B), None)
        if row is None:
            row = {"batch": B}
            result["batches"].append(row)
        d0, d1 = tile(dev0, B), tile(dev1, B)
        t = time.perf_counter()
        if mode == "qpax":
            f = qpax_batched.lower(*d1).compile()
            comp = time.perf_counter() - t
            x, conv, it = jax.block_until_ready(f(*d1))
            ts = _timeit(lambda: f(*d1)[0])
            xx = np.asarray(x[:n_prob], np.float64)
            P1, q1 = nxt.P[: len(xx)], nxt.q[: len(xx)]
            obj = 0.5 * np.einsum("bi,bij,bj->b", xx, P1, xx) + np.einsum("bi,bi->b", q1, xx)
            row["qpax"] = {
                "time_s": ts, "solves_per_s": B / ts, "compile_s": comp,
                "converged_fraction": float(np.mean(np.asarray(conv) == 1)),
                "iterations_median": float(np.median(np.asarray(it))),
                "objective_rel_err_median": rel_err(obj),
            }  # fmt: skip
        else:
            o = mode_opts[mode]
            if "warm" in mode:
                if B not in cold_exe:
                    cold_exe[B] = jax.jit(lambda *d: qp.solve(*d, **opts)).lower(*d0).compile()
                prev = cold_exe[B](*d0)
                f = jax.jit(lambda *d: qp.solve(*d[:8], init=d[8], **o))
                f = f.lower(*d1, prev).compile()
                run = lambda: f(*d1, prev)  # noqa: E731
            else:
                f = jax.jit(lambda *d: qp.solve(*d, **o)).lower(*d1).compile()
                run = lambda: f(*d1)  # noqa: E731
                if mode == "cold":
                    cold_exe[B] = f
            comp = time.perf_counter() - t
            sol = jax.block_until_ready(run())
            ts = _timeit(run)
            row[mode] = {"time_s": ts, "solves_per_s": B / ts, "compile_s": comp, **summary(sol)}
        r = row[mode]
        print(f"batch {B:6d} {mode:10s}: {r['solves_per_s']:10.0f} solves/s "
              f"(it {r['iterations_median']:.0f}, compile {comp:.1f} s)", flush=True)  # fmt: skip
        dump()

    def real_wbc():
        """Convergence on the real QPs: exact iteration counts (check_every=1)."""
        kw1 = dict(opts, check_every=1)
        prev = qp.solve(*dev0, **kw1)
        res = {"n_problems": n_prob, "tol": args.tol}
        res["cold"] = summary(qp.solve(*dev1, **kw1))
        res["warm"] = summary(qp.solve(*dev1, init=prev, **kw1))
        res["cold_polish_defaults"] = summary(qp.solve(*dev1, tol=args.tol, max_iter=args.max_iter))
        res[f"fixed{k}_warm"] = summary(qp.solve(*dev1, init=prev, **fixed_warm))
        res[f"fixed{2 * k}_cold"] = summary(qp.solve(*dev1, **fixed_cold))
        result["real_wbc"] = res
        print("real WBC QPs:", json.dumps(res), flush=True)
        dump()

    def baselines():
        """OSQP serial (host): setup+solve, and the next tick warm-started (solve timed)."""
        import osqp
        import scipy.sparse as sp

        def setup(d):
            m = osqp.OSQP()
            Cm = sp.csc_matrix(np.vstack([d.A, d.G, np.eye(n)]))
            lo = np.concatenate([d.b, np.full(mi, -np.inf), d.lb])
            hi = np.concatenate([d.b, d.h, d.ub])
            m.setup(
                sp.csc_matrix(np.triu(d.P)), d.q, Cm, lo, hi, verbose=False,
                eps_abs=args.tol, eps_rel=args.tol, polish=False, max_iter=4000,
            )  # fmt: skip
            return m

        pick = lambda d, i: QPData(*[a[i] for a in d])  # noqa: E731
        m_p = min(n_prob, 64)
        t = time.perf_counter()
        ok, its = 0, []
        for i in range(m_p):
            r = setup(pick(nxt, i)).solve()
            ok += r.info.status_val == 1
            its.append(r.info.iter)
        t_cold = (time.perf_counter() - t) / m_p
        ts, its_w = [], []
        for i in range(m_p):
            r0 = setup(pick(base, i)).solve()
            m = setup(pick(nxt, i))
            m.warm_start(x=r0.x, y=r0.y)
            t = time.perf_counter()
            r = m.solve()
            ts.append(time.perf_counter() - t)
            its_w.append(r.info.iter)
        result["osqp_serial_cpu"] = {
            "setup_solve_s": t_cold,
            "warm_solve_s": float(np.median(ts)),
            "warm_solve_p99_s": float(np.percentile(ts, 99)),
            "solved_fraction": ok / m_p,
            "iterations_median_cold": float(np.median(its)),
            "iterations_median_warm": float(np.median(its_w)),
            "version": getattr(osqp, "__version__", None),
        }
        print("OSQP:", result["osqp_serial_cpu"], flush=True)
        dump()

    def latency_sync():
        """The batch-1 latencies again in a child process with synchronous CPU dispatch
        (``jax_cpu_enable_async_dispatch=False``, a process-wide setting)."""
        import subprocess
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            child = Path(tmp) / "sync.json"
            cmd = [sys.executable, __file__, "--out", str(child), "--items", "latency"]
            cmd += ["--sync-dispatch", "--dtype", args.dtype, "--tol", str(args.tol)]
            cmd += ["--max-iter", str(args.max_iter), "--budget-s", "1e9"]
            cmd += ["--no-real"] if not n_real else ["--real", str(n_real)]
            cmd += ["--quick"] if args.quick else []
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, timeout=1200)
            sync = json.loads(child.read_text())["latency_batch1"]
        result["latency_batch1_sync_dispatch"] = sync
        for name, v in sync.items():
            print(f"latency (sync dispatch) {name}: {v['median_us']:.0f} / {v['p99_us']:.0f} us")
        dump()

    items = []
    # qpax 0.1.4 under jax.vmap on XLA CPU hung (all threads idle in futex waits, > 100 s)
    # at batch 256, twice; 128 ran in 0.4 s. On the CPU it is run up to 128 only.
    qpax_max = 128 if not gpu else max(batches)
    for B in batches:
        if qpax_batched is not None and B > qpax_max:
            result["skipped"].append({"item": f"sweep_{B}_qpax", "reason": "qpax hangs on CPU"})
    # On the GPU the largest batch first: it decides the throughput target, should the
    # budget cut the sweep short.
    order = sorted(batches, reverse=True) if gpu else batches
    sweep = [(f"sweep_{B}_{m}", lambda B=B, m=m: sweep_item(B, m))
             for B in order for m in (*MODES, "qpax")
             if m != "qpax" or (qpax_batched is not None and B <= qpax_max)]  # fmt: skip
    if gpu:  # throughput first (the GPU target), then the rest
        items = [*sweep, ("real_wbc", real_wbc), ("latency", latency), ("osqp", baselines)]
    else:  # latency first (the CPU target)
        items = [("latency", latency), ("latency_sync", latency_sync), ("osqp", baselines)]
        items += [("real_wbc", real_wbc), *sweep]
    if args.items:
        want = set(args.items.split(","))
        if not want <= set(ITEMS):
            raise SystemExit(f"--items: unknown {sorted(want - set(ITEMS))}; choose from {ITEMS}")
        items = [
            (lb, f) for lb, f in items if lb in want or ("sweep" in want and lb[:6] == "sweep_")
        ]
    for label, fn in items:
        if not budget_ok(label):
            continue
        try:
            fn()
        except ImportError as e:  # optional baselines absent (e.g. on the GPU machine)
            result["skipped"].append({"item": label, "reason": f"import: {e}"})
        except Exception as e:  # noqa: BLE001 -- one failed item must not lose the rest
            result["errors"].append({"item": label, "error": repr(e)[:500]})
            print(f"error in {label}: {e!r}", flush=True)
        dump()

    rows = result["batches"]
    best = {m: max((r[m]["solves_per_s"] for r in rows if m in r), default=None) for m in MODES}
    lat = result["latency_batch1"]
    faster = [
        r["batch"]
        for r in rows
        if "qpax" in r
        and max(r.get(m, {}).get("solves_per_s", 0.0) for m in MODES) > r["qpax"]["solves_per_s"]
    ]
    result["best_solves_per_s"] = best
    # The structure hint's speedup, same run and batch: 30 warm steps with and without it.
    result["tail_speedup"] = {
        str(r["batch"]): r["fixed_warm"]["solves_per_s"] / r["fixed_warm_generic"]["solves_per_s"]
        for r in rows
        if "fixed_warm" in r and "fixed_warm_generic" in r
    }
    result["targets"] = {
        "latency_warm_in_scan_median_le_200us": (
            lat["warm_in_scan"]["median_us"] <= 200.0 if "warm_in_scan" in lat else None
        ),
        "solves_per_s_ge_1e6": max((v for v in best.values() if v), default=0.0) >= 1e6,
        "faster_than_qpax_at_batches": faster,
        "qpax_batches": [r["batch"] for r in rows if "qpax" in r],
    }
    dump()
    for B, ratio in result["tail_speedup"].items():
        print(f"batch {B}: fixed_warm / fixed_warm_generic = {ratio:.2f}")
    print(f"wrote {out}")
    _plot(result, out.with_suffix(".png"))
    return 0


def _plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2), width_ratios=[1.6, 1])
    rows = sorted(res["batches"], key=lambda r: r["batch"])
    marks = {"cold": "o-", "warm": "s-", "fixed_cold": "v--", "fixed_warm": "d--",
             "fixed_warm_generic": "x:", "qpax": "^:"}  # fmt: skip
    for m, style in marks.items():
        pts = [(r["batch"], r[m]["solves_per_s"]) for r in rows if m in r]
        if pts:
            label = "qpax (PDIP)" if m == "qpax" else f"jaxloco.qp {m}"
            ax.loglog(*zip(*pts, strict=True), style, label=label)
    osqp = res.get("osqp_serial_cpu")
    if osqp:
        ax.axhline(1 / osqp["warm_solve_s"], color="k", ls="--", lw=0.8, label="OSQP warm, 1 CPU")
    if res.get("clarabel_serial_cpu_s"):
        ax.axhline(
            1 / res["clarabel_serial_cpu_s"], color="gray", ls=":", lw=0.8, label="Clarabel, 1 CPU"
        )
    ax.set_xlabel("batch size")
    ax.set_ylabel("solves / s")
    when = f", {res['date'][:10]}" if res.get("date") else ""
    ax.set_title(f"WBC QP (n={res['problem']['n']}), {res['device']}, {res['dtype']}{when}",
                 fontsize=9)  # fmt: skip
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    _plot_right(ax2, res, rows, osqp)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def _plot_right(ax, res, rows, osqp):
    """Batch-1 latency; where the run has none (a GPU run spends its budget on the sweep),
    the structure hint's speedup per batch; else what was skipped, so the panel is never
    blank."""
    lat = res.get("latency_batch1", {})
    names = [k for k in lat if isinstance(lat[k], dict) and "median_us" in lat[k]]
    if names:
        med = [lat[k]["median_us"] for k in names]
        p99 = [lat[k]["p99_us"] for k in names]
        y = np.arange(len(names))
        ax.barh(y, p99, color="#cccccc", label="p99")
        ax.barh(y, med, color="#4477aa", label="median")
        ax.axvline(200, color="r", ls="--", lw=0.8, label="200 µs target")
        if osqp:
            ax.axvline(osqp["warm_solve_s"] * 1e6, color="k", ls=":", lw=0.8, label="OSQP warm")
        ax.set_yticks(y, names, fontsize=7)
        ax.set_xlabel("batch-1 latency (µs)")
        ax.legend(fontsize=7)
        return
    pts = [(r["batch"], r["fixed_warm"]["solves_per_s"] / r["fixed_warm_generic"]["solves_per_s"])
           for r in rows if "fixed_warm" in r and "fixed_warm_generic" in r]  # fmt: skip
    if pts:
        ax.semilogx(*zip(*pts, strict=True), "d-", color="tab:red")
        for b, r in pts:
            ax.annotate(f"{r:.2f}×", (b, r), textcoords="offset points", xytext=(4, 4), fontsize=7)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("batch size")
        ax.set_ylabel("fixed_warm / fixed_warm_generic")
        ax.set_title(f"diagonal_tail={res.get('diagonal_tail')} speedup (no latency rows)",
                     fontsize=9)  # fmt: skip
        ax.grid(True, which="both", alpha=0.3)
        return
    skipped = ", ".join(s["item"] for s in res.get("skipped", [])[:6]) or "none"
    ax.text(0.5, 0.5, f"no latency rows\n(skipped: {skipped})", ha="center", va="center",
            fontsize=8, transform=ax.transAxes)  # fmt: skip
    ax.set_axis_off()


if __name__ == "__main__":
    sys.exit(main())
