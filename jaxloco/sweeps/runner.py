"""The sweep runner: a chunk program over a sampler, into a resumable result folder.

:func:`run_sweep` compiles a chunk program (:func:`jaxloco.rollout.compile_chunked`), runs it
over every chunk of a :class:`~jaxloco.sweeps.sampling.Sampler` (double-buffered, sharded,
resumable), writes each chunk's outcomes to the folder (:mod:`jaxloco.sweeps.store`), counts the
agreement with the closed form (:mod:`jaxloco.sweeps.boundary`) and writes ``summary.json``.
With several processes (``jax.distributed``) every process computes and only process 0
touches the folder (docs/multihost.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from jaxloco.rollout import chunks
from jaxloco.rollout import distributed as dist
from jaxloco.sweeps import store
from jaxloco.sweeps.boundary import add_counts, agreement_counts, agreement_summary
from jaxloco.sweeps.sampling import Box, Sampler

# Rows kept in memory for the plot: about this many, evenly spaced in sample index.
_PLOT_ROWS = 20_000


def columns(out: dict, start: int, names) -> dict:
    """Chunk outputs as table columns: ``index``, the state coordinates ``names`` (from the
    output ``x0``) and the other outputs."""
    out = dict(out)
    x0 = out.pop("x0")
    cols = {"index": np.arange(start, start + x0.shape[0], dtype=np.int64)}
    cols.update({n: x0[:, i] for i, n in enumerate(names)})
    cols.update(out)
    return cols


def _on_main(main: bool, multi: bool, fn, *args):
    """Run ``fn`` on process 0 only; its ValueError/OSError reaches every process."""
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


def run_sweep(
    out_dir,
    *,
    config: dict,
    fn: Callable,
    params,
    sampler: Sampler,
    state_names,
    chunk_size: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    plot: Callable | None = None,
    devices=None,
) -> dict:
    """Run (or resume) a sweep of ``fn`` over ``sampler`` into the folder ``out_dir``.

    Args:
      out_dir: result folder (created; resumed if it holds the same sweep, refused if it
        holds another one).
      config: what identifies the sweep (model, back end, box, seed, ...); its fingerprint
        is written into the manifest and every chunk file.
      fn: the chunk program ``(params, x (C, n)) -> dict`` with ``x0`` (the states, named by
        ``state_names``), ``balanced``, ``closed_form``, ``near_boundary`` and optionally
        ``undecided``; compared by equality for the compile cache.
      params: its parameters (replicated on every device).
      sampler: the samples.
      state_names: names of the columns of ``x0``.
      chunk_size: worlds per chunk (default: measured from device memory; a resumed sweep
        keeps its own).
      overwrite: discard an existing sweep in ``out_dir``.
      progress: show a progress bar (stderr).
      plot: ``(path, columns) -> file name`` for ``slice.png`` (a subsample of the rows).
      devices: devices to shard over (default: all local devices; all devices with several
        processes).

    Returns:
      the summary dict (also ``out_dir/summary.json``).
    """
    t_start = time.perf_counter()
    n = sampler.n_samples
    multi = dist.process_count() > 1
    main = dist.is_main()
    if multi and devices is None:
        devices = jax.devices()
    mesh = chunks.local_mesh(devices)

    def setup():
        folder = store.prepare_folder(out_dir, overwrite)
        return folder, store.load_manifest(folder, config)  # a different sweep fails here

    out, old = _on_main(main, multi, setup) or (Path(out_dir), None)
    old_chunk = int(dist.broadcast_ints([old["chunk_size"] if old is not None else 0])[0])
    if old_chunk:
        chunk_size = old_chunk
    if chunk_size is not None:
        chunk_size = min(int(chunk_size), n)
    t_compile = time.perf_counter()
    program = chunks.compile_chunked(
        fn,
        params,
        len(sampler.box.names),
        chunk_size=chunk_size,
        max_chunk_size=None if chunk_size else n,  # never compile for more worlds than needed
        mesh=mesh,
    )
    compile_s = time.perf_counter() - t_compile  # ~0 when the program was cached
    layout = chunk_size or program.chunk_size
    manifest, done = _on_main(main, multi, store.open_sweep, out, config, layout, n) or ({}, set())
    layout = manifest.get("chunk_size", layout)
    if multi:  # every process skips the chunks process 0 found finished
        mask = np.zeros(-(-n // layout), np.int64)
        mask[sorted(done)] = 1
        done = set(np.nonzero(dist.broadcast_ints(mask))[0].tolist())
    counts = agreement_counts([], [], [])
    stride = max(1, n // _PLOT_ROWS)
    keep: list[dict] = []

    def absorb(cols):
        nonlocal counts
        c = agreement_counts(
            cols["balanced"], cols["closed_form"], cols["near_boundary"], cols.get("undecided")
        )
        counts = add_counts(counts, c)
        sel = (cols["index"] % stride) == 0
        keep.append({k: np.asarray(v)[sel] for k, v in cols.items()})

    if main:
        for k in sorted(done):
            absorb(store.read_chunk(out, k))

    def on_chunk(k, start, host):
        if not main:
            return
        cols = columns(host, start, state_names)
        store.write_chunk(out, k, cols, manifest["fingerprint"])
        absorb(cols)

    t_roll = time.perf_counter()
    stats = chunks.run_chunked(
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
    rate = stats.rollouts / roll_s if roll_s > 0 and stats.rollouts else None
    summary = {
        "model": config["model"],
        "samples": n,
        "backend": config["backend"],
        "device": chunks.device_description(mesh),
        "n_devices": mesh.size,
        "n_processes": dist.process_count(),
        "wall_time_s": wall,
        "rollout_time_s": roll_s,
        "compile_time_s": compile_s,
        "rollouts_computed": stats.rollouts,
        "rollouts_per_s": rate,
        "steps_per_rollout": steps,
        "steps_per_s": steps * rate if rate else None,
        "chunk_size": layout,
        "chunks": stats.n_chunks,
        "chunks_resumed": len(done),
        "program_bytes_per_device": program.bytes_per_chunk,
        "agreement_margin": config["margin"],
        "margin_units": config.get(
            "margin_units", "lengths / z_f, velocities / sqrt(g z_f); inf-norm box"
        ),
        **agreement_summary(counts),
        "seed": sampler.seed,
        "sampler": sampler.kind,
        "config": config,
        "fingerprint": manifest.get("fingerprint"),
        "files": {"outcomes": store.OUTCOMES, "manifest": store.MANIFEST, "plot": png},
    }
    if main:
        store.write_json(out / "summary.json", summary)
    return summary


__all__ = ["columns", "run_sweep"]


def run_box_sweep(
    out_dir,
    *,
    head: dict,
    tail: dict,
    sampler: Sampler,
    box: Box,
    fn: Callable,
    params,
    state_names,
    plot: Callable | None,
    chunk_size: int | None,
    overwrite: bool,
    progress: bool,
    devices,
) -> dict:
    """:func:`run_sweep` of a model's sweep over ``sampler`` in ``box`` (float32 rollouts).

    The sweep's config is ``head`` (model, back end, what selects the controller), the
    sampler's fields (count, kind, seed, grid shape, box), then ``tail`` (the model's
    parameters); the other arguments are those of :func:`run_sweep`.
    """
    config = {
        **head,
        "samples": sampler.n_samples,
        "sampler": sampler.kind,
        "seed": sampler.seed,
        "grid_shape": list(sampler.grid_shape),
        "box": box.as_dict(),
        **tail,
        "dtype": "float32",
    }
    return run_sweep(
        out_dir,
        config=config,
        fn=fn,
        params=params,
        sampler=sampler,
        state_names=state_names,
        chunk_size=chunk_size,
        overwrite=overwrite,
        progress=progress,
        plot=plot,
        devices=devices,
    )
