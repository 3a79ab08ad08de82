"""The one place that bridges brax 0.14.2 training to jax >= 0.10.

``brax.training`` (PPO, SAC, ``brax.training.pmap``) calls ``jax.device_put_replicated``
and ``jax.device_put_sharded``, which jax 0.10 removed from its public namespace. Before
``brax.training`` is imported, :func:`ensure_device_put` puts them back: the originals
from ``jax._src.api`` when that private module still has them, otherwise the small
reimplementations below (same contract: stack along a new leading device axis, one slice
per device). Nothing else in jax is touched.

The restored functions also give their output the sharding that brax's pmapped functions
give theirs (:func:`pmap_layout`): jax 0.10 lays a pmap output out on a mesh whose axis is
the pmap's ``axis_name`` (brax.training's agents all use ``"i"``), ``device_put_replicated``
on one named ``_device_put_replicated``. Brax feeds the replicated initial ``TrainingState``
to its pmapped ``training_epoch`` and from then on that function's own outputs, so without
this every training run compiled its epoch twice (measured on CPU: 8 s for VHIPBalance,
~95 s for AtlasBalance).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "BRAX_PMAP_AXIS_NAME",
    "device_put_replicated",
    "device_put_sharded",
    "ensure_device_put",
    "pmap_layout",
]

_WRAPPED = "_jaxloco_pmap_layout"


BRAX_PMAP_AXIS_NAME = "i"  # brax.training.agents.*.train._PMAP_AXIS_NAME


def pmap_layout(tree, devices: Sequence[jax.Device], axis_name: str = BRAX_PMAP_AXIS_NAME):
    """Re-lay a pytree of stacked arrays (leading axis = ``devices``) out as the outputs of a
    ``jax.pmap(..., axis_name=axis_name)`` are, so that such a pmapped function sees one
    input sharding on every call (and compiles once)."""
    return jax.pmap(lambda t: t, axis_name=axis_name, devices=list(devices))(tree)


def _with_pmap_layout(put, devices_arg: int):
    def wrapped(*args, **kwargs):
        devices = args[devices_arg] if len(args) > devices_arg else kwargs["devices"]
        return pmap_layout(put(*args, **kwargs), devices)

    setattr(wrapped, _WRAPPED, put)
    wrapped.__doc__ = put.__doc__
    return wrapped


def device_put_sharded(shards: Sequence, devices: Sequence[jax.Device]):
    """Stack ``shards`` (a sequence of equal-structure pytrees) along a new leading axis and
    place slice ``i`` on ``devices[i]`` (the contract of the removed jax function)."""
    if len(shards) != len(devices):
        raise ValueError(f"need one shard per device; got {len(shards)} and {len(devices)}")
    mesh = jax.sharding.Mesh(np.asarray(devices), ("d",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))

    def put(*xs):
        return jax.device_put(jnp.stack([jnp.asarray(x) for x in xs]), sharding)

    return jax.tree.map(put, *shards)


def device_put_replicated(x, devices: Sequence[jax.Device]):
    """Replicate pytree ``x`` along a new leading axis, one copy per device."""
    return device_put_sharded([x] * len(devices), devices)


_SOURCE: dict[str, str] = {}


def ensure_device_put() -> dict[str, str]:
    """Provide ``jax.device_put_replicated``/``jax.device_put_sharded`` for brax training.

    Each comes from jax (if it still has it), else ``jax._src.api``, else the
    reimplementation above, and is wrapped (once) with :func:`pmap_layout`.

    Returns:
      for each name, where it comes from: ``"jax"``, ``"jax._src.api"`` or ``"jaxloco"``.
    """
    import jax._src.api as _api

    fallback = {
        "device_put_replicated": device_put_replicated,
        "device_put_sharded": device_put_sharded,
    }
    for name, ours in fallback.items():
        current = getattr(jax, name, None)
        if current is not None and hasattr(current, _WRAPPED):
            continue  # already done; _SOURCE has it
        if current is not None:
            _SOURCE[name] = "jax"
        elif hasattr(_api, name):
            current, _SOURCE[name] = getattr(_api, name), "jax._src.api"
        else:
            current, _SOURCE[name] = ours, "jaxloco"
        setattr(jax, name, _with_pmap_layout(current, devices_arg=1))
    return dict(_SOURCE)
