"""Multi-process (multi-host) helpers of the chunked engine (:mod:`jaxloco.rollout.chunks`).

JAX's multi-controller runtime: every process runs the same program, ``jax.devices()`` lists
the devices of all processes, and a computation over a mesh of all of them runs in lock step
(XLA collectives: NCCL on GPU, gloo on CPU). The engine uses it as follows:

* one global mesh over ``jax.devices()``; each chunk's initial states are sampled on every
  process (the samplers depend only on the sample indices) and each process puts its own
  slice on its own devices (:func:`to_global`);
* the outcomes of a chunk are all-gathered inside one asynchronous jitted copy
  (:func:`replicate`), so double-buffering is kept and every process can read the whole chunk;
* only process 0 touches the result folder (manifest, Parquet chunks, summary, plot), so no
  shared file system is needed; what process 0 decides (resumed chunks, chunk size, counts,
  errors) reaches the others by :func:`broadcast_ints`.

With one process every helper is the identity or a no-op.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.experimental import multihost_utils


def process_count() -> int:
    """The number of processes of the JAX runtime (1 unless ``jax.distributed`` runs)."""
    return jax.process_count()


def is_main() -> bool:
    """Whether this is process 0 (the one that writes results)."""
    return jax.process_index() == 0


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    auto: bool = False,
) -> bool:
    """Start JAX's multi-process runtime (``jax.distributed.initialize``) if asked.

    Args:
      coordinator: ``HOST:PORT`` of process 0's coordinator service.
      num_processes, process_id: this job's process count and this process's index.
      auto: with no explicit arguments, let JAX detect the cluster (SLURM, Open MPI,
        Kubernetes/TPU environments).

    Returns:
      whether the runtime was started here. Must be called before any JAX computation.
    """
    explicit = (coordinator, num_processes, process_id)
    if all(v is None for v in explicit) and not auto:
        return False
    if any(v is None for v in explicit) and any(v is not None for v in explicit):
        raise ValueError(
            "--coordinator, --num-processes and --process-id go together "
            "(or use --distributed to detect them from the cluster environment)"
        )
    if num_processes is not None:
        if num_processes < 1:
            raise ValueError(f"--num-processes must be >= 1; got {num_processes}")
        if not 0 <= process_id < num_processes:
            raise ValueError(f"--process-id must be in [0, {num_processes}); got {process_id}")
        if ":" not in coordinator:
            raise ValueError(f"--coordinator must be HOST:PORT; got {coordinator!r}")
    try:
        jax.distributed.initialize(
            coordinator_address=coordinator,
            num_processes=num_processes,
            process_id=process_id,
        )
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"jax.distributed.initialize failed: {e}") from e
    return True


def min_int(value: int) -> int:
    """The minimum of ``value`` over all processes."""
    if process_count() == 1:
        return int(value)
    return int(np.min(multihost_utils.process_allgather(np.int64(value))))


def broadcast_ints(values) -> np.ndarray:
    """Process 0's ``values`` (int64 vector; same length on every process) on every process."""
    values = np.asarray(values, np.int64)
    if process_count() == 1:
        return values
    return np.asarray(multihost_utils.broadcast_one_to_all(values), np.int64)


def to_global(x, sharding) -> jax.Array:
    """A global array of host value ``x`` (the same on every process) with ``sharding``."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def replicate(tree, sharding):
    """Asynchronously all-gather a pytree of global arrays onto ``sharding`` (replicated)."""
    return _copy_to(sharding)(tree)


_COPIES: dict = {}


def _copy_to(sharding):
    if sharding not in _COPIES:
        _COPIES[sharding] = jax.jit(lambda t: t, out_shardings=sharding)
    return _COPIES[sharding]


def host(a) -> np.ndarray:
    """Host copy of an array that is fully addressable or replicated."""
    if getattr(a, "is_fully_addressable", True):
        return np.asarray(jax.device_get(a))
    return np.asarray(a.addressable_data(0))


def sync(name: str) -> None:
    """Barrier over all processes."""
    if process_count() > 1:
        multihost_utils.sync_global_devices(name)


__all__ = [
    "broadcast_ints",
    "host",
    "initialize",
    "is_main",
    "min_int",
    "process_count",
    "replicate",
    "sync",
    "to_global",
]
