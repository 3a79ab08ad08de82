"""The one place that bridges brax 0.14.2 training to jax >= 0.10.

``brax.training`` (PPO, SAC, ``brax.training.pmap``) calls ``jax.device_put_replicated``
and ``jax.device_put_sharded`` when it trains, and jax 0.10 removed them from its public
namespace. :func:`device_put_functions` puts them back for the duration of a ``with``
block around the training call and restores ``jax`` as it was afterwards (importing
jaxloco changes nothing in jax): the originals from ``jax._src.api`` when that private
module still has them, otherwise the small reimplementations below (same contract: stack
along a new leading device axis, one slice per device). Nothing else in jax is touched.

The restored functions also give their output the sharding that brax's pmapped functions
give theirs (:func:`pmap_layout`): jax 0.10 lays a pmap output out on a mesh whose axis is
the pmap's ``axis_name`` (brax.training's agents all use ``"i"``), ``device_put_replicated``
on one named ``_device_put_replicated``. Brax feeds the replicated initial ``TrainingState``
to its pmapped ``training_epoch`` and from then on that function's own outputs, so without
this every training run compiled its epoch twice (measured on CPU: 8 s for VHIPBalance,
~95 s for AtlasBalance).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "BRAX_PMAP_AXIS_NAME",
    "device_put_functions",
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
_NAMES = ("device_put_replicated", "device_put_sharded")


def ensure_device_put() -> dict[str, str]:
    """Provide ``jax.device_put_replicated``/``jax.device_put_sharded`` for brax training.

    Each comes from jax (if it still has it), else ``jax._src.api``, else the
    reimplementation above, and is wrapped (once) with :func:`pmap_layout`. This sets
    attributes of ``jax``: use :func:`device_put_functions`, which restores them.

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


@contextlib.contextmanager
def device_put_functions() -> Iterator[dict[str, str]]:
    """Within the block, ``jax`` has the functions brax training calls (
    :func:`ensure_device_put`); on exit its attributes are what they were before.

    Yields:
      for each name, where it comes from (see :func:`ensure_device_put`).
    """
    missing = object()
    saved = {name: vars(jax).get(name, missing) for name in _NAMES}
    try:
        yield ensure_device_put()
    finally:
        for name, value in saved.items():
            if value is missing:
                if name in vars(jax):
                    delattr(jax, name)
            else:
                setattr(jax, name, value)
