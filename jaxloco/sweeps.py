"""Capturability sweeps: samplers, closed-form classification, resumable result folders, CLI.

A sweep samples initial states (uniform box, Sobol, grid; slices fix coordinates, e.g.
``cd_z = 0, c_z = z_f``), rolls each out with the engine of :mod:`jaxloco.rollout` (pure-JAX
or MJX back end), and compares the simulated outcome with the closed-form region:

* VHIP (thesis ch. 4): region of attraction (4.25) of the orbital-energy controller (4.20),
  or (4.5) & (4.7) for the clipped controller (4.22) (section 4.6.2);
* LIP (thesis 2.5, Koolen et al. 2012): N-step capturability ``|xi - foot| <= d_N``.

``agreement`` is the fraction of samples whose outcome matches the closed form, counted over
samples farther than ``margin`` from the boundary: a sample is *near* the boundary when the
closed form changes at any of the points ``x +- margin * scale * e_i`` or the corners
``x + margin * scale * (+-1, ..., +-1)`` (free coordinates only), with ``scale`` the natural
units (lengths over ``z_f``, velocities over ``sqrt(g z_f)``). Near-boundary samples are
counted separately.

Every sweep writes ``DIR/manifest.json``, ``DIR/outcomes.parquet/`` (one file per chunk),
``DIR/summary.json`` and ``DIR/slice.png``; rerunning the same command resumes. CLI::

    jaxloco sweep vhip --backend jax --samples 100000 --out results/vhip
    jaxloco sweep lip --steps 2 --backend mjx --samples 10000 --out results/lip2
"""

from __future__ import annotations

import functools
import itertools
import math
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxloco import _sweep_io as io
from jaxloco import _sweep_models as models
from jaxloco import rollout, vhip
from jaxloco._sweep_lip import sweep_lip
from jaxloco.rollout import distributed as dist

VHIP_STATE = ("c_x", "c_z", "cd_x", "cd_z")
LIP_STATE = ("c_x", "cd_x")
BACKENDS = ("jax", "mjx")
SAMPLERS = ("uniform", "sobol", "grid")
DEFAULT_MARGIN = 0.01
DEFAULT_VHIP_BOX = "c_x=-0.5:-0.3,c_z=z_f,cd_x=-0.5:1.7,cd_z=0"
DEFAULT_LIP_BOX = "c_x=-0.5:0.5,cd_x=-2:2"

# ----------------------------------------------------------------------------------- boxes


class Box(NamedTuple):
    """An axis-aligned box of initial states; ``low == high`` fixes a coordinate (a slice)."""

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @property
    def free(self) -> tuple[bool, ...]:
        return tuple(lo != hi for lo, hi in zip(self.low, self.high, strict=True))

    def as_dict(self) -> dict:
        return {n: [lo, hi] for n, lo, hi in zip(self.names, self.low, self.high, strict=True)}


def parse_box(spec: str | None, names, default: str, symbols: dict | None = None) -> Box:
    """Parse ``"c_x=-0.5:0.5,cd_z=0,c_z=z_f"`` (ranges ``lo:hi``, slices ``value``).

    Items of ``spec`` override those of ``default``; ``symbols`` maps names such as ``z_f``
    to numbers.
    """
    symbols = symbols or {}

    def number(tok: str) -> float:
        tok = tok.strip()
        if tok in symbols:
            return float(symbols[tok])
        try:
            v = float(tok)
        except ValueError:
            raise ValueError(f"--box: cannot read {tok!r} as a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--box: bounds must be finite; got {tok!r}")
        return v

    values: dict[str, tuple[float, float]] = {}
    for part_spec in (default, spec or ""):
        for item in filter(None, (s.strip() for s in part_spec.split(","))):
            if "=" not in item:
                raise ValueError(f"--box: expected name=lo:hi or name=value; got {item!r}")
            name, rng = (s.strip() for s in item.split("=", 1))
            if name not in names:
                raise ValueError(f"--box: unknown coordinate {name!r}; choose from {list(names)}")
            lo, _, hi = rng.partition(":")
            lo_v = number(lo)
            hi_v = number(hi) if hi else lo_v
            if hi_v < lo_v:
                raise ValueError(f"--box: {name} needs lo <= hi; got {rng!r}")
            values[name] = (lo_v, hi_v)
    missing = [n for n in names if n not in values]
    if missing:
        raise ValueError(f"--box: no range for {missing}")
    return Box(tuple(names), tuple(values[n][0] for n in names), tuple(values[n][1] for n in names))


