"""Sweeps of any size: chunks sized from measured memory, sharded over devices, double-buffered.

:func:`compile_chunked` compiles one chunk program ``(params, x0 (C, n)) -> outputs``, sharded
over a 1-D device mesh with ``shard_map`` (each device runs the one-device program on its
slice of worlds), at a chunk size measured from the compiled program's ``memory_analysis()``.
:func:`run_chunked` runs a sweep chunk by chunk: chunk ``k + 1`` is dispatched before chunk
``k`` is pulled to the host, finished chunks can be skipped (resumption), and a tqdm bar shows
rollouts/s. Over a mesh that spans several processes (``jax.distributed``, see
docs/multihost.md) every process feeds its own devices and receives every chunk's outputs.
"""

from __future__ import annotations

import math
import os
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm.auto import tqdm

from jaxloco.rollout.distributed import host, is_main, min_int, replicate, to_global

# Chunking defaults. On accelerators the chunk is sized from device.memory_stats(); the CPU
# backend reports no memory statistics, so there a fixed budget is used (documented in
# docs/sweeps.md).
CPU_MEMORY_BUDGET = 1 << 30  # bytes per device for the two chunks in flight
CPU_MAX_CHUNK_PER_DEVICE = 1 << 14
ACCEL_MAX_CHUNK_PER_DEVICE = 1 << 22
ACCEL_MEMORY_FRACTION = 0.4  # of the free device memory, per chunk (two are in flight)
MIN_CHUNK_PER_DEVICE = 64


# ------------------------------------------------------------------ devices and chunking


def local_mesh(devices: Iterable | None = None) -> Mesh:
    """A 1-D mesh with axis ``"world"`` over all local devices (or the given ones)."""
    devices = list(jax.local_devices() if devices is None else devices)
    return Mesh(np.array(devices), ("world",))


