"""Batched closed-loop rollouts: one engine for reduced models (pure JAX) and MuJoCo models (MJX).

* :mod:`~jaxloco.rollout.engine`: :class:`Plant`, :class:`Monitor`, :func:`rollout` and
  :func:`batched` step any plant under any controller of :mod:`jaxloco.protocol`
  (``lax.scan`` over time, ``vmap`` over worlds; per-world parameters declared with
  ``param_axes``).
* :mod:`~jaxloco.rollout.mjx`: :func:`mjx_plant`, ``mjx.step`` as a plant.
* :mod:`~jaxloco.rollout.chunks`: :func:`compile_chunked` and :func:`run_chunked`, sweeps of
  any size (chunks sized from measured memory, sharded over devices, double-buffered,
  resumable, with a progress bar).
* :mod:`~jaxloco.rollout.distributed`: the multi-process runtime (docs/multihost.md).

See docs/protocol.md.
"""

from jaxloco.rollout import distributed
from jaxloco.rollout.chunks import (
    CPU_MAX_CHUNK_PER_DEVICE,
    CPU_MEMORY_BUDGET,
    ChunkedProgram,
    ChunkStats,
    batch_sharding,
    clear_programs,
    compile_chunked,
    device_description,
    global_mesh,
    local_mesh,
    replicated,
    run_chunked,
)
from jaxloco.rollout.engine import (
    Monitor,
    Plant,
    RolloutResult,
    Trajectory,
    batched,
    check_param_axes,
    n_worlds,
    rollout,
)
from jaxloco.rollout.mjx import mjx_plant

__all__ = [
    "CPU_MAX_CHUNK_PER_DEVICE",
    "CPU_MEMORY_BUDGET",
    "ChunkStats",
    "ChunkedProgram",
    "Monitor",
    "Plant",
    "RolloutResult",
    "Trajectory",
    "batch_sharding",
    "batched",
    "check_param_axes",
    "clear_programs",
    "compile_chunked",
    "device_description",
    "distributed",
    "global_mesh",
    "local_mesh",
    "mjx_plant",
    "n_worlds",
    "replicated",
    "rollout",
    "run_chunked",
]