# -------------------------------------------------------------------------------- samplers


@functools.partial(jax.jit, static_argnums=(2, 3))
def _uniform_unit(seed, start, count: int, d: int):
    key = jax.random.key(seed)
    idx = start + jnp.arange(count, dtype=jnp.uint32)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(idx)
    return jax.vmap(lambda k: jax.random.uniform(k, (d,)))(keys)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _grid_unit(start, count: int, shape: tuple[int, ...]):
    idx = start + jnp.arange(count, dtype=jnp.int64 if jax.config.x64_enabled else jnp.int32)
    cols = []
    for n in reversed(shape):
        cols.append(jnp.where(n > 1, (idx % n) / max(n - 1, 1), 0.5))
        idx = idx // n
    return jnp.stack(cols[::-1], axis=-1).astype(jnp.float32)


class Sampler(NamedTuple):
    """Deterministic sampler of a :class:`Box`: ``sample(start, count)`` depends only on the
    sample indices ``start ... start + count - 1`` (not on the chunking or device count).

    Attributes:
      kind: ``"uniform"`` (JAX threefry, one key per sample index folded into ``seed``),
        ``"sobol"`` (scrambled Sobol, ``scipy.stats.qmc``, seeded) or ``"grid"``.
      box: the box (fixed coordinates are not sampled).
      seed: random seed (recorded in the manifest).
      n_samples: number of samples (for ``"grid"``: the product of ``grid_shape``).
      grid_shape: points per free coordinate (grid only).
    """

    kind: str
    box: Box
    seed: int
    n_samples: int
    grid_shape: tuple[int, ...] = ()

    def sample(self, start: int, count: int) -> jax.Array:
        free = np.array(self.box.free)
        d = int(free.sum())
        lo = np.array(self.box.low, np.float32)
        hi = np.array(self.box.high, np.float32)
        if d == 0:
            unit = jnp.zeros((count, 0), jnp.float32)
        elif self.kind == "uniform":
            unit = _uniform_unit(np.uint32(self.seed % 2**32), np.uint32(start), count, d)
        elif self.kind == "grid":
            unit = _grid_unit(start, count, self.grid_shape)
        else:
            from scipy.stats import qmc

            eng = qmc.Sobol(d, scramble=True, seed=self.seed)
            if start:
                eng.fast_forward(start)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "balance properties" for non-powers of 2
                unit = jnp.asarray(eng.random(count), jnp.float32)
        x = jnp.broadcast_to(jnp.asarray(lo), (count, lo.size))
        span = jnp.asarray((hi - lo)[free])
        return x.at[:, np.nonzero(free)[0]].add(unit * span)


def make_sampler(kind: str, box: Box, n_samples: int, seed: int = 0) -> Sampler:
    """A :class:`Sampler`; for ``"grid"`` the points per free axis are ``round(n^(1/d))``."""
    if kind not in SAMPLERS:
        raise ValueError(f"sampler must be one of {SAMPLERS}; got {kind!r}")
    _check_samples(n_samples)
    if not 0 <= int(seed) < 2**32:
        raise ValueError(f"seed must be in [0, 2^32); got {seed}")
    shape: tuple[int, ...] = ()
    if kind == "grid":
        d = sum(box.free)
        per = max(2, int(round(n_samples ** (1.0 / max(d, 1)))))
        shape = (per,) * d
        n_samples = per**d if d else 1
    return Sampler(kind, box, int(seed), int(n_samples), shape)


def _check_samples(n):
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"--samples must be a positive integer; got {n!r}")