def global_mesh() -> Mesh:
    """A 1-D mesh with axis ``"world"`` over the devices of all processes (``jax.devices()``).

    Equals :func:`local_mesh` with one process; after ``jax.distributed.initialize`` it spans
    every host (see docs/multihost.md).
    """
    return local_mesh(jax.devices())


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Sharding that splits the leading (world) axis over the mesh."""
    return NamedSharding(mesh, PartitionSpec("world"))


def replicated(mesh: Mesh) -> NamedSharding:
    """Sharding that replicates an array on every device of the mesh."""
    return NamedSharding(mesh, PartitionSpec())


def device_description(mesh: Mesh | None = None) -> str:
    """``"<backend>: <n> x <device kind>"`` for reports."""
    mesh = mesh or local_mesh()
    dev = mesh.devices.flat[0]
    return f"{jax.default_backend()}: {mesh.size} x {getattr(dev, 'device_kind', str(dev))}"


def _memory_budget(mesh: Mesh) -> tuple[int, int]:
    """(bytes available per chunk per device, max chunk per device)."""
    mine = [d for d in mesh.devices.flat if d.process_index == jax.process_index()]
    dev = mine[0] if mine else mesh.devices.flat[0]
    try:
        stats = dev.memory_stats()
    except Exception:  # noqa: BLE001  (backends without the API)
        stats = None
    if stats and "bytes_limit" in stats:
        free = int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
        budget, cap = int(ACCEL_MEMORY_FRACTION * free), ACCEL_MAX_CHUNK_PER_DEVICE
    else:
        budget = int(os.environ.get("JAXLOCO_CPU_MEMORY_BUDGET", CPU_MEMORY_BUDGET)) // 2
        cap = CPU_MAX_CHUNK_PER_DEVICE
    # Every process must compile the same chunk size: agree on the smallest budget.
    return min_int(budget), cap


def _program_bytes(compiled) -> int | None:
    try:
        ma = compiled.memory_analysis()
    except Exception:  # noqa: BLE001
        return None
    if ma is None:
        return None
    return int(
        ma.temp_size_in_bytes
        + ma.argument_size_in_bytes
        + ma.output_size_in_bytes
        - ma.alias_size_in_bytes
    )


class ChunkedProgram(NamedTuple):
    """A chunk program compiled for a chunk size (see :func:`compile_chunked`)."""

    compiled: Any
    chunk_size: int  # worlds per chunk, all devices together
    bytes_per_chunk: int | None  # measured per device (None: backend gives no analysis)
    mesh: Mesh
    compile_s: float


# Compiled chunk programs, least recently used last; bounded so that programs (and the
# functions they close over) of finished sweeps are released.
_PROGRAMS: OrderedDict = OrderedDict()
_MAX_PROGRAMS = 16


def compile_chunked(
    chunk_fn: Callable,
    params,
    n_features: int,
    *,
    dtype=jnp.float32,
    chunk_size: int | None = None,
    max_chunk_size: int | None = None,
    mesh: Mesh | None = None,
    cache_key=None,
) -> ChunkedProgram:
    """Compile ``chunk_fn(params, x0 (C, n)) -> pytree`` for a chunk size that fits memory.

    With ``chunk_size=None`` the size is measured: the program is compiled at the largest
    candidate per-device size and its ``memory_analysis()`` (arguments + outputs + temporaries,
    per device) is compared with the budget (a fraction of the free memory from
    ``device.memory_stats()`` on accelerators, :data:`CPU_MEMORY_BUDGET` on CPU); the size is
    halved until it fits. With ``max_chunk_size`` (the sweep size) the worlds are split into
    equal chunks no larger than that.
    ``x0`` is sharded over ``mesh`` (all local devices by default),
    ``params`` replicated. The last few compiled programs are kept, keyed on ``cache_key``
    (default ``chunk_fn`` itself, compared by equality: the sweeps' chunk programs are value
    objects), the shapes of ``params`` and the mesh, so repeated sweeps do not recompile.
    """
    mesh = mesh or local_mesh()
    n_dev = mesh.size
    key = (
        cache_key if cache_key is not None else chunk_fn,
        n_features,
        jnp.dtype(dtype).name,
        chunk_size,
        max_chunk_size,
        tuple(d.id for d in mesh.devices.flat),
        jax.tree.structure(params),
        tuple((jnp.shape(p), jnp.result_type(p).name) for p in jax.tree.leaves(params)),
    )
    if key in _PROGRAMS:
        _PROGRAMS.move_to_end(key)
        return _PROGRAMS[key]
    if chunk_size is not None and chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1; got {chunk_size}")
    budget, cap = _memory_budget(mesh)
    # shard_map: every device runs the one-device program on its slice of worlds (no
    # communication), so results do not depend on the number of devices.
    per_device = jax.shard_map(
        chunk_fn,
        mesh=mesh,
        in_specs=(PartitionSpec(), PartitionSpec("world")),
        out_specs=PartitionSpec("world"),
        check_vma=False,
    )
    jitted = jax.jit(per_device, in_shardings=(replicated(mesh), batch_sharding(mesh)))
    params_spec = jax.tree.map(
        lambda p: jax.ShapeDtypeStruct(jnp.shape(p), jnp.result_type(p), sharding=replicated(mesh)),
        params,
    )
    fixed = chunk_size is not None

    def balanced(per_dev_max: int) -> int:
        # With a known total, split it into equal chunks of at most per_dev_max per device
        # (no mostly-padded last chunk).
        if max_chunk_size is None:
            return per_dev_max
        total = -(-int(max_chunk_size) // n_dev)
        n_chunks = -(-total // per_dev_max)
        return max(1, -(-total // n_chunks))

    per_dev = -(-int(chunk_size) // n_dev) if fixed else balanced(cap)
    t0 = time.perf_counter()
    while True:
        size = per_dev * n_dev
        x_spec = jax.ShapeDtypeStruct((size, n_features), dtype, sharding=batch_sharding(mesh))
        compiled = jitted.lower(params_spec, x_spec).compile()
        nbytes = _program_bytes(compiled)
        if fixed or nbytes is None or nbytes <= budget or per_dev <= MIN_CHUNK_PER_DEVICE:
            break
        # Memory grows linearly with the batch: jump to the power of two that fits.
        fit = per_dev * budget / nbytes
        new = max(MIN_CHUNK_PER_DEVICE, 2 ** int(math.floor(math.log2(max(fit, 1.0)))))
        per_dev = balanced(min(new, per_dev // 2))
    prog = ChunkedProgram(compiled, size, nbytes, mesh, time.perf_counter() - t0)
    _PROGRAMS[key] = prog
    while len(_PROGRAMS) > _MAX_PROGRAMS:
        _PROGRAMS.popitem(last=False)
    return prog


def clear_programs() -> None:
    """Forget the compiled chunk programs (the next :func:`compile_chunked` compiles)."""
    _PROGRAMS.clear()


class ChunkStats(NamedTuple):
    """What :func:`run_chunked` did."""

    n_chunks: int
    n_computed: int  # chunks computed in this call
    rollouts: int  # worlds computed in this call
    wall_s: float
    chunk_size: int


def _pad(x, size: int):
    n = x.shape[0]
    if n == size:
        return x
    reps = jnp.broadcast_to(x[-1:], (size - n,) + x.shape[1:])
    return jnp.concatenate([jnp.asarray(x), reps.astype(x.dtype)], axis=0)


def run_chunked(
    program: ChunkedProgram,
    params,
    sample: Callable[[int, int], Any],
    n_total: int,
    on_chunk: Callable[[int, int, dict], None],
    *,
    skip: Iterable[int] = (),
    chunk_size: int | None = None,
    progress: bool = True,
    desc: str = "rollouts",
) -> ChunkStats:
    """Run a sweep of ``n_total`` worlds chunk by chunk, double-buffered.

    Chunk ``k`` covers worlds ``[k C, min((k + 1) C, n_total))`` with ``C = chunk_size``
    (default ``program.chunk_size``, at most that; chunks are padded to the program's size);
    ``sample(start, count)`` returns their initial states ``(count, n)``
    (it must depend only on the world indices, so results do not depend on the chunking or the
    number of devices). The last chunk is padded to ``C``. Chunk ``k + 1`` is dispatched
    before chunk ``k`` is pulled to the host, so the device never waits for the host; then
    ``on_chunk(k, start, outputs)`` receives host NumPy arrays trimmed to ``count`` (write the
    results there: a chunk is finished once ``on_chunk`` returns).

    Args:
      program: from :func:`compile_chunked`.
      params: the parameters the program was compiled for.
      sample: ``(start, count) -> x0``.
      n_total: number of worlds.
      on_chunk: ``(k, start, outputs) -> None``.
      skip: chunk indices already done (resumption).
      chunk_size: the chunk layout (e.g. a resumed sweep's); default the program's size.
      progress: show a tqdm bar (rollouts/s).
      desc: bar label.

    Returns:
      :class:`ChunkStats`.
    """
    if n_total < 0:
        raise ValueError(f"n_total must be >= 0; got {n_total}")
    size = program.chunk_size if chunk_size is None else int(chunk_size)
    if not 1 <= size <= program.chunk_size:
        raise ValueError(f"chunk_size must be in [1, {program.chunk_size}]; got {size}")
    n_chunks = -(-n_total // size)
    skip = set(skip)
    todo = [k for k in range(n_chunks) if k not in skip]
    x_sharding = batch_sharding(program.mesh)
    # Multi-process: each process puts its own slice of the (identically sampled) chunk on its
    # devices, and the outputs are all-gathered so every process can read the whole chunk.
    multi = not all(d.process_index == jax.process_index() for d in program.mesh.devices.flat)
    rep = replicated(program.mesh)
    if multi:
        params = jax.tree.map(lambda p: to_global(p, rep), params)
    else:
        params = jax.device_put(params, rep)
    bar = None
    if progress and is_main():
        done_worlds = sum(min(size, n_total - k * size) for k in skip if k < n_chunks)
        bar = tqdm(total=n_total, initial=done_worlds, desc=desc, unit="rollout", unit_scale=True)
    t0 = time.perf_counter()
    rollouts = 0

    def finish(k, start, count, out):
        nonlocal rollouts
        got = jax.tree.map(host, out) if multi else jax.device_get(out)
        got = jax.tree.map(lambda a: np.asarray(a)[:count], got)
        on_chunk(k, start, got)
        rollouts += count
        if bar is not None:
            bar.update(count)

    pending = None
    try:
        for k in todo:
            start = k * size
            count = min(size, n_total - start)
            x0 = _pad(jnp.asarray(sample(start, count)), program.chunk_size)
            if multi:
                x0 = to_global(x0, x_sharding)
                out = replicate(program.compiled(params, x0), rep)  # async dispatch
            else:
                x0 = jax.device_put(x0, x_sharding)
                out = program.compiled(params, x0)  # async dispatch
            if pending is not None:
                finish(*pending)
            pending = (k, start, count, out)
        if pending is not None:
            finish(*pending)
            pending = None
    finally:
        if bar is not None:
            bar.close()
    return ChunkStats(n_chunks, len(todo), rollouts, time.perf_counter() - t0, size)


__all__ = [
    "ACCEL_MAX_CHUNK_PER_DEVICE",
    "ACCEL_MEMORY_FRACTION",
    "CPU_MAX_CHUNK_PER_DEVICE",
    "CPU_MEMORY_BUDGET",
    "ChunkStats",
    "ChunkedProgram",
    "batch_sharding",
    "clear_programs",
    "compile_chunked",
    "device_description",
    "global_mesh",
    "local_mesh",
    "replicated",
    "run_chunked",
]