# --------------------------------------------------------------------------- classification


def _perturbations(free: tuple[bool, ...]) -> np.ndarray:
    """``(K, n)``: +-e_i and the corners of the cube, over the free coordinates."""
    idx = [i for i, f in enumerate(free) if f]
    dirs = []
    for i in idx:
        for s in (-1.0, 1.0):
            e = np.zeros(len(free))
            e[i] = s
            dirs.append(e)
    if len(idx) > 1:
        for signs in itertools.product((-1.0, 1.0), repeat=len(idx)):
            e = np.zeros(len(free))
            e[idx] = signs
            dirs.append(e)
    return np.array(dirs, np.float32).reshape(-1, len(free))


def near_boundary(classify, x, steps):
    """Whether ``classify`` changes between ``x`` and any of ``x + steps[k]``.

    Args:
      classify: ``(B, n) -> (B,)`` bool closed form.
      x: ``(B, n)`` samples.
      steps: ``(K, n)`` perturbations (e.g. ``margin * scale *`` :func:`_perturbations`).

    Returns:
      ``(B,)`` bool.
    """
    c0 = classify(x)
    near = jnp.zeros_like(c0)
    for k in range(steps.shape[0]):
        near = near | (classify(x + steps[k]) != c0)
    return near


def agreement_counts(simulated, closed_form, near) -> dict:
    """Counts behind ``agreement`` (NumPy bool arrays in, ints out)."""
    simulated, closed_form, near = (np.asarray(a, bool) for a in (simulated, closed_form, near))
    match = simulated == closed_form
    off = ~near
    return {
        "samples": int(match.size),
        "off_boundary_samples": int(off.sum()),
        "off_boundary_matches": int((match & off).sum()),
        "near_boundary_samples": int(near.sum()),
        "near_boundary_matches": int((match & near).sum()),
        "simulated_positive": int(simulated.sum()),
        "closed_form_positive": int(closed_form.sum()),
        "false_positive_off_boundary": int((simulated & ~closed_form & off).sum()),
        "false_negative_off_boundary": int((~simulated & closed_form & off).sum()),
    }


def _agreement_summary(c: dict) -> dict:
    off, near = c["off_boundary_samples"], c["near_boundary_samples"]
    return {
        "agreement": c["off_boundary_matches"] / off if off else float("nan"),
        "near_boundary_count": near,
        "near_boundary_agreement": c["near_boundary_matches"] / near if near else float("nan"),
        "counts": c,
    }


# ------------------------------------------------------------------------------ programs


@functools.cache
def vhip_chunk_fn(
    backend: str,
    dt: float | None,
    substeps: int | None,
    duration: float,
    free: tuple[bool, ...],
    margin: float,
):
    """``(VhipParams, x0 (C, 4)) -> dict`` of outcomes + ``closed_form`` + ``near_boundary``.

    One compiled program per chunk: rollouts (engine), the closed-form region ((4.25) or
    (4.5) & (4.7)) and the near-boundary flag. The controller is ``params.clipped`` (traced:
    both controllers share the program). Cached, so the same arguments give the same
    function (and the engine's cache reuses its compiled program).
    """
    plant = models.vhip_plant(backend, dt, substeps)
    run = rollout.batched(plant, models.vhip_switch_controller, models.vhip_monitor(), duration)
    dirs = jnp.asarray(_perturbations(free))

    def fn(params, x0):
        out = dict(run(params, x0).outcomes)

        def classify(x):
            return jnp.where(
                params.clipped,
                vhip.in_region_of_attraction(x, params.z_f, params.g, clipped=True),
                vhip.in_region_of_attraction(x, params.z_f, params.g, clipped=False),
            )

        v = jnp.sqrt(params.g * params.z_f)
        scale = margin * jnp.stack([params.z_f, params.z_f, v, v])
        out["closed_form"] = classify(x0)
        out["near_boundary"] = near_boundary(classify, x0, dirs * scale)
        out["x0"] = x0
        return out

    fn.steps_per_rollout = plant.n_steps(duration) * (1 if backend == "jax" else substeps or 1)
    return fn


# ------------------------------------------------------------------------------ the sweep


def _columns(out: dict, start: int, names) -> dict:
    x0 = out.pop("x0")
    cols = {"index": np.arange(start, start + x0.shape[0], dtype=np.int64)}
    cols.update({n: x0[:, i] for i, n in enumerate(names)})
    cols.update(out)
    return cols


def _run(
    out_dir,
    *,
    config: dict,
    fn,
    params,
    sampler: Sampler,
    state_names,
    chunk_size: int | None,
    overwrite: bool,
    progress: bool,
    plot,
    devices=None,
) -> dict:
    t_start = time.perf_counter()
    n = sampler.n_samples
    # Multi-process (jax.distributed): a global mesh; only process 0 touches the folder and
    # broadcasts what it found (docs/multihost.md).
    multi = dist.process_count() > 1
    main = dist.is_main()
    if multi and devices is None:
        devices = jax.devices()
    mesh = rollout.local_mesh(devices)

    def on_main(fn, *args):
        # Run fn on process 0 only; its ValueError/OSError reaches every process.
        err = None
        res = None
        if main:
            try:
                res = fn(*args)
            except (ValueError, OSError) as e:
                err = e
        if multi and dist.broadcast_ints([err is not None])[0] and err is None:
            raise ValueError("the sweep failed on process 0 (see its error message)")
        if err is not None:
            raise err
        return res

    def setup():
        folder = io.prepare_folder(out_dir, overwrite)
        return folder, io.load_manifest(folder, config)  # a different sweep fails here

    out, old = on_main(setup) or (Path(out_dir), None)
    old_chunk = int(dist.broadcast_ints([old["chunk_size"] if old is not None else 0])[0])
    if old_chunk:
        chunk_size = old_chunk
    if chunk_size is not None:
        chunk_size = min(int(chunk_size), n)
    t_compile = time.perf_counter()
    program = rollout.compile_chunked(
        fn,
        params,
        len(state_names),
        chunk_size=chunk_size,
        max_chunk_size=None if chunk_size else n,  # never compile for more worlds than needed
        mesh=mesh,
    )
    compile_s = time.perf_counter() - t_compile  # ~0 when the program was cached
    layout = chunk_size or program.chunk_size
    manifest, done = on_main(io.open_sweep, out, config, layout, n) or ({}, set())
    layout = manifest.get("chunk_size", layout)
    if multi:  # every process skips the chunks process 0 found finished
        mask = np.zeros(-(-n // layout), np.int64)
        mask[sorted(done)] = 1
        done = set(np.nonzero(dist.broadcast_ints(mask))[0].tolist())
    counts = dict.fromkeys(agreement_counts([], [], []), 0)
    stride = max(1, n // 20000)
    keep: list[dict] = []

    def absorb(cols):
        c = agreement_counts(cols["balanced"], cols["closed_form"], cols["near_boundary"])
        for k, v in c.items():
            counts[k] += v
        sel = (cols["index"] % stride) == 0
        keep.append({k: np.asarray(v)[sel] for k, v in cols.items()})

    if main:
        for k in sorted(done):
            absorb(io.read_chunk(out, k))

    def on_chunk(k, start, host):
        if not main:
            return
        cols = _columns(dict(host), start, state_names)
        io.write_chunk(out, k, cols)
        absorb(cols)

    t_roll = time.perf_counter()
    stats = rollout.run_chunked(
        program,
        params,
        sampler.sample,
        n,
        on_chunk,
        skip=done,
        chunk_size=layout,
        progress=progress,
        desc=f"sweep {config['model']}",
    )
    roll_s = time.perf_counter() - t_roll
    if multi:  # process 0's counts, so every process returns the same summary
        counts = dict(zip(counts, dist.broadcast_ints(list(counts.values())).tolist(), strict=True))
    png = None
    if plot and keep and main:
        sub = {k: np.concatenate([c[k] for c in keep]) for k in keep[0]}
        png = plot(out / "slice.png", sub)
    wall = time.perf_counter() - t_start
    steps = int(getattr(fn, "steps_per_rollout", 0))
    summary = {
        "model": config["model"],
        "samples": n,
        "backend": config["backend"],
        "device": rollout.device_description(mesh),
        "n_devices": mesh.size,
        "n_processes": dist.process_count(),
        "wall_time_s": wall,
        "rollout_time_s": roll_s,
        "compile_time_s": compile_s,
        "rollouts_computed": stats.rollouts,
        "rollouts_per_s": stats.rollouts / roll_s if roll_s > 0 and stats.rollouts else None,
        "steps_per_rollout": steps,
        "steps_per_s": steps * stats.rollouts / roll_s if roll_s > 0 and stats.rollouts else None,
        "chunk_size": layout,
        "chunks": stats.n_chunks,
        "chunks_resumed": len(done),
        "program_bytes_per_device": program.bytes_per_chunk,
        "agreement_margin": config["margin"],
        "margin_units": "lengths / z_f, velocities / sqrt(g z_f); inf-norm box",
        **_agreement_summary(counts),
        "seed": sampler.seed,
        "sampler": sampler.kind,
        "config": config,
        "files": {"outcomes": io.OUTCOMES, "manifest": "manifest.json", "plot": png},
    }
    if main:
        io.write_json(out / "summary.json", summary)
    return summary


def sweep_vhip(
    out,
    *,
    backend: str = "jax",
    controller: str = "clipped",
    samples: int = 10_000,
    sampler: str = "uniform",
    box: str | None = None,
    seed: int = 0,
    z_f: float = 1.0,
    g: float = vhip.G,
    duration: float = 3.0,
    dt: float | None = None,
    substeps: int | None = None,
    margin: float = DEFAULT_MARGIN,
    max_leg_force: float | None = None,
    max_leg_length: float | None = None,
    chunk_size: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    plot: bool = True,
    devices=None,
) -> dict:
    """Run (or resume) a VHIP region-of-attraction sweep into folder ``out``.

    Samples initial states in ``box`` (default :data:`DEFAULT_VHIP_BOX`, the slice
    ``cd_z = 0, c_z = z_f`` of Fig. 4-6), simulates the clipped (4.22) or orbital-energy
    (4.20) controller for ``duration`` seconds and compares ``balanced`` with the closed form
    ((4.5) & (4.7), or (4.25)). Writes ``summary.json``, ``outcomes.parquet/``, ``slice.png``.

    Args:
      out: result folder (created; resumed if it holds the same sweep).
      backend: ``"jax"`` (Sundman RK4 of :mod:`jaxloco.vhip`, fictitious step ``dt``, default
        0.01) or ``"mjx"`` (``models/vhip.xml``, RK4 with timestep ``dt``, default 1 ms,
        ``substeps`` physics steps per control step, default 1).
      controller: ``"clipped"`` or ``"orbital_energy"``.
      samples: number of samples (> 0).
      sampler: ``"uniform"``, ``"sobol"`` or ``"grid"``.
      box: box spec, e.g. ``"c_x=-0.5:0.5,cd_x=-3:3"`` (overrides the default's items).
      seed: sampler seed.
      z_f, g: desired final height [m], gravity [m/s^2].
      duration: horizon [s].
      margin: boundary margin in natural units.
      max_leg_force, max_leg_length: optional limits (units of ``m g``; m). The closed form
        stays the ideal (limit-free) region, so agreement then measures what the limits cost.
      chunk_size: worlds per chunk (default: measured from memory).
      overwrite: discard an existing sweep in ``out``.
      progress, plot: progress bar; write ``slice.png``.
      devices: devices to shard over (default: all local devices).

    Returns:
      the summary dict (also written to ``out/summary.json``).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if controller not in ("clipped", "orbital_energy"):
        raise ValueError(f"controller must be 'clipped' or 'orbital_energy'; got {controller!r}")
    _check_samples(samples)
    for name, v in (("z_f", z_f), ("g", g), ("duration", duration)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be finite and > 0; got {v}")
    if not (math.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin must be finite and >= 0; got {margin}")
    if dt is not None and not dt > 0:
        raise ValueError(f"dt must be > 0; got {dt}")
    if substeps is not None and substeps < 1:
        raise ValueError(f"substeps must be >= 1; got {substeps}")
    if backend == "jax" and substeps not in (None, 1):
        raise ValueError("substeps applies to the mjx backend only")
    b = parse_box(box, VHIP_STATE, DEFAULT_VHIP_BOX, {"z_f": z_f})
    s = make_sampler(sampler, b, samples, seed)
    dt_eff = (models.JAX_DT if backend == "jax" else models.MJX_TIMESTEP) if dt is None else dt
    sub_eff = None if backend == "jax" else (substeps or models.MJX_SUBSTEPS)
    fn = vhip_chunk_fn(backend, float(dt_eff), sub_eff, float(duration), b.free, float(margin))
    params = models.as_params(z_f, g, max_leg_force, max_leg_length, controller == "clipped")
    config = {
        "model": "vhip",
        "backend": backend,
        "controller": controller,
        "samples": s.n_samples,
        "sampler": s.kind,
        "seed": s.seed,
        "grid_shape": list(s.grid_shape),
        "box": b.as_dict(),
        "z_f": z_f,
        "g": g,
        "duration": duration,
        "dt": dt_eff,
        "substeps": sub_eff,
        "margin": margin,
        "max_leg_force": max_leg_force,
        "max_leg_length": max_leg_length,
        "tolerance": vhip.DEFAULT_TOLERANCE._asdict(),
        "dtype": "float32",
    }

    def plot_fn(path, sub):
        from jaxloco._sweep_plot import plot_vhip

        return plot_vhip(path, sub, b, z_f, g, controller, backend)

    return _run(
        out,
        config=config,
        fn=fn,
        params=params,
        sampler=s,
        state_names=VHIP_STATE,
        chunk_size=chunk_size,
        overwrite=overwrite,
        progress=progress,
        plot=plot_fn if plot else None,
        devices=devices,
    )


# ------------------------------------------------------------------------------------ CLI


def _add_common(p, default_box: str):
    p.add_argument("--backend", choices=BACKENDS, default="jax", help="rollout back end")
    p.add_argument("--samples", type=int, required=True, help="number of initial states")
    p.add_argument("--out", required=True, help="result folder (resumed if it exists)")
    p.add_argument("--sampler", choices=SAMPLERS, default="uniform")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--box", default=None, help=f"box/slice spec (default {default_box!r})")
    p.add_argument(
        "--margin",
        type=float,
        default=DEFAULT_MARGIN,
        help="boundary margin in natural units (default %(default)s)",
    )
    p.add_argument(
        "--dt",
        type=float,
        default=None,
        help="jax: fictitious step (0.01); mjx: physics timestep (VHIP 1e-3)",
    )
    p.add_argument("--substeps", type=int, default=None, help="mjx physics steps per control")
    p.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        help="worlds per chunk (default: measured from device memory)",
    )
    p.add_argument("--overwrite", action="store_true", help="discard an existing sweep in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plot", action="store_true", help="do not write slice.png")
    g = p.add_argument_group(
        "multi-process (jax.distributed; see docs/multihost.md)",
        "one process per host or per GPU; process 0 writes --out",
    )
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="process 0's address")
    g.add_argument("--num-processes", type=int, default=None, help="number of processes")
    g.add_argument("--process-id", type=int, default=None, help="this process's index")
    g.add_argument(
        "--distributed",
        action="store_true",
        help="jax.distributed.initialize() with the cluster detected from the environment "
        "(SLURM, Open MPI)",
    )


def configure_parser(parser) -> None:
    """``jaxloco sweep {vhip,lip}``: see :func:`sweep_vhip` and :func:`sweep_lip`."""
    sub = parser.add_subparsers(dest="model", metavar="<model>")
    sub.required = True
    pv = sub.add_parser("vhip", help="VHIP region-of-attraction sweep (thesis 4.6)")
    _add_common(pv, DEFAULT_VHIP_BOX)
    pv.add_argument("--controller", choices=("clipped", "orbital_energy"), default="clipped")
    pv.add_argument("--z-f", type=float, default=1.0, help="desired final CoM height [m]")
    pv.add_argument("--g", type=float, default=vhip.G, help="gravity [m/s^2]")
    pv.add_argument("--duration", type=float, default=3.0, help="horizon [s]")
    pv.add_argument("--max-leg-force", type=float, default=None, help="units of m g")
    pv.add_argument("--max-leg-length", type=float, default=None, help="m")
    pl = sub.add_parser("lip", help="LIP N-step capturability sweep (thesis 2.5)")
    _add_common(pl, DEFAULT_LIP_BOX)
    pl.add_argument("--steps", type=int, required=True, help="N, the number of steps (>= 0)")
    pl.add_argument("--z0", type=float, default=1.0, help="CoM height [m]")
    pl.add_argument("--g", type=float, default=vhip.G, help="gravity [m/s^2]")
    pl.add_argument(
        "--r-foot",
        type=float,
        default=models.LIP_R_FOOT,
        help="CoP disc radius [m] (default %(default)s)",
    )
    pl.add_argument(
        "--l-max",
        type=float,
        default=models.LIP_L_MAX,
        help="maximum step length [m] (default %(default)s)",
    )
    pl.add_argument(
        "--dt-step",
        type=float,
        default=models.LIP_DT_STEP,
        help="minimum step time [s] (default %(default)s)",
    )
    pl.add_argument(
        "--settle",
        type=float,
        default=models.LIP_SETTLE,
        help="mjx: settling time after the last step [s] (default %(default)s)",
    )
    parser.set_defaults(func=run)


def run(args) -> int:
    """Entry point of ``jaxloco sweep``; returns the exit status."""
    common = dict(
        backend=args.backend,
        samples=args.samples,
        sampler=args.sampler,
        box=args.box,
        seed=args.seed,
        dt=args.dt,
        substeps=args.substeps,
        margin=args.margin,
        chunk_size=args.chunk_size,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        plot=not args.no_plot,
    )
    _check_samples(args.samples)
    if args.chunk_size is not None and args.chunk_size < 1:
        raise ValueError(f"--chunk-size must be a positive integer; got {args.chunk_size}")
    dist.initialize(
        getattr(args, "coordinator", None),
        getattr(args, "num_processes", None),
        getattr(args, "process_id", None),
        auto=getattr(args, "distributed", False),
    )
    if args.model == "vhip":
        summary = sweep_vhip(
            args.out,
            controller=args.controller,
            z_f=args.z_f,
            g=args.g,
            duration=args.duration,
            max_leg_force=args.max_leg_force,
            max_leg_length=args.max_leg_length,
            **common,
        )
    else:
        summary = sweep_lip(
            args.out,
            steps=args.steps,
            z0=args.z0,
            g=args.g,
            r_foot=args.r_foot,
            l_max=args.l_max,
            dt_step=args.dt_step,
            settle=args.settle,
            **common,
        )
    c = summary["counts"]
    if not dist.is_main():
        return 0
    print(
        f"{summary['model']} sweep: {summary['samples']} samples on {summary['device']} "
        f"({summary['backend']}), {summary['wall_time_s']:.2f} s; agreement "
        f"{summary['agreement']:.5f} off boundary ({c['off_boundary_samples']} samples, margin "
        f"{summary['agreement_margin']}), {c['near_boundary_samples']} near boundary -> "
        f"{Path(args.out) / 'summary.json'}"
    )
    return 0


__all__ = [
    "Box",
    "Sampler",
    "parse_box",
    "make_sampler",
    "near_boundary",
    "agreement_counts",
    "vhip_chunk_fn",
    "sweep_vhip",
    "sweep_lip",
    "configure_parser",
    "run",
    "BACKENDS",
    "SAMPLERS",
    "DEFAULT_MARGIN",
]
